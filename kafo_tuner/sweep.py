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

import concurrent.futures as cf
import itertools
import math
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, NamedTuple, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .decision import (COMPONENTS, measure_intervals, overlapping, flexion_order, score_components,  # noqa: F401
                       score_interval, scored_components)
from .formulation import Formulation
from .knee import KneeTrajectory, PerLegKnee, knee_setting_from_dict
from .observed import ObservedGait
from .progress import StopSolve
from .measures import ClinicalMeasures
from .results_store import ResultStore, engine_version, request_key
from .solve import DEFAULT_TOLERANCE, INFEASIBLE_STATUSES, tolerance_options
from .subject import Device, Subject

PARAMETERS: tuple[str, ...] = ("k_a", "k_s", "k_w", "t_c")
MAX_SETTINGS = 48
DEFAULT_PATTERN = "four_point_alternating"
# meshes a sweep offers: coarse = quick preview; fine = every default interval halved (several minutes a setting);
# dense_support = four times the intervals per multiple support (the mesh study's, with symmetric and tolerance 1e-8)
# dense_support_fine = dense_support halved: on it halving moved no measure by more than 1 % (docs/mesh.md)
MESHES = ("default", "coarse", "fine", "dense_support", "dense_support_fine")
BASELINE_LABEL = "locked"
# k_a has no device default; 30 deg (mid-range of the study's 20-50 deg) is used when only others are swept.
KNEE_DEFAULTS: dict[str, float] = {"k_a": 30.0, **{p: float(KneeTrajectory.model_fields[p].default)
                                                   for p in ("k_s", "k_w", "t_c")}}
# Distances between settings (for choosing warm starts) in these units of each parameter.
_DISTANCE_SCALE = {"k_a": 10.0, "k_s": 0.1, "k_w": 0.1, "t_c": 0.1}
_UNITS = {"k_a": "deg", "k_s": "", "k_w": "", "t_c": "s"}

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


# ============================================================================ inputs

class LegGrid(BaseModel):
    """Values to try per knee-trajectory parameter; omitted parameters keep their default value."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    k_a: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description="Maximum knee flexion values, degrees (0 to 90; 30 if omitted).")
    k_s: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Peak displacement values (default {KNEE_DEFAULTS['k_s']}).")
    k_w: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Peak width values (default {KNEE_DEFAULTS['k_w']}).")
    t_c: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Flexion-extension durations, s (default {KNEE_DEFAULTS['t_c']}).")

    @field_validator(*PARAMETERS)
    @classmethod
    def _non_empty_distinct(cls, values: list[float] | None) -> list[float] | None:
        if values is None:
            return None
        if not values:
            raise ValueError("list is empty: give at least one value or leave the parameter out")
        if len(set(values)) != len(values):
            dup = sorted({v for v in values if values.count(v) > 1})
            raise ValueError(f"values must be distinct, {', '.join(f'{v:g}' for v in dup)} given more than once")
        return values

    @property
    def given(self) -> list[str]:
        return [p for p in PARAMETERS if getattr(self, p) is not None]

    def values(self) -> dict[str, list[float]]:
        """Every parameter's values, defaults filled in for omitted ones."""
        return {p: list(getattr(self, p)) if getattr(self, p) is not None else [float(KNEE_DEFAULTS[p])]
                for p in PARAMETERS}

    def _swept(self) -> list[str]:
        """Parameters that take more than one value; for a single setting k_a and any non-default value."""
        multi = [p for p in self.given if len(getattr(self, p)) > 1]
        if multi:
            return multi
        return [p for p in self.given if p == "k_a" or getattr(self, p)[0] != KNEE_DEFAULTS[p]] or self.given

    @property
    def combinations(self) -> int:
        """Settings of this leg alone."""
        return math.prod(len(v) for v in LegGrid.values(self).values())


