"""What a sweep says of each prediction (status, warnings, its summary against the locked knee) and of the whole
(the recommendation, by the rule ``RULE``, from the scores and intervals of decision.py)."""

from __future__ import annotations

from typing import Any

from .decision import (COMPONENTS, flexion_order, measure_intervals, overlapping, score_components, score_interval,
                       scored_components)
from .sweep_grid import PlannedSetting, Thresholds
from .sweep_results import BASELINE_LABEL, Recommendation, SettingResult, SettingStatus, SweepWarning

RULE = (
    "A setting is eligible if its prediction converged, passed the independent check, keeps the knee motor's peak "
    "torque below {motor_pct:.0f} % of its limit and keeps both foot clearances at or above {clearance_cm:.1f} cm. "
    "Its score is the mean percentage change against the locked knee of the lower foot clearance, the walking speed "
    "(stride and cadence counted once, together) and the summed right and left hip flexion range of motion, "
    "leaving out any of them that a bound of the formulation decides. Each score has an interval, from the "
    "measures' intervals (the starts within 1 % of the lowest objective, at least 2 % either way) and the locked "
    "knee's. The best setting is recommended alone only if its interval lies above every other setting's and the "
    "locked knee's; otherwise those whose intervals reach it are equivalent within the model's uncertainty: choose "
    "among them by comfort, starting with the smallest flexion (the locked knee if it is among them).")


def _cm(value_m: float, threshold_m: float) -> str:
    """Centimetres with one decimal, more when rounding would reach the threshold (1.96 cm is '1.96', not '2.0')."""
    for digits in (1, 2, 3):
        text = f"{100 * value_m:.{digits}f}"
        if float(text) < 100 * threshold_m:
            return text
    return f"{100 * value_m:.4f}"



# ============================================================================ judging one prediction

def _get(pred: Any, name: str, default: Any = None) -> Any:
    return getattr(pred, name, default)


def _warnings_for(pred: Any, th: Thresholds) -> list[SweepWarning]:
    out: list[SweepWarning] = []
    if not pred.converged:
        out.append(SweepWarning(code="not_converged", message=(
            f"solver did not converge ({pred.status}, {pred.iterations} iterations): measures are not reliable")))
    reason = _get(pred, "infeasible_reason")
    if reason:
        out.append(SweepWarning(code="infeasible", message=f"no feasible gait found: {reason}"))
    check = _get(pred, "check") or {}
    if check and not check.get("passed", True):
        worst = {k: v for k, v in check.items() if k != "passed" and isinstance(v, (int, float))}
        failed = check.get("failed") or []
        between = check.get("between_nodes") or {}
        named = {k: (between.get(k.removeprefix("between_nodes.")) if k.startswith("between_nodes.") else worst.get(k))
                 for k in failed}
        detail = ", ".join(f"{k} {v:.3g}" if isinstance(v, (int, float)) else k for k, v in named.items()) or \
            ", ".join(f"{k} {v:.3g}" for k, v in worst.items())
        out.append(SweepWarning(code="check_failed", message=f"dynamic-consistency check failed ({detail})"))
    refined = (_get(pred, "extra") or {}).get("refinement") or {}
    if refined.get("left_coarser_optimum"):
        out.append(SweepWarning(code="left_coarser_optimum", message=(
            f"refined from the {refined['from_mesh']} mesh, the solver settled in a worse optimum (objective "
            f"{100 * refined['objective_rise']:+.0f} %): compare with the {refined['from_mesh']}-mesh prediction")))
    peak, limit = _get(pred, "knee_peak_torque_nm"), _get(pred, "knee_torque_limit_nm")
    if peak is not None and limit:
        if peak >= th.motor_limit_fraction * limit:
            out.append(SweepWarning(code="motor_at_limit", message=(
                f"knee motor at its limit: peak {peak:.1f} N m of {limit:.1f} N m ({100 * peak / limit:.0f} %)")))
    m = _get(pred, "measures")
    if m is not None:
        for side in ("right", "left"):
            c = getattr(m.foot_clearance_m, side)
            if c < th.clearance_min_m:
                out.append(SweepWarning(code="low_clearance", message=(
                    f"{side} foot clearance {_cm(c, th.clearance_min_m)} cm is below {100 * th.clearance_min_m:.1f} cm: "
                    f"risk of catching the toe")))
    return out


