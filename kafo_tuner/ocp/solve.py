"""Running IPOPT on a ``CrutchOCP``: options, progress reporting, and the raw outcome."""

from __future__ import annotations

import ctypes
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import casadi as ca
import numpy as np

from .derivatives import assembled_derivatives, compiled_library
from .problem import CrutchOCP
from ..data import HSL_LIBRARY_ENV, hsl_library
from .progress import ProgressFn, StopSolve
from .settings import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, LINEAR_SOLVERS, SolveSettings

IPOPT_DEFAULTS = {
    "ipopt.linear_solver": "mumps",
    "ipopt.mumps_pivot_order": 5,          # METIS: ~3.5x faster factorisation here (DESIGN.md section 8)
    "ipopt.mumps_mem_percent": 2000,
    "ipopt.tol": DEFAULT_TOLERANCE,
    "ipopt.constr_viol_tol": DEFAULT_TOLERANCE,
    "ipopt.acceptable_tol": 1e-3,
    "ipopt.acceptable_constr_viol_tol": 1e-3,
    "ipopt.acceptable_iter": 10,
    "ipopt.max_iter": DEFAULT_MAX_ITERATIONS,
    "ipopt.nlp_scaling_method": "gradient-based",
    "ipopt.mu_strategy": "adaptive",
    "ipopt.print_level": 0,
    "print_time": False,
}


# IPOPT stops that prove local infeasibility: only Infeasible_Problem_Detected, where IPOPT converged to a
# stationary point of the constraint violation with the violation above its tolerance. Restoration_Failed
# means the restoration phase found no acceptable step from where the iterate was (it may be near feasible);
# like a stop for iterations, time or a too-small step it says nothing about whether the setting can be walked.
INFEASIBLE_STATUSES = frozenset({"Infeasible_Problem_Detected"})

# Starting from a neighbouring solution and its multipliers: keep the point (tiny bound push) and
# start the barrier parameter small, so IPOPT does not walk back to the central path first.
WARM_START_OPTIONS = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_init": 1e-4,
}


@dataclass
class SolveOutcome:
    """What IPOPT returned: scaled solution vector, status and timing."""

    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    converged: bool
    status: str
    iterations: int
    solve_time_s: float
    objective: float
    max_violation: float
    g: np.ndarray | None = None  # constraint values at x
    derivatives: str = "expanded"  # whose derivatives IPOPT used: "compiled" node derivatives or CasADi's own