class SweepGrid(LegGrid):
    """Knee settings to try: the product of the listed values, the same trajectory on both legs.

    With ``left`` given, the top-level lists are the right leg's and ``left`` lists the left leg's
    values: every right setting is combined with every left setting (one trajectory per leg).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              json_schema_extra={"examples": [{"k_a": [20, 30, 40, 50]},
                                                              {"k_a": [30, 40], "t_c": [0.6, 0.7]},
                                                              {"k_a": [30, 40], "left": {"k_a": [20]}}]})

    left: LegGrid | None = Field(None, description="The left leg's values, when its trajectory differs from the "
                                                   "right leg's; the top-level lists are then the right leg's.")

    @model_validator(mode="after")
    def _size(self) -> "SweepGrid":
        if not self.given:
            raise ValueError(f"grid is empty: give a list of values for at least one of {', '.join(PARAMETERS)}")
        if self.left is not None and not self.left.given:
            raise ValueError(f"left grid is empty: give values for at least one of {', '.join(PARAMETERS)}")
        n = self.size
        if n > MAX_SETTINGS:
            raise ValueError(f"grid has {n} settings (product of the list lengths); at most {MAX_SETTINGS} allowed")
        return self

    @property
    def per_leg(self) -> bool:
        return self.left is not None

    def values(self) -> dict[str, list[float]]:
        """Every parameter's values (defaults filled in); per leg, the left leg's under ``left_<name>``."""
        out = super().values()
        if self.left is not None:
            out.update({f"left_{p}": v for p, v in self.left.values().items()})
        return out

    @property
    def swept(self) -> list[str]:
        """Parameters that take more than one value (the left leg's as ``left_<name>``)."""
        if self.left is None:
            return self._swept()
        right = [p for p in self.given if len(getattr(self, p)) > 1]
        left = [f"left_{p}" for p in self.left.given if len(getattr(self.left, p)) > 1]
        return right + left or self._swept() + [f"left_{p}" for p in self.left._swept()]

    @property
    def size(self) -> int:
        """Number of settings."""
        return self.combinations * (self.left.combinations if self.left is not None else 1)


@dataclass(frozen=True)
class PlannedSetting:
    """One grid point: its parameters and either a valid trajectory or the reason it is invalid."""

    index: int
    label: str
    parameters: dict[str, float]
    knee: KneeTrajectory | PerLegKnee | None
    error: str | None


def _cm(value_m: float, threshold_m: float) -> str:
    """Centimetres with one decimal, more when rounding would reach the threshold (1.96 cm is '1.96', not '2.0')."""
    for digits in (1, 2, 3):
        text = f"{100 * value_m:.{digits}f}"
        if float(text) < 100 * threshold_m:
            return text
    return f"{100 * value_m:.4f}"


def _fmt(p: str, v: float) -> str:
    base = p.removeprefix("left_")
    return f"{base}={v:g}{' ' + _UNITS[base] if _UNITS[base] else ''}"


def _validation_message(err: ValidationError) -> str:
    return "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors())


def _trajectory(params: Mapping[str, float]) -> tuple[KneeTrajectory | None, str | None]:
    try:
        return KneeTrajectory(**params), None
    except ValidationError as err:
        return None, _validation_message(err)


def expand_grid(grid: SweepGrid | Mapping[str, Any]) -> list[PlannedSetting]:
    """The grid's settings in order (last parameter fastest), invalid ones carrying their reason."""
    grid = grid if isinstance(grid, SweepGrid) else SweepGrid.model_validate(
        {k: (dict(v) if isinstance(v, Mapping) else list(v)) for k, v in dict(grid).items()})
    swept = grid.swept
    right_combos = [dict(zip(PARAMETERS, map(float, c)))
                    for c in itertools.product(*(LegGrid.values(grid)[p] for p in PARAMETERS))]
    if grid.left is None:
        out = []
        for index, params in enumerate(right_combos):
            knee, error = _trajectory(params)
            out.append(PlannedSetting(index, ", ".join(_fmt(p, params[p]) for p in swept), params, knee, error))
        return out
    left_combos = [dict(zip(PARAMETERS, map(float, c)))
                   for c in itertools.product(*(grid.left.values()[p] for p in PARAMETERS))]
    shown_r = [p for p in swept if not p.startswith("left_")] or ["k_a"]
    shown_l = [p.removeprefix("left_") for p in swept if p.startswith("left_")] or ["k_a"]
    out = []
    for index, (r, l) in enumerate(itertools.product(right_combos, left_combos)):
        (kr, er), (kl, el) = _trajectory(r), _trajectory(l)
        error = "; ".join(f"{side} leg: {e}" for side, e in (("right", er), ("left", el)) if e) or None
        label = (f"right {', '.join(_fmt(p, r[p]) for p in shown_r)} / "
                 f"left {', '.join(_fmt(p, l[p]) for p in shown_l)}")
        params = {**r, **{f"left_{p}": v for p, v in l.items()}}
        knee = PerLegKnee(right=kr, left=kl) if error is None else None
        out.append(PlannedSetting(index, label, params, knee, error))
    return out


def require_valid(grid: SweepGrid | Mapping[str, Any]) -> list[PlannedSetting]:
    """The grid's settings; ValueError naming the rule if any setting is not a valid trajectory."""
    plans = expand_grid(grid)
    bad = [p for p in plans if p.error]
    if bad:
        by_reason: dict[str, list[str]] = {}
        for p in bad:
            by_reason.setdefault(str(p.error), []).append(p.label)
        parts = []
        for reason, labels in list(by_reason.items())[:3]:
            shown = ", ".join(labels[:3]) + (f" and {len(labels) - 3} more" if len(labels) > 3 else "")
            parts.append(f"{reason} (settings {shown})")
        raise ValueError(f"{len(bad)} of {len(plans)} settings are not valid knee trajectories: " + "; ".join(parts))
    return plans


class Thresholds(BaseModel):
    """Warning thresholds (do not change predictions, only how they are judged)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    clearance_min_m: float = Field(0.02, ge=0.0, le=0.2,
                                   description="Warn when a foot clearance is below this, m (default 0.02).")
    motor_limit_fraction: float = Field(0.98, gt=0.0, le=1.0,
                                        description="Warn when the knee motor's peak reaches this fraction of "
                                                    "its limit (default 0.98).")


# ============================================================================ results

class SweepWarning(BaseModel):
    """A finding the physiotherapist must see next to the setting."""

    code: Literal["invalid_setting", "solve_failed", "not_converged", "infeasible", "check_failed",
                  "motor_at_limit", "low_clearance", "baseline_unavailable", "left_coarser_optimum"]
    message: str


SettingStatus = Literal["solved", "not_converged", "infeasible", "invalid", "failed", "cancelled"]


class StartRecord(BaseModel):
    """One solve of a setting from one start (``restarts``): where it started and which optimum it reached."""

    start: str = Field(..., description="'reference' (the stored reference cycle), 'locked' or a setting's label.")
    status: SettingStatus
    converged: bool | None = None
    usable: bool | None = Field(None, description="Converged and passed the dynamic-consistency check.")
    objective: float | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    measures: ClinicalMeasures | None = None
    kept: bool = Field(False, description="The lowest objective of the usable solves: the setting's result.")
    error: str | None = None


class SettingResult(BaseModel):
    """Outcome of one prediction of the sweep (the locked-knee baseline or a grid setting)."""

    index: int | None = Field(..., description="Position in the grid; null for the locked-knee baseline.")
    label: str
    parameters: dict[str, float] | None = Field(..., description="k_a (deg), k_s, k_w, t_c (s); null when locked.")
    status: SettingStatus
    converged: bool | None = None
    solver_status: str | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    measures: ClinicalMeasures | None = None
    change: dict[str, Any] | None = Field(None, description="ClinicalMeasures.change_against(locked knee).")
    knee_peak_torque_nm: float | None = None
    knee_torque_limit_nm: float | None = None
    crutch_peak_load_bw: float | None = None
    warnings: list[SweepWarning] = Field(default_factory=list)
    error: str | None = None
    prediction_id: str | None = Field(None, description="Content hash of the stored prediction.")
    from_cache: bool = False
    warm_start_from: str | None = None
    solved_on: str | None = Field(None, description="Where it was solved: 'process:host:pid' or 'dask:address'.")
    starts: list[StartRecord] = Field(default_factory=list, description=(
        "With restarts, or when a first solve stopped unconverged and the setting was solved again from a "
        "second start: every start this setting was solved from, the kept one marked."))
    spread: dict[str, float] | None = Field(None, description=(
        "With restarts: largest minus smallest value of each measure over the usable starts, by "
        "ClinicalMeasures.flat names, in their units (m, steps/min, deg)."))
    intervals: dict[str, list[float]] | None = Field(None, description=(
        "Each measure's interval [low, high] by ClinicalMeasures.flat names: over the usable starts whose objective "
        "is within OBJECTIVE_MARGIN of the best, widened to at least MEASURE_FLOOR of the kept value each way."))
    bound_limited: list[str] = Field(default_factory=list, description=(
        "Measures (ClinicalMeasures.flat names) that an active bound of the formulation decides: artefacts, "
        "left out of the score."))
    active_bounds: list[dict[str, Any]] = Field(default_factory=list, description="Prediction.active_bounds.")
    cost_shares: dict[str, float | None] | None = Field(None, description=(
        "Each cost term's share of the kept solution's objective (weighted, scaled, normalised)."))


class Recommendation(BaseModel):
    """The recommended setting and why (the rule is always shown)."""

    label: str | None = Field(..., description="Recommended setting's label, 'locked', or null if none.")
    index: int | None = None
    parameters: dict[str, float] | None = None
    rule: str
    reason: str
    scores: dict[str, float | None] = Field(default_factory=dict, description="Score per label, %; null = ineligible.")
    score_intervals: dict[str, list[float]] = Field(default_factory=dict, description=(
        "Score interval [low, high] per eligible label, %, from the measures' intervals and the baseline's."))
    indistinguishable: list[str] = Field(default_factory=list, description=(
        "Labels whose score intervals overlap the best one's: the model cannot tell them apart."))
    ineligible: dict[str, str] = Field(default_factory=dict, description="Why a setting was not eligible.")


class SweepResult(BaseModel):
    """Everything a sweep found, JSON-serialisable."""

    subject: Subject
    device: Device
    pattern: str
    mesh: str
    grid: dict[str, list[float]]
    swept: list[str]
    thresholds: Thresholds
    baseline: SettingResult
    settings: list[SettingResult]
    recommendation: Recommendation
    version: dict[str, str]
    wall_time_s: float
    cancelled: bool = False
    symmetric: bool = False  # every prediction solved over half the cycle, the other half its mirror image
    tolerance: float | None = None  # IPOPT's tolerance when not the library's (1e-4)

    def find(self, label: str | int) -> SettingResult:
        """The baseline ('locked'/'baseline') or a setting by grid index (int or digit string)."""
        if label in (BASELINE_LABEL, "baseline"):
            return self.baseline
        try:
            index = int(label)
        except (TypeError, ValueError):
            raise KeyError(f"unknown setting {label!r}: use 'baseline' or a grid index") from None
        for s in self.settings:
            if s.index == index:
                return s
        raise KeyError(f"no setting with index {index} (grid has {len(self.settings)})")


@dataclass
class SweepEvent:
    """Progress report: predictions done of total, plus what just happened."""

    kind: Literal["started", "iteration", "finished"]
    done: int
    total: int
    label: str
    setting: SettingResult | None = None
    iteration: int | None = None


# ============================================================================ one prediction (runs in a worker)

class _Aborted(StopSolve):
    """Raised from the solver's progress callback when the abort marker file exists: IPOPT stops there."""


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return f"dask:{get_worker().address}"
    except (ImportError, ValueError):
        return f"process:{socket.gethostname()}:{os.getpid()}"


def solve_request(payload: Mapping[str, Any],
                  on_iteration: Callable[[int, dict], None] | None = None) -> dict[str, Any]:
    """Solve one prediction from a JSON-safe request; returns its dict or the error (never raises)."""
    marker = payload.get("abort_marker")
    started = time.perf_counter()

    def progress(iteration: int, info: dict) -> None:
        if marker and os.path.exists(marker):
            raise _Aborted()
        if on_iteration is not None:
            on_iteration(iteration, info)

    try:
        from . import Prediction, predict  # type: ignore[attr-defined]

        subject = Subject.model_validate(payload["subject"])
        device = Device.model_validate(payload["device"])
        knee = knee_setting_from_dict(payload.get("knee"))
        warm = Prediction.from_dict(payload["warm_start"]) if payload.get("warm_start") else None
        tol, cap = payload.get("tolerance"), payload.get("max_iterations")
        options = ({} if tol is None else tolerance_options(float(tol))) | \
            ({} if cap is None else {"ipopt.max_iter": int(cap)})
        observed = ObservedGait.model_validate(payload["observed"]) if payload.get("observed") else None
        form = Formulation.model_validate(payload["formulation"]) if payload.get("formulation") else None
        pred = predict(subject, device=device, knee=knee, pattern=payload["pattern"], warm_start=warm,
                       mesh=payload["mesh"], progress=progress, symmetric=bool(payload.get("symmetric", False)),
                       ipopt_options=options or None, via_mesh=payload.get("via_mesh"), observed=observed,
                       formulation=form)
        return {"prediction": pred.to_dict(), "wall_s": time.perf_counter() - started, "worker": _worker_name()}
    except Exception as exc:  # reported per setting, the sweep goes on
        if isinstance(exc, _Aborted) or (marker and os.path.exists(marker)):
            return {"aborted": True, "worker": _worker_name()}
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8),
                "wall_s": time.perf_counter() - started, "worker": _worker_name()}


