"""Several starts of one prediction: where each further start comes from, which solve is kept, how far the
starts' measures lie apart, and what a sweep plans to solve."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

from ..gait.measures import ClinicalMeasures
from ..ocp.mesh import coarser_mesh, finer_mesh, locked_start_mesh
from ..ocp.solve import INFEASIBLE_STATUSES
from .sweep_grid import KNEE_DEFAULTS, MESHES, PARAMETERS
from .sweep_results import BASELINE_LABEL, SettingResult, SettingStatus, StartRecord

# Distances between settings (for choosing warm starts) in these units of each parameter.
_DISTANCE_SCALE = {"k_a": 10.0, "k_s": 0.1, "k_w": 0.1, "t_c": 0.1}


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


class Start(NamedTuple):
    """One further start of a prediction: its label, the prediction dict it starts from (None: as ``predict``
    would without one) and the mesh solved on first (``predict(via_mesh=...)``; None: none)."""

    label: str
    prediction: dict[str, Any] | None
    via_mesh: str | None = None


def other_locked_route(mesh: str) -> str | None:
    """The mesh ``mesh`` halves where its locked knee is first solved from another (``mesh.locked_start_mesh``):
    the route a further start of the locked knee takes (from the reference through it), else None."""
    halved = coarser_mesh(mesh)
    return halved if halved is not None and halved != locked_start_mesh(mesh) else None


def route_start(route: str) -> Start:
    """The locked knee's further start from the reference through the mesh ``route`` (``other_locked_route``):
    it needs no other solve, so a sweep starts it beside the knee settings' first solves."""
    return Start(f"the reference through the {route} mesh", None, route)


def needs_route_start(first: Mapping[str, Any] | None) -> bool:
    """Whether the locked knee's first solve leaves a sweep nothing to compare the settings against: it is not
    usable (unconverged, infeasible, failing the check) or a bound decides one of its measures.

    Of a subject without a stored reference (80 kg, clinician path, 2026-12-23), the first solve had its stride on
    the lower bound and the route start was kept (stride 0.54 m). Since the stance crutches are held and the mesh
    is cut at the strikes it tied or lost on all three subjects measured (docs/performance.md), at about 330 s of
    a core, so a sweep takes it only when this says so."""
    return first is None or not (first.get("converged") and first.get("usable")) \
        or bool(first.get("infeasible_reason")) or bool(first.get("bound_limited"))


def restart_starts(label: str, params: Mapping[str, float], first_start: str,
                   solved: list[_Solved], finer_mesh: str | None = None) -> list[Start]:
    """The further starts of one prediction.

    The locked knee starts again from the nearest knee setting; given ``finer_mesh`` (the mesh that
    halves the sweep's), from its own solution solved on that mesh and brought back: on ``dense_support``,
    of a sweep's starts only that one reached a locked-knee optimum that survives halving (the route its first
    solve did not take, ``route_start``, is a fallback: ``needs_route_start``). A knee setting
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
        # the locked knee's further starts
        total += (n_settings >= 1) + (finer_mesh(mesh) in MESHES)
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


def kept_pool(records: list[StartRecord]) -> list[int]:
    """The starts the kept one is chosen from: the usable ones; where none is (the check fails for every start,
    as on a mesh too coarse for the formulation), the converged ones, whose objectives still rank the optima."""
    usable = [i for i, r in enumerate(records) if r.usable and r.objective is not None]
    return usable or [i for i, r in enumerate(records) if r.converged and r.objective is not None]


def keep_best(records: list[StartRecord]) -> int:
    """Index of the kept start: the lowest objective of ``kept_pool`` (the first start if it is empty)."""
    pool = kept_pool(records)
    return min(pool, key=lambda i: records[i].objective) if pool else 0


# two solves whose objectives differ by less than this fraction ended at the same optimum: the study's healthy
# subject's locked knee reached 1.2562104094 from three starts (clinician path, 2026-12-23), apart by 1e-10, where
# distinct optima of a sweep lie 0.1-6 % apart (docs/mesh.md)
SAME_OPTIMUM_REL = 1e-6


def kept_locked_start(first_start: str, first: Mapping[str, Any] | None, further: list[StartRecord],
                      dicts: Mapping[tuple[str, str], dict[str, Any]]) -> Start | None:
    """The locked knee's kept optimum as a start for the knee settings, when it is another optimum than the first
    solve they started from (None: the same one, by ``SAME_OPTIMUM_REL``, or the locked knee was not solved again in
    this pass). ``first``: that first solve's prediction dict, solved from ``first_start``; ``further``: the
    locked knee's other starts, whose prediction dicts ``dicts`` holds by (``BASELINE_LABEL``, start).

    Of a subject without a stored reference (80 kg, 1.80 m, clinician path, 2026-12-23), the locked knee's first
    solve ended at objective 1.4279 with stride on its lower bound; its start through the dense_swing mesh at
    1.4107, stride 0.54 m, and was kept. Every setting had been solved from the first one only, so each change
    against the locked knee compared two optima, not two settings (stride -20 %)."""
    if first is None or not further:
        return None
    records = [_start_record(first_start, first)] + list(further)
    kept = keep_best(records)
    if kept == 0 or (BASELINE_LABEL, records[kept].start) not in dicts:
        return None
    first, best = records[0].objective, records[kept].objective
    if first is not None and best is not None and abs(first - best) <= SAME_OPTIMUM_REL * abs(first):
        return None
    return Start(f"{BASELINE_LABEL} ({records[kept].start})", dicts[(BASELINE_LABEL, records[kept].start)])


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