class _IterationReporter(ca.Callback):
    """Forwards IPOPT iterations to a Python callable (iteration number and objective)."""

    def __init__(self, nx: int, ng: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng, self.fn, self.it, self.stop = nx, ng, None, 0, None
        self.construct("iteration_reporter", {})

    def start(self, fn: ProgressFn | None) -> None:
        """Route the next solve's iterations to ``fn`` (None: report nothing)."""
        self.fn, self.it, self.stop = fn, 0, None

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("f",):
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.it += 1
        if self.fn is None:
            return [0]
        try:
            self.fn(self.it, {"objective": float(arg[1])})
        except StopSolve as stop:  # a non-zero return makes IPOPT stop (User_Requested_Stop)
            self.stop = stop
            return [1]
        except Exception:  # a failing progress display must never stop the solve
            pass
        return [0]


def single_threaded_blas() -> bool:
    """Run CasADi's bundled OpenBLAS (used by MUMPS) on one thread unless OPENBLAS_NUM_THREADS says otherwise.

    Measured on this 2-core machine (coarse locked-knee prediction): with OpenBLAS' default threads
    IPOPT took 837 iterations and 245 s (3 min of it spinning in the kernel), on one thread 210
    iterations and 63 s; one thread also makes the iteration path reproducible run to run.
    Returns True when the thread count was set.
    """
    if os.environ.get("OPENBLAS_NUM_THREADS"):
        return False
    lib = Path(ca.__file__).parent / "libcasadi-tp-openblas.so.0"
    try:
        ctypes.CDLL(str(lib)).openblas_set_num_threads(1)
    except (OSError, AttributeError):  # another CasADi build (system BLAS): leave it as it is
        return False
    return True


# IPOPT's linear solvers in CasADi's wheel (settings.LINEAR_SOLVERS): MUMPS and SPRAL are built in (SPRAL without
# OpenMP: the dense_support locked knee's first 40 iterations, the same path, took 102 s against MUMPS' 8.4 s here);
# the HSL solvers are loaded at run time from a library the site holds a licence for (libhsl.so of coin-hsl), which
# IPOPT looks for as ``hsllib``.
HSL_SOLVERS = frozenset({"ma27", "ma57", "ma77", "ma86", "ma97"})


def linear_solver_options(name: str = "mumps") -> dict:
    """IPOPT options for the linear solver ``name`` (MUMPS: none added).

    An HSL solver needs the site's library (``data.hsl_library``), loaded here first, so a missing or unloadable
    library is a clear ValueError before any solve, not an IPOPT failure in the middle of one."""
    name = name.strip().lower()
    if name not in LINEAR_SOLVERS:
        raise ValueError(f"linear solver {name!r}: choose one of {', '.join(LINEAR_SOLVERS)}")
    if name == "mumps":
        return {}
    opts: dict = {"ipopt.linear_solver": name}
    if name in HSL_SOLVERS:
        lib = hsl_library()
        try:
            ctypes.CDLL(lib)
        except OSError as err:
            raise ValueError(f"linear solver {name} needs the HSL library, which could not be loaded from "
                             f"{lib!r} ({err}); set {HSL_LIBRARY_ENV} to the path of your licensed libhsl.so, "
                             f"or choose mumps") from None
        opts["ipopt.hsllib"] = lib
    return opts


# "auto" compiles the node derivatives from this many collocation points on (dense_support_fine, half cycle: 72).
# There the gradient, Jacobian and Hessian take 0.07 s per iteration against 0.18 s, and the solver builds in 3 s
# instead of 50 s, once the model's library is compiled (94 s at -O1, then cached on disk; benchmarks/derivatives.py).
# The field's default stays CasADi's own; the clinician and study presets take the compiled ones (settings.PRESETS),
# and a compiled solve that stops unconverged is solved again with CasADi's (study.predict): the derivatives agree
# to round-off but the paths differ, and formulation 3's k_a = 40 deg stopped unconverged after 1,500 iterations
# where CasADi's converged in 83 (docs/performance.md).
COMPILED_MIN_POINTS = 64


def derivative_mode(ocp: CrutchOCP, requested: str = "expanded") -> str:
    """``"compiled"`` or ``"expanded"`` for this problem (``requested`` ``"auto"``: by its size)."""
    if requested not in ("auto", "compiled", "expanded"):
        raise ValueError(f"derivatives {requested!r}: choose auto, compiled or expanded")
    if requested == "auto":
        points = sum(outs[0].shape[1] for _, outs in ocp.node_calls)
        return "compiled" if points >= COMPILED_MIN_POINTS else "expanded"
    return requested


# IPOPT factorises every new KKT matrix unregularised first and regularises the Hessian only when that matrix
# has the wrong inertia, which on 20/16 is 62-94 % of iterations: 2.1-2.4 factorisations per iteration. It skips
# the unregularised attempt once its degeneracy test (first iterations) has found the unregularised matrix
# singular. One free variable that enters neither cost nor constraints makes it so; its step is always zero, so
# the optimum is unchanged. Measured (converged mesh, compiled derivatives, docs/performance.md): 1.4 factorisations
# per iteration, the locked knee in 437 iterations and 166 s instead of 509 and 215 s, to a neighbouring optimum
# (objective +0.4 %, clearance +0.1 %); k_a = 20 and 30 deg then at the same optima as without. On 10/8 it cost
# iterations (cold start 598 instead of 209), so it goes only where the compiled derivatives do.
def widened_derivatives(derivatives: dict[str, ca.Function], nx: int) -> dict[str, ca.Function]:
    """IPOPT's ``grad_f``, ``jac_g`` and ``hess_lag`` for x with one more variable at its end that enters nothing."""
    xa = ca.MX.sym("x", nx + 1)
    widen = {"grad_f_x": lambda o: ca.densify(ca.vertcat(o, ca.MX(1, 1))),  # IPOPT takes the gradient dense
             "jac_g_x": lambda o: ca.horzcat(o, ca.MX(o.shape[0], 1)),
             "triu_hess_gamma_x_x": lambda o: ca.diagcat(o, ca.MX(1, 1))}
    out = {}
    for option, fn in derivatives.items():
        rest = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(1, fn.n_in())]
        values = fn.call([xa[:nx]] + rest)
        names = [fn.name_out(i) for i in range(fn.n_out())]
        outs = [widen.get(n, lambda o: o)(v) for n, v in zip(names, values)]
        out[option] = ca.Function(fn.name(), [xa] + rest, outs, [fn.name_in(i) for i in range(fn.n_in())], names)
    return out