# ============================================================================ where predictions run

class Runner(Protocol):
    """Somewhere to run ``solve_request`` calls: ``capacity`` at a time."""

    capacity: int

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> Any: ...

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]: ...


class InlineRunner:
    """Solves in the calling process, one at a time (solver iterations are reported)."""

    capacity = 1

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> cf.Future:
        """Run now; return a finished future."""
        fut: cf.Future = cf.Future()
        fut.set_result(solve_request(payload, on_iteration))
        return fut

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """All given futures are already done."""
        return list(futures)

    def close(self) -> None:
        """Nothing to release."""


class PoolRunner:
    """Worker processes on this machine (spawned, so each has its own solver state)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.capacity = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(max_workers=self.capacity, mp_context=mp.get_context("spawn"))

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> cf.Future:
        """Queue one prediction."""
        try:
            return self._pool.submit(solve_request, payload)
        except cf.BrokenExecutor:
            self._pool = self._new_pool()
            return self._pool.submit(solve_request, payload)

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """Futures finished (waits for at least one unless ``timeout`` passes)."""
        done, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def _terminate(self) -> None:
        for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
            proc.terminate()

    def abort(self) -> None:
        """Terminate every running solve of this pool and start fresh workers."""
        old = self._pool
        self._terminate()
        old.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()

    def close(self, kill: bool = False) -> None:
        """Stop the workers (``kill``: terminate running solves too)."""
        if kill:
            self._terminate()
        self._pool.shutdown(wait=not kill, cancel_futures=True)


class DaskRunner:
    """A Dask distributed cluster: one prediction per task."""

    def __init__(self, address: str, timeout_s: float = 20.0) -> None:
        from distributed import Client

        self.address = address
        self.client = Client(address, timeout=timeout_s, set_as_default=False)
        self.capacity = max(1, sum(self.client.nthreads().values()))

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> Any:
        """Send one prediction to the cluster."""
        self.capacity = max(1, sum(self.client.nthreads().values()))
        return self.client.submit(solve_request, payload, pure=False)

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """Futures finished (at least one unless ``timeout`` passes); polls, predictions take minutes."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            done = [f for f in futures if f.done()]
            if done or (deadline is not None and time.monotonic() >= deadline):
                return done
            time.sleep(0.1)

    def close(self, kill: bool = False) -> None:
        """Disconnect from the scheduler (the cluster keeps running)."""
        self.client.close()


