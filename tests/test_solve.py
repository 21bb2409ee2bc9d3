"""``solve_ocp`` on a small real NLP (Rosenbrock with a constraint): stopping, warm start, status.

The crutch OCP takes ~45 s to build; the solver plumbing (iteration reporter, stop request,
multiplier warm start) is the same for any problem with the ``CrutchOCP`` interface.
"""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
import pytest
from pydantic import ValidationError

from kafo_tuner import SolveSettings, StopSolve
from kafo_tuner.ocp.solve import solve_ocp


class Rosenbrock:
    """min (1-x)^2 + 100 (y-x^2)^2  s.t.  x^2 + y^2 <= r^2: the optimum is on the circle for r < sqrt(2)."""

    def __init__(self, radius: float = 1.0) -> None:
        self.x = ca.MX.sym("x", 2)
        self.p = ca.MX.sym("p", 0)
        self.f = (1 - self.x[0]) ** 2 + 100 * (self.x[1] - self.x[0] ** 2) ** 2
        self.g = ca.sumsqr(self.x)
        self.lbx, self.ubx = np.full(2, -5.0), np.full(2, 5.0)
        self.lbg, self.ubg = np.array([0.0]), np.array([radius ** 2])
        self.radius = radius

    def structure_key(self) -> str:
        return f"rosenbrock-{self.radius}"

    def p_value(self) -> np.ndarray:
        return np.zeros(0)


def test_converges_to_the_constrained_optimum():
    out = solve_ocp(Rosenbrock(), np.array([-1.2, 1.0]))
    assert out.converged and out.status == "Solve_Succeeded"
    assert np.hypot(*out.x) == pytest.approx(1.0, abs=1e-4)       # active constraint (IPOPT tol 1e-4)
    assert out.x[0] == pytest.approx(0.7864, abs=1e-3)             # known optimum (0.7864, 0.6177)
    assert out.lam_g[0] > 0 and out.lam_x.shape == (2,)


def test_stop_request_ends_the_solve_at_that_iteration():
    seen = []

    def progress(it, info):
        seen.append(it)
        if it == 3:
            raise StopSolve("cancelled")

    with pytest.raises(StopSolve, match="cancelled"):
        solve_ocp(Rosenbrock(), np.array([-1.2, 1.0]), progress=progress)
    assert seen == [1, 2, 3]


def test_a_failing_progress_display_does_not_stop_the_solve():
    def progress(it, info):
        raise RuntimeError("terminal went away")

    out = solve_ocp(Rosenbrock(), np.array([-1.2, 1.0]), progress=progress)
    assert out.converged and out.iterations > 3


def test_warm_start_with_multipliers_takes_fewer_iterations_on_a_neighbouring_problem():
    first = solve_ocp(Rosenbrock(1.0), np.array([-1.2, 1.0]))
    near = Rosenbrock(1.02)
    cold = solve_ocp(near, first.x)
    warm = solve_ocp(near, first.x, lam_g0=first.lam_g, lam_x0=first.lam_x)
    assert cold.converged and warm.converged
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-5)
    assert warm.iterations < cold.iterations


def test_mumps_blas_runs_on_one_thread(monkeypatch):
    """Multi-threaded OpenBLAS made IPOPT's path irreproducible and 3-4x slower here (solve.single_threaded_blas)."""
    import ctypes
    from pathlib import Path

    from kafo_tuner.ocp.solve import single_threaded_blas

    lib = Path(ca.__file__).parent / "libcasadi-tp-openblas.so.0"
    if not lib.exists():
        pytest.skip("CasADi without its bundled OpenBLAS")
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert single_threaded_blas()
    assert ctypes.CDLL(str(lib)).openblas_get_num_threads() == 1


def test_a_second_solver_of_the_same_problem_reuses_the_generated_derivatives():
    """A warm-start solver (other IPOPT options) takes the first solver's Hessian, Jacobian and gradient."""
    from kafo_tuner.ocp.solve import _SOLVERS

    problem = Rosenbrock(0.9)
    cold = solve_ocp(problem, np.array([-1.2, 1.0]))
    warm = solve_ocp(problem, cold.x, lam_g0=cold.lam_g, lam_x0=cold.lam_x)
    solvers = [s for key, (s, *_) in _SOLVERS.items() if key.startswith(problem.structure_key())]
    assert len(solvers) == 2
    hessians = {s.get_function("nlp_hess_l").__hash__() for s in solvers}
    assert len(hessians) == 1  # one generated Hessian serves both solvers
    assert cold.converged and warm.converged
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-6)
    assert np.hypot(*warm.x) == pytest.approx(0.9, abs=1e-4)


def test_the_linear_solver_setting_selects_ipopts_linear_solver(capfd):
    """``SolveSettings(linear_solver="spral")`` (built into CasADi's IPOPT) solves with SPRAL, to the optimum
    MUMPS (the default) reaches."""
    problem = Rosenbrock(0.95)
    mumps = solve_ocp(problem, np.array([-1.2, 1.0]), options={"ipopt.print_level": 5})
    assert "linear solver MUMPS" in capfd.readouterr().out
    spral = solve_ocp(problem, np.array([-1.2, 1.0]), SolveSettings(linear_solver="SPRAL"),
                      options={"ipopt.print_level": 5})
    banner = capfd.readouterr().out
    assert "linear solver spral" in banner.lower() and "MUMPS" not in banner
    assert mumps.converged and spral.converged
    np.testing.assert_allclose(spral.x, mumps.x, atol=1e-6)
    assert np.hypot(*spral.x) == pytest.approx(0.95, abs=1e-4)