def _compiled_derivatives(ocp: CrutchOCP, log: Callable[[str], None]) -> dict[str, ca.Function] | None:
    """The assembled compiled derivatives, or None (no C compiler, or a problem they do not cover)."""
    lib = compiled_library(ocp.nodes, log=log)
    if lib is None:
        log("solve: no compiled node derivatives (no C compiler on PATH, or it failed): CasADi's own, slower here")
        return None
    derivatives = assembled_derivatives(ocp, lib)
    if derivatives is None:
        log("solve: the compiled node derivatives do not cover this problem: CasADi's own derivatives")
    return derivatives


class _BuiltSolver(NamedTuple):
    """A cached IPOPT solver: its reporter, whether its x ends in the free variable, and whether its derivatives
    are compiled node derivatives (False: CasADi's, also when compiled ones were asked for but not available)."""

    solver: ca.Function
    reporter: "_IterationReporter"
    free: bool
    compiled: bool


_SOLVERS: dict[str, _BuiltSolver] = {}
_COMPILED: set[str] = set()  # structures whose cached derivatives are compiled ones
_DERIVATIVES: dict[str, dict[str, ca.Function]] = {}
_MAX_CACHED = 8
# CasADi's names for the derivative functions an IPOPT solver generates, by the nlpsol option taking them
_DERIVATIVE_FUNCTIONS = {"hess_lag": "nlp_hess_l", "jac_g": "nlp_jac_g", "grad_f": "nlp_grad_f"}


def _solver(ocp: CrutchOCP, opts: dict, settings: SolveSettings,
            log: Callable[[str], None] = lambda s: None) -> _BuiltSolver:
    """IPOPT solver for this problem structure and these options, built once per process, with the free variable at
    the end of its x when ``settings.skip_unregularised`` asks for it (with compiled derivatives).

    Knee settings, bounds, tracking targets and cost weights are parameters or bounds, so every
    prediction on the same model, mesh and cost terms reuses the same solver. Generating the exact
    Hessian, constraint Jacobian and gradient is most of the build (default mesh: ~30 s), so a second
    solver of the same structure (other IPOPT options, e.g. a warm start) reuses the first one's
    derivative functions and builds in about a second. With ``settings.derivatives`` compiled (or auto, on large
    problems) they are compiled node derivatives instead (``derivative_mode``, derivatives.py). Its iteration reporter forwards to whichever
    progress function the current solve was given.
    """
    mode = derivative_mode(ocp, settings.derivatives)
    free = settings.skip_unregularised and mode == "compiled"
    structure = ocp.structure_key() + mode
    key = structure + repr(sorted((k, repr(v)) for k, v in opts.items())) + ("+free" if free else "")
    if not _SOLVERS:
        single_threaded_blas()
    if key not in _SOLVERS:
        if len(_SOLVERS) >= _MAX_CACHED:
            _SOLVERS.pop(next(iter(_SOLVERS)))
        derivatives = _DERIVATIVES.get(structure)
        if derivatives is None and mode == "compiled":
            derivatives = _compiled_derivatives(ocp, log)
        free = free and derivatives is not None  # without a compiler the derivatives are CasADi's: no free variable
        nx = ocp.x.shape[0]
        x = ca.vertcat(ocp.x, ca.MX.sym("free")) if free else ocp.x
        given = widened_derivatives(derivatives, nx) if free else derivatives
        reporter = _IterationReporter(nx + free, ocp.g.shape[0])
        full = dict(opts, iteration_callback=reporter, iteration_callback_step=1, **(given or {}))
        solver = ca.nlpsol("crutch_ocp", "ipopt", {"x": x, "p": ocp.p, "f": ocp.f, "g": ocp.g}, full)
        if structure not in _DERIVATIVES:
            if len(_DERIVATIVES) >= _MAX_CACHED:
                _DERIVATIVES.pop(next(iter(_DERIVATIVES)))
            # CasADi's own (expanded) unless compiled ones were given: the next solver of this structure reuses them
            _DERIVATIVES[structure] = derivatives or {opt: solver.get_function(name)
                                                      for opt, name in _DERIVATIVE_FUNCTIONS.items()}
            if derivatives is not None:
                _COMPILED.add(structure)
        _SOLVERS[key] = _BuiltSolver(solver, reporter, free, structure in _COMPILED)
    return _SOLVERS[key]