def make_runner(workers: int | None = None, scheduler: str | None = None) -> Any:
    """Dask if a scheduler address is given, else ``workers`` processes (1 or None: this process)."""
    if scheduler:
        return DaskRunner(scheduler)
    if workers is None or workers == 1:
        return InlineRunner()
    return PoolRunner(workers)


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

def _distance(a: Mapping[str, float], b: Mapping[str, float]) -> float:
    """Distance between two settings in ``_DISTANCE_SCALE`` units (a missing left-leg value: the locked knee's)."""
    keys = set(a) | set(b)

    def val(m: Mapping[str, float], k: str) -> float:
        return m[k] if k in m else _LOCKED_PARAMS[k.removeprefix("left_")]

    return math.sqrt(sum(((val(a, k) - val(b, k)) / _DISTANCE_SCALE[k.removeprefix("left_")]) ** 2 for k in keys))


_LOCKED_PARAMS = {"k_a": 0.0, **{p: float(KNEE_DEFAULTS[p]) for p in PARAMETERS if p != "k_a"}}


@dataclass
class _Solved:
    label: str
    params: dict[str, float]
    prediction: dict[str, Any]
    converged: bool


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

class Start(NamedTuple):
    """One further start of a prediction: its label, the prediction dict it starts from (None: as ``predict``
    would without one) and the mesh solved on first (``predict(via_mesh=...)``; None: none)."""

    label: str
    prediction: dict[str, Any] | None
    via_mesh: str | None = None


