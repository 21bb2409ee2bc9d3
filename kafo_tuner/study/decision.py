"""The decision: each measure's interval from several starts, a score with its interval, and a rule that
recommends a setting only where the model can tell it from the others.

The problem has several local optima (DESIGN.md section 6): one setting solved from several starts reaches
measures several per cent apart. The field keeps the lowest objective and counts every start within about
1 % of it as an equally good answer (Falisse et al. discard solutions above 1.01 x the lowest cost); their
spread is the interval. Two settings are told apart only where their score intervals do not overlap.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from ..gait.measures import ClinicalMeasures

OBJECTIVE_MARGIN = 0.01  # starts within this fraction of the lowest objective are equally good optima
# every interval at least this fraction of its value either way: the discretisation error of the clinician
# path's mesh, where halving every interval moved the measures by up to about 2 % (docs/validation.md)
MEASURE_FLOOR = 0.02

COMPONENTS = ("foot_clearance", "walking_speed", "hip_flexion_rom")
COMPONENT_MEASURES = {"foot_clearance": ("foot_clearance_m.right", "foot_clearance_m.left"),
                      "walking_speed": ("stride_length_m", "cadence_steps_per_min"),
                      "hip_flexion_rom": ("hip_flexion_rom_deg.right", "hip_flexion_rom_deg.left")}

Interval = tuple[float, float]


def measure_intervals(kept: ClinicalMeasures, starts: Iterable[tuple[float | None, ClinicalMeasures | None]],
                      best_objective: float | None) -> dict[str, list[float]]:
    """[low, high] of every measure (``ClinicalMeasures.flat`` names) over the starts (objective, measures) within
    ``OBJECTIVE_MARGIN`` of ``best_objective``, and the kept value, widened to +- ``MEASURE_FLOOR`` of it."""
    values: dict[str, list[float]] = {k: [v] for k, v in kept.flat().items()}
    for objective, measures in starts:
        if measures is None or objective is None or best_objective is None:
            continue
        if objective <= best_objective + OBJECTIVE_MARGIN * abs(best_objective):
            for k, v in measures.flat().items():
                values[k].append(v)
    out = {}
    for k, vs in values.items():
        v0 = kept.flat()[k]
        out[k] = [min(min(vs), v0 - MEASURE_FLOOR * abs(v0)), max(max(vs), v0 + MEASURE_FLOOR * abs(v0))]
    return out


def _component_values(flat: Mapping[str, float]) -> dict[str, float]:
    """The three scored quantities of one gait: lower clearance, walking speed (stride x cadence / 2, m/min),
    and right + left hip flexion ROM."""
    return {"foot_clearance": min(flat["foot_clearance_m.right"], flat["foot_clearance_m.left"]),
            "walking_speed": flat["stride_length_m"] * flat["cadence_steps_per_min"] / 2.0,
            "hip_flexion_rom": flat["hip_flexion_rom_deg.right"] + flat["hip_flexion_rom_deg.left"]}


def _component_intervals(iv: Mapping[str, list[float]]) -> dict[str, Interval]:
    """The same quantities' intervals from the measures' (each is monotone in every measure it uses)."""
    lo = _component_values({k: v[0] for k, v in iv.items()})
    hi = _component_values({k: v[1] for k, v in iv.items()})
    return {c: (lo[c], hi[c]) for c in COMPONENTS}


def score_components(m: ClinicalMeasures, base: ClinicalMeasures) -> dict[str, float]:
    """Percentage change against the locked knee of the lower foot clearance, the walking speed (stride and
    cadence counted once together) and the summed hip flexion ROM."""
    a, b = _component_values(m.flat()), _component_values(base.flat())
    return {c: 100.0 * (a[c] - b[c]) / abs(b[c]) if b[c] else 0.0 for c in COMPONENTS}


def score_interval(iv: Mapping[str, list[float]], base_iv: Mapping[str, list[float]], base: ClinicalMeasures,
                   components: Iterable[str]) -> Interval:
    """[low, high] of the mean percentage change over ``components``: each change's extremes from the
    setting's and the baseline's intervals (conservative: the two are taken as independent)."""
    a, b = _component_intervals(iv), _component_intervals(base_iv)
    ref = _component_values(base.flat())
    comps = list(components)
    lows = [100.0 * (a[c][0] - b[c][1]) / abs(ref[c]) for c in comps if ref[c]]
    highs = [100.0 * (a[c][1] - b[c][0]) / abs(ref[c]) for c in comps if ref[c]]
    if not lows:
        return 0.0, 0.0
    return sum(lows) / len(lows), sum(highs) / len(highs)


def scored_components(bound_limited: Iterable[str]) -> list[str]:
    """The score's components that no active bound decides (in any of the sweep's predictions)."""
    limited = set(bound_limited)
    return [c for c in COMPONENTS if not limited & set(COMPONENT_MEASURES[c])]


def overlapping(intervals: Mapping[str, Interval], best: str) -> list[str]:
    """Labels whose interval reaches the best one's lower end (``best`` included), in the given order."""
    low = intervals[best][0]
    return [label for label, (_, high) in intervals.items() if high >= low]


def flexion_order(parameters: Mapping[str, Any] | None) -> tuple[float, float]:
    """Sort key for 'the smallest flexion': k_a, then the left leg's k_a (locked knee first)."""
    if not parameters:
        return (0.0, 0.0)
    return (float(parameters.get("k_a", 0.0)), float(parameters.get("left_k_a", parameters.get("k_a", 0.0))))
