"""Sweep of knee-trajectory settings: locked-knee baseline, one warm-started prediction per setting.

``sweep(subject, device, {"k_a": [20, 30, 40, 50]})`` solves the locked knee first, then every
setting of the grid (the Cartesian product of the given values; parameters not given keep their
defaults), each warm-started from the nearest setting already solved. Every setting gets its
clinical measures, their change against the locked knee, the knee motor's peak torque, warnings,
and the sweep ends with a recommendation and the rule that chose it (``RULE``).

A grid with a ``left`` sub-grid gives each leg its own trajectory (``PerLegKnee``); otherwise both legs take the
same one.

Predictions are stored by content hash (``results_store``): a request solved before is read back,
not solved again. Work runs in the calling process by default, in worker processes with
``PoolRunner(n)`` or on a Dask distributed cluster with ``DaskRunner(address)``, one prediction
per task.

Over 400 lines because ``sweep`` is one event loop (launch, collect, second starts, cancellation) whose
closures share its state; what it says of each result is in judging.py, the grid, starts and runners in their
own modules.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .decision import (COMPONENTS, measure_intervals, overlapping, flexion_order, score_components,  # noqa: F401
                       score_interval, scored_components)
from ..ocp.formulation import Formulation
from ..gait.observed import ObservedGait
from .results_store import ResultStore, engine_version, request_key
from .runners import DaskRunner, InlineRunner, PoolRunner, Runner, make_runner, solve_request  # noqa: F401
from ..ocp.settings import DEFAULT_TOLERANCE, SolveSettings
from ..model.subject import Device, Subject
# the grid, results, runners and restarts live in their own modules; their public names are kept here too
from .restarts import (_LOCKED_PARAMS, Start, _distance, _Solved, _start_record, keep_best,  # noqa: F401
                       kept_locked_start, kept_pool, measure_spread, needs_route_start, needs_second_start,
                       other_locked_route,
                       planned_predictions, restart_starts, route_start, second_start, spread_text)
from .sweep_grid import (DEFAULT_PATTERN, KNEE_DEFAULTS, MAX_SETTINGS, MESHES, PARAMETERS, LegGrid,  # noqa: F401
                         PlannedSetting, SweepGrid, Thresholds, expand_grid, require_valid)
from .sweep_results import (BASELINE_LABEL, Recommendation, SettingResult, SettingStatus, StartRecord,  # noqa: F401
                            SweepEvent, SweepResult, SweepWarning)
# what a sweep says of each prediction and the recommendation (judging.py); the CSV table (sweep_table.py)
from .judging import RULE, _summarise, _unsolved, _warnings_for, recommend  # noqa: F401
from .sweep_table import CSV_COLUMNS, csv_rows, write_csv  # noqa: F401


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

def _restart_payload(base_request: Mapping[str, Any], knee: dict[str, Any] | None, start: Start,
                     marker: str | None) -> dict[str, Any]:
    """What a worker solves for one further start of a prediction."""
    return {**base_request, "knee": knee, "settings": {**base_request["settings"], "via_mesh": start.via_mesh},
            "warm_start": start.prediction, "abort_marker": marker}


def _run_restarts(outcomes: dict[str, tuple], state: _State, runner: Runner, base_request: Mapping[str, Any],
                  marker: str | None, key_of: Callable[..., str], store: ResultStore,
                  emit: Callable[[SweepEvent], None], stopping: Callable[[], bool], poll: float | None,
                  done: int, early: Mapping[Any, str] | None = None, fallback: Sequence[str] = ()) -> bool:
    """Solve every prediction of ``outcomes`` again from ``restart_starts``; keep each one's best (stored).

    A knee setting's start from the locked knee waits until the locked knee's own starts are solved: it starts from
    the locked knee that is kept (``kept_locked_start``), which need not be the one the settings were first solved
    from. Replaces the entries of ``outcomes`` by the kept predictions, which carry ``extra["starts"]`` and
    ``extra["spread"]``. ``early``: the locked knee's fallback start already submitted beside the settings (future ->
    start label), taken up here instead of solved again; ``fallback``: the labels of the locked knee's fallback starts
    the sweep took (``needs_route_start``). Returns True if the sweep was stopped meanwhile.
    """
    from ..ocp.problem import finer_mesh  # the solver's modules load only where a sweep solves

    finer = finer_mesh(base_request["settings"]["mesh"])
    finer = finer if finer in MESHES else None  # not beyond the meshes a sweep offers (40/32 takes an hour)
    route = other_locked_route(base_request["settings"]["mesh"])
    tasks: list[tuple[str, Start]] = []
    from_locked: list[tuple[str, Start | None]] = []  # each setting's start from the locked knee, decided later
    for label, (plan, key, pred, _, warm_label, _) in outcomes.items():
        knee = None if plan is None else plan.knee
        if key == key_of(knee, True):
            continue  # read back as the best of its starts
        params = _LOCKED_PARAMS if plan is None else plan.parameters
        starts = restart_starts(label, params, warm_label or "reference", state.solved, finer)
        if label == BASELINE_LABEL and route is not None and route_start(route).label in fallback:
            starts.append(route_start(route))  # taken by launch_fallback: solving beside the settings, or stored
        if label != BASELINE_LABEL:
            locked = [st for st in starts if st.label == BASELINE_LABEL]
            from_locked.append((label, locked[0] if locked else None))
            starts = [st for st in starts if st.label != BASELINE_LABEL]
        tasks.extend((label, st) for st in starts)
    found: dict[str, list[StartRecord]] = {}
    dicts: dict[tuple[str, str], dict[str, Any]] = {}

    def keep(label: str, start: str, prediction: dict[str, Any] | None, error: str | None) -> StartRecord:
        record = _start_record(start, prediction, error)
        found.setdefault(label, []).append(record)
        if prediction is not None:
            dicts[(label, start)] = prediction
        return record

    def knee_json(label: str) -> dict[str, Any] | None:
        plan = outcomes[label][0]
        return None if plan is None else plan.knee.model_dump(mode="json")

    pending: list[tuple[str, str, dict[str, Any]]] = []
    submitted = {start: fut for fut, start in (early or {}).items()}

    def queue(label: str, start: Start) -> None:
        """Take up a start submitted early, read it back from the store, or queue it to be solved."""
        stored = store.get_prediction_dict(key_of(knee_json(label), start=start.label))
        if label == BASELINE_LABEL and start.label in submitted:
            state.running[submitted.pop(start.label)] = (None, outcomes[label][1], start.label)
        elif stored is not None:
            keep(label, start.label, stored, None)
        else:
            pending.append((label, start.label, _restart_payload(base_request, knee_json(label), start, marker)))

    for label, start in tasks:  # each restart's solve is stored: a sweep stopped here loses none
        queue(label, start)

    def locked_done() -> bool:
        return not any(lbl == BASELINE_LABEL for lbl, _, _ in pending) and \
            not any(plan is None for plan, _, _ in state.running.values())

    def queue_from_locked() -> None:
        base = outcomes.get(BASELINE_LABEL)
        kept = None if base is None else kept_locked_start(base[4] or "reference", base[2],
                                                           found.get(BASELINE_LABEL, []), dicts)
        for label, start in from_locked:
            if kept is not None:  # the kept locked knee is another optimum than the settings were first solved from
                start = kept
            if start is not None:
                queue(label, start)
        from_locked.clear()

    def total_now() -> int:  # the starts still to decide from the locked knee are counted as one each meanwhile
        return done + len(pending) + len(state.running) + sum(st is not None for _, st in from_locked)

    if locked_done():
        queue_from_locked()
    total = total_now()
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
        if from_locked and locked_done():
            queue_from_locked()
            total = total_now()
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
        pool = kept_pool(records)
        if kept in pool and records[kept].measures is not None:  # over the optima the kept one was chosen among
            intervals = measure_intervals(records[kept].measures, [(records[i].objective, records[i].measures)
                                                                   for i in pool], records[kept].objective)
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
    from .. import Prediction  # type: ignore[attr-defined]

    plan, key, data, from_cache, start, worker = outcome
    pred = Prediction.from_dict(data)
    result = _summarise(plan, pred, key, th, baseline, from_cache, None if start == "reference" else start, worker)
    extra = data.get("extra") or {}
    result.starts = [StartRecord.model_validate(r) for r in extra.get("starts", [])]
    result.spread = extra.get("spread")
    return result, (pred if pred.converged else None)


def sweep(subject: Subject, device: Device | None = None,
          grid: SweepGrid | Mapping[str, Any] | None = None, pattern: str = DEFAULT_PATTERN, *,
          settings: SolveSettings | None = None, progress: Callable[[SweepEvent], None] | None = None,
          runner: Runner | None = None, store: ResultStore | str | os.PathLike[str] | None = None,
          thresholds: Thresholds | None = None, should_stop: Callable[[], bool] | None = None,
          abort_marker: str | os.PathLike[str] | None = None, hard_stop: bool = False,
          observed: ObservedGait | None = None, formulation: Formulation | None = None) -> SweepResult:
    """Predict the locked knee and every grid setting; measures, changes, warnings, recommendation.

    ``grid`` maps k_a (deg), k_s, k_w, t_c (s) to lists of values (default ``{"k_a": [20, 30, 40, 50]}``),
    the same trajectory on both legs; with a ``left`` sub-grid, one trajectory per leg (``SweepGrid``).
    Invalid settings are reported with their reason, not solved. ``should_stop`` is polled between
    predictions; when it returns True the sweep returns at once with ``cancelled=True``: it creates
    ``abort_marker`` (solves running on this machine stop at their next iteration where the solver
    allows it: IPOPT stops at the iteration the marker is seen) and, with ``hard_stop``, terminates the runner's running solves (``runner.abort()``;
    only for a runner that no other sweep shares). ``settings`` say how every prediction is solved
    (``settings.SolveSettings``; a sweep offers the meshes of ``MESHES`` and trapezoidal collocation). With
    ``settings.restarts`` every prediction is solved again from other starts (``restart_starts``) once all are
    solved; the lowest objective is kept and every start and the spread of the measures are reported: the problem
    has optima whose objectives differ by tenths of a per cent and whose measures differ by several per cent.
    Without it, a knee setting whose solve stops unconverged for a reason other than infeasibility is solved once
    more from a second start (``second_start``), and reports both. ``observed`` (the patient's locked-knee walk)
    and ``formulation`` are passed to ``predict``.
    """
    started = time.perf_counter()
    device = device or Device()
    settings = settings or SolveSettings()
    mesh, symmetric, restarts = settings.mesh, settings.symmetric, settings.restarts
    if mesh not in MESHES:
        raise ValueError(f"a sweep solves on one of the meshes {', '.join(MESHES)}, not {mesh!r}")
    if settings.collocation != "trapezoidal":
        raise ValueError(f"a sweep solves with trapezoidal collocation, not {settings.collocation!r}")
    grid = SweepGrid.model_validate(grid if grid is not None else {"k_a": [20, 30, 40, 50]}) \
        if not isinstance(grid, SweepGrid) else grid
    if symmetric and grid.per_leg:
        raise ValueError("a symmetric gait takes one knee trajectory for both legs: drop the left sub-grid")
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
                    "pattern": pattern, "settings": settings.model_dump(mode="json", exclude={"preset"}),
                    "observed": None if observed is None else observed.model_dump(mode="json"),
                    "formulation": None if formulation is None else formulation.model_dump(mode="json")}
    marker = str(abort_marker) if abort_marker is not None else None
    # per label, what a final summary needs: (plan, key, prediction dict, from cache, warm-start label, worker)
    outcomes: dict[str, tuple[PlannedSetting | None, str, dict[str, Any], bool, str | None, str | None]] = {}
    # per label: a first solve that stopped unconverged (its record and outcome) while a second start solves
    first_tries: dict[str, tuple[StartRecord, dict[str, Any]]] = {}

    def key_of(knee: Any, best_of_starts: bool = False, start: str | None = None) -> str:
        return request_key(subject, device, knee, pattern, settings, version,
                           restarts=best_of_starts or start is not None, start=start,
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
        from .. import Prediction  # type: ignore[attr-defined]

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

    early: dict[Any, str] = {}  # future -> start: the locked knee's fallback start, beside the settings
    fallback: list[str] = []  # the locked knee's fallback start, when its first solve needs it

    def launch_fallback() -> None:
        """Start the locked knee's route start (``route_start``) when its first solve is no answer to compare
        against (``needs_route_start``); the restarts take it up. Not when the locked knee's best is stored."""
        route = other_locked_route(mesh)
        base = outcomes.get(BASELINE_LABEL)
        if not restarts or route is None or base is None or base[0] is not None \
                or store.get_prediction_dict(key_of(None, True)) or not needs_route_start(base[2]):
            return
        start = route_start(route)
        fallback.append(start.label)  # solved now, or read back from the store by the restarts
        if store.get_prediction_dict(key_of(None, start=start.label)) is None:
            name = f"{BASELINE_LABEL} from {start.label}"
            emit(SweepEvent("started", done, total, name))
            early[runner.submit(_restart_payload(base_request, None, start, marker),
                                lambda it, info: emit(SweepEvent("iteration", done, total, name, iteration=it)))] \
                = start.label

    def busy() -> int:
        return len(state.running) + sum(not fut.done() for fut in early)

    cancelled = False
    poll = None if should_stop is None else 1.0
    try:
        if not stopping():
            launch(None)
            while state.running and not cancelled:  # the baseline first: every setting starts from it
                collect(poll)
                cancelled = stopping()
            launch_fallback()
            while (state.todo or state.running) and not cancelled:
                while state.todo and busy() < runner.capacity:
                    launch(state.pop_next())
                if state.running:
                    collect(poll)
                cancelled = stopping()
            if restarts and not cancelled:
                cancelled = _run_restarts(outcomes, state, runner, base_request, marker, key_of, store, emit,
                                          stopping, poll, done, early, fallback)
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
    knee_results = [results[p.index] for p in plans]
    return SweepResult(subject=subject, device=device, pattern=pattern, mesh=mesh, grid=grid.values(),
                       swept=grid.swept, thresholds=thresholds, baseline=baseline_result, settings=knee_results,
                       recommendation=recommend(baseline_result, knee_results, thresholds), version=dict(version),
                       wall_time_s=time.perf_counter() - started, cancelled=cancelled, symmetric=symmetric,
                       tolerance=None if settings.tolerance == DEFAULT_TOLERANCE else settings.tolerance,
                       solve_settings=settings, preview=settings.is_preview)
