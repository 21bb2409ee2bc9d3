"""Would a structure-exploiting solver (FATROP, shipped with CasADi) beat IPOPT + MUMPS per iteration here?

FATROP needs the problem stage-wise: each stage's state given explicitly by the previous stage's state
and control, every other constraint local to one stage. The crutch OCP is not in that form (trapezoidal
defects, periodicity, free phase durations, sliding and symmetry constraints span stages), so before
rewriting the transcription this script measures the two solvers on one synthetic OCP of the crutch
problem's stage sizes, solved by both:

- state q, q', q'', tau (4 x 31) and control jerk, tau' and ground reactions (2 x 31 + 18), integrated
  exactly over each interval with the jerk and the torque rate held (as ``collocation="constant_rates"``);
- per stage an inverse-dynamics-like residual (31 rows, a dense configuration-dependent mass matrix
  times q'' plus velocity terms, minus tau, minus a dense contact Jacobian times the ground reactions)
  and 18 smooth contact-force equations of six coordinates each, and box bounds on every variable;
- optionally periodicity, which FATROP can only take as a copy of the first state carried through every
  stage (``--periodic``), doubling the state.

Prints each solver's iterations, objective (the two must agree), its own time and time per iteration.
Exact Hessians, MUMPS with METIS and one BLAS thread, as in ``kafo_tuner.ocp.solve``. Run alone:
``python benchmarks/structured_kkt.py --periodic``.

FATROP's dense kernels come from BLASFEO, which CasADi's wheel ships built for no particular CPU (no AVX).
To measure it with BLASFEO built for this CPU: build BLASFEO 0.1.4.2 (the wheel's version) with
``cmake -DTARGET=X64_INTEL_HASWELL -DBUILD_SHARED_LIBS=ON``, copy the installed ``casadi`` package to a
scratch directory, replace its ``libblasfeo.so.0`` by the new ``libblasfeo.so`` and run with ``PYTHONPATH``
set to that directory (``LD_PRELOAD`` is not enough: FATROP stays bound to the bundled library).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from kafo_tuner.ocp.solve import single_threaded_blas

N_Q, N_GRF = 31, 18
N_X, N_U = 4 * N_Q, 2 * N_Q + N_GRF


def _problem_data(seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """A dense positive-definite 'mass matrix', a dense 'contact Jacobian' and six coordinates per contact force."""
    rng = np.random.default_rng(seed)
    m = 0.1 * rng.normal(size=(N_Q, N_Q))
    jac = 0.3 * rng.normal(size=(N_Q, N_GRF))
    picks = [rng.choice(N_Q, 6, replace=False) for _ in range(N_GRF)]
    return m @ m.T + np.eye(N_Q), jac, picks


def _step(x: ca.MX, u: ca.MX, h: float) -> ca.MX:
    """The next state, jerk and torque rate held over an interval of length ``h`` (s)."""
    q, v, a, tau = (x[i * N_Q:(i + 1) * N_Q] for i in range(4))
    jerk, taud = u[:N_Q], u[N_Q:2 * N_Q]
    return ca.vertcat(q + h * v + h ** 2 / 2 * a + h ** 3 / 6 * jerk, v + h * a + h ** 2 / 2 * jerk, a + h * jerk,
                      tau + h * taud)


def _path(x: ca.MX, u: ca.MX, data: tuple[np.ndarray, np.ndarray, list[np.ndarray]]) -> ca.MX:
    """Stage equalities: the dynamics-like residual (31) and the contact-force equations (18)."""
    mass, jac, picks = data
    q, v, a, tau = (x[i * N_Q:(i + 1) * N_Q] for i in range(4))
    grf = u[2 * N_Q:]
    residual = ca.mtimes(ca.DM(mass) + ca.diag(0.1 * ca.sin(q)), a) + 0.5 * ca.sin(q) + 0.05 * v * v - tau \
        - ca.mtimes(ca.DM(jac), grf)
    contact = [grf[i] - ca.log(1 + ca.exp(ca.sum1(ca.sin(q[[int(j) for j in p]])) + 0.1 * v[int(p[0])]))
               for i, p in enumerate(picks)]
    return ca.vertcat(residual, *contact)


@dataclass
class SyntheticOCP:
    """The NLP in stage order (FATROP's ``structure_detection="auto"`` reads the stages from that order);
    box bounds are variable bounds, as in ``CrutchOCP``, and every constraint is an equality."""

    nlp: dict
    lbx: np.ndarray
    ubx: np.ndarray
    n_g: int


def build(n_intervals: int, periodic: bool) -> SyntheticOCP:
    """Stage k: its state (and, with ``periodic``, from stage 1 on a copy of the first state), then its control;
    the rows: the next stage's state, then stage k's equalities."""
    data, h = _problem_data(), 1.0 / n_intervals
    xs = [ca.MX.sym(f"x{k}", N_X) for k in range(n_intervals + 1)]
    us = [ca.MX.sym(f"u{k}", N_U) for k in range(n_intervals)]
    firsts = [ca.MX.sym(f"x0_{k}", N_X) for k in range(1, n_intervals + 1)] if periodic else []
    order: list[tuple[ca.MX, float]] = []  # each variable block with its symmetric bound
    for k in range(n_intervals + 1):
        order.append((xs[k], 3.0))
        if periodic and k > 0:
            order.append((firsts[k - 1], np.inf))
        if k < n_intervals:
            order.append((us[k], 5.0))
    bound = np.concatenate([np.full(v.numel(), b) for v, b in order])
    ref = np.sin(np.linspace(0, 2 * np.pi, n_intervals + 1))
    rows, cost = [], 0
    if not periodic:
        rows.append(xs[0][:N_Q] - 0.1)
    for k in range(n_intervals):
        rows.append(xs[k + 1] - _step(xs[k], us[k], h))
        if periodic:  # the copy: the first state at stage 1, then passed on unchanged
            rows.append(firsts[k] - (xs[0] if k == 0 else firsts[k - 1]))
        rows.append(_path(xs[k], us[k], data))
        cost += h * (1e-2 * ca.sumsqr(us[k][:2 * N_Q]) + ca.sumsqr(xs[k][3 * N_Q:]) + 10 * ca.sumsqr(xs[k][:N_Q] - ref[k]))
    if periodic:
        rows.append(xs[-1] - firsts[-1])
    g = ca.vertcat(*rows)
    return SyntheticOCP({"x": ca.vertcat(*(v for v, _ in order)), "f": cost, "g": g}, -bound, bound, g.shape[0])


def solve(solver: str, n_intervals: int, periodic: bool, max_iter: int) -> dict:
    """Build and solve once from zero; iterations, the solver's own time and the time with setup."""
    t0 = time.perf_counter()
    ocp = build(n_intervals, periodic)
    common = {"expand": True, "print_time": False, "record_time": True}
    if solver == "ipopt":
        opts = {**common, "ipopt.linear_solver": "mumps", "ipopt.mumps_pivot_order": 5, "ipopt.max_iter": max_iter,
                "ipopt.tol": 1e-8, "ipopt.print_level": 0}
    else:
        opts = {**common, "structure_detection": "auto", "equality": [True] * ocp.n_g,
                "fatrop.max_iter": max_iter, "fatrop.tol": 1e-8, "fatrop.print_level": 0}
    nlp = ca.nlpsol("synthetic", solver, ocp.nlp, opts)
    sol = nlp(x0=np.zeros(ocp.lbx.size), lbx=ocp.lbx, ubx=ocp.ubx, lbg=0, ubg=0)
    stats = nlp.stats()
    wall = time.perf_counter() - t0
    return {"solver": solver, "intervals": n_intervals, "periodic": periodic, "variables": ocp.lbx.size,
            "constraints": ocp.n_g, "success": bool(stats.get("success")), "iterations": int(stats.get("iter_count", -1)),
            "objective": float(sol["f"]), "wall_s": wall, "solver_s": float(stats.get("t_wall_total", wall))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--intervals", type=int, nargs="+", default=[72], help="intervals (72 ~ symmetric 20/16)")
    ap.add_argument("--periodic", action="store_true", help="also the periodic variant (first state carried)")
    ap.add_argument("--max-iter", type=int, default=100)
    args = ap.parse_args()
    single_threaded_blas()
    print(f"stage: {N_X} states, {N_U} controls, {N_Q + N_GRF} equalities, every variable boxed")
    for n in args.intervals:
        for periodic in ([False, True] if args.periodic else [False]):
            for solver in ("ipopt", "fatrop"):
                r = solve(solver, n, periodic, args.max_iter)
                per_it = r["solver_s"] / max(r["iterations"], 1)
                print(f"{solver:6s} N={n:3d} {'periodic' if periodic else 'initial state':13s} "
                      f"{r['variables']:6d} variables {r['constraints']:6d} constraints: "
                      f"{'converged' if r['success'] else 'NOT converged'} in {r['iterations']:3d} iterations "
                      f"(objective {r['objective']:.10g}), "
                      f"{r['solver_s']:6.2f} s in the solver ({1000 * per_it:6.1f} ms/iteration), "
                      f"{r['wall_s']:6.2f} s with setup", flush=True)


if __name__ == "__main__":
    main()