def restart_starts(label: str, params: Mapping[str, float], first_start: str,
                   solved: list[_Solved], finer_mesh: str | None = None) -> list[Start]:
    """The further starts of one prediction.

    The locked knee starts again from the nearest knee setting and, given ``finer_mesh`` (the mesh that
    halves the sweep's), from its own solution solved on that mesh and brought back: on ``dense_support``,
    of a sweep's starts only that one reached a locked-knee optimum that survives halving. A knee setting
    starts again from the locked knee and from the nearest other setting, so it is approached from both
    sides of the grid;
    the reference only when there is no other start. (From the reference, k_a = 30 deg on the
    dense-support mesh at tolerance 1e-8 had not converged after 20 minutes; from a solved neighbour
    such solves take one to three.)
    """
    usable = [s for s in solved if s.converged and s.label not in (label, first_start)]
    near = min((s for s in usable if s.label != BASELINE_LABEL), key=lambda s: _distance(s.params, params),
               default=None)
    if label == BASELINE_LABEL:
        starts = [] if near is None else [Start(near.label, near.prediction)]
        if finer_mesh is not None:
            own = next((s.prediction for s in solved if s.label == label and s.converged), None)
            starts.append(Start(f"the {finer_mesh} mesh", own, finer_mesh))
        return starts
    starts = [Start(s.label, s.prediction) for s in usable if s.label == BASELINE_LABEL]
    if near is not None:
        starts.append(Start(near.label, near.prediction))
    if not starts and first_start != "reference":
        starts.append(Start("reference", None))
    return starts