def _status_of(pred: Any) -> SettingStatus:
    if _get(pred, "infeasible_reason"):
        return "infeasible"
    return "solved" if pred.converged else "not_converged"


def _summarise(plan: PlannedSetting | None, pred: Any, key: str, th: Thresholds, baseline: Any | None,
               from_cache: bool, warm_label: str | None, solved_on: str | None = None) -> SettingResult:
    measures = pred.measures
    change = None
    if baseline is not None and measures is not None and _get(baseline, "measures") is not None:
        change = measures.change_against(baseline.measures)
    warnings = _warnings_for(pred, th)
    if plan is not None and baseline is None:
        warnings.append(SweepWarning(code="baseline_unavailable",
                                     message="no locked-knee baseline: changes cannot be computed"))
    return SettingResult(
        index=None if plan is None else plan.index, label=BASELINE_LABEL if plan is None else plan.label,
        parameters=None if plan is None else plan.parameters, status=_status_of(pred),
        converged=bool(pred.converged), solver_status=str(pred.status), iterations=int(pred.iterations),
        solve_time_s=float(pred.solve_time_s), measures=measures, change=change,
        knee_peak_torque_nm=_get(pred, "knee_peak_torque_nm"),
        knee_torque_limit_nm=_get(pred, "knee_torque_limit_nm"),
        crutch_peak_load_bw=_get(pred, "crutch_peak_load_bw"), warnings=warnings, prediction_id=key,
        from_cache=from_cache, warm_start_from=warm_label, solved_on=solved_on,
        intervals=(_get(pred, "extra") or {}).get("intervals") or (
            None if measures is None else measure_intervals(measures, [], None)),
        bound_limited=list(_get(pred, "bound_limited", []) or []), active_bounds=list(_get(pred, "active_bounds", []) or []),
        cost_shares={t: v.get("share") for t, v in ((_get(pred, "extra") or {}).get("cost_terms") or {}).items()} or None)


def _unsolved(plan: PlannedSetting | None, status: SettingStatus, message: str,
              key: str | None = None) -> SettingResult:
    code = {"invalid": "invalid_setting", "failed": "solve_failed"}.get(status)
    return SettingResult(
        index=None if plan is None else plan.index, label=BASELINE_LABEL if plan is None else plan.label,
        parameters=None if plan is None else plan.parameters, status=status, error=message, prediction_id=key,
        warnings=[SweepWarning(code=code, message=message)] if code else [])


# ============================================================================ recommendation

def _intervals_of(s: SettingResult) -> dict[str, list[float]]:
    """A result's measure intervals; without several starts, the floor around its measures alone."""
    return s.intervals or measure_intervals(s.measures, [], None)


