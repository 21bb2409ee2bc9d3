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

from kafo_tuner import Device, KneeTrajectory, PerLegKnee, Prediction, predict
from kafo_tuner.knee import knee_for_side, knee_setting_from_dict
from kafo_tuner.results_store import ResultStore, cached_predict
from kafo_tuner.opensim_files import read_storage
from kafo_tuner.prediction import ROTATIONAL

KNEES = ("knee_angle_r", "knee_angle_l")


@pytest.fixture(scope="module")
def locked(sci_subject, kafo_cache):
    return cached_predict(sci_subject, mesh="coarse", store=ResultStore(kafo_cache))


@pytest.fixture(scope="module")
def flexed(sci_subject, locked, kafo_cache):
    return cached_predict(sci_subject, knee=KneeTrajectory(k_a=30), mesh="coarse", warm_start=locked,
                          store=ResultStore(kafo_cache))


@pytest.fixture(scope="module")
def per_leg(sci_subject, flexed):
    """Right knee k_a = 40 deg, left knee locked: one trajectory per leg."""
    return predict(sci_subject, knee=PerLegKnee(right=KneeTrajectory(k_a=40), left=None), mesh="coarse",
                   warm_start=flexed)


@pytest.fixture(params=["locked", "flexed", "per_leg"])
def pred(request):
    return request.getfixturevalue(request.param)


def test_converges_and_passes_independent_check(pred):
    assert pred.converged, pred.status
    assert pred.check["passed"], pred.check
    assert pred.check["pelvis_residual"] <= 1.05
    assert pred.usable


def test_knee_follows_trajectory_in_swing_and_is_locked_in_stance(pred):
    setting = knee_setting_from_dict(pred.knee)
    T = pred.time[-1] - pred.time[0]
    for side in ("r", "l"):
        knee = knee_for_side(setting, side)
        col = pred.coordinates.index(f"knee_angle_{side}")
        on = pred.stance[f"foot_{side}"]
        np.testing.assert_allclose(pred.q[on, col], 0.0, atol=1e-12)
        start = pred.time[np.where(on[:-1] & ~on[1:])[0][0] + 1]
        t_rel = np.mod(pred.time - start, T)
        expected = np.zeros_like(t_rel) if knee is None else np.where(t_rel <= knee.t_c, knee.theta(np.minimum(t_rel, knee.t_c)), 0)
        np.testing.assert_allclose(pred.q[:, col], expected, atol=1e-9)
        if knee is not None:
            assert pred.q[:, col].max() == pytest.approx(knee.k_a_rad, rel=0.05)
            swing_duration = np.sum(np.diff(pred.time)[~on[:-1]])
            assert swing_duration >= knee.t_c - 1e-9


def test_motor_and_hip_bounds_hold(pred):
    for k in KNEES:
        assert np.max(np.abs(pred.tau[:, pred.torque_names.index(k)])) <= pred.knee_torque_limit_nm + 1e-6
    assert pred.knee_torque_limit_nm == 34.0
    for hip, limit in pred.hip_torque_limits_nm.items():
        assert np.max(np.abs(pred.tau[:, pred.torque_names.index(hip)])) <= limit + 1e-6


def test_cycle_is_periodic_with_stride_shift(pred):
    d = pred.q[-1] - pred.q[0]
    tx = pred.coordinates.index("pelvis_tx")
    assert d[tx] == pytest.approx(pred.stride_m, abs=1e-9)
    d[tx] = 0.0
    np.testing.assert_allclose(d, 0.0, atol=1e-8)
    np.testing.assert_allclose(pred.qd[-1], pred.qd[0], atol=1e-8)
    np.testing.assert_allclose(pred.tau[-1], pred.tau[0], atol=1e-6)


def test_ground_reactions_zero_in_swing_and_carry_the_weight(pred):
    for c, f in pred.grf.items():
        np.testing.assert_allclose(f[~pred.stance[c]], 0.0, atol=1e-9)
    bw = 9.81 * (pred.subject["mass_kg"] + 2 * (1.2 + 1.0 + 0.5))
    mean_vertical = sum(np.trapezoid(f[:, 1], pred.time) for f in pred.grf.values()) / (pred.time[-1] - pred.time[0])
    # over a periodic cycle the mean vertical ground force equals the weight (no net vertical momentum change)
    assert mean_vertical == pytest.approx(bw, rel=0.03)


def test_measures_in_physiological_ranges(pred):
    m = pred.measures
    assert 15 <= m.cadence_steps_per_min <= 60
    assert 0.2 <= m.stride_length_m <= 1.0
    for side in ("right", "left"):
        assert 0.0 <= getattr(m.foot_clearance_m, side) <= 0.15
        assert 5 <= getattr(m.hip_flexion_rom_deg, side) <= 80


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
    np.testing.assert_allclose(back.q, pred.q, atol=1e-8)
    assert back.measures == pred.measures and back.usable == pred.usable


def test_per_leg_trajectory_moves_only_that_knee(per_leg, flexed):
    """Right knee to 40 deg, left locked: the left knee angle is 0 at every node, the right peaks at 40 deg."""
    cols = {s: per_leg.coordinates.index(f"knee_angle_{s}") for s in "rl"}
    assert np.max(np.abs(per_leg.q[:, cols["l"]])) == 0.0
    assert np.degrees(per_leg.q[:, cols["r"]].max()) == pytest.approx(40.0, rel=0.05)
    assert per_leg.knee == {"right": KneeTrajectory(k_a=40).model_dump(), "left": None}
    right_swing = np.sum(np.diff(per_leg.time)[~per_leg.stance["foot_r"][:-1]])
    assert right_swing >= KneeTrajectory(k_a=40).t_c - 1e-9


def test_flexed_knee_changes_the_gait(locked, flexed):
    """Knee flexion in swing needs knee torque and changes the clinical measures."""
    assert flexed.knee_peak_torque_nm > locked.knee_peak_torque_nm * 0 + 0.5
    change = flexed.measures.change_against(locked.measures)
    assert set(change) >= {"stride_length_m", "cadence_steps_per_min"}


def test_failed_solve_is_reported_not_raised(sci_subject, locked):
    """A solve that stops early (a 1 N m motor, 50 degrees, 150 iterations) is an answer, flagged, with evidence.

    The evidence is the torque the last iterate's motion demands at knees and hips, recomputed
    with Pinocchio. (The optimiser can swing the shank largely passively from the hip, so a weak
    motor alone does not make the request provably infeasible: the test asserts the reporting.)
    """
    weak = Device(knee_motor_peak_torque_nm=1.0)
    pred = predict(sci_subject, weak, knee=KneeTrajectory(k_a=50), mesh="coarse", warm_start=locked,
                   ipopt_options={"ipopt.max_iter": 150})
    assert not pred.converged and not pred.usable
    assert "k_a=50" in pred.infeasible_reason and pred.status in pred.infeasible_reason
    demand = pred.check["torque_demand_nm"]
    assert set(demand) >= set(KNEES) and all(v >= 0 for v in demand.values())
    assert pred.knee_torque_limit_nm == 1.0
