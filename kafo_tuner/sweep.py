"""Sweep of knee-trajectory settings: locked-knee baseline, one warm-started prediction per setting.

``sweep(subject, device, {"k_a": [20, 30, 40, 50]})`` solves the locked knee first, then every
setting of the grid (the Cartesian product of the given values; parameters not given keep their
defaults), each warm-started from the nearest setting already solved. Every setting gets its
clinical measures, their change against the locked knee, the knee motor's peak torque, warnings,
and the sweep ends with a recommendation and the rule that chose it (``RULE``).

The same trajectory is applied to both legs: ``predict`` takes one ``KneeTrajectory``.

Predictions are stored by content hash (``results_store``): a request solved before is read back,
not solved again. Work runs in the calling process by default, in worker processes with
``PoolRunner(n)`` or on a Dask distributed cluster with ``DaskRunner(address)``, one prediction
per task.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from .decision import (COMPONENTS, measure_intervals, overlapping, flexion_order, score_components,  # noqa: F401
                       score_interval, scored_components)
from .formulation import Formulation
from .observed import ObservedGait
from .results_store import ResultStore, engine_version, request_key
from .runners import DaskRunner, InlineRunner, PoolRunner, Runner, make_runner, solve_request  # noqa: F401
from .solve import DEFAULT_TOLERANCE, tolerance_options
from .subject import Device, Subject
# the grid, results, runners and restarts live in their own modules; their public names are kept here too
from .restarts import (_LOCKED_PARAMS, Start, _distance, _Solved, _start_record, keep_best,  # noqa: F401
                       measure_spread, needs_second_start, planned_predictions, restart_starts, second_start,
                       spread_text)
from .sweep_grid import (DEFAULT_PATTERN, KNEE_DEFAULTS, MAX_SETTINGS, MESHES, PARAMETERS, LegGrid,  # noqa: F401
                         PlannedSetting, SweepGrid, Thresholds, expand_grid, require_valid)
from .sweep_results import (BASELINE_LABEL, Recommendation, SettingResult, SettingStatus, StartRecord,  # noqa: F401
                            SweepEvent, SweepResult, SweepWarning)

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


# ============================================================================ the sweep

@dataclass
class _State:
    todo: list[PlannedSetting]
    solved: list[_Solved] = field(default_factory=list)
    # future -> (plan, store key, the start it was solved from)
    running: dict[Any, tuple[PlannedSetting | None, str, str | None]] = field(default_factory=dict)

    def nearest(self, params: Mapping[str, float]) -> _Solved | None:
        pool = [s for s in self.solved if s.converged] or self.solved
        return min(pool, key=lambda s: _distance(s.params, params), default=None)

    def pop_next(self) -> PlannedSetting:
        """The waiting setting closest to anything already solved."""
        if self.solved:
            best = min(self.todo, key=lambda p: min(_distance(p.parameters, s.params) for s in self.solved))
        else:
            best = self.todo[0]
        self.todo.remove(best)
        return best


# ============================================================================ restarts (best of several starts)

def _run_restarts(outcomes: dict[str, tuple], state: _State, runner: Runner, base_request: Mapping[str, Any],
                  marker: str | None, key_of: Callable[..., str], store: ResultStore,
                  emit: Callable[[SweepEvent], None], stopping: Callable[[], bool], poll: float | None,
                  done: int) -> bool:
    """Solve every prediction of ``outcomes`` again from ``restart_starts``; keep each one's best (stored).

    Replaces the entries of ``outcomes`` by the kept predictions, which carry ``extra["starts"]`` and
    ``extra["spread"]``. Returns True if the sweep was stopped meanwhile.
    """
    from .ocp import finer_mesh  # the solver's modules load only where a sweep solves

    finer = finer_mesh(base_request["mesh"])
    finer = finer if finer in MESHES else None  # not beyond the meshes a sweep offers (40/32 takes an hour)
    tasks: list[tuple[str, str, dict[str, Any]]] = []
    for label, (plan, key, pred, _, warm_label, _) in outcomes.items():
        knee = None if plan is None else plan.knee
        if key == key_of(knee, True):
            continue  # read back as the best of its starts
        params = _LOCKED_PARAMS if plan is None else plan.parameters
        for start in restart_starts(label, params, warm_label or "reference", state.solved, finer):
            payload = {**base_request, "knee": None if knee is None else knee.model_dump(mode="json"),
                       "warm_start": start.prediction, "via_mesh": start.via_mesh, "abort_marker": marker}
            tasks.append((label, start.label, payload))
    found: dict[str, list[StartRecord]] = {}
    dicts: dict[tuple[str, str], dict[str, Any]] = {}

    def keep(label: str, start: str, prediction: dict[str, Any] | None, error: str | None) -> StartRecord:
        record = _start_record(start, prediction, error)
        found.setdefault(label, []).append(record)
        if prediction is not None:
            dicts[(label, start)] = prediction
        return record

    pending = []
    for label, start, payload in tasks:  # each restart's solve is stored: a sweep stopped here loses none
        stored = store.get_prediction_dict(key_of(payload["knee"], start=start))
        if stored is not None:
            keep(label, start, stored, None)
        else:
            pending.append((label, start, payload))
    total = done + len(pending)
    while pending or state.running:
        while pending and len(state.running) < runner.capacity:
            label, start, payload = pending.pop(0)
            name = f"{label} from {start}"
            emit(SweepEvent("started", done, total, name))
            fut = runner.submit(payload, lambda it, info, n=name: emit(SweepEvent("iteration", done, total, n,
                                                                                  iteration=it)))
            state.running[fut] = (outcomes[label][0], outcomes[label][1], start)
        for fut in runner.wait_any(list(state.running), timeout=poll):
            plan, key, start = state.running.pop(fut)
            label = BASELINE_LABEL if plan is None else plan.label
            try:
                outcome = fut.result()
            except Exception as exc:  # worker process died, cluster lost the task, ...
                outcome = {"error": f"{type(exc).__name__}: {exc}"}
            if outcome.get("aborted"):
                continue
            record = keep(label, start, outcome.get("prediction"), outcome.get("error", "unknown error"))
            if "prediction" in outcome:
                knee = None if plan is None else plan.knee.model_dump(mode="json")
                store.put(key_of(knee, start=start), outcome["prediction"],
                          {**base_request, "knee": knee, "restart_from": start})
            done += 1
            emit(SweepEvent("finished", done, total, f"{label} from {start}", setting=SettingResult(
                index=None if plan is None else plan.index, label=f"{label} from {start}",
                parameters=None if plan is None else plan.parameters, status=record.status,
                converged=record.converged, iterations=record.iterations, measures=record.measures)))
        if stopping():
            return True
    for label, (plan, key, pred, from_cache, warm_label, worker) in list(outcomes.items()):
        knee = None if plan is None else plan.knee
        best_key = key_of(knee, True)
        if key == best_key:
            continue
        first = warm_label or "reference"
        records = [_start_record(first, pred)] + found.get(label, [])
        kept = keep_best(records)
        records[kept].kept = True
        chosen = pred if kept == 0 else dicts[(label, records[kept].start)]
        intervals = None
        if records[kept].usable and records[kept].measures is not None:
            intervals = measure_intervals(records[kept].measures, [(r.objective, r.measures) for r in records
                                                                   if r.usable], records[kept].objective)
        chosen = {**chosen, "extra": {**(chosen.get("extra") or {}),
                                      "starts": [r.model_dump(mode="json") for r in records],
                                      "spread": measure_spread(records), "intervals": intervals}}
        store.put(best_key, chosen, {**base_request, "knee": None if knee is None else knee.model_dump(mode="json"),
                                     "restarts": True})
        outcomes[label] = (plan, best_key, chosen, False, records[kept].start, worker)
    return False


def _after_second_start(first: tuple[StartRecord, dict[str, Any]], outcome: dict[str, Any],
                        second_label: str | None) -> tuple[dict[str, Any], str | None]:
    """The outcome a setting reports after a second start, and the start it came from.

    The second solve is the result, carrying both starts in ``extra["starts"]`` (the second marked kept when it is
    usable); if it raised, the first solve's unconverged prediction is the result instead, so nothing is lost.
    """
    first_record, first_outcome = first
    if outcome.get("aborted"):
        return outcome, second_label
    second = _start_record(second_label or "reference", outcome.get("prediction"), outcome.get("error"))
    second.kept = bool(second.usable)
    records = [first_record.model_copy(), second]
    if "prediction" not in outcome:
        outcome, second_label = first_outcome, first_record.start
    pred = outcome["prediction"]
    extra = {**(pred.get("extra") or {}), "starts": [r.model_dump(mode="json") for r in records]}
    return {**outcome, "prediction": {**pred, "extra": extra}}, second_label


def _resummarise(outcome: tuple | None, th: Thresholds, baseline: Any | None) -> tuple[SettingResult | None, Any]:
    """The setting's result from its kept prediction (changes against ``baseline``); and the prediction."""
    if outcome is None:
        return None, None
    from . import Prediction  # type: ignore[attr-defined]

    plan, key, data, from_cache, start, worker = outcome
    pred = Prediction.from_dict(data)
    result = _summarise(plan, pred, key, th, baseline, from_cache, None if start == "reference" else start, worker)
    extra = data.get("extra") or {}
    result.starts = [StartRecord.model_validate(r) for r in extra.get("starts", [])]
    result.spread = extra.get("spread")
    return result, (pred if pred.converged else None)


