"""The physical checks every prediction must pass, for any mesh, scheme or knee setting.

Each check takes a ``pred`` fixture; a test module imports them all (``from prediction_checks import *``)
and defines its own ``pred``, so pytest collects them there with that module's predictions. The
checks: the independent Pinocchio check, the knee following theta(t) in swing and locked in stance,
motor and hip bounds, periodicity with the stride shift, ground reactions (zero in swing, carrying the
weight over the cycle) and clinical measures in physiological ranges.
"""

from __future__ import annotations

import numpy as np
import pytest

from kafo_tuner import check_prediction
from kafo_tuner.study.check import BETWEEN_NODE_LIMITS
from kafo_tuner.gait.knee import knee_for_side, knee_setting_from_dict

KNEES = ("knee_angle_r", "knee_angle_l")
__all__ = ["test_converges_and_passes_independent_check", "test_knee_follows_trajectory_in_swing_and_is_locked_in_stance", "test_motor_and_hip_bounds_hold", "test_cycle_is_periodic_with_stride_shift", "test_ground_reactions_zero_in_swing_and_carry_the_weight", "test_measures_in_physiological_ranges"]


def test_converges_and_passes_independent_check(pred):
    """Converged; the check recomputed from the prediction's own arrays (``check_prediction``) is the stored one;
    every node figure within its limit; the between-node figures reported against their body-weight bounds.
    Whether they hold there is the mesh's to show: ``usable`` says so (the converged configuration asserts it in
    test_predict_converged_mesh.py; the coarse and default meshes are previews that do not)."""
    assert pred.converged, pred.status
    again = check_prediction(pred)
    assert again["failed"] == pred.check["failed"] and again["passed"] == pred.check["passed"], (again, pred.check)
    assert [f for f in pred.check["failed"] if not f.startswith("between_nodes")] == [], pred.check
    between = pred.check["between_nodes"]
    assert set(BETWEEN_NODE_LIMITS) <= set(between)
    assert {f"between_nodes.{k}" for k, lim in BETWEEN_NODE_LIMITS.items() if between[k] > lim} <= set(pred.check["failed"])
    assert pred.usable == pred.check["passed"]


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
    for hip, (lower, upper) in pred.hip_torque_limits_nm.items():
        tau = pred.tau[:, pred.torque_names.index(hip)]
        assert lower < 0.0 < upper
        assert lower - 1e-6 <= tau.min() and tau.max() <= upper + 1e-6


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