def solve_ocp(ocp: CrutchOCP, x0: np.ndarray, settings: SolveSettings | None = None,
              progress: ProgressFn | None = None, options: dict | None = None, lam_g0: np.ndarray | None = None,
              lam_x0: np.ndarray | None = None, log: Callable[[str], None] = lambda s: None) -> SolveOutcome:
    """Solve with IPOPT as ``settings`` say (default: exact Hessian, MUMPS with METIS ordering, tolerance 1e-4);
    never raises on non-convergence. ``options``: IPOPT options of this stage only (``predict``'s starts).

    The only exceptions are ``StopSolve`` raised by ``progress`` (IPOPT stops at that iteration and
    the exception propagates) and a ValueError for an HSL solver without its library (``linear_solver_options``).

    Given the multipliers of a neighbouring solution (``lam_g0``, ``lam_x0``), IPOPT starts from
    them with a small barrier parameter (``WARM_START_OPTIONS``) instead of re-centring.
    """
    settings = settings or SolveSettings()
    opts = dict(IPOPT_DEFAULTS)
    opts.update(linear_solver_options(settings.linear_solver))
    opts.update(settings.ipopt())
    warm = lam_g0 is not None and lam_x0 is not None
    if warm:
        opts.update(WARM_START_OPTIONS)
    opts.update(options or {})
    opts["expand"] = True
    solver, reporter, free, compiled = _solver(ocp, opts, settings, log)
    reporter.start(progress)
    t0 = time.perf_counter()
    args = dict(x0=x0, p=ocp.p_value(), lbx=ocp.lbx, ubx=ocp.ubx, lbg=ocp.lbg, ubg=ocp.ubg)
    if warm:
        args["lam_g0"], args["lam_x0"] = lam_g0, lam_x0
    if free:  # the free variable: started at 0, unbounded, no multiplier
        for name, value in (("x0", 0.0), ("lbx", -np.inf), ("ubx", np.inf), ("lam_x0", 0.0)):
            if name in args:
                args[name] = np.append(args[name], value)
    sol = solver(**args)
    elapsed = time.perf_counter() - t0
    if reporter.stop is not None:
        raise reporter.stop
    stats = solver.stats()
    n = ocp.x.shape[0]
    x = np.array(sol["x"]).ravel()[:n]
    g = np.array(sol["g"]).ravel()
    viol = float(max(np.max(ocp.lbg - g, initial=0.0), np.max(g - ocp.ubg, initial=0.0)))
    status = stats.get("return_status", "unknown")
    converged = bool(stats.get("success", False)) and status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    return SolveOutcome(x, np.array(sol["lam_g"]).ravel(), np.array(sol["lam_x"]).ravel()[:n], converged, status, int(stats.get("iter_count", -1)),
                        elapsed, float(sol["f"]), viol, g, "compiled" if compiled else "expanded")
