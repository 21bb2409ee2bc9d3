"""Warm starts predicted along the sweep's path, against the neighbour's solution as is.

The sweep starts each knee setting from the neighbour already solved. The solution moves with k_a, so a first-order
prediction of the next setting's solution (primal variables and multipliers) may start IPOPT nearer its optimum:
here the secant through the two previous settings, z(k_a) ~ z_2 + (z_2 - z_1) (k_a - k_a2) / (k_a2 - k_a1), the
finite-difference form of the parametric-sensitivity step (it needs no KKT solve of its own). For each setting
after the second, both starts are solved and compared: iterations, wall time, objective and measures reached.

    python benchmarks/secant_start.py                    # the preview preset, k_a 20-50 deg
    python benchmarks/secant_start.py --preset clinician --ka 20 30 40 50

Run it alone on the machine: the figures are wall times.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from kafo_tuner import KneeTrajectory, SolveSettings, Subject, predict
from kafo_tuner.gait.observed import STUDY_SCI_GAIT
from kafo_tuner.study.prediction import Prediction

FIELDS = ("q", "qd", "qdd", "tau", "durations")


def secant(p1: Prediction, p2: Prediction, a1: float, a2: float, a3: float) -> Prediction:
    """``p2`` moved along the line through ``p1`` and ``p2`` to k_a = ``a3`` (nodes, loads, timing, multipliers)."""
    s = (a3 - a2) / (a2 - a1)
    line = lambda x1, x2: np.asarray(x2, float) + s * (np.asarray(x2, float) - np.asarray(x1, float))  # noqa: E731
    extra = dict(p2.extra)
    for name in ("jerk", "taud"):
        if name in p1.extra and name in p2.extra:
            extra[name] = line(p1.extra[name], p2.extra[name])
    m1, m2 = p1.extra.get("multipliers") or {}, p2.extra.get("multipliers") or {}
    if all(len(m1.get(k, [])) == len(m2.get(k, [])) > 0 for k in ("lam_g", "lam_x")):
        extra["multipliers"] = {k: line(m1[k], m2[k]).tolist() for k in ("lam_g", "lam_x")}
    return dataclasses.replace(
        p2, **{f: line(getattr(p1, f), getattr(p2, f)) for f in FIELDS},
        grf={c: line(p1.grf[c], p2.grf[c]) for c in p2.grf},
        grf_moments={c: line(p1.grf_moments[c], p2.grf_moments[c]) for c in p2.grf_moments},
        stride_m=float(line(p1.stride_m, p2.stride_m)), extra=extra)


def _row(label: str, start: str, p: Prediction, wall: float) -> str:
    m = p.measures.flat() if p.measures else {}
    clear = min(m.get("foot_clearance_m.right", np.nan), m.get("foot_clearance_m.left", np.nan)) * 100
    return (f"| {label} | {start} | {p.status} | {p.iterations} | {wall:.1f} | {float(p.extra.get('objective', np.nan)):.6f} | "
            f"{m.get('stride_length_m', np.nan):.3f} | {m.get('cadence_steps_per_min', np.nan):.1f} | {clear:.2f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="preview", choices=("preview", "clinician", "study"))
    ap.add_argument("--ka", type=float, nargs="+", default=[20, 30, 40, 50])
    a = ap.parse_args(argv)
    if len(a.ka) < 3:
        ap.error("--ka needs at least three settings: the secant needs two solved ones")
    subject = Subject(mass_kg=72.0, height_m=1.72, sex="male")
    settings = SolveSettings(preset=a.preset)
    run = lambda knee, warm: predict(subject, knee=knee, settings=settings, warm_start=warm,  # noqa: E731
                                     observed=STUDY_SCI_GAIT)
    locked = run(None, None)
    print(f"# secant starts, SCI subject, preset {a.preset} ({time.strftime('%Y-%m-%d')}); locked knee: "
          f"{locked.status}, {locked.iterations} it\n")
    print("| setting | start | status | iterations | wall s | objective | stride m | cadence /min | clearance cm |")
    print("|---|---|---|---|---|---|---|---|---|")
    solved: list[tuple[float, Prediction]] = []
    totals = {"neighbour": [0, 0.0], "secant": [0, 0.0]}
    for ka in a.ka:
        knee = KneeTrajectory(ka)
        starts = {"neighbour": solved[-1][1] if solved else locked}
        if len(solved) >= 2:
            (a1, p1), (a2, p2) = solved[-2], solved[-1]
            starts["secant"] = secant(p1, p2, a1, a2, ka)
        outcomes = {}
        for name, warm in starts.items():
            t0 = time.perf_counter()
            outcomes[name] = (run(knee, warm), time.perf_counter() - t0)
            print(_row(f"k_a {ka:g}", name, *outcomes[name]), flush=True)
            if len(starts) == 2:
                totals[name][0] += outcomes[name][0].iterations
                totals[name][1] += outcomes[name][1]
        if not outcomes["neighbour"][0].converged:
            print(f"k_a {ka:g} from its neighbour did not converge: the path stops here", file=sys.stderr)
            return 1
        solved.append((ka, outcomes["neighbour"][0]))   # the path the sweep takes, so both starts see the same past
    for name, (it, wall) in totals.items():
        print(f"\n{name}: {it} iterations, {wall:.1f} s over the settings with both starts", end="")
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
