"""How a solve that stopped short is classified: infeasible (with evidence) or only not converged (fast tier)."""

from __future__ import annotations

import importlib
from types import SimpleNamespace

from kafo_tuner import Device, KneeTrajectory
from kafo_tuner.cli_predict import _not_usable_reason

P = importlib.import_module("kafo_tuner.predict")  # the module (``kafo_tuner.predict`` is also the function)
HIP_LIMITS = {"hip_flexion_r": 40.0, "hip_adduction_r": 33.2}
WITHIN = {"knee_angle_r": 20.0, "knee_angle_l": 19.0, "hip_flexion_r": 39.9, "hip_adduction_r": 30.0}


def test_iteration_limit_without_torque_evidence_is_not_called_infeasible():
    """Running out of iterations with every demanded torque within its bound says nothing about feasibility."""
    reason = P._infeasibility_evidence("Maximum_Iterations_Exceeded", {"torque_demand_nm": WITHIN}, Device(),
                                       HIP_LIMITS, KneeTrajectory(k_a=30))
    assert reason is None


def test_torque_above_its_bound_is_the_evidence_whatever_the_stop():
    """A knee torque above the motor limit and a hip torque above its capacity bound are both named, with units."""
    demand = dict(WITHIN, knee_angle_l=40.5, hip_adduction_r=33.9)
    reason = P._infeasibility_evidence("Maximum_Iterations_Exceeded", {"torque_demand_nm": demand}, Device(),
                                       HIP_LIMITS, KneeTrajectory(k_a=30))
    assert reason.startswith("no feasible gait found for k_a=30") and "Maximum_Iterations_Exceeded" in reason
    assert "knee_angle_l needs 40.5 N m, above the motor limit 34 N m" in reason
    assert "hip_adduction_r needs 33.9 N m, above the hip capacity bound 33.2 N m" in reason
    assert "knee_angle_r" not in reason and "hip_flexion_r" not in reason


def test_excess_within_the_check_tolerance_is_not_evidence():
    """A torque over its bound by no more than the check's torque tolerance (0.6 N m), which a converged
    solution that passes the check may itself demand, does not make a stopped solve infeasible; just past it does."""
    tol = P.CHECK_LIMITS["torque_mismatch_nm"]
    for name, bound in (("knee_angle_r", Device().knee_motor_peak_torque_nm), ("hip_flexion_r", HIP_LIMITS["hip_flexion_r"])):
        near = dict(WITHIN, **{name: bound + 0.9 * tol})
        assert P._infeasibility_evidence("Maximum_Iterations_Exceeded", {"torque_demand_nm": near}, Device(),
                                         HIP_LIMITS, KneeTrajectory(k_a=30)) is None
        past = dict(WITHIN, **{name: bound + 1.1 * tol})
        reason = P._infeasibility_evidence("Maximum_Iterations_Exceeded", {"torque_demand_nm": past}, Device(),
                                           HIP_LIMITS, KneeTrajectory(k_a=30))
        assert reason is not None and name in reason


def test_infeasibility_stop_is_reported_even_within_bounds():
    """IPOPT's own infeasibility stops are reported as such, saying no torque was above its bound."""
    for status in sorted(P.INFEASIBLE_STATUSES):
        reason = P._infeasibility_evidence(status, {"torque_demand_nm": WITHIN}, Device(), HIP_LIMITS, None)
        assert status in reason and "no torque above its bound at the last iterate" in reason


def test_cli_says_why_a_prediction_is_not_usable():
    base = dict(infeasible_reason=None, converged=False, status="Maximum_Iterations_Exceeded", iterations=1500)
    assert _not_usable_reason(SimpleNamespace(**base)) == (
        "the solver did not converge (IPOPT: Maximum_Iterations_Exceeded, 1500 iterations)")
    assert _not_usable_reason(SimpleNamespace(**dict(base, infeasible_reason="no feasible gait"))) == "no feasible gait"
    assert _not_usable_reason(SimpleNamespace(**dict(base, converged=True))) == "the independent check failed"
