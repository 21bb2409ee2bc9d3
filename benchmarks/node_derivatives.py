"""Per-node derivatives compiled to C: size, gcc time, and evaluation against CasADi's SX virtual machine.

The NLP's exact Jacobian and Hessian are mostly the per-node model function's (dynamics residuals,
contact forces, kinematics, costs: ``ocp.NodeFunctions.eval``). This builds that function's Jacobian and
the lower triangle of the Hessian of lambda' * outputs as single SX functions, generates C for each,
compiles it with gcc at each flag, and times the function mapped over ``--nodes`` nodes interpreted and
compiled (default SCI subject). The compiled results must equal the interpreted ones.
Run: python benchmarks/node_derivatives.py [--nodes 72] [--flags -O0 -O1]
(72 nodes is the symmetric dense_support_fine problem.)
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from kafo_tuner import Subject
from kafo_tuner.model.crutch_model import build_model
from kafo_tuner.ocp.problem import NodeFunctions
from timing import seconds_per_call


def node_derivatives() -> tuple[ca.Function, ca.Function, ca.Function]:
    """The node function, its Jacobian, and its Lagrangian Hessian (lower triangle), inputs stacked in one vector."""
    f = NodeFunctions(build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))).eval
    ins = f.sx_in()
    z = ca.vertcat(*ins)
    out = ca.vertcat(*[ca.vec(o) for o in f.call(ins)])
    lam = ca.SX.sym("lam", out.shape[0])
    jac = ca.Function("node_jac", [z], [ca.jacobian(out, z)])
    hess = ca.Function("node_hess", [z, lam], [ca.tril(ca.hessian(ca.dot(lam, out), z)[0])])
    return f, jac, hess


def mean_time(fn: ca.Function, args: list[np.ndarray], repeats: int = 5) -> float:
    """Seconds per call, after one call to warm up."""
    return seconds_per_call(fn, args, repeats)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nodes", type=int, default=72, help="nodes the functions are mapped over (72: 20/16, symmetric)")
    ap.add_argument("--flags", nargs="+", default=["-O0", "-O1"], help="gcc optimisation flags to compare")
    args = ap.parse_args()
    if shutil.which("gcc") is None:
        print("node_derivatives: gcc is not on PATH; this benchmark compiles C", file=sys.stderr)
        return 2
    f, jac, hess = node_derivatives()
    print(f"node function: {f.nnz_in()} inputs, {sum(f.nnz_out(i) for i in range(f.n_out()))} outputs, "
          f"{f.n_instructions()} instructions")
    rng = np.random.default_rng(0)
    z = np.tile(0.1 * rng.normal(size=(jac.nnz_in(0), 1)), (1, args.nodes))
    lam = np.ones((hess.size1_in(1), args.nodes))
    print(f"{'function':<10}{'instr':>9}{'nnz':>6}{'C MB':>6}{'flag':>6}{'gcc s':>7}{'VM s':>8}{'C s':>8}{'speed-up':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for fn, inputs in ((jac, [z]), (hess, [z, lam])):
            source = Path(tmp) / f"{fn.name()}.c"
            gen = ca.CodeGenerator(str(source.name))
            gen.add(fn)
            gen.generate(str(Path(tmp)) + "/")
            mapped = fn.map(args.nodes, "serial")
            vm = mean_time(mapped, inputs)
            for flag in args.flags:
                lib = Path(tmp) / f"{fn.name()}{flag}.so"
                t0 = time.perf_counter()
                subprocess.run(["gcc", flag, "-fPIC", "-shared", str(source), "-o", str(lib), "-lm"], check=True)
                gcc_s = time.perf_counter() - t0
                compiled = ca.external(fn.name(), str(lib)).map(args.nodes, "serial")
                diff = float(np.max(np.abs(np.array(mapped(*inputs)) - np.array(compiled(*inputs)))))
                if diff > 1e-9:
                    print(f"{fn.name()} {flag}: compiled differs from interpreted by {diff:g}", file=sys.stderr)
                    return 1
                c = mean_time(compiled, inputs)
                print(f"{fn.name():<10}{fn.n_instructions():>9}{fn.nnz_out(0):>6}{source.stat().st_size / 1e6:>6.1f}"
                      f"{flag:>6}{gcc_s:>7.1f}{vm:>8.4f}{c:>8.4f}{vm / c:>8.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