def sweep(subject: Subject, device: Device | None = None,
          grid: SweepGrid | Mapping[str, Any] | None = None, pattern: str = DEFAULT_PATTERN,
          mesh: str = "default", *, progress: Callable[[SweepEvent], None] | None = None,
          runner: Runner | None = None, store: ResultStore | str | os.PathLike[str] | None = None,
          thresholds: Thresholds | None = None, should_stop: Callable[[], bool] | None = None,
          abort_marker: str | os.PathLike[str] | None = None, hard_stop: bool = False,
          symmetric: bool = False, tolerance: float | None = None, restarts: bool = False,
          max_iterations: int | None = None, observed: ObservedGait | None = None,
          formulation: Formulation | None = None) -> SweepResult:
    """Predict the locked knee and every grid setting; measures, changes, warnings, recommendation.

    ``grid`` maps k_a (deg), k_s, k_w, t_c (s) to lists of values (default ``{"k_a": [20, 30, 40, 50]}``),
    the same trajectory on both legs; with a ``left`` sub-grid, one trajectory per leg (``SweepGrid``).
    Invalid settings are reported with their reason, not solved. ``should_stop`` is polled between
    predictions; when it returns True the sweep returns at once with ``cancelled=True``: it creates
    ``abort_marker`` (solves running on this machine stop at their next iteration where the solver
    allows it: IPOPT stops at the iteration the marker is seen) and, with ``hard_stop``, terminates the runner's running solves (``runner.abort()``;
    only for a runner that no other sweep shares). ``symmetric`` solves every prediction over the first half
    cycle, the second its mirror image (one trajectory for both legs; ``predict``). ``tolerance`` solves
    every prediction to that IPOPT tolerance instead of 1e-4 (``solve.tolerance_options``). ``restarts`` solves
    every prediction again from other starts (``restart_starts``) once all are solved, keeps the lowest objective
    and reports every start and the spread of the measures: the problem has optima whose objectives differ by
    tenths of a per cent and whose measures differ by several per cent. Without ``restarts``, a knee setting
    whose solve stops unconverged for a reason other than infeasibility is solved once more from a second
    start (``second_start``), and reports both. ``max_iterations`` caps every solve's IPOPT iterations
    (default 1,500). ``observed`` (the patient's locked-knee walk) and ``formulation`` are passed to ``predict``.
    """
    started = time.perf_counter()
    device = device or Device()
    if mesh not in MESHES:
        raise ValueError(f"unknown mesh {mesh!r}; use one of {', '.join(MESHES)}")
    grid = SweepGrid.model_validate(grid if grid is not None else {"k_a": [20, 30, 40, 50]}) \
        if not isinstance(grid, SweepGrid) else grid
    if symmetric and grid.per_leg:
        raise ValueError("a symmetric gait takes one knee trajectory for both legs: drop the left sub-grid")
    if tolerance is not None:
        tolerance_options(tolerance)  # ValueError for a tolerance IPOPT cannot take
        if tolerance == DEFAULT_TOLERANCE:
            tolerance = None  # the default: same results, same cache keys
    if max_iterations is not None and (isinstance(max_iterations, bool) or not isinstance(max_iterations, int)
                                       or max_iterations < 1):
        raise ValueError(f"max_iterations must be a positive whole number, got {max_iterations!r}")
    thresholds = thresholds or Thresholds()
    store = store if isinstance(store, ResultStore) else ResultStore(store)
    runner = runner or InlineRunner()
    version = engine_version()
    plans = expand_grid(grid)
    results: dict[int, SettingResult] = {p.index: _unsolved(p, "invalid", p.error) for p in plans if p.error}
    state = _State(todo=[p for p in plans if not p.error])
    total, done = planned_predictions(len(state.todo), restarts, mesh), 0
    baseline_pred: Any = None
    baseline_result: SettingResult | None = None
    base_request = {"subject": subject.model_dump(mode="json"), "device": device.model_dump(mode="json"),
                    "pattern": pattern, "mesh": mesh, "symmetric": symmetric, "tolerance": tolerance,
                    "max_iterations": max_iterations,
                    "observed": None if observed is None else observed.model_dump(mode="json"),
                    "formulation": None if formulation is None else formulation.model_dump(mode="json")}
    marker = str(abort_marker) if abort_marker is not None else None
    # per label, what a final summary needs: (plan, key, prediction dict, from cache, warm-start label, worker)
    outcomes: dict[str, tuple[PlannedSetting | None, str, dict[str, Any], bool, str | None, str | None]] = {}
    # per label: a first solve that stopped unconverged (its record and outcome) while a second start solves
    first_tries: dict[str, tuple[StartRecord, dict[str, Any]]] = {}

    def key_of(knee: Any, best_of_starts: bool = False, start: str | None = None) -> str:
        return request_key(subject, device, knee, pattern, mesh, version, symmetric=symmetric, tolerance=tolerance,
                           restarts=best_of_starts or start is not None, start=start, max_iterations=max_iterations,
                           observed=base_request["observed"], formulation=base_request["formulation"])

    def emit(event: SweepEvent) -> None:
        if progress is not None:
            progress(event)

    def stopping() -> bool:
        if should_stop is not None and should_stop():
            if marker:
                Path(marker).parent.mkdir(parents=True, exist_ok=True)
                Path(marker).touch()
            return True
        return False

    def finish(plan: PlannedSetting | None, key: str, outcome: dict[str, Any], from_cache: bool,
               warm_label: str | None) -> None:
        nonlocal done, baseline_pred, baseline_result
        from . import Prediction  # type: ignore[attr-defined]

        if plan is not None and plan.label in first_tries:
            outcome, warm_label = _after_second_start(first_tries.pop(plan.label), outcome, warm_label)
        if "prediction" in outcome:
            if not from_cache:  # with the start it came from, which restarts need to know
                store.put(key, outcome["prediction"], {**base_request, "knee": None if plan is None else
                                                       plan.knee.model_dump(mode="json"), "warm_start_from": warm_label})
            outcomes[BASELINE_LABEL if plan is None else plan.label] = (
                plan, key, outcome["prediction"], from_cache, warm_label, outcome.get("worker"))
            pred = Prediction.from_dict(outcome["prediction"])
            result = _summarise(plan, pred, key, thresholds, baseline_pred, from_cache, warm_label,
                                outcome.get("worker"))
            result.starts = [StartRecord.model_validate(r) for r in (pred.extra or {}).get("starts", [])]
            state.solved.append(_Solved(result.label, _LOCKED_PARAMS if plan is None else plan.parameters,
                                        outcome["prediction"], bool(pred.converged)))
            if plan is None:
                baseline_pred = pred if pred.converged else None
        elif outcome.get("aborted"):
            result = _unsolved(plan, "cancelled", "cancelled while solving", key)
        else:
            result = _unsolved(plan, "failed", outcome.get("error", "unknown error"), key)
        if plan is None:
            baseline_result = result
        else:
            results[plan.index] = result
        done += 1
        emit(SweepEvent("finished", done, total, result.label, setting=result))

    def launch(plan: PlannedSetting | None) -> None:
        knee = None if plan is None else plan.knee
        key = key_of(knee)
        label = BASELINE_LABEL if plan is None else plan.label
        best_key = key_of(knee, True) if restarts else None
        stored = store.get_prediction_dict(best_key) if best_key else None
        if stored is not None:  # solved from every start before
            finish(plan, best_key, {"prediction": stored}, True, None)
            return
        entry = store.get(key)
        if entry is not None and entry.get("prediction") is not None:
            # the start of a prediction stored before starts were recorded is not known
            started_from = (entry.get("request") or {}).get("warm_start_from", "an earlier solve")
            finish(plan, key, {"prediction": entry["prediction"]}, True, None if plan is None else started_from)
            return
        near = None if plan is None else state.nearest(plan.parameters)
        if plan is not None and near is not None and not restarts:
            # a sweep stopped during a second start: the first start's stop is stored, do not walk that path again
            stopped = store.get_prediction_dict(key_of(plan.knee, start=near.label))
            if needs_second_start(stopped) and solve_again(plan, key, near.label, {"prediction": stopped}, True):
                return
        submit(plan, key, None if near is None else near.label, None if near is None else near.prediction)

    def submit(plan: PlannedSetting | None, key: str, start_label: str | None,
               start: dict[str, Any] | None) -> None:
        knee = None if plan is None else plan.knee
        label = BASELINE_LABEL if plan is None else plan.label
        payload = {**base_request, "knee": None if knee is None else knee.model_dump(mode="json"),
                   "warm_start": start, "abort_marker": marker}
        emit(SweepEvent("started", done, total, label))

        def on_iteration(it: int, info: dict) -> None:
            emit(SweepEvent("iteration", done, total, label, iteration=it))

        fut = runner.submit(payload, on_iteration)
        state.running[fut] = (plan, key, start_label)

    def solve_again(plan: PlannedSetting, key: str, first_label: str | None, outcome: dict[str, Any],
                    stored: bool = False) -> bool:
        """Start ``plan`` once more when its first solve stopped unconverged (``second_start``); False if not.
        ``stored``: that first solve was read back from the store, not just solved."""
        nonlocal done, total
        start = second_start(plan.label, plan.parameters, first_label or "reference", state.solved)
        if start is None:
            return False
        first = _start_record(first_label or "reference", outcome["prediction"])
        first_tries[plan.label] = (first, outcome)
        knee = plan.knee.model_dump(mode="json")
        if not stored:  # nothing solved is lost
            store.put(key_of(knee, start=first.start), outcome["prediction"],
                      {**base_request, "knee": knee, "restart_from": first.start})
        done, total = done + 1, total + 1
        name = f"{plan.label} from {first.start}"
        emit(SweepEvent("finished", done, total, name, setting=SettingResult(
            index=plan.index, label=name, parameters=plan.parameters, status=first.status,
            converged=first.converged, solver_status=outcome["prediction"].get("status"),
            iterations=first.iterations, measures=first.measures,
            error=f"stopped unconverged: solving again from {start.label}")))
        submit(plan, key, start.label, start.prediction)
        return True

    def collect(timeout: float | None) -> None:
        for fut in runner.wait_any(list(state.running), timeout=timeout):
            plan, key, warm_label = state.running.pop(fut)
            try:
                outcome = fut.result()
            except Exception as exc:  # worker process died, cluster lost the task, ...
                outcome = {"error": f"{type(exc).__name__}: {exc}"}
            if plan is not None and not restarts and plan.label not in first_tries \
                    and needs_second_start(outcome.get("prediction")) and solve_again(plan, key, warm_label, outcome):
                continue
            finish(plan, key, outcome, False, warm_label)

    cancelled = False
    poll = None if should_stop is None else 1.0
    try:
        if not stopping():
            launch(None)
            while state.running and not cancelled:  # the baseline first: every setting starts from it
                collect(poll)
                cancelled = stopping()
            while (state.todo or state.running) and not cancelled:
                while state.todo and len(state.running) < runner.capacity:
                    launch(state.pop_next())
                if state.running:
                    collect(poll)
                cancelled = stopping()
            if restarts and not cancelled:
                cancelled = _run_restarts(outcomes, state, runner, base_request, marker, key_of, store, emit,
                                          stopping, poll, done)
        else:
            cancelled = True
    finally:
        if cancelled and state.running and hard_stop and hasattr(runner, "abort"):
            runner.abort()
        for fut, (plan, key, _) in list(state.running.items()):
            fut.cancel()
            result = _unsolved(plan, "cancelled", "sweep stopped before this prediction finished", key)
            if plan is None:
                baseline_result = result
            else:
                results[plan.index] = result
        for plan in state.todo:
            results[plan.index] = _unsolved(plan, "cancelled", "sweep stopped before this prediction started")
    if baseline_result is None:
        baseline_result = _unsolved(None, "cancelled", "sweep stopped before the baseline was solved")
    if restarts and not cancelled:  # the kept optima: every change is against the kept locked knee
        if BASELINE_LABEL in outcomes:
            baseline_result, baseline_pred = _resummarise(outcomes[BASELINE_LABEL], thresholds, None)
        for plan in plans:
            if plan.label in outcomes:
                results[plan.index], _ = _resummarise(outcomes[plan.label], thresholds, baseline_pred)
    settings = [results[p.index] for p in plans]
    return SweepResult(subject=subject, device=device, pattern=pattern, mesh=mesh, grid=grid.values(),
                       swept=grid.swept, thresholds=thresholds, baseline=baseline_result, settings=settings,
                       recommendation=recommend(baseline_result, settings, thresholds), version=dict(version),
                       wall_time_s=time.perf_counter() - started, cancelled=cancelled, symmetric=symmetric,
                       tolerance=tolerance)


