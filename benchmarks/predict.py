"""Prediction speed: locked knee from the stored reference, then k_a = 30 deg warm-started.

Prints iterations, wall time and time per iteration (default SCI subject, default mesh), and with
``--factorizations`` how many times MUMPS factorised the KKT system.
Run: python benchmarks/predict.py [--mesh default|coarse|fine|dense_support|dense_support_fine|dense_swing_fine] [--symmetric]
     [--tol 1e-8] [--chain] [--factorizations] [--ipopt NAME=VALUE ...]
(``--symmetric``: the half-cycle problem, the other half its mirror image; ``--tol``: IPOPT's tolerance
and constraint-violation tolerance, acceptable levels ten times looser; default the library's 1e-4;
``--chain``: also k_a = 20 deg from the locked knee and k_a = 30 deg from that, the route a sweep takes,
each setting warm-started from its neighbour; ``--factorizations``: also count MUMPS' numerical factorisations
per prediction, from MUMPS' own report (``mumps_print_level`` 2, read off the process' standard output), since
an iteration whose Hessian needs regularising factorises the KKT system two or more times; ``--ipopt``: an extra
IPOPT option for every solve, e.g. ``--ipopt obj_scaling_factor=10``, repeatable, so a lever is judged on the
whole route; ``--cost study`` drops the default's tracking terms, ``--cost-mode`` normalises the cost integral
otherwise (Formulation).)
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from contextlib import contextmanager
from typing import Iterator

# MUMPS reports through Fortran unit 6; unbuffered, every line is in the capture file before it is read
os.environ.setdefault("GFORTRAN_UNBUFFERED_PRECONNECTED", "y")

from kafo_tuner import KneeTrajectory, SolveSettings, Subject, predict
from kafo_tuner.ocp.formulation import Formulation
from kafo_tuner.ocp.problem import DEFAULT_COST, STUDY_COST
from kafo_tuner.ocp.settings import DEFAULT_TOLERANCE


@contextmanager
def factorizations_counted(counts: list[int]) -> Iterator[None]:
    """Send the process' standard output (where MUMPS reports) to a file; append the factorisations it reports."""
    with tempfile.TemporaryFile(mode="w+") as sink:
        saved = os.dup(1)
        os.dup2(sink.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            sink.seek(0)
            counts.append(sum("Elapsed time for factorization " in line for line in sink))


@contextmanager
def nothing_counted(counts: list[int]) -> Iterator[None]:
    """Count nothing (without ``--factorizations``): standard output stays where it is."""
    yield


def ipopt_option(text: str) -> tuple[str, int | float | str]:
    """``NAME=VALUE`` as an IPOPT option for CasADi (``ipopt.NAME``); the value an int, a float or a string."""
    name, sep, raw = text.partition("=")
    if not sep or not name.strip() or not raw.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    for kind in (int, float):
        try:
            return f"ipopt.{name.strip()}", kind(raw)
        except ValueError:
            pass
    return f"ipopt.{name.strip()}", raw.strip()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="default")
    ap.add_argument("--symmetric", action="store_true", help="solve half the cycle (SolveSettings(symmetric=True))")
    ap.add_argument("--tol", type=float, default=None, help="IPOPT tol and constr_viol_tol (default 1e-4)")
    ap.add_argument("--chain", action="store_true",
                    help="also k_a = 20 from the locked knee and k_a = 30 from k_a = 20 (a sweep's route)")
    ap.add_argument("--factorizations", action="store_true",
                    help="count MUMPS' factorisations per prediction (its report is read off standard output)")
    ap.add_argument("--ipopt", type=ipopt_option, action="append", default=[], metavar="NAME=VALUE",
                    help="an extra IPOPT option for every solve (repeatable)")
    ap.add_argument("--cost", choices=("default", "study"), default="default",
                    help="default: the study's chosen function plus its tracking terms at 0.1; study: without them")
    ap.add_argument("--cost-mode", choices=("integral", "per_distance", "mean"), default="integral")
    args = ap.parse_args()
    form = Formulation(cost=dict(DEFAULT_COST if args.cost == "default" else STUDY_COST), cost_mode=args.cost_mode)
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    counted = factorizations_counted if args.factorizations else nothing_counted
    counts: list[int] = []
    opts = dict(args.ipopt)
    if args.factorizations:
        opts["ipopt.mumps_print_level"] = 2  # a report per MUMPS call; the solves' numbers are unchanged
    try:  # --tol: optimality and constraint violation, acceptable levels ten times looser (SolveSettings.ipopt)
        settings = SolveSettings(mesh=args.mesh, symmetric=args.symmetric, ipopt_options=opts,
                                 tolerance=DEFAULT_TOLERANCE if args.tol is None else args.tol)
    except ValueError as err:
        ap.error(str(err))
    rows = []
    t0 = time.perf_counter()
    with counted(counts):
        locked = predict(subject, settings=settings, formulation=form)
    rows.append(("locked knee", locked, time.perf_counter() - t0))
    t0 = time.perf_counter()
    with counted(counts):
        flexed = predict(subject, knee=KneeTrajectory(k_a=30), settings=settings, warm_start=locked,
                         formulation=form)
    rows.append(("k_a = 30 deg (warm)", flexed, time.perf_counter() - t0))
    if args.chain:  # the sweep's route: each setting from the one before it
        previous = locked
        for k_a in (20, 30):
            t0 = time.perf_counter()
            with counted(counts):
                previous = predict(subject, knee=KneeTrajectory(k_a=k_a), settings=settings, warm_start=previous,
                                   formulation=form)
            source = "locked" if k_a == 20 else "k_a 20"
            rows.append((f"k_a = {k_a} (from {source})", previous, time.perf_counter() - t0))
    print(f"mesh {args.mesh}: {locked.q.shape[0] - 1} intervals" + (", half of them solved (symmetric)"
                                                                    if args.symmetric else "")
          + f", IPOPT tol {settings.tolerance:g}, cost {args.cost} ({args.cost_mode})"
          + "".join(f", {name} {value}" for name, value in args.ipopt))
    print(f"{'case':<25}{'usable':>7}{'iter':>6}{'wall s':>9}{'solve s':>9}{'s/iter':>8}"
          + (f"{'factor.':>9}{'per it':>8}" if counts else "") + "  status")
    for i, (name, p, wall) in enumerate(rows):
        factors = f"{counts[i]:>9}{counts[i] / max(p.iterations, 1):>8.2f}" if counts else ""
        print(f"{name:<25}{str(p.usable):>7}{p.iterations:>6}{wall:>9.1f}{p.solve_time_s:>9.1f}"
              f"{p.solve_time_s / max(p.iterations, 1):>8.3f}{factors}  {p.status}")
    for name, p, _ in rows:  # which optimum: the objective and the measures
        m = p.measures
        if m is not None:
            print(f"{name:<25}objective {p.extra['objective']:.6f}  clearance R/L "
                  f"{100 * m.foot_clearance_m.right:.3f}/{100 * m.foot_clearance_m.left:.3f} cm  stride "
                  f"{m.stride_length_m:.4f} m  cadence {m.cadence_steps_per_min:.3f}/min  hip ROM R/L "
                  f"{m.hip_flexion_rom_deg.right:.2f}/{m.hip_flexion_rom_deg.left:.2f} deg")


if __name__ == "__main__":
    main()
