"""Which bounds of a solved problem are active, and which clinical measures they decide.

A measure that sits on a bound of the formulation (stride on its tolerance, cadence on the cycle-duration
bound, a hip at its joint range, a swinging foot on the minimum swing height) is the bound's answer, not the
model's: it is reported as ``bound_limited`` so that no decision rests on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..gait.measures import SWING_EDGE_FRACTION
from .mesh import swing_runs
from .problem import FOREFOOT_GROUPS, CrutchOCP

# inequality rows (``RowBlock.label`` prefixes) whose activity says something about the gait; the tolerance
# bands of the dynamics, contact and slip constraints are active by design and are left out
_ROW_LABELS = ("speed", "cycle duration", "swing height", "mid swing height", "stance height", "mid stance height",
               "feet apart", "right crutch out", "left crutch out")
# box-bounded variable blocks reported per coordinate
_VARIABLE_BLOCKS = ("q", "tau", "qd", "qdd", "jerk", "taud")
# with a FOREFOOT_GROUPS unit (models/contact/foot_layout.json) on the minimum swing height in mid-swing, the foot
# is as low as the formulation lets it go
REL_TOL = 1e-4  # active: within this fraction of the bound's range (or 1e-7 absolute) of the bound


def _near(value: float, bound: float, span: float) -> bool:
    return bool(np.isfinite(bound) and abs(value - bound) <= max(REL_TOL * span, 1e-7))


def _sides(value: float, lo: float, hi: float) -> list[str]:
    """'lower' and/or 'upper' when ``value`` is on that bound of a non-degenerate interval [lo, hi]."""
    if not lo < hi:
        return []
    finite = [abs(b) for b in (lo, hi) if np.isfinite(b)]
    span = (hi - lo) if np.isfinite(hi - lo) else max(finite + [1.0])  # one-sided: the bound's own size
    return [side for side, b in (("lower", lo), ("upper", hi)) if _near(value, b, span)]


def active_bounds(ocp: CrutchOCP, x: np.ndarray, g: np.ndarray) -> list[dict[str, Any]]:
    """Every active bound at a solution (scaled ``x``, constraint values ``g``), grouped by name and side.

    Each entry: ``name`` (a segment duration, ``stride``, a coordinate's range or torque, a constraint row's
    label), ``side``, ``value`` and ``limit`` (physical units: s, m, rad, N m) and ``count`` (how many nodes)."""
    found: dict[tuple[str, str], dict[str, Any]] = {}

    def note(name: str, side: str, value: float, limit: float) -> None:
        entry = found.setdefault((name, side), {"name": name, "side": side, "value": float(value),
                                                "limit": float(limit), "count": 0})
        entry["count"] += 1

    x, g = np.asarray(x, float), np.asarray(g, float)
    names = {"q": [ocp.model.coordinates[i] for i in ocp.free], "tau": list(ocp.model.coordinates[6:])}
    names.update(qd=names["q"], qdd=names["q"], jerk=names["q"], taud=names["tau"])
    k, ncol = 0, ocp.N + 1
    for block, n in ocp.layout:  # node blocks only: midpoints share the nodes' bounds
        if block in _VARIABLE_BLOCKS:
            scale = ocp.var_scale[block]
            for col in range(ncol):
                for row in range(n):
                    i = k + col * n + row
                    for side in _sides(x[i], ocp.lbx[i], ocp.ubx[i]):
                        limit = ocp.lbx[i] if side == "lower" else ocp.ubx[i]
                        note(f"{block} {names[block][row]}", side, x[i] * scale[row], limit * scale[row])
        k += n * ncol
    nseg = len(ocp.mesh.segments)
    tail = len(x) - nseg - 1
    for j, seg in enumerate(ocp.mesh.segments):
        i = tail + j
        for side in _sides(x[i], ocp.lbx[i], ocp.ubx[i]):
            note(f"duration {seg.name}", side, x[i], ocp.lbx[i] if side == "lower" else ocp.ubx[i])
    i = len(x) - 1
    for side in _sides(x[i], ocp.lbx[i], ocp.ubx[i]):
        note("stride", side, x[i], ocp.lbx[i] if side == "lower" else ocp.ubx[i])
    times = ocp.mesh.node_times(x[tail:tail + nseg])
    for blk in ocp.row_blocks:
        if not blk.label.startswith(_ROW_LABELS):
            continue
        foot = "swing height foot" in blk.label
        middle = _mid_swing_columns(ocp, blk, times) if foot else set()
        for r in range(blk.start, blk.stop):
            for side in _sides(g[r], ocp.lbg[r], ocp.ubg[r]):
                col, row = divmod(r - blk.start, blk.rows)
                name = blk.label + (f" (mid-swing {_foot_row_part(ocp, blk, row)})" if col in middle else "")
                note(name, side, g[r], ocp.lbg[r] if side == "lower" else ocp.ubg[r])
    return sorted(found.values(), key=lambda e: (e["name"], e["side"]))


def _foot_row_part(ocp: CrutchOCP, blk, row: int) -> str:
    """What a foot's swing-height row holds: its sole units (``forefoot`` for the shoe's front, ``sole`` for the
    rest), then the toe (the point clearance is measured at), then the heel."""
    units = ocp.model.foot_unit_names(blk.label.split()[-1][-1])
    if row < len(units):
        return "forefoot" if ocp.model.foot_unit_group(units[row]) in FOREFOOT_GROUPS else "sole"
    return "toe" if row == len(units) else "heel"


def _mid_swing_columns(ocp: CrutchOCP, blk, times: np.ndarray) -> set[int]:
    """Columns of a swing-height block that lie in the middle of their swing, where clearance is measured
    (``measures.SWING_EDGE_FRACTION`` left out at each end): at the swing's edges the foot is on the ground."""
    contact = blk.label.split()[-1]
    on = ocp.spec.mesh.node_stance(contact)[:ocp.N + 1]
    t_col = [times[k] if blk.index == "node" else 0.5 * (times[k] + times[k + 1]) for k in blk.at]
    out = set()
    for k, j in swing_runs(on, ocp.N):
        t_a, t_b = times[k], times[j]
        lo, hi = t_a + SWING_EDGE_FRACTION * (t_b - t_a), t_b - SWING_EDGE_FRACTION * (t_b - t_a)
        out |= {c for c, t in enumerate(t_col) if lo <= t <= hi}
    return out


def bound_limited(active: list[dict[str, Any]]) -> list[str]:
    """The measures (``ClinicalMeasures.flat`` names) that an active bound decides.

    Stride: its own bounds or the speed bound. Cadence: the cycle-duration or speed bound (a phase on its
    duration bound fixes a relative duration, not the cycle's). Hip flexion ROM: that hip's flexion range. Foot
    clearance: that foot's toe, or a contact unit at the front of its shoe, on the minimum swing height in
    mid-swing (the foot would go lower if the bound let it; a heel or midfoot unit there leaves the toe free).
    Torque bounds (motor, hip capacity) are the patient's and the device's limits, reported in ``active`` but not
    counted here: they are part of what the model predicts."""
    out: set[str] = set()
    for e in active:
        name = e["name"]
        if name in ("stride", "speed"):
            out.add("stride_length_m")
        if name in ("cycle duration", "speed"):
            out.add("cadence_steps_per_min")
        for side, s in (("right", "r"), ("left", "l")):
            if name == f"q hip_flexion_{s}":
                out.add(f"hip_flexion_rom_deg.{side}")
            if name.endswith((f"swing height foot_{s} (mid-swing toe)", f"swing height foot_{s} (mid-swing forefoot)")):
                out.add(f"foot_clearance_m.{side}")
    return sorted(out)