def needs_second_start(prediction: Mapping[str, Any] | None) -> bool:
    """Whether a solve ended without an answer that another start could give: it stopped unconverged for a
    reason other than IPOPT's local-infeasibility evidence (iterations, a too-small step, ...).

    On the converged mesh, k_a = 40 deg from k_a = 30 deg took 83 iterations with CasADi's derivatives and
    stopped unconverged after 1,500 with the compiled ones, which agree with them to round-off: such a stop
    says more about the path than about the setting.
    """
    return prediction is not None and not prediction.get("converged") \
        and prediction.get("status") not in INFEASIBLE_STATUSES


def second_start(label: str, params: Mapping[str, float], first_start: str,
                 solved: list[_Solved]) -> Start | None:
    """Where a knee setting whose first solve stopped unconverged starts once more: the locked knee, or the
    nearest other converged setting (``restart_starts``' first start); None when no converged start is left."""
    if label == BASELINE_LABEL:
        return None
    starts = [s for s in restart_starts(label, params, first_start, solved) if s.prediction is not None]
    return starts[0] if starts else None


def planned_predictions(n_settings: int, restarts: bool = False, mesh: str = "default") -> int:
    """Predictions a sweep of ``n_settings`` knee settings solves when every one converges: the locked-knee baseline
    and each setting, and with ``restarts`` each one's further starts (``restart_starts``), so that progress is
    counted against that total from the start. It assumes the settings chained one after another, the first from
    the locked knee; when several solve at once it can be off by a few, and the restart pass counts exactly."""
    total = 1 + n_settings
    if restarts:
        from .ocp import finer_mesh

        total += (n_settings >= 1) + (finer_mesh(mesh) in MESHES)  # the locked knee's further starts
        if n_settings >= 1:  # the first setting: a neighbour (or the reference); the others: the locked knee and
            total += 1 + (n_settings - 1) * (1 + (n_settings >= 3))  # a neighbour other than the one they came from
    return total