# ============================================================================ table export

_INTERVAL_COLUMNS = {"foot_clearance_right_m": "foot_clearance_m.right", "foot_clearance_left_m": "foot_clearance_m.left",
                     "stride_length_m": "stride_length_m", "cadence_steps_per_min": "cadence_steps_per_min",
                     "hip_flexion_rom_right_deg": "hip_flexion_rom_deg.right",
                     "hip_flexion_rom_left_deg": "hip_flexion_rom_deg.left"}
CSV_COLUMNS = ("label", "index", *PARAMETERS, "status", "converged", "iterations", "solve_time_s",
               "foot_clearance_right_m", "foot_clearance_left_m", "stride_length_m", "cadence_steps_per_min",
               "hip_flexion_rom_right_deg", "hip_flexion_rom_left_deg",
               "change_foot_clearance_right_pct", "change_foot_clearance_left_pct", "change_stride_length_pct",
               "change_cadence_pct", "change_hip_flexion_rom_right_pct", "change_hip_flexion_rom_left_pct",
               "knee_peak_torque_nm", "knee_torque_limit_nm", "crutch_peak_load_bw", "score_pct", "score_low_pct",
               "score_high_pct", "recommended", "indistinguishable", "bound_limited",
               *(f"{m}_{end}" for m in _INTERVAL_COLUMNS for end in ("low", "high")),
               "warnings", "prediction_id", "starts")