def test_an_unknown_linear_solver_is_a_clear_error_before_any_solve():
    from kafo_tuner.ocp.solve import linear_solver_options

    with pytest.raises(ValidationError, match="'mumps', 'spral', 'ma27'.*input_value='pardiso'"):
        SolveSettings(linear_solver="pardiso")  # the settings refuse it: no solve can be asked for
    with pytest.raises(ValueError, match="'pardiso': choose one of mumps, spral, ma27"):
        linear_solver_options("pardiso")


def test_an_hsl_solver_without_its_library_is_a_clear_error_before_any_solve(monkeypatch):
    from kafo_tuner.data import HSL_LIBRARY_ENV

    monkeypatch.setenv(HSL_LIBRARY_ENV, "/nonexistent/libhsl.so")
    seen = []
    with pytest.raises(ValueError, match="KAFO_HSLLIB"):
        solve_ocp(Rosenbrock(), np.array([-1.2, 1.0]), SolveSettings(linear_solver="ma57"),
                  progress=lambda it, info: seen.append(it))
    assert seen == []  # IPOPT never started


def _iteration_lines(text: str) -> list[list[str]]:
    """IPOPT's iteration lines (print_level 5) split into columns: iter objective inf_pr inf_du lg(mu) ||d|| lg(rg) ..."""
    return [line.split() for line in text.splitlines() if re.match(r"^\s*\d+r?\s+-?\d\.\d+e[+-]\d+\s", line)]


def test_the_free_variable_makes_ipopt_skip_the_unregularised_factorisation(monkeypatch, capfd):
    """With ``SolveSettings(skip_unregularised=True)`` and given derivatives, IPOPT solves one more variable,
    regularises the Hessian at every iteration after its degeneracy test (lg(rg) always a number), and reaches
    the same optimum."""
    from kafo_tuner.ocp import solve

    problem = Rosenbrock(0.85)
    plain = ca.nlpsol("plain", "ipopt", {"x": problem.x, "p": problem.p, "f": problem.f, "g": problem.g},
                      {"ipopt.print_level": 0, "print_time": False})
    own = {opt: plain.get_function(name) for opt, name in solve._DERIVATIVE_FUNCTIONS.items()}
    monkeypatch.setattr(solve, "_compiled_derivatives", lambda ocp, log: own)  # Rosenbrock has no node library
    compiled = SolveSettings(derivatives="compiled")
    opts = {"ipopt.print_level": 5, "ipopt.tol": 1e-10}
    without = solve_ocp(problem, np.array([-1.2, 1.0]), compiled, options=opts)
    log_without = capfd.readouterr().out
    with_free = solve_ocp(problem, np.array([-1.2, 1.0]), compiled.but(skip_unregularised=True), options=opts)
    log_with = capfd.readouterr().out
    assert re.search(r"Total number of variables\.*:\s+2\b", log_without)
    assert re.search(r"Total number of variables\.*:\s+3\b", log_with)
    assert without.converged and with_free.converged
    assert with_free.x.shape == (2,) and with_free.lam_x.shape == (2,)
    np.testing.assert_allclose(with_free.x, without.x, atol=1e-7)
    assert np.hypot(*with_free.x) == pytest.approx(0.85, abs=1e-8)
    # lg(rg) is "-" where the unregularised matrix was kept; with the free variable that never happens after
    # IPOPT's degeneracy test (its first three iterations)
    assert any(cols[6] == "-" for cols in _iteration_lines(log_without)[1:])
    later = _iteration_lines(log_with)[4:]
    assert later and all(cols[6] != "-" for cols in later)


def test_widened_derivatives_add_a_zero_row_and_column():
    """The widened gradient, Jacobian and Hessian equal the originals with zeros for the extra variable."""
    from kafo_tuner.ocp.solve import _DERIVATIVE_FUNCTIONS, widened_derivatives

    problem = Rosenbrock()
    plain = ca.nlpsol("plain", "ipopt", {"x": problem.x, "p": problem.p, "f": problem.f, "g": problem.g},
                      {"ipopt.print_level": 0, "print_time": False})
    own = {opt: plain.get_function(name) for opt, name in _DERIVATIVE_FUNCTIONS.items()}
    wide = widened_derivatives(own, 2)
    x, xa, p, lam = [0.3, -0.7], [0.3, -0.7, 12.0], np.zeros(0), [2.5]
    f, grad = own["grad_f"](x, p)
    fw, gradw = wide["grad_f"](xa, p)
    assert float(fw) == pytest.approx(float(f)) and np.allclose(np.array(gradw).ravel(), [*np.array(grad).ravel(), 0])
    _, jac = own["jac_g"](x, p)
    _, jacw = wide["jac_g"](xa, p)
    assert np.allclose(np.array(jacw), np.hstack([np.array(jac), np.zeros((1, 1))]))
    hess = np.array(own["hess_lag"](x, p, 1.0, lam))
    hessw = np.array(wide["hess_lag"](xa, p, 1.0, lam))
    expected = np.zeros((3, 3))
    expected[:2, :2] = hess
    assert np.allclose(hessw, expected)


def test_a_bad_skip_unregularised_setting_is_a_clear_error_before_any_solve():
    seen = []
    with pytest.raises(ValidationError, match="skip_unregularised\n.*input_value='maybe'"):
        solve_ocp(Rosenbrock(), np.array([-1.2, 1.0]), SolveSettings(skip_unregularised="maybe"),
                  progress=lambda it, info: seen.append(it))
    assert seen == []
