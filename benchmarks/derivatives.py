"""NLP derivatives per IPOPT iteration: compiled node derivatives assembled by hand against CasADi's expanded ones.

Builds one prediction problem (default SCI subject, k_a = 30 deg, half cycle), then both sets of derivative
functions (derivatives.py; CasADi's own from an ``expand``-ed solver) and prints, for each, the build time
and the time per call of the gradient, the constraint Jacobian and the Lagrangian Hessian at a random
point. Fails when the two differ beyond round-off. The node library is compiled into the usual cache
unless it is there already (the time it took is printed).
Run: python benchmarks/derivatives.py [--mesh dense_support_fine] [--repeats 10]
"""

from __future__ import annotations

import argparse
import sys
import time

import casadi as ca
import numpy as np

from kafo_tuner import KneeTrajectory, Subject
from kafo_tuner.ocp import derivatives as D
from kafo_tuner.model.crutch_model import build_model
from kafo_tuner.ocp.problem import CrutchOCP, ProblemSpec, build_mesh, default_bounds
from kafo_tuner.gait.patterns import load_pattern
from timing import seconds_per_call

FUNCTIONS = (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g"), ("hess_lag", "nlp_hess_l"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="dense_support_fine")
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    if D.compiler() is None:
        print("derivatives: no C compiler on PATH", file=sys.stderr)
        return 2
    model = build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))
    knee = KneeTrajectory(k_a=30)
    mesh = build_mesh(load_pattern("four_point_alternating"), 4.0, knee, args.mesh)
    ocp = CrutchOCP(model, ProblemSpec(mesh, knee, default_bounds(model, 34.0), 0.1, 0.4, symmetric=True))
    points = sum(outs[0].shape[1] for _, outs in ocp.node_calls)
    print(f"{args.mesh}, half cycle: {ocp.x.shape[0]} variables, {ocp.g.shape[0]} constraints, {points} points")

    t0 = time.perf_counter()
    lib = D.compiled_library(ocp.nodes)
    t_lib = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = D.assembled_derivatives(ocp, lib)
    t_asm = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver = ca.nlpsol("s", "ipopt", {"x": ocp.x, "p": ocp.p, "f": ocp.f, "g": ocp.g},
                       {"expand": True, "ipopt.print_level": 0, "print_time": False})
    expanded = {opt: solver.get_function(name) for opt, name in FUNCTIONS}
    t_exp = time.perf_counter() - t0
    how = f"compiled now with {' '.join(D.compile_flags())}" if lib.compiled_now else "loaded from the cache"
    print(f"build: node library {t_lib:.1f} s ({how}), assembly {t_asm:.1f} s; CasADi expanded solver {t_exp:.1f} s")

    rng = np.random.default_rng(1)
    x = rng.uniform(-0.5, 0.5, ocp.x.shape[0])
    p = ocp.p_value()
    lam_g = rng.normal(size=ocp.g.shape[0])
    print(f"{'function':<10}{'nonzeros':>10}{'compiled s':>12}{'expanded s':>12}{'ratio':>7}")
    totals = [0.0, 0.0]
    for opt, _ in FUNCTIONS:
        fargs = [x, p, 0.7, lam_g] if opt == "hess_lag" else [x, p]
        ours, theirs = compiled[opt](*fargs), expanded[opt](*fargs)
        a, b = (ours[-1], theirs[-1]) if isinstance(ours, (list, tuple)) else (ours, theirs)
        if a.sparsity() != b.sparsity():
            print(f"{opt}: structure differs from CasADi's", file=sys.stderr)
            return 1
        diff = float(np.max(np.abs(np.array(a.nonzeros()) - np.array(b.nonzeros()))))
        if diff > 1e-12 * max(1.0, float(np.max(np.abs(b.nonzeros())))):
            print(f"{opt}: differs from CasADi's by {diff:g}", file=sys.stderr)
            return 1
        tc, te = seconds_per_call(compiled[opt], fargs, args.repeats), seconds_per_call(expanded[opt], fargs, args.repeats)
        totals[0] += tc
        totals[1] += te
        print(f"{opt:<10}{b.nnz():>10}{tc:>12.4f}{te:>12.4f}{te / tc:>6.1f}x")
    print(f"{'all three':<10}{'':>10}{totals[0]:>12.4f}{totals[1]:>12.4f}{totals[1] / totals[0]:>6.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