def recommend(baseline: SettingResult, settings: list[SettingResult], th: Thresholds) -> Recommendation:
    """Apply ``RULE`` to the sweep's results (decision.py: intervals, score, overlap)."""
    rule = RULE.format(motor_pct=100 * th.motor_limit_fraction, clearance_cm=100 * th.clearance_min_m)
    if baseline.status != "solved" or baseline.measures is None:
        return Recommendation(label=None, rule=rule, reason=(
            f"no recommendation: the locked-knee baseline is not usable ({baseline.status}"
            f"{': ' + baseline.error if baseline.error else ''}), so changes cannot be measured"))
    scores: dict[str, float | None] = {}
    ineligible: dict[str, str] = {}
    eligible: list[SettingResult] = []
    blocking = {"not_converged", "infeasible", "check_failed", "motor_at_limit", "low_clearance", "solve_failed",
                "invalid_setting"}
    for s in settings:
        why = [w.message for w in s.warnings if w.code in blocking]
        if s.status != "solved" or s.measures is None:
            why = why or [s.error or s.status]
        if why:
            scores[s.label], ineligible[s.label] = None, "; ".join(why)
        else:
            eligible.append(s)
    caveat = ""
    if baseline.warnings:
        caveat = "; note, with the knee locked too: " + "; ".join(w.message for w in baseline.warnings)
    if not eligible:
        return Recommendation(label=BASELINE_LABEL, rule=rule, scores=scores, ineligible=ineligible,
                              reason="keep the knee locked: no setting of the grid is eligible" + caveat)
    limited = set(baseline.bound_limited).union(*(s.bound_limited for s in eligible))
    comps = scored_components(limited)
    left_out = [c.replace("_", " ") for c in COMPONENTS if c not in comps]
    note = f"; left out of the score, decided by a bound: {', '.join(left_out)}" if left_out else ""
    if not comps:
        return Recommendation(label=None, rule=rule, scores=scores, ineligible=ineligible,
                              reason="no recommendation: a bound of the formulation decides every scored measure")
    base_iv = _intervals_of(baseline)
    parts = {s.label: {c: v for c, v in score_components(s.measures, baseline.measures).items() if c in comps}
             for s in eligible}
    for s in eligible:
        scores[s.label] = sum(parts[s.label].values()) / len(comps)
    bands = {BASELINE_LABEL: score_interval(base_iv, base_iv, baseline.measures, comps)}
    bands.update({s.label: score_interval(_intervals_of(s), base_iv, baseline.measures, comps) for s in eligible})
    best = max(eligible, key=lambda s: scores[s.label])
    best_score = scores[best.label]
    common = dict(rule=rule, scores=scores, ineligible=ineligible,
                  score_intervals={k: [round(a, 3), round(b, 3)] for k, (a, b) in bands.items()})
    lo, hi = bands[best.label]
    if best_score <= 0.0:
        return Recommendation(label=BASELINE_LABEL, indistinguishable=[], **common,
                              reason=f"keep the knee locked: the best eligible setting ({best.label}) scores "
                                     f"{best_score:+.1f} % [{lo:+.1f}, {hi:+.1f}], no improvement on the locked knee"
                                     + note + caveat)
    group = overlapping(bands, best.label)
    detail = ", ".join(f"{k.replace('_', ' ')} {v:+.1f} %" for k, v in parts[best.label].items())
    if group == [best.label]:
        runner_up = max((k for k in bands if k != best.label), key=lambda k: bands[k][1])
        reason = (f"{best.label}: score {best_score:+.1f} % [{lo:+.1f}, {hi:+.1f}] ({detail}), above every other "
                  f"setting's interval (next highest reach: {runner_up}, up to {bands[runner_up][1]:+.1f} %)")
        return Recommendation(label=best.label, index=best.index, parameters=best.parameters, reason=reason + note
                              + caveat, indistinguishable=[], **common)
    by_label = {s.label: s for s in eligible}
    members = sorted(group, key=lambda k: flexion_order(None if k == BASELINE_LABEL else by_label[k].parameters))
    chosen = members[0]
    names = ", ".join(members)
    if chosen == BASELINE_LABEL:
        reason = (f"no setting is distinguishable from the locked knee within the model's uncertainty ({names}: "
                  f"score intervals overlap; best {best.label} {best_score:+.1f} % [{lo:+.1f}, {hi:+.1f}]); keep the "
                  f"knee locked or choose by comfort")
        return Recommendation(label=BASELINE_LABEL, indistinguishable=members, reason=reason + note + caveat,
                              **common)
    s = by_label[chosen]
    reason = (f"{names}: equivalent within the model's uncertainty (score intervals overlap; best {best.label} "
              f"{best_score:+.1f} % [{lo:+.1f}, {hi:+.1f}]); choose by comfort, start with the smallest flexion, "
              f"{chosen}, which meets the clearance threshold")
    return Recommendation(label=chosen, index=s.index, parameters=s.parameters, indistinguishable=members,
                          reason=reason + note + caveat, **common)
