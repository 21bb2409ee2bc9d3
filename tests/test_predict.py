"""Predictions on the coarse mesh for the default SCI subject (fast tier).

Each prediction is solved once per session (through the shared results cache, so the service
tests reuse the same coarse solves); the assertions are physical: dynamics re-checked
with Pinocchio, the knee following theta(t) in swing and locked in stance, motor and hip bounds,
periodicity, and clinical measures in physiological ranges.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from kafo_tuner import Device, KneeTrajectory, PerLegKnee, Prediction, SolveSettings, Subject, build_model, predict
from kafo_tuner.study.check import CHECK_LIMITS, point_errors, stacked_grf
from kafo_tuner.study.results_store import ResultStore, cached_predict
from kafo_tuner.ocp.solve import INFEASIBLE_STATUSES
from kafo_tuner.gait.observed import default_observed
from kafo_tuner.model.opensim_files import read_storage
from kafo_tuner.gait.patterns import load_pattern
from kafo_tuner.ocp.reference import get_reference
from kafo_tuner.study.prediction import ROTATIONAL
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

KNEES = ("knee_angle_r", "knee_angle_l")
COARSE = SolveSettings(mesh="coarse")


@pytest.fixture(scope="module")
def locked(sci_subject, kafo_cache):
    return cached_predict(sci_subject, settings=COARSE, store=ResultStore(kafo_cache))


@pytest.fixture(scope="module")
def flexed(sci_subject, locked, kafo_cache):
    return cached_predict(sci_subject, knee=KneeTrajectory(k_a=30), settings=COARSE, warm_start=locked,
                          store=ResultStore(kafo_cache))


@pytest.fixture(scope="module")
def per_leg(sci_subject, flexed):
    """Right knee k_a = 40 deg, left knee locked: one trajectory per leg."""
    return predict(sci_subject, knee=PerLegKnee(right=KneeTrajectory(k_a=40), left=None), settings=COARSE,
                   warm_start=flexed)


@pytest.fixture(params=["locked", "flexed", "per_leg"])
def pred(request):
    return request.getfixturevalue(request.param)


def test_opensim_files_and_json_round_trip(pred, tmp_path):
    labels, data, in_degrees = read_storage(pred.write_mot(tmp_path / "k.mot"))
    assert labels == ["time", *pred.coordinates] and in_degrees
    i = pred.coordinates.index("hip_flexion_r")
    np.testing.assert_allclose(data[:, 1 + i], np.degrees(pred.q[:, i]), rtol=1e-6, atol=1e-6)
    assert "hip_flexion_r" in ROTATIONAL
    labels, data, _ = read_storage(pred.write_sto(tmp_path / "g.sto"))
    j = labels.index("foot_r_force_vy")
    np.testing.assert_allclose(data[:, j], pred.grf["foot_r"][:, 1], rtol=1e-6, atol=1e-5)
    back = Prediction.from_dict(json.loads(json.dumps(pred.to_dict())))
    for name in ("time", "q", "qd", "qdd", "tau", "durations"):  # bit for bit: a sweep warm-starts from this form
        assert np.array_equal(getattr(back, name), getattr(pred, name)), name
    assert all(np.array_equal(back.grf[c], pred.grf[c]) for c in pred.grf)
    assert back.measures == pred.measures and back.usable == pred.usable


def test_per_leg_trajectory_moves_only_that_knee(per_leg, flexed):
    """Right knee to 40 deg, left locked: the left knee angle is 0 at every node, the right peaks at 40 deg."""
    cols = {s: per_leg.coordinates.index(f"knee_angle_{s}") for s in "rl"}
    assert np.max(np.abs(per_leg.q[:, cols["l"]])) == 0.0
    assert np.degrees(per_leg.q[:, cols["r"]].max()) == pytest.approx(40.0, rel=0.05)
    assert per_leg.knee == {"right": KneeTrajectory(k_a=40).model_dump(), "left": None}
    right_swing = np.sum(np.diff(per_leg.time)[~per_leg.stance["foot_r"][:-1]])
    assert right_swing >= KneeTrajectory(k_a=40).t_c - 1e-9


def test_flexed_knee_needs_another_knee_torque_than_the_straight_knee(flexed):
    """Flexion itself changes the knee's load: at the flexed prediction's deepest swing flexion, the knee torque its
    motion needs (Pinocchio, ground reactions zero in swing) differs from the torque the same motion with the knee
    straight needs by more than the check's torque tolerance (the shank's weight acts at a lever that flexion
    changes), and the prediction carries the former."""
    col = flexed.coordinates.index("knee_angle_r")
    k = int(np.argmax(flexed.q[:, col]))
    assert not flexed.stance["foot_r"][k] and flexed.q[k, col] > np.radians(20)
    model = build_model(Subject(**flexed.subject), Device(**flexed.device))
    grf = stacked_grf(flexed)[k]
    on = {c: bool(flexed.stance[c][k]) for c in flexed.stance}
    _, flexed_need = point_errors(model, model.pin.createData(), flexed.q[k], flexed.qd[k], flexed.qdd[k],
                                  flexed.tau[k], grf, on)
    straight = [x[k].copy() for x in (flexed.q, flexed.qd, flexed.qdd)]
    for x in straight:
        x[col] = 0.0
    _, straight_need = point_errors(model, model.pin.createData(), *straight, flexed.tau[k], grf, on)
    tol = CHECK_LIMITS["torque_mismatch_nm"]
    assert abs(flexed_need[col] - straight_need[col]) > tol
    assert flexed.tau[k, flexed.torque_names.index("knee_angle_r")] == pytest.approx(flexed_need[col], abs=tol)


def test_a_prediction_via_another_mesh_ends_on_its_own_mesh_and_counts_both_solves(sci_subject, locked):
    """``via_mesh``: the default mesh first (from the coarse locked knee), then the coarse mesh from there.

    Each solve is cut at 3 iterations (a converged default-mesh stage takes minutes): what is asserted is
    the staging, that both solves ran and count as the prediction's work, and that the answer says it is
    not converged."""
    back = predict(sci_subject, settings=COARSE.but(via_mesh="default", max_iterations=3), warm_start=locked)
    (stage,) = back.extra["stages"]
    assert stage["mesh"] == "default" and stage["iterations"] == 3 and not stage["converged"]
    assert back.mesh == "coarse" and back.q.shape[0] - 1 == 28  # 6 per swing, 1 per multiple support
    assert back.iterations == 6 and back.solve_time_s > stage["solve_time_s"] > 0
    assert not back.converged and not back.usable


def test_full_cycle_starts_from_its_half_cycle_only_when_that_converged(sci_subject):
    """Cut at 3 iterations, the half-cycle stage stops unconverged: the full cycle is then started from the
    reference, not from that iterate, and both solves count as the prediction's work."""
    lines: list[str] = []
    pred = predict(sci_subject, settings=COARSE.but(max_iterations=3), log=lines.append)
    (half,) = pred.extra["stages"]
    assert half["symmetric"] and not half["converged"] and half["iterations"] == 3
    assert pred.iterations == 6 and not pred.converged and not pred.extra["symmetric"]
    assert any("the full cycle starts from the reference" in line for line in lines), lines


