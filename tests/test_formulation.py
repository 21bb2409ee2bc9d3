"""The formulation's physics and bookkeeping, without a solve: the cost is the quadrature of its integrand, each
cost mode divides it by what it says, the active-bound report reads the bounds the vector is on, and the
observed walk shapes the template."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from kafo_tuner.ocp.active_bounds import active_bounds, bound_limited
from kafo_tuner.ocp.formulation import Formulation
from kafo_tuner.gait.observed import STUDY_SCI_GAIT, ObservedGait, default_observed
from kafo_tuner.ocp.problem import CrutchOCP, ProblemSpec, build_mesh, default_bounds
from kafo_tuner.gait.patterns import load_pattern
from kafo_tuner.ocp.reference import get_reference, resample
from kafo_tuner.ocp.template import gait_targets

import casadi as ca

PATTERN = load_pattern("four_point_alternating")


@pytest.fixture(scope="module")
def setting(sci_model):
    """The stored reference on the coarse mesh and a problem per cost mode built around it."""
    ref = get_reference(sci_model, PATTERN, log=lambda s: None, observed=STUDY_SCI_GAIT)
    targets = gait_targets(sci_model, PATTERN, STUDY_SCI_GAIT)
    mesh = build_mesh(PATTERN, targets.cycle_s, None, "coarse")
    guess = resample(ref.guess, build_mesh(PATTERN, targets.cycle_s, None, ref.mesh), mesh)
    bounds = default_bounds(sci_model, 34.0)
    ocps = {mode: CrutchOCP(sci_model, ProblemSpec(mesh, None, bounds, targets.speed_m_s, targets.stride_m,
                                                    cost_mode=mode, cycle_bounds_s=(0.8 * targets.cycle_s,
                                                                                    1.2 * targets.cycle_s)))
            for mode in ("integral", "per_distance", "mean")}
    return ocps, guess, targets


def _objective(ocp: CrutchOCP, x: np.ndarray) -> float:
    return float(ca.Function("f", [ocp.x, ocp.p], [ocp.f])(x, ocp.p_value()))


def test_the_integral_cost_is_the_trapezoidal_quadrature_of_its_integrand(setting, sci_model):
    ocps, guess, targets = setting
    ocp = ocps["integral"]
    x = ocp.pack(guess)
    sol = ocp.unpack(x)
    t = ocp.mesh.node_times(sol.durations)
    nodes = ocp.nodes
    vals = np.array([np.array(nodes.eval(sol.q[k], sol.qd[k], sol.qdd[k], sol.tau[k], sol.grf[k])[9]).ravel()
                     for k in range(len(t))])
    S = ocp.scales
    jerk = np.sum((sol.jerk[:, ocp.free] / S.jerk[ocp.free]) ** 2, axis=1) / len(ocp.free)
    taud = np.sum((sol.taud / S.taud) ** 2, axis=1) / 25.0
    mass_scale = sci_model.body_weight_n * sci_model.subject.height_m
    integrand = {"angular_momentum": vals[:, 0] / ((0.02 * mass_scale) ** 2 / 9.81),
                 "lumbar_power": vals[:, 1] / (0.01 * mass_scale) ** 2, "knee_torque": vals[:, 3] / 25.0 ** 2,
                 "jerk": jerk, "torque_change": taud}
    expected = sum(ocp.spec.cost[term] * np.trapezoid(integrand[term], t) for term in integrand)
    span_ref = targets.stride_m / targets.speed_m_s
    assert _objective(ocp, x) == pytest.approx(expected / span_ref, rel=1e-9)
    contributions = ocp.term_contributions(x)
    assert sum(contributions.values()) == pytest.approx(_objective(ocp, x), rel=1e-9)


def test_each_cost_mode_divides_the_same_integral_by_what_it_names(setting):
    ocps, guess, targets = setting
    x = ocps["integral"].pack(guess)
    sol = ocps["integral"].unpack(x)
    T, stride = float(np.sum(sol.durations)), sol.stride_m
    span_ref = targets.stride_m / targets.speed_m_s
    integral = _objective(ocps["integral"], x) * span_ref
    assert _objective(ocps["mean"], x) == pytest.approx(integral / T, rel=1e-9)
    assert _objective(ocps["per_distance"], x) == pytest.approx(integral / (span_ref * stride / targets.stride_m),
                                                                rel=1e-9)


def test_active_bounds_report_the_stride_and_cycle_bounds_the_vector_is_on(setting):
    ocps, guess, targets = setting
    ocp = ocps["integral"]
    x = ocp.pack(guess)
    x[-1] = ocp.lbx[-1]  # stride on its lower bound
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(x, ocp.p_value())).ravel()
    found = {(e["name"], e["side"]) for e in active_bounds(ocp, x, g)}
    assert ("stride", "lower") in found
    assert "stride_length_m" in bound_limited(active_bounds(ocp, x, g))
    x = ocp.pack(guess)
    x[-1] = 0.5 * (ocp.lbx[-1] + ocp.ubx[-1])
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(x, ocp.p_value())).ravel()
    assert ("stride", "lower") not in {(e["name"], e["side"]) for e in active_bounds(ocp, x, g)}


def test_a_one_sided_bound_is_active_only_on_it(setting):
    ocps, guess, _ = setting
    ocp = ocps["integral"]
    x = ocp.pack(guess)
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(x, ocp.p_value())).ravel()
    swing = [b for b in ocp.row_blocks if b.label.startswith("swing height foot_r")][0]
    rows = range(swing.start, swing.stop)
    expected = sum(abs(g[r] - ocp.lbg[r]) <= 1e-4 for r in rows)
    found = sum(e["count"] for e in active_bounds(ocp, x, g) if e["name"].startswith("swing height foot_r"))
    assert found == expected < len(rows)


def test_bound_limited_maps_bounds_to_the_measures_they_decide():
    active = [{"name": "cycle duration", "side": "upper"}, {"name": "q hip_flexion_l", "side": "lower"},
              {"name": "mid swing height foot_r (mid-swing toe)", "side": "lower"},
              {"name": "swing height foot_l (mid-swing heel)", "side": "lower"},
              {"name": "swing height foot_l (mid-swing sole)", "side": "lower"}, {"name": "duration multiple support",
                                                                                 "side": "lower"}, {"name": "tau hip_flexion_r", "side": "upper"}]
    assert bound_limited(active) == ["cadence_steps_per_min", "foot_clearance_m.right", "hip_flexion_rom_deg.left"]
    forefoot = [{"name": "swing height foot_l (mid-swing forefoot)", "side": "lower"}]
    assert bound_limited(forefoot) == ["foot_clearance_m.left"]


def test_the_observed_walk_sets_the_templates_stride_cycle_and_hip_target(sci_model):
    typical = gait_targets(sci_model, PATTERN)
    shaped = gait_targets(sci_model, PATTERN, STUDY_SCI_GAIT)
    assert shaped.stride_m == 0.51 and shaped.cycle_s == pytest.approx(120 / 30.23)
    assert shaped.hip_rom_rad == pytest.approx((np.radians(58), np.radians(54)))
    assert typical.hip_rom_rad is None and typical.stride_m == pytest.approx(0.29 * 1.72)
    speed_only = gait_targets(sci_model, PATTERN, ObservedGait(walking_speed_m_s=0.2))
    assert speed_only.speed_m_s == pytest.approx(0.2)


def test_observed_gait_refuses_inconsistent_or_coerced_values():
    with pytest.raises(ValidationError, match="disagrees"):
        ObservedGait(walking_speed_m_s=0.5, stride_length_m=0.5, cadence_steps_per_min=30)
    with pytest.raises(ValidationError):
        ObservedGait(cadence_steps_per_min="30")
    with pytest.raises(ValidationError, match="between 5 and 90"):
        ObservedGait(hip_flexion_rom_deg=(120, 50))
    assert ObservedGait(hip_flexion_rom_deg=[58, 54]).hip_flexion_rom_deg.left == 54


def test_the_study_subjects_default_to_their_measured_walk(sci_subject):
    assert default_observed(sci_subject) == STUDY_SCI_GAIT
    assert default_observed(sci_subject.model_copy(update={"hip_capacity": 0.6})) == STUDY_SCI_GAIT
    assert default_observed(sci_subject.model_copy(update={"mass_kg": 80.0})) is None


def test_formulation_refuses_unknown_terms_and_all_zero_weights():
    with pytest.raises(ValidationError, match="unknown cost terms"):
        Formulation(cost={"elegance": 1.0})
    with pytest.raises(ValidationError, match="at least one"):
        Formulation(cost={"jerk": 0.0})



def test_the_foot_rows_are_named_for_the_points_they_hold(setting, sci_model):
    """The row an active-bound entry calls the toe is the toe's height; forefoot rows are the shoe's front units."""
    from kafo_tuner.ocp.active_bounds import FOREFOOT_GROUPS, _foot_row_part

    ocps, guess, _ = setting
    ocp = ocps["integral"]
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(ocp.pack(guess), ocp.p_value())).ravel()
    blk = [b for b in ocp.row_blocks if b.label.endswith("swing height foot_r") and b.index == "node"][0]
    parts = [_foot_row_part(ocp, blk, row) for row in range(blk.rows)]
    units = sci_model.foot_unit_names("r")
    assert parts.count("forefoot") == sum(sci_model.foot_unit_group(n) in FOREFOOT_GROUPS for n in units) > 0
    toe_row, col = parts.index("toe"), 0
    node = blk.at[col]
    toe = np.asarray(sci_model.points_positions([sci_model.toe_name("r")], guess.q[[node]]))[0, 0, 1]
    assert g[blk.start + col * blk.rows + toe_row] == pytest.approx(toe, abs=1e-9)


def test_the_trip_risk_is_the_quadrature_of_the_shoe_fronts_heights(setting, sci_model):
    """The trip-risk term equals exp(-height / h0) over the front of each swinging shoe (Pinocchio's point heights),
    weighted by sin^2 of the swing fraction and integrated by the trapezoidal rule over the node times."""
    from kafo_tuner.ocp.problem import FOREFOOT_GROUPS, TRIP_RISK_HEIGHT_M

    base, guess, targets = setting
    spec = base["integral"].spec
    ocp = CrutchOCP(sci_model, ProblemSpec(spec.mesh, None, spec.bounds, targets.speed_m_s, targets.stride_m,
                                           cost={"trip_risk": 1.0}, cycle_bounds_s=spec.cycle_bounds_s))
    x = ocp.pack(guess)
    sol = ocp.unpack(x)
    t = ocp.mesh.node_times(sol.durations)
    integrand = np.zeros(len(t))
    for side in ("r", "l"):
        names = [n for n in sci_model.foot_unit_names(side) if sci_model.foot_unit_group(n) in FOREFOOT_GROUPS]
        names.append(sci_model.toe_name(side))
        heights = np.asarray(sci_model.points_positions(names, sol.q))[:, :, 1]  # nodes x points
        risk = np.exp(-heights / TRIP_RISK_HEIGHT_M).sum(axis=1)
        on = ocp.mesh.node_stance(f"foot_{side}")[:len(t)]
        k = 0
        while k < len(t) - 1:
            if on[k]:
                k += 1
                continue
            j = k
            while j < len(t) - 1 and not on[j]:
                j += 1
            frac = (t[k:j] - t[k]) / (t[j] - t[k])
            integrand[k:j] += np.sin(np.pi * frac) ** 2 * risk[k:j]
            k = j
    assert integrand.max() > 0  # a foot swings on this mesh
    integrand[-1] = integrand[0]  # node N is node 0 (periodicity), as the problem folds it
    expected = np.trapezoid(integrand, t) / t[-1]  # term_values: the cycle mean
    assert ocp.term_values(x)["trip_risk"] == pytest.approx(expected, rel=1e-9)


def test_a_stance_crutch_tip_is_held_no_higher_than_a_swinging_one_may_go_low(setting, sci_model):
    """At every stance node of a crutch the row is its tip's height above the floor (Pinocchio), bounded above by
    the swing's least height: the pattern's stance cannot hide a lift-off. Feet are not held so (heel and toe
    rise in turn within a stance)."""
    ocps, guess, _ = setting
    ocp = ocps["integral"]
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(ocp.pack(guess), ocp.p_value())).ravel()
    radius = sci_model.device.crutch_tip_radius_m
    for side in ("r", "l"):
        blk = [b for b in ocp.row_blocks if b.label == f"stance height crutch_{side}"][0]
        assert list(blk.at) == list(np.flatnonzero(ocp.node_stance[f"crutch_{side}"][:ocp.N]))
        for col, node in enumerate(blk.at):
            tip = sci_model.point_position(sci_model.crutch_tip_name(side), guess.q[node])[1] - radius
            assert g[blk.start + col] == pytest.approx(tip, abs=1e-9)
        assert np.all(ocp.ubg[blk.start:blk.stop] == ocp.spec.bounds.swing_clearance_m)
        assert np.all(np.isneginf(ocp.lbg[blk.start:blk.stop]))
    assert not [b for b in ocp.row_blocks if b.label.startswith("stance height foot")]
