"""Exact NLP derivatives from per-node compiled derivatives, assembled by the chain rule.

Most of the NLP's Jacobian and Hessian is the node function's (``ocp.NodeFunctions.eval``: inverse
dynamics, contact models, kinematics, costs), repeated at every collocation point. CasADi's own route
(``expand``) differentiates the whole expanded NLP and interprets the result; here the node function's
Jacobian and Lagrangian Hessian are generated once per model as single functions, compiled to C with
gcc (cached on disk, ``compiled_library``), and mapped over the collocation points. The rest of the
NLP (defects, periodicity, bounds on node outputs, the cost's quadrature) is cheap and differentiated
by CasADi. With u = (x, y), y the node outputs at every point and z(x) the node inputs (affine in x):

    dg/dx = G_x + G_y J Z_x,        H = W' H_u W + Z_x' blockdiag(sum_j mu_j d2y_j/dz2) Z_x,

where J is the block-diagonal node Jacobian, W = [I; J Z_x], H_u the Hessian of the cheap Lagrangian
in u and mu = dL/dy its multipliers of the node outputs. ``tests/test_derivatives.py`` checks the
result against CasADi's expanded derivatives. Without gcc, or for a problem whose node inputs are not
affine in x (constant-rate midpoints), ``assembled_derivatives`` returns None and the solver keeps
CasADi's own.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import casadi as ca
import numpy as np

from ..data import NODE_CFLAGS_ENV, cache_root, node_cflags
from .problem import CrutchOCP, NodeFunctions

GENERATOR_VERSION = "1"  # bump when the generated functions change: the disk cache is keyed on it
DEFAULT_FLAGS = ("-O1",)  # -O1: 3.5-11x the interpreter's speed; -O0 compiles 4x faster (benchmarks/node_derivatives.py)
FLAGS_ENV = NODE_CFLAGS_ENV


def cache_dir() -> Path:
    """Where compiled node libraries are kept: ``$KAFO_CACHE_DIR/compiled`` (default ``~/.cache/kafo-tuner``)."""
    return cache_root() / "compiled"


def compiler() -> str | None:
    """The C compiler used (``$CC``, else gcc or cc on PATH), or None when there is none."""
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


def _stacked(eval_fn: ca.Function) -> tuple[ca.SX, ca.SX]:
    """The node function's inputs stacked in one SX vector z, and its outputs y(z) stacked likewise."""
    ins = eval_fn.sx_in()
    return ca.vertcat(*[ca.vec(i) for i in ins]), ca.vertcat(*[ca.vec(o) for o in eval_fn.call(ins)])


def node_functions_sx(eval_fn: ca.Function) -> list[ca.Function]:
    """The node function with its inputs stacked in one vector z, its Jacobian, and the lower triangle
    of the Hessian of mu' * outputs (mu: one multiplier per output)."""
    z, y = _stacked(eval_fn)
    mu = ca.SX.sym("mu", y.shape[0])
    return [ca.Function("kafo_node_y", [z], [y]),
            ca.Function("kafo_node_jac", [z], [ca.jacobian(y, z)]),
            ca.Function("kafo_node_hess", [z, mu], [ca.tril(ca.hessian(ca.dot(mu, y), z)[0])])]


@dataclass
class NodeLibrary:
    """The compiled node function, Jacobian and Hessian (CasADi externals), and where they were loaded from."""

    y: ca.Function
    jac: ca.Function
    hess: ca.Function
    path: Path
    compiled_now: bool


def compile_flags() -> tuple[str, ...]:
    """Compiler flags: the deployment's (``data.node_cflags``; ``-O0`` compiles 4x faster, runs 2-5x slower), else -O1."""
    return node_cflags() or DEFAULT_FLAGS


def _library_path(serialised: str, flags: tuple[str, ...]) -> Path:
    """Where this model's library is cached: keyed on the serialised node function, CasADi's version, the flags
    and ``GENERATOR_VERSION``, so another subject or device gets its own and a changed model never loads a stale one."""
    key = hashlib.sha256("\n".join([serialised, ca.__version__, " ".join(flags),
                                    GENERATOR_VERSION]).encode()).hexdigest()[:24]
    return cache_dir() / f"node_{key}.so"


