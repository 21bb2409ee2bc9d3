"""Corrupted copies of a solved prediction, for the independent check to catch (``kafo_tuner.check_prediction``).

Each returns a new ``Prediction`` (the original is left alone) with one physical inconsistency.
"""

from __future__ import annotations

import copy

import numpy as np

from kafo_tuner import Prediction

G = 9.81


def copy_of(pred: Prediction) -> Prediction:
    """A deep copy through the JSON form (bit for bit)."""
    return Prediction.from_dict(copy.deepcopy(pred.to_dict()))


def stance_node(pred: Prediction, contact: str = "foot_r") -> int:
    """An interior node (not the last) where ``contact`` is on the ground."""
    on = np.flatnonzero(np.asarray(pred.stance[contact], bool)[:-1])
    return int(on[len(on) // 2])


def perturbed_q(pred: Prediction, coordinate: str = "hip_flexion_r", delta_rad: float = 0.05) -> Prediction:
    """The right hip flexed by ``delta_rad`` more at one stance node (nothing else changed)."""
    bad = copy_of(pred)
    bad.q[stance_node(pred), pred.coordinates.index(coordinate)] += delta_rad
    return bad


def dropped_contact(pred: Prediction, contact: str = "foot_r") -> Prediction:
    """The ground reaction of one contact removed at every node (the foot still on the ground)."""
    bad = copy_of(pred)
    bad.grf[contact] = np.zeros_like(bad.grf[contact])
    bad.grf_moments[contact] = np.zeros_like(bad.grf_moments[contact])
    return bad


def shifted_knee(pred: Prediction, side: str = "r", nodes: int = 1) -> Prediction:
    """The knee's angle, rate and acceleration moved ``nodes`` nodes later along the cycle."""
    bad = copy_of(pred)
    col = pred.coordinates.index(f"knee_angle_{side}")
    for x in (bad.q, bad.qd, bad.qdd):
        x[:-1, col] = np.roll(x[:-1, col], nodes)
        x[-1, col] = x[0, col]
    return bad


def between_node_jolt(pred: Prediction, g_fraction: float = 0.5) -> Prediction:
    """The nodes kept, but the vertical pelvis jerk at one node raised so that the collocated curve halfway through
    the interval after it accelerates upwards by ``g_fraction`` g more (the cubic Hermite midpoint of q-ddot moves by
    h/8 times the jerk change): only between nodes does the body then need a force of ``g_fraction`` body weight."""
    bad = copy_of(pred)
    k = stance_node(pred)
    h = float(pred.time[k + 1] - pred.time[k])
    jerk = np.array(bad.extra["jerk"], float)
    jerk[k, pred.coordinates.index("pelvis_ty")] += 8.0 * g_fraction * G / h
    bad.extra["jerk"] = jerk.tolist()
    return bad
