"""Trajectories between collocation nodes: exact on cubics, and what the measures gain from them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kafo_tuner.gait.interpolation import hermite, repeat_per_interval, subdivide
from kafo_tuner.gait.measures import compute_measures, measures_between_nodes
from kafo_tuner.ocp.problem import Guess, build_mesh
from kafo_tuner.gait.patterns import load_pattern
from kafo_tuner.ocp.reference import resample


def _cubic(t):
    """A cubic per column and its first three derivatives."""
    a, b, c, d = np.array([0.3, -1.2]), np.array([-0.5, 0.4]), np.array([1.1, 0.2]), np.array([0.05, -0.3])
    t = np.asarray(t)[:, None]
    return a * t**3 + b * t**2 + c * t + d, 3 * a * t**2 + 2 * b * t + c, 6 * a * t + 2 * b, np.broadcast_to(6 * a, (len(t), 2))


def test_hermite_reproduces_a_cubic_between_nodes():
    nodes = np.array([0.0, 0.13, 0.4, 0.41, 0.9, 1.3])
    query = np.linspace(0.0, 1.3, 97)
    q, qd, _, _ = _cubic(nodes)
    assert np.max(np.abs(hermite(nodes, q, qd, query) - _cubic(query)[0])) < 1e-12


def test_subdivide_and_schedule_repeat():
    t = subdivide(np.array([0.0, 1.0, 3.0]), 4)
    assert np.allclose(t, [0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert repeat_per_interval(np.array([True, False, True]), 4).tolist() == [True] * 4 + [False] * 4 + [True]


def test_resample_onto_a_finer_mesh_keeps_the_collocated_curves():
    """A cubic q (q-dot quadratic, q-ddot linear, jerk constant) is carried exactly to the new nodes."""
    pat = load_pattern("four_point_alternating")
    coarse, fine = build_mesh(pat, 3.0, None, "coarse"), build_mesh(pat, 3.0, None, "fine")
    durations = np.array([s.duration_guess for s in coarse.segments])
    t_src = coarse.node_times(durations)
    q2, qd2, qdd2, jerk2 = _cubic(t_src)

    def wide(m2, cols):
        out = np.zeros((len(t_src), cols))
        out[:, :2] = m2
        return out

    g = Guess(wide(q2, 31), wide(qd2, 31), wide(qdd2, 31), wide(q2, 25), wide(q2, 18), wide(jerk2, 31),
              wide(qd2, 25), durations, 0.5)
    r = resample(g, coarse, fine)
    t_dst = fine.node_times(durations)
    q, qd, qdd, _ = _cubic(t_dst)
    assert r.q.shape == (fine.n_intervals + 1, 31)
    for got, want in ((r.q, q), (r.qd, qd), (r.qdd, qdd), (r.tau, q)):
        assert np.max(np.abs(got[:, :2] - want)) < 1e-12


@pytest.fixture(scope="module")
def smooth_cycle(sci_model):
    """A standing body whose pelvis rises and falls (cos) or whose hips swing (sin): q(t) and q-dot(t)."""
    model = sci_model
    q0 = np.zeros(len(model.coordinates))
    q0[model.coordinates.index("pelvis_ty")] = -model.point_position(model.foot_mid_name("r"), q0)[1]
    ty, hip_r, hip_l = (model.coordinates.index(c) for c in ("pelvis_ty", "hip_flexion_r", "hip_flexion_l"))
    w, a_r, a_l = 2 * np.pi, math.radians(20.0), math.radians(12.0)

    def curve(t, what):
        q, qd = np.tile(q0, (len(t), 1)), np.zeros((len(t), len(q0)))
        if what == "pelvis":
            q[:, ty] += 0.05 + 0.03 * np.cos(w * t)
            qd[:, ty] = -0.03 * w * np.sin(w * t)
        else:
            q[:, hip_r], qd[:, hip_r] = a_r * np.sin(w * t), a_r * w * np.cos(w * t)
            q[:, hip_l], qd[:, hip_l] = a_l * np.sin(w * t + 1.0), a_l * w * np.cos(w * t + 1.0)
        return q, qd

    n = 11  # intervals over a 1 s cycle: the pelvis is lowest at t = 0.5 s, between nodes 5 and 6
    swing = np.zeros(n + 1, bool)
    swing[3:8] = True  # foot_r swings from node 3 until touchdown at node 8 (t = 0.27 ... 0.73 s)
    stance = {"foot_r": ~swing, "foot_l": ~np.roll(swing, 6), "crutch_r": np.ones(n + 1, bool),
              "crutch_l": np.ones(n + 1, bool)}
    toe = model.point_position(model.toe_name("r"), q0)[1]
    return model, np.linspace(0.0, 1.0, n + 1), curve, stance, toe


def test_measures_between_nodes_find_the_lowest_toe_between_nodes(smooth_cycle):
    """The pelvis is lowest at t = 0.5 s, mid-interval: the toe is then 0.02 m above its standing height."""
    model, t, curve, stance, toe = smooth_cycle
    q, qd = curve(t, "pelvis")
    dense = measures_between_nodes(model, t, q, qd, stance).foot_clearance_m.right
    nodes_only = compute_measures(model, t, q, stance).foot_clearance_m.right
    assert dense - (toe + 0.02) == pytest.approx(0.0, abs=1e-5)
    assert nodes_only - (toe + 0.02) > 1e-3  # the nodes alone miss the lowest point by over 1 mm


def test_measures_between_nodes_find_the_hip_range(smooth_cycle):
    """Hip flexion 20 sin(2 pi t) and 12 sin(2 pi t + 1) deg: ROM 40 and 24 deg, peaks between nodes."""
    model, t, curve, stance, _ = smooth_cycle
    q, qd = curve(t, "hips")
    dense = measures_between_nodes(model, t, q, qd, stance)
    nodes_only = compute_measures(model, t, q, stance)
    assert dense.hip_flexion_rom_deg.right == pytest.approx(40.0, rel=2e-3)
    assert dense.hip_flexion_rom_deg.left == pytest.approx(24.0, rel=2e-3)
    for side, full in (("right", 40.0), ("left", 24.0)):
        err_dense = abs(getattr(dense.hip_flexion_rom_deg, side) - full)
        assert abs(getattr(nodes_only.hip_flexion_rom_deg, side) - full) > 5 * err_dense
    assert dense.stride_length_m == pytest.approx(nodes_only.stride_length_m, abs=1e-12)
    assert dense.cadence_steps_per_min == pytest.approx(120.0, rel=1e-12)