@contextmanager
def _compile_lock(lib: Path) -> Iterator[None]:
    """Held while ``lib`` is checked for and compiled: a process that needs a library another one is compiling
    waits for it instead of compiling it again (an advisory lock on a file beside it; released if that process dies)."""
    lib.parent.mkdir(parents=True, exist_ok=True)
    with open(lib.with_suffix(".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _compile(eval_fn: ca.Function, lib: Path, cc: str, flags: tuple[str, ...]) -> str | None:
    """Generate the node function, Jacobian and Hessian as C and compile them into ``lib``; None, or why it failed."""
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        gen = ca.CodeGenerator("kafo_node.c")
        for fn in node_functions_sx(eval_fn):
            gen.add(fn)
        gen.generate(tmp + "/")
        out = Path(tmp) / lib.name
        try:
            subprocess.run([cc, *flags, "-fPIC", "-shared", str(Path(tmp) / "kafo_node.c"), "-o", str(out), "-lm"],
                           check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as err:
            return (getattr(err, "stderr", "") or str(err)).strip()[:200]
        os.replace(out, lib)  # atomic: a process that does not take the lock sees the whole library or none
    return None


def compiled_library(nodes: NodeFunctions, flags: tuple[str, ...] | None = None,
                     log: Callable[[str], None] = lambda s: None) -> NodeLibrary | None:
    """Load, or generate and compile once, the node derivative library of this model (``_library_path``); None
    without a C compiler or when compiling fails (``log`` says why). Waits for one ``compile_in_background`` began."""
    cc = compiler()
    if cc is None:
        return None
    flags = compile_flags() if flags is None else flags
    lib = _library_path(nodes.eval.serialize(), flags)
    compiled_now = False
    if not lib.exists():
        t0 = time.perf_counter()
        with _compile_lock(lib):
            if not lib.exists():
                log(f"solve: compiling this model's node derivatives with {cc} {' '.join(flags)} "
                    f"(once per subject and device, about 1 min at -O1; kept in {lib.parent})")
                failed = _compile(nodes.eval, lib, cc, flags)
                if failed is not None:  # the solve goes on with CasADi's derivatives
                    log(f"solve: compiling the node derivatives failed ({failed})")
                    return None
                log(f"solve: node derivatives compiled in {time.perf_counter() - t0:.0f} s")
                compiled_now = True
            else:
                log(f"solve: waited {time.perf_counter() - t0:.0f} s for the node derivatives compiled beside")
    return NodeLibrary(*(ca.external(name, str(lib)) for name in ("kafo_node_y", "kafo_node_jac", "kafo_node_hess")),
                       path=lib, compiled_now=compiled_now)


def compile_in_background(nodes: NodeFunctions, log: Callable[[str], None] = lambda s: None) -> \
        subprocess.Popen | None:
    """Start compiling this model's library in another process (on another core) while this one does other work
    (a subject's reference stage, which needs no compiled derivatives); the first solve that needs it waits for it
    (``compiled_library``). None when it is cached already or there is no C compiler."""
    cc = compiler()
    if cc is None:
        return None
    flags = compile_flags()
    serialised = nodes.eval.serialize()
    lib = _library_path(serialised, flags)
    if lib.exists():
        return None
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=lib.parent, suffix=".casadi", delete=False) as handle:
        handle.write(serialised)
    log(f"solve: compiling this model's node derivatives beside (with {cc} {' '.join(flags)})")
    return subprocess.Popen([sys.executable, "-m", __name__, handle.name, str(lib), cc, *flags],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _compile_main(argv: list[str]) -> int:
    """``python -m kafo_tuner.ocp.derivatives FUNCTION_FILE LIBRARY CC [FLAGS...]``: ``compile_in_background``'s
    process; it removes the serialised function it was given."""
    source, lib, cc, flags = Path(argv[0]), Path(argv[1]), argv[2], tuple(argv[3:])
    try:
        eval_fn = ca.Function.deserialize(source.read_text())
    finally:
        source.unlink(missing_ok=True)
    with _compile_lock(lib):
        if lib.exists():
            return 0
        return 0 if _compile(eval_fn, lib, cc, flags) is None else 1


def _block_diagonal(stacked: ca.MX, block: ca.Sparsity, n: int) -> ca.MX:
    """The n blocks of a mapped output (side by side) as one block-diagonal matrix, without copying:
    both have the same nonzeros in the same column-major order."""
    return ca.sparsity_cast(stacked, ca.diagcat(*([block] * n)))


def _node_hessian_sparsity(eval_fn: ca.Function, used: np.ndarray) -> ca.Sparsity:
    """Lower-triangle sparsity of the Hessian of the used node outputs (``used``: one flag per output).

    A node's unused outputs (the contact model in swing, swing heights in stance) have zero multipliers,
    but the compiled Hessian covers every output; restricting each node's block to the outputs it uses
    gives IPOPT the same Hessian structure CasADi's own derivatives have."""
    z, y = _stacked(eval_fn)
    grad = ca.gradient(ca.dot(ca.DM(used.astype(float)), y), z)
    return ca.Sparsity.lower(z.shape[0]) * ca.jacobian_sparsity(grad, z)


def _lifted(ocp: CrutchOCP, n_out: int) -> tuple[ca.Function, ca.MX] | None:
    """The NLP's f and g as a function of (x, y, p), every node output replaced by a symbol y: what is
    left is cheap. None when a node call survives the substitution."""
    ys = [ca.MX.sym(f"y{c}", n_out, outs[0].shape[1]) for c, (_, outs) in enumerate(ocp.node_calls)]
    old, new = [], []
    for (_, outs), y in zip(ocp.node_calls, ys):
        row = 0
        for o in outs:
            old.append(o)
            new.append(y[row:row + o.shape[0], :])
            row += o.shape[0]
    f, g = ca.graph_substitute([ocp.f, ocp.g], old, new)
    yv = ca.vertcat(*[ca.vec(y) for y in ys])
    cheap = ca.Function("cheap", [ocp.x, yv, ocp.p], [f, g])
    return None if cheap.find_functions() else (cheap.expand(), yv)


def _affine_inputs(ocp: CrutchOCP) -> tuple[ca.Function, ca.DM] | None:
    """The node inputs of every call stacked, z(x, p), and their constant Jacobian dz/dx; None if not affine in x."""
    z = ca.vertcat(*[ca.vec(ca.vertcat(*ins)) for ins, _ in ocp.node_calls])
    zfun = ca.Function("z", [ocp.x, ocp.p], [z]).expand()
    xs, ps = ca.SX.sym("x", ocp.x.shape[0]), ca.SX.sym("p", ocp.p.shape[0])
    z_x = ca.jacobian(zfun(xs, ps), xs)
    if ca.depends_on(z_x, ca.vertcat(xs, ps)):
        return None
    return zfun, ca.DM(ca.Function("z_x", [xs, ps], [z_x])(np.zeros(xs.shape[0]), np.zeros(ps.shape[0])))


def _cheap_derivatives(cheap: ca.Function, ny: int) -> tuple[ca.Function, ca.Function]:
    """First derivatives of the cheap f, g in x and y; and of its Lagrangian, dL/dy and the Hessian blocks in u = (x, y)."""
    nx, npar, ng = cheap.size1_in(0), cheap.size1_in(2), cheap.size1_out(1)
    xs, ys, ps = ca.SX.sym("x", nx), ca.SX.sym("y", ny), ca.SX.sym("p", npar)
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", ng)
    fs, gs = cheap(xs, ys, ps)
    lag = sigma * fs + ca.dot(lam, gs)
    h_u = ca.hessian(lag, ca.vertcat(xs, ys))[0]
    first = ca.Function("cheap_first", [xs, ys, ps], [fs, gs, ca.jacobian(fs, xs), ca.jacobian(fs, ys),
                                                     ca.jacobian(gs, xs), ca.jacobian(gs, ys)])
    second = ca.Function("cheap_second", [xs, ys, ps, sigma, lam],
                         [ca.jacobian(lag, ys).T, h_u[:nx, :nx], h_u[:nx, nx:], h_u[nx:, nx:]])
    return first, second


def assembled_derivatives(ocp: CrutchOCP, lib: NodeLibrary) -> dict[str, ca.Function] | None:
    """``grad_f``, ``jac_g`` and ``hess_lag`` for IPOPT (CasADi's signatures and structures), from the
    compiled node derivatives; None when the node inputs are not affine in the decision vector."""
    n_in, n_out = lib.jac.size1_in(0), lib.y.size1_out(0)
    lifted, inputs = _lifted(ocp, n_out), _affine_inputs(ocp)
    if lifted is None or inputs is None:
        return None
    (cheap, yv), (zfun, z_x) = lifted, inputs
    first, second = _cheap_derivatives(cheap, yv.shape[0])
    points = [outs[0].shape[1] for _, outs in ocp.node_calls]
    xm, pm = ca.MX.sym("x", ocp.x.shape[0]), ca.MX.sym("p", ocp.p.shape[0])
    zm = zfun(xm, pm)
    starts = [n_in * sum(points[:c]) for c in range(len(points))]
    z_calls = [ca.reshape(zm[k:k + n_in * n], n_in, n) for k, n in zip(starts, points)]

    # node values and Jacobians at x (dy/dx has a constant structure: z is affine)
    yval = ca.vertcat(*[ca.vec(lib.y.map(n, "serial")(z)) for z, n in zip(z_calls, points)])
    jz = ca.mtimes(ca.diagcat(*[_block_diagonal(lib.jac.map(n, "serial")(z), lib.jac.sparsity_out(0), n)
                                for z, n in zip(z_calls, points)]), z_x)
    fv, gv, f_x, f_y, g_x, g_y = first(xm, yval, pm)
    grad = ca.densify((f_x + ca.mtimes(f_y, jz)).T)  # IPOPT's interface takes the gradient's nonzeros as dense
    jac = g_x + ca.mtimes(g_y, jz)

    # Hessian: W' H_u W, then the nodes' own second derivatives weighted by mu = dL/dy
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ocp.g.shape[0])
    mu, h_xx, h_xy, h_yy = second(xm, yval, pm, lam_f, lam_g)
    cross = ca.mtimes(h_xy, jz)
    hess = h_xx + cross + cross.T
    if h_yy.nnz():
        hess += ca.mtimes([jz.T, h_yy, jz])
    used_rows = np.zeros(yv.shape[0], bool)
    used_rows[second.sparsity_out(0).row()] = True
    patterns: dict[bytes, ca.Sparsity] = {}
    blocks, row = [], 0
    for z, n in zip(z_calls, points):
        muc = ca.reshape(mu[row:row + n_out * n], n_out, n)
        used = used_rows[row:row + n_out * n].reshape((n, n_out))  # row k: the outputs node k's Lagrangian uses
        row += n_out * n
        for u in used:
            if u.tobytes() not in patterns:
                patterns[u.tobytes()] = _node_hessian_sparsity(ocp.nodes.eval, u)
        block = _block_diagonal(lib.hess.map(n, "serial")(z, muc), lib.hess.sparsity_out(0), n)
        blocks.append(ca.project(block, ca.diagcat(*[patterns[u.tobytes()] for u in used])))
    low = ca.mtimes([z_x.T, ca.diagcat(*blocks), z_x])  # lower triangle in z; in x any triangle
    hess += low + low.T - ca.diag(ca.diag(low))
    return {
        "grad_f": ca.Function("nlp_grad_f", [xm, pm], [fv, grad], ["x", "p"], ["f", "grad_f_x"]),
        "jac_g": ca.Function("nlp_jac_g", [xm, pm], [gv, jac], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [xm, pm, lam_f, lam_g], [ca.triu(hess)],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }


if __name__ == "__main__":
    sys.exit(_compile_main(sys.argv[1:]))