def _start_record(start: str, prediction: Mapping[str, Any] | None, error: str | None = None) -> StartRecord:
    if prediction is None:
        return StartRecord(start=start, status="failed" if error else "cancelled", error=error)
    status: SettingStatus = "infeasible" if prediction.get("infeasible_reason") else (
        "solved" if prediction.get("converged") else "not_converged")
    measures = prediction.get("measures")
    return StartRecord(start=start, status=status, converged=bool(prediction.get("converged")),
                       usable=bool(prediction.get("usable")) and not prediction.get("infeasible_reason"),
                       objective=(prediction.get("extra") or {}).get("objective"),
                       iterations=prediction.get("iterations"), solve_time_s=prediction.get("solve_time_s"),
                       measures=None if measures is None else ClinicalMeasures.model_validate(measures))


def keep_best(records: list[StartRecord]) -> int:
    """Index of the kept start: the lowest objective of the usable ones (the first start if none is)."""
    ok = [i for i, r in enumerate(records) if r.usable and r.objective is not None]
    return min(ok, key=lambda i: records[i].objective) if ok else 0


def measure_spread(records: list[StartRecord]) -> dict[str, float] | None:
    """Largest minus smallest value of every measure over the usable starts (None with fewer than two)."""
    flats = [r.measures.flat() for r in records if r.usable and r.measures is not None]
    if len(flats) < 2:
        return None
    return {k: max(f[k] for f in flats) - min(f[k] for f in flats) for k in flats[0]}


_SPREAD_SHOWN = (("foot_clearance_m", "clearance", 100.0, "cm"), ("stride_length_m", "stride", 1.0, "m"),
                 ("cadence_steps_per_min", "cadence", 1.0, "/min"), ("hip_flexion_rom_deg", "hip ROM", 1.0, "deg"))


def spread_text(result: SettingResult) -> str:
    """One line on a setting's starts: how many were usable, which was kept, how far their measures lie apart."""
    usable = [r for r in result.starts if r.usable]
    kept = next((r.start for r in result.starts if r.kept), None)
    line = f"best of {len(usable)} usable start(s) of {len(result.starts)}, " + (
        f"kept the one from {kept}" if kept is not None else "none usable")
    if result.spread:
        parts = []
        for name, text, scale, unit in _SPREAD_SHOWN:
            values = [v for k, v in result.spread.items() if k.split(".")[0] == name]
            parts.append(f"{text} {scale * max(values):.2f} {unit}")
        line += "; measures apart by up to: " + ", ".join(parts)
    return line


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
