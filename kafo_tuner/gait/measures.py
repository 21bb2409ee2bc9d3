"""Clinical measures of one predicted gait cycle (DESIGN.md section 6).

The four measures a physiotherapist looks at when tuning the knee trajectory (seed 004):

- foot clearance, right and left: the lowest height above the ground (y = 0) of the toe point
  (the metatarsophalangeal joint centre) during the middle of that foot's swing, i.e. the swing
  without its first and last 20 % of duration;
- stride length: forward (x) displacement over the cycle, averaged over both feet (sole
  midpoints) and both crutch tips;
- cadence: two steps per cycle, in steps per minute;
- hip flexion range of motion, right and left: max - min of hip flexion over the cycle, degrees.

Inputs share one convention: ``time`` (N,) covers one whole cycle *with both ends*, as the
collocation nodes do, so ``time[-1] - time[0]`` is the cycle duration and sample N-1 is the same
gait event as sample 0 (advanced by one stride). ``q`` is (N, 31) in ``model.coordinates`` order
(radians and metres). ``stance`` maps a contact name ("foot_r", "foot_l", "crutch_r",
"crutch_l") to a boolean (N,) array, True in stance; a swing may run over the end of the cycle
into its beginning.

Predictions are measured with ``measures_between_nodes``: the same measures on the collocated curve
between the nodes (cubic Hermite through q and q-dot), sampled several times per interval.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .interpolation import hermite, repeat_per_interval, subdivide

CONTACTS = ("foot_r", "foot_l", "crutch_r", "crutch_l")
SWING_EDGE_FRACTION = 0.2  # left out at each end of a swing for foot clearance
SAMPLES_PER_INTERVAL = 8  # measures_between_nodes: samples of the collocated curve per interval
_SIDES = (("right", "r"), ("left", "l"))


# ----------------------------------------------------------------------------- results

class Bilateral(BaseModel):
    """One value per side."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    right: float
    left: float


