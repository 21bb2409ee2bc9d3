"""How a solve that stopped short is classified: infeasible only where IPOPT proves it (with evidence),
otherwise only not converged (fast tier)."""

from __future__ import annotations

import importlib
from types import SimpleNamespace

from kafo_tuner import Device, KneeTrajectory
from kafo_tuner.study.check import CHECK_LIMITS, infeasibility_evidence
from kafo_tuner.cli.predict import _not_usable_reason
from kafo_tuner.ocp.solve import INFEASIBLE_STATUSES

HIP_LIMITS = {"hip_flexion_r": 40.0, "hip_adduction_r": 33.2}
WITHIN = {"knee_angle_r": 20.0, "knee_angle_l": 19.0, "hip_flexion_r": 39.9, "hip_adduction_r": 30.0}
PROOF = "Infeasible_Problem_Detected"  # IPOPT: converged to a point of local infeasibility


def test_only_a_local_infeasibility_stop_is_a_proof():
    """Restoration failing, iterations or time running out, a too-small step: where IPOPT ended, not a proof."""
    assert INFEASIBLE_STATUSES == {PROOF}
    for status in ("Restoration_Failed", "Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded",
                   "Search_Direction_Becomes_Too_Small", "Error_In_Step_Computation"):
        assert infeasibility_evidence(status, {"torque_demand_nm": WITHIN}, Device(), HIP_LIMITS, None) is None


def test_a_torque_an_unconverged_iterate_demands_is_no_evidence():
    """An iterate stopped for iterations may demand any torque on its way: not "no feasible gait", only not converged."""
    demand = dict(WITHIN, knee_angle_l=40.5, hip_adduction_r=33.9)
    assert infeasibility_evidence("Maximum_Iterations_Exceeded", {"torque_demand_nm": demand}, Device(), HIP_LIMITS,
                                  KneeTrajectory(k_a=30)) is None


def test_with_the_proof_the_torques_over_their_bounds_are_named_with_units():
    """A knee torque above the motor limit and a hip torque above its capacity bound are both named, with units,
    and the constraint violation IPOPT could not reduce."""
    demand = dict(WITHIN, knee_angle_l=40.5, hip_adduction_r=33.9)
    reason = infeasibility_evidence(PROOF, {"torque_demand_nm": demand}, Device(), HIP_LIMITS, KneeTrajectory(k_a=30),
                                    max_violation=0.25)
    assert reason.startswith("no feasible gait found for k_a=30") and PROOF in reason and "0.25 left" in reason
    assert "knee_angle_l needs 40.5 N m, above the motor limit 34 N m" in reason
    assert "hip_adduction_r needs 33.9 N m, above the hip capacity bound 33.2 N m" in reason
    assert "knee_angle_r" not in reason and "hip_flexion_r" not in reason


def test_excess_within_the_check_tolerance_is_not_named():
    """A torque over its bound by no more than the check's torque tolerance (0.6 N m), which a converged
    solution that passes the check may itself demand, is not named; just past it is."""
    tol = CHECK_LIMITS["torque_mismatch_nm"]
    for name, bound in (("knee_angle_r", Device().knee_motor_peak_torque_nm), ("hip_flexion_r", HIP_LIMITS["hip_flexion_r"])):
        near = dict(WITHIN, **{name: bound + 0.9 * tol})
        assert name not in infeasibility_evidence(PROOF, {"torque_demand_nm": near}, Device(), HIP_LIMITS,
                                                  KneeTrajectory(k_a=30))
        past = dict(WITHIN, **{name: bound + 1.1 * tol})
        assert name in infeasibility_evidence(PROOF, {"torque_demand_nm": past}, Device(), HIP_LIMITS,
                                              KneeTrajectory(k_a=30))


def test_infeasibility_stop_is_reported_even_within_bounds():
    """IPOPT's own infeasibility stop is reported as such, saying no torque was above its bound."""
    reason = infeasibility_evidence(PROOF, {"torque_demand_nm": WITHIN}, Device(), HIP_LIMITS, None)
    assert PROOF in reason and "no torque above its bound at the last iterate" in reason


def test_predict_uses_the_check_modules_evidence():
    """``predict`` classifies its stops with this function (the names it imports)."""
    predict_module = importlib.import_module("kafo_tuner.study.predict")  # ``kafo_tuner.study.predict`` is also the function
    assert predict_module._infeasibility_evidence is infeasibility_evidence


def test_cli_says_why_a_prediction_is_not_usable():
    base = dict(infeasible_reason=None, converged=False, status="Maximum_Iterations_Exceeded", iterations=1500)
    assert _not_usable_reason(SimpleNamespace(**base)) == (
        "the solver did not converge (IPOPT: Maximum_Iterations_Exceeded, 1500 iterations)")
    assert _not_usable_reason(SimpleNamespace(**dict(base, infeasible_reason="no feasible gait"))) == "no feasible gait"
    assert _not_usable_reason(SimpleNamespace(**dict(base, converged=True))) == "the independent check failed"
