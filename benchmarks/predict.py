"""Prediction speed: locked knee from the stored reference, then k_a = 30 deg warm-started.

Prints iterations, wall time and time per iteration (default SCI subject, default mesh).
Run: python benchmarks/predict.py [--mesh default|coarse|fine|dense_support|dense_support_fine] [--symmetric]
     [--tol 1e-8] [--chain]
(``--symmetric``: the half-cycle problem, the other half its mirror image; ``--tol``: IPOPT's tolerance
and constraint-violation tolerance, acceptable levels ten times looser; default the library's 1e-4;
``--chain``: also k_a = 20 deg from the locked knee and k_a = 30 deg from that, the route a sweep takes,
each setting warm-started from its neighbour.)
"""

from __future__ import annotations

import argparse
import time

from kafo_tuner import KneeTrajectory, Subject, predict
from kafo_tuner.solve import tolerance_options


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="default")
    ap.add_argument("--symmetric", action="store_true", help="solve half the cycle (predict(symmetric=True))")
    ap.add_argument("--tol", type=float, default=None, help="IPOPT tol and constr_viol_tol (default 1e-4)")
    ap.add_argument("--chain", action="store_true",
                    help="also k_a = 20 from the locked knee and k_a = 30 from k_a = 20 (a sweep's route)")
    args = ap.parse_args()
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    opts = None if args.tol is None else tolerance_options(args.tol)
    rows = []
    t0 = time.perf_counter()
    locked = predict(subject, mesh=args.mesh, symmetric=args.symmetric, ipopt_options=opts)
    rows.append(("locked knee", locked, time.perf_counter() - t0))
    t0 = time.perf_counter()
    flexed = predict(subject, knee=KneeTrajectory(k_a=30), mesh=args.mesh, warm_start=locked,
                     symmetric=args.symmetric, ipopt_options=opts)
    rows.append(("k_a = 30 deg (warm)", flexed, time.perf_counter() - t0))
    if args.chain:  # the sweep's route: each setting from the one before it
        previous = locked
        for k_a in (20, 30):
            t0 = time.perf_counter()
            previous = predict(subject, knee=KneeTrajectory(k_a=k_a), mesh=args.mesh, warm_start=previous,
                               symmetric=args.symmetric, ipopt_options=opts)
            source = "locked" if k_a == 20 else "k_a 20"
            rows.append((f"k_a = {k_a} (from {source})", previous, time.perf_counter() - t0))
    print(f"mesh {args.mesh}: {locked.q.shape[0] - 1} intervals" + (", half of them solved (symmetric)"
                                                                    if args.symmetric else "")
          + f", IPOPT tol {args.tol or 1e-4:g}")
    print(f"{'case':<25}{'usable':>7}{'iter':>6}{'wall s':>9}{'solve s':>9}{'s/iter':>8}  status")
    for name, p, wall in rows:
        print(f"{name:<25}{str(p.usable):>7}{p.iterations:>6}{wall:>9.1f}{p.solve_time_s:>9.1f}"
              f"{p.solve_time_s / max(p.iterations, 1):>8.3f}  {p.status}")
    for name, p, _ in rows:  # which optimum: the objective and the measures
        m = p.measures
        if m is not None:
            print(f"{name:<25}objective {p.extra['objective']:.6f}  clearance R/L "
                  f"{100 * m.foot_clearance_m.right:.3f}/{100 * m.foot_clearance_m.left:.3f} cm  stride "
                  f"{m.stride_length_m:.4f} m  cadence {m.cadence_steps_per_min:.3f}/min  hip ROM R/L "
                  f"{m.hip_flexion_rom_deg.right:.2f}/{m.hip_flexion_rom_deg.left:.2f} deg")


if __name__ == "__main__":
    main()
