"""Two sweeps of the same grid side by side: each setting's measures, score and the change between them.

Made for mesh studies: run the same sweep on two meshes, then compare, e.g.

    kafo-tuner sweep --mass 72 --height 1.72 --sex male --out runs/default
    kafo-tuner sweep --mass 72 --height 1.72 --sex male --mesh fine --out runs/fine
    python benchmarks/compare_sweeps.py runs/default/sweep.json runs/fine/sweep.json

Prints, per setting (locked knee first), both sweeps' iterations, solve time, the six measures and the
sweep score, then the percentage change of every measure from the first sweep to the second, and
whether both sweeps rank the settings alike.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

MEASURES = (("clearance R", "foot_clearance_m", "right", 100.0), ("clearance L", "foot_clearance_m", "left", 100.0),
            ("stride", "stride_length_m", None, 1.0), ("cadence", "cadence_steps_per_min", None, 1.0),
            ("hip ROM R", "hip_flexion_rom_deg", "right", 1.0), ("hip ROM L", "hip_flexion_rom_deg", "left", 1.0))


def _values(setting: dict) -> dict[str, float] | None:
    """The six measures of one setting (clearance in cm), or None when it has none."""
    m = setting.get("measures")
    if not m:
        return None
    return {name: (m[key][side] if side else m[key]) * unit for name, key, side, unit in MEASURES}


def _settings(sweep: dict) -> list[dict]:
    return [sweep["baseline"], *sweep["settings"]]


def _scores(sweep: dict) -> dict[str, float]:
    """Sweep score per setting label (percent), as the recommendation computed it."""
    return dict(sweep["recommendation"].get("scores") or {})


def _rank(sweep: dict) -> list[str]:
    scores = _scores(sweep)
    return sorted(scores, key=lambda label: -scores[label])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first", type=Path, help="sweep.json of the first sweep (e.g. the default mesh)")
    ap.add_argument("second", type=Path, help="sweep.json of the second sweep (e.g. the fine mesh)")
    args = ap.parse_args()
    a, b = (json.loads(p.read_text()) for p in (args.first, args.second))
    print(f"first: mesh {a['mesh']}, {a['wall_time_s']:.0f} s wall; second: mesh {b['mesh']}, {b['wall_time_s']:.0f} s wall")
    head = f"{'setting':<12}{'sweep':<8}{'iter':>5}{'solve s':>8}" + "".join(f"{n:>12}" for n, *_ in MEASURES) + f"{'score %':>9}"
    print(head)
    by_label = {s["label"]: s for s in _settings(b)}
    score_of = {"first": _scores(a), "second": _scores(b)}
    changes = []
    for sa in _settings(a):
        sb = by_label.get(sa["label"])
        for tag, s in (("first", sa), ("second", sb)):
            if s is None:
                continue
            vals = _values(s) or {}
            score = score_of[tag].get(s["label"])
            print(f"{s['label']:<12}{tag:<8}{s.get('iterations') or 0:>5}{s.get('solve_time_s') or 0:>8.0f}"
                  + "".join(f"{vals.get(n, float('nan')):>12.3f}" for n, *_ in MEASURES)
                  + (f"{score:>9.2f}" if score is not None else f"{'':>9}"))
        va, vb = _values(sa), _values(sb) if sb else None
        if va and vb:
            pct = {n: 100.0 * (vb[n] - va[n]) / abs(va[n]) for n in va}
            changes.append((sa["label"], pct))
            print(f"{'':<12}{'change':<8}{'':>13}" + "".join(f"{pct[n]:>+11.1f}%" for n, *_ in MEASURES))
    if changes:
        worst = max((abs(v), lbl, n) for lbl, pct in changes for n, v in pct.items())
        print(f"largest change: {worst[0]:.1f} % ({worst[2]}, {worst[1]})")
    ra, rb = _rank(a), _rank(b)
    print(f"ranking by score: first {ra}; second {rb}; {'same order' if ra == rb else 'DIFFERENT order'}")


if __name__ == "__main__":
    main()