def csv_rows(result: SweepResult) -> list[dict[str, Any]]:
    """One flat row per prediction (baseline first), columns ``CSV_COLUMNS``."""
    rows = []
    for s in [result.baseline, *result.settings]:
        params = s.parameters or _LOCKED_PARAMS
        row: dict[str, Any] = {"label": s.label, "index": "" if s.index is None else s.index,
                               **{p: params[p] for p in PARAMETERS}, "status": s.status,
                               "converged": s.converged, "iterations": s.iterations, "solve_time_s": s.solve_time_s}
        m, ch = s.measures, s.change or {}
        if m is not None:
            row.update(foot_clearance_right_m=m.foot_clearance_m.right, foot_clearance_left_m=m.foot_clearance_m.left,
                       stride_length_m=m.stride_length_m, cadence_steps_per_min=m.cadence_steps_per_min,
                       hip_flexion_rom_right_deg=m.hip_flexion_rom_deg.right,
                       hip_flexion_rom_left_deg=m.hip_flexion_rom_deg.left)
        for name in ("foot_clearance", "hip_flexion_rom"):
            full = {"foot_clearance": "foot_clearance_m", "hip_flexion_rom": "hip_flexion_rom_deg"}[name]
            for side in ("right", "left"):
                row[f"change_{name}_{side}_pct"] = ch.get(full, {}).get(side, {}).get("percent")
        row["change_stride_length_pct"] = ch.get("stride_length_m", {}).get("percent")
        row["change_cadence_pct"] = ch.get("cadence_steps_per_min", {}).get("percent")
        row.update(knee_peak_torque_nm=s.knee_peak_torque_nm, knee_torque_limit_nm=s.knee_torque_limit_nm,
                   crutch_peak_load_bw=s.crutch_peak_load_bw, score_pct=result.recommendation.scores.get(s.label),
                   recommended=s.label == result.recommendation.label,
                   indistinguishable=s.label in result.recommendation.indistinguishable,
                   bound_limited=" ".join(s.bound_limited) or None,
                   warnings=" | ".join(w.message for w in s.warnings), prediction_id=s.prediction_id,
                   starts=spread_text(s) if s.starts else None)
        band = result.recommendation.score_intervals.get(s.label)
        if band is not None:
            row.update(score_low_pct=band[0], score_high_pct=band[1])
        for column, flat in _INTERVAL_COLUMNS.items():
            if s.intervals and flat in s.intervals:
                row[f"{column}_low"], row[f"{column}_high"] = s.intervals[flat]
        rows.append({c: ("" if row.get(c) is None else row.get(c)) for c in CSV_COLUMNS})
    return rows


def write_csv(result: SweepResult, path: str | os.PathLike[str]) -> None:
    """Write ``csv_rows`` to a CSV file."""
    import csv

    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        writer.writeheader()
        writer.writerows(csv_rows(result))