class ClinicalMeasures(BaseModel):
    """The clinical measures of one gait cycle."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    foot_clearance_m: Bilateral = Field(
        ..., description="Lowest toe (MTP joint centre) height above the ground in mid-swing, m.")
    stride_length_m: float = Field(
        ..., description="Forward displacement over the cycle, mean of both feet and both crutch tips, m.")
    cadence_steps_per_min: float = Field(..., description="Steps per minute (two steps per cycle).")
    hip_flexion_rom_deg: Bilateral = Field(..., description="Hip flexion range of motion over the cycle, deg.")

    def change_against(self, baseline: "ClinicalMeasures") -> dict[str, Any]:
        """Differences from a baseline (normally the locked-knee prediction).

        Returns ``{measure: {"absolute": a, "percent": p}}`` for the scalar measures and
        ``{measure: {"right": {...}, "left": {...}}}`` for the bilateral ones, with
        ``a = self - baseline`` (in the measure's unit) and ``p = 100 * a / |baseline|``
        (``None`` when the baseline is 0).
        """

        def diff(value: float, base: float) -> dict[str, float | None]:
            absolute = float(value - base)
            percent = None if base == 0.0 else 100.0 * absolute / abs(base)
            return {"absolute": absolute, "percent": percent}

        out: dict[str, Any] = {}
        for name in type(self).model_fields:
            mine, theirs = getattr(self, name), getattr(baseline, name)
            if isinstance(mine, Bilateral):
                out[name] = {side: diff(getattr(mine, side), getattr(theirs, side)) for side in ("right", "left")}
            else:
                out[name] = diff(mine, theirs)
        return out

    def flat(self) -> dict[str, float]:
        """Every value by a dotted name (``"foot_clearance_m.right"``, ``"stride_length_m"``), in its unit."""
        out: dict[str, float] = {}
        for name in type(self).model_fields:
            value = getattr(self, name)
            if isinstance(value, Bilateral):
                out.update({f"{name}.{side}": float(getattr(value, side)) for side in ("right", "left")})
            else:
                out[name] = float(value)
        return out


# ----------------------------------------------------------------------------- input checks

def _check_time(time: Any) -> np.ndarray:
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("time contains non-finite values")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("time must be strictly increasing")
    return t


def _check_q(model: Any, q: Any, n: int | None = None) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    nq = len(model.coordinates)
    if q.ndim != 2 or q.shape[1] != nq or q.shape[0] < 2:
        raise ValueError(f"q must have shape (N >= 2, {nq}) in model.coordinates order, got {q.shape}")
    if n is not None and q.shape[0] != n:
        raise ValueError(f"q has {q.shape[0]} rows but time has {n} samples")
    if not np.all(np.isfinite(q)):
        raise ValueError("q contains non-finite values")
    return q


def _check_stance(stance: Mapping[str, Any], n: int, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not isinstance(stance, Mapping):
        raise ValueError(f"stance must be a mapping of contact name -> boolean array, got {type(stance).__name__}")
    unknown = sorted(set(stance) - set(CONTACTS))
    if unknown:
        raise ValueError(f"unknown contact name(s) {unknown} in stance; expected names from {CONTACTS}")
    missing = [name for name in required if name not in stance]
    if missing:
        raise ValueError(f"stance has no schedule for {missing}")
    out = {}
    for name, flags in stance.items():
        arr = np.asarray(flags)
        if arr.shape != (n,):
            raise ValueError(f"stance[{name!r}] must have shape ({n},) like time, got {arr.shape}")
        if arr.dtype != bool:
            if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
                raise ValueError(f"stance[{name!r}] must be boolean (True in stance)")
            arr = arr.astype(bool)
        out[name] = arr
    return out


# ----------------------------------------------------------------------------- swing detection

def swing_interval(time: Any, in_stance: Any, name: str = "contact") -> tuple[np.ndarray, np.ndarray]:
    """Samples of the single swing of one contact and their times, unrolled over the cycle end.

    Returns ``(indices, times)``: the sample indices of the swing in order and their times, where
    samples taken from the beginning of the cycle after a wrap get ``+ T`` (cycle duration) and
    sample 0 is skipped there (it is the same instant as sample N-1). Raises ValueError if the
    contact never swings, never stands, swings more than once or swings for a single sample.
    """
    t = _check_time(time)
    flags = np.asarray(in_stance, dtype=bool)
    if flags.shape != t.shape:
        raise ValueError(f"stance of {name} must have shape {t.shape} like time, got {flags.shape}")
    swing = ~flags
    if not swing.any():
        raise ValueError(f"no swing found for {name}: it is in stance at every sample")
    if swing.all():
        raise ValueError(f"{name} is never in stance: its swing has no start or end")
    n = t.size
    edges = np.diff(swing.astype(np.int8))
    starts = list(np.flatnonzero(edges == 1) + 1)
    ends = list(np.flatnonzero(edges == -1))
    if swing[0]:
        starts.insert(0, 0)
    if swing[-1]:
        ends.append(n - 1)
    runs = [np.arange(a, b + 1) for a, b in zip(starts, ends)]
    times = [t[r] for r in runs]
    if len(runs) > 1 and swing[0] and swing[-1]:  # one swing across the cycle end
        period = t[-1] - t[0]
        head, head_t = runs.pop(0), times.pop(0)
        runs[-1] = np.concatenate([runs[-1], head[1:]])
        times[-1] = np.concatenate([times[-1], head_t[1:] + period])
    if len(runs) != 1:
        bounds = ", ".join(f"[{t[r[0]]:.3g}, {t[r[-1]]:.3g}] s" for r in runs)
        raise ValueError(f"{name} swings {len(runs)} times in the cycle ({bounds}); one swing per cycle expected")
    if runs[0].size < 2:
        raise ValueError(f"swing of {name} lasts a single sample (t = {t[runs[0][0]]:.3g} s): too short to measure")
    return runs[0], times[0]


def _mid_swing_minimum(times: np.ndarray, values: np.ndarray) -> float:
    """Minimum of a sampled signal (linear between samples) over the swing without its edges."""
    duration = times[-1] - times[0]
    lo = times[0] + SWING_EDGE_FRACTION * duration
    hi = times[-1] - SWING_EDGE_FRACTION * duration
    inside = values[(times > lo) & (times < hi)]
    edges = np.interp([lo, hi], times, values)
    return float(min(inside.min(initial=np.inf), edges.min()))


# ----------------------------------------------------------------------------- measures

def _positions(model: Any, names: list[str], q: np.ndarray) -> np.ndarray:
    if hasattr(model, "points_positions"):
        return np.asarray(model.points_positions(names, q), dtype=float)
    return np.array([[model.point_position(name, row) for name in names] for row in q])


def foot_clearance_m(model: Any, time: Any, q: Any, stance: Mapping[str, Any]) -> dict[str, float]:
    """Lowest toe height above the ground in the middle 60 % of each foot's swing, m."""
    t = _check_time(time)
    q = _check_q(model, q, t.size)
    flags = _check_stance(stance, t.size, ("foot_r", "foot_l"))
    heights = _positions(model, [model.toe_name(s) for _, s in _SIDES], q)[:, :, 1]
    out = {}
    for column, (label, side) in enumerate(_SIDES):
        idx, swing_t = swing_interval(t, flags[f"foot_{side}"], f"foot_{side}")
        out[label] = _mid_swing_minimum(swing_t, heights[idx, column])
    return out


def stride_length_m(model: Any, q: Any) -> float:
    """Forward displacement first -> last sample, mean over both feet and both crutch tips, m."""
    q = _check_q(model, q)
    names = [model.foot_mid_name(s) for _, s in _SIDES] + [model.crutch_tip_name(s) for _, s in _SIDES]
    ends = _positions(model, names, q[[0, -1]])
    return float(np.mean(ends[1, :, 0] - ends[0, :, 0]))


def cadence_steps_per_min(time: Any) -> float:
    """Steps per minute: two steps in the cycle from ``time[0]`` to ``time[-1]``."""
    t = _check_time(time)
    return 120.0 / float(t[-1] - t[0])


def hip_flexion_rom_deg(model: Any, q: Any) -> dict[str, float]:
    """Range (max - min) of right and left hip flexion over the cycle, degrees."""
    q = _check_q(model, q)
    out = {}
    for label, side in _SIDES:
        angle = q[:, list(model.coordinates).index(f"hip_flexion_{side}")]
        out[label] = float(np.degrees(angle.max() - angle.min()))
    return out


def compute_measures(model: Any, time: Any, q: Any, stance: Mapping[str, Any]) -> ClinicalMeasures:
    """All clinical measures of one gait cycle."""
    t = _check_time(time)
    q = _check_q(model, q, t.size)
    return ClinicalMeasures(
        foot_clearance_m=Bilateral(**foot_clearance_m(model, t, q, stance)),
        stride_length_m=stride_length_m(model, q),
        cadence_steps_per_min=cadence_steps_per_min(t),
        hip_flexion_rom_deg=Bilateral(**hip_flexion_rom_deg(model, q)),
    )


def measures_between_nodes(model: Any, time: Any, q: Any, qd: Any, stance: Mapping[str, Any],
                           per_interval: int = SAMPLES_PER_INTERVAL) -> ClinicalMeasures:
    """Clinical measures of a collocated cycle's whole curve, not only of its nodes.

    ``stance`` holds for the interval that starts at each node. Between nodes q is the Hermite cubic
    through q and ``qd``; sampling it ``per_interval`` times per interval keeps a toe minimum or a hip
    peak that falls between nodes, and ends each swing within an eighth of an interval of its
    touchdown (not one interval early): the measures do not depend on where the nodes fall.
    """
    t = _check_time(time)
    t_fine = subdivide(t, per_interval)
    q_fine = hermite(t, _check_q(model, q, t.size), _check_q(model, qd, t.size), t_fine)
    return compute_measures(model, t_fine, q_fine,
                            {c: repeat_per_interval(np.asarray(f), per_interval) for c, f in stance.items()})