def test_failed_solve_is_reported_not_raised(sci_subject, locked):
    """A solve that stops early (a 1 N m motor, 50 degrees, 150 iterations) is an answer, flagged, not a verdict.

    A stop for iterations proves nothing about the setting (only IPOPT's local-infeasibility stop does): it is
    "not converged", with the torque the last iterate's motion demands at knees and hips (Pinocchio) reported.
    """
    weak = Device(knee_motor_peak_torque_nm=1.0)
    # the stored locked-knee reference (the weak motor's own would be computed from scratch: minutes)
    reference = get_reference(build_model(sci_subject), load_pattern("four_point_alternating"),
                              observed=default_observed(sci_subject))
    pred = predict(sci_subject, weak, knee=KneeTrajectory(k_a=50), settings=COARSE.but(max_iterations=150),
                   warm_start=locked, reference=reference)
    assert not pred.converged and not pred.usable
    if pred.status in INFEASIBLE_STATUSES:
        assert "k_a=50" in pred.infeasible_reason and pred.status in pred.infeasible_reason
    else:
        assert pred.infeasible_reason is None, pred.infeasible_reason
    demand = pred.check["torque_demand_nm"]
    assert set(demand) >= set(KNEES) and all(v >= 0 for v in demand.values())
    assert pred.knee_torque_limit_nm == 1.0
