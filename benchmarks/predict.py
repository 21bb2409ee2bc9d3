"""Prediction speed: locked knee from the stored reference, then k_a = 30 deg warm-started.

Prints iterations, wall time and time per iteration (default SCI subject, default mesh).
Run: python benchmarks/predict.py [--mesh default|coarse|fine|dense_support] [--symmetric]
(``--symmetric``: the half-cycle problem, the other half its mirror image.)
"""

from __future__ import annotations

import argparse
import time

from kafo_tuner import KneeTrajectory, Subject, predict


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="default")
    ap.add_argument("--symmetric", action="store_true", help="solve half the cycle (predict(symmetric=True))")
    args = ap.parse_args()
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    rows = []
    t0 = time.perf_counter()
    locked = predict(subject, mesh=args.mesh, symmetric=args.symmetric)
    rows.append(("locked knee", locked, time.perf_counter() - t0))
    t0 = time.perf_counter()
    flexed = predict(subject, knee=KneeTrajectory(k_a=30), mesh=args.mesh, warm_start=locked,
                     symmetric=args.symmetric)
    rows.append(("k_a = 30 deg (warm)", flexed, time.perf_counter() - t0))
    print(f"mesh {args.mesh}: {locked.q.shape[0] - 1} intervals" + (", half of them solved (symmetric)"
                                                                    if args.symmetric else ""))
    print(f"{'case':<22}{'usable':>7}{'iter':>6}{'wall s':>9}{'solve s':>9}{'s/iter':>8}  status")
    for name, p, wall in rows:
        print(f"{name:<22}{str(p.usable):>7}{p.iterations:>6}{wall:>9.1f}{p.solve_time_s:>9.1f}"
              f"{p.solve_time_s / max(p.iterations, 1):>8.3f}  {p.status}")


if __name__ == "__main__":
    main()
