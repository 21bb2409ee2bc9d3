"""Compiled per-node derivatives (derivatives.py) against CasADi's own expanded derivatives.

The assembled gradient, constraint Jacobian and Lagrangian Hessian must equal, to round-off, what
CasADi derives from the whole expanded NLP, at a point away from any solution with arbitrary
multipliers; the library is compiled once into a temporary cache and then loaded from it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from pydantic import ValidationError

from kafo_tuner import KneeTrajectory
from kafo_tuner.ocp import derivatives as D
from kafo_tuner.ocp import solve
from kafo_tuner.ocp.problem import STUDY_COST, CrutchOCP, ProblemSpec, build_mesh, default_bounds
from kafo_tuner.gait.patterns import load_pattern
from kafo_tuner.ocp.settings import SolveSettings

pytestmark = pytest.mark.skipif(D.compiler() is None, reason="needs a C compiler (gcc)")
FLAGS = ("-O0",)  # the quickest to compile; the generated code is the same at -O1


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("kafo_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("KAFO_CACHE_DIR", str(path))
        mp.setenv(D.FLAGS_ENV, " ".join(FLAGS))  # the solves below load the library compiled here
        yield path


def _problem(model, collocation: str) -> CrutchOCP:
    knee = KneeTrajectory(k_a=30)
    mesh = build_mesh(load_pattern("four_point_alternating"), 4.0, knee, "coarse")
    cost = {**STUDY_COST, "trip_risk": 1.0}  # a term on node outputs (heights) and free durations as well
    return CrutchOCP(model, ProblemSpec(mesh, knee, default_bounds(model, 34.0), 0.1, 0.4, symmetric=True,
                                        collocation=collocation, cost=cost))


@pytest.fixture(scope="module")
def library(sci_model, cache):
    from kafo_tuner.ocp.problem import NodeFunctions

    return D.compiled_library(NodeFunctions(sci_model))


def test_library_is_compiled_once_and_then_loaded(library, sci_model, cache):
    from kafo_tuner.ocp.problem import NodeFunctions

    assert library.compiled_now and library.path.parent == cache / "compiled"
    again = D.compiled_library(NodeFunctions(sci_model))
    assert again.path == library.path and not again.compiled_now


def test_a_library_compiled_beside_is_loaded_not_compiled_again(sci_model, cache, monkeypatch):
    """``compile_in_background``'s process compiles the library into the cache (as a subject's reference stage
    runs); the solve after it loads that library, and nothing is left to start or clean up."""
    from kafo_tuner.ocp.problem import NodeFunctions

    monkeypatch.setenv(D.FLAGS_ENV, "-O0 -fno-ident")  # another key than the module's library: compiled anew
    nodes = NodeFunctions(sci_model)
    proc = D.compile_in_background(nodes)
    assert proc is not None and proc.wait(timeout=900) == 0
    lib = D.compiled_library(nodes)
    assert lib is not None and not lib.compiled_now and lib.path.parent == cache / "compiled"
    assert D.compile_in_background(nodes) is None
    assert not list(lib.path.parent.glob("*.casadi"))  # the serialised function handed over is removed
    rng = np.random.default_rng(5)
    args = [0.2 * rng.normal(size=nodes.eval.size_in(i)) for i in range(nodes.eval.n_in())]
    expected = np.concatenate([np.array(v).ravel(order="F") for v in nodes.eval(*args)])
    z = np.concatenate([a.ravel(order="F") for a in args])
    np.testing.assert_allclose(np.array(lib.y(z)).ravel(), expected, rtol=1e-12, atol=1e-9)


def test_library_evaluates_the_node_function(library, sci_model):
    """The compiled node outputs equal the interpreted node function's at a random input."""
    from kafo_tuner.ocp.problem import NodeFunctions

    f = NodeFunctions(sci_model).eval
    rng = np.random.default_rng(3)
    args = [0.2 * rng.normal(size=f.size_in(i)) for i in range(f.n_in())]
    expected = np.concatenate([np.array(v).ravel(order="F") for v in f(*args)])
    z = np.concatenate([a.ravel(order="F") for a in args])
    np.testing.assert_allclose(np.array(library.y(z)).ravel(), expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("collocation", ["trapezoidal", "hermite_simpson"])
def test_assembled_derivatives_equal_casadis(sci_model, library, collocation):
    ocp = _problem(sci_model, collocation)
    mine = D.assembled_derivatives(ocp, library)
    assert mine is not None
    s = ca.nlpsol("s", "ipopt", {"x": ocp.x, "p": ocp.p, "f": ocp.f, "g": ocp.g},
                  {"expand": True, "ipopt.print_level": 0, "print_time": False})
    rng = np.random.default_rng(7)
    x = rng.uniform(-0.5, 0.5, ocp.x.shape[0])
    p = ocp.p_value()
    lam_g = rng.normal(size=ocp.g.shape[0])
    for option, name, args in (("grad_f", "nlp_grad_f", [x, p]), ("jac_g", "nlp_jac_g", [x, p]),
                               ("hess_lag", "nlp_hess_l", [x, p, 0.7, lam_g])):
        ours, theirs = mine[option](*args), s.get_function(name)(*args)
        ours = ours if isinstance(ours, (list, tuple)) else [ours]
        theirs = theirs if isinstance(theirs, (list, tuple)) else [theirs]
        for a, b in zip(ours, theirs):
            # IPOPT's interface reads the nonzeros in order: the same structure, not only the same values
            assert a.sparsity() == b.sparsity(), option
            a, b = np.array(a.nonzeros()), np.array(b.nonzeros())
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b))), option
            assert np.count_nonzero(b) > 0


def test_same_ipopt_iterations_as_casadis_derivatives(library):
    """Both routes give IPOPT the same numbers to round-off, so its first iterations are the same; a compiled solve
    that stops unconverged (here at the cap) is solved again with CasADi's derivatives from the same start, so
    that second solve repeats the expanded route's iterates."""
    import importlib

    from kafo_tuner import Subject

    predict_module = importlib.import_module("kafo_tuner.study.predict")
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    runs = {}
    for mode in ("expanded", "compiled"):
        objectives = []
        settings = SolveSettings(mesh="coarse", symmetric=True, max_iterations=25, derivatives=mode)
        p = predict_module.predict(subject, settings=settings,
                                   progress=lambda it, info: objectives.append(info["objective"]))
        runs[mode] = (p, objectives)
    expanded, compiled = runs["expanded"], runs["compiled"]
    assert expanded[0].iterations == 25 and "compiled_attempt" not in expanded[0].extra
    assert compiled[0].extra["compiled_attempt"]["iterations"] == 25 and compiled[0].iterations == 50
    assert not compiled[0].converged
    n = len(expanded[1])
    assert len(compiled[1]) == 2 * n
    np.testing.assert_allclose(compiled[1][:n], expanded[1], rtol=1e-9)
    np.testing.assert_allclose(compiled[1][n:], expanded[1], rtol=1e-12)


def test_constant_rate_midpoints_are_left_to_casadi(sci_model, library):
    """Their node inputs are polynomials in the durations, not affine in x: no assembled derivatives."""
    assert D.assembled_derivatives(_problem(sci_model, "constant_rates"), library) is None


def test_derivative_mode_by_size_and_by_setting(sci_model):
    ocp = _problem(sci_model, "trapezoidal")
    assert solve.derivative_mode(ocp) == solve.derivative_mode(ocp, SolveSettings().derivatives) == "expanded"
    points = sum(outs[0].shape[1] for _, outs in ocp.node_calls)
    assert points < solve.COMPILED_MIN_POINTS and solve.derivative_mode(ocp, "auto") == "expanded"
    assert solve.derivative_mode(ocp, SolveSettings(derivatives="compiled").derivatives) == "compiled"
    with pytest.raises(ValueError, match="derivatives 'fast'"):
        solve.derivative_mode(ocp, "fast")
    with pytest.raises(ValidationError, match="derivatives"):  # the settings refuse it before any problem is built
        SolveSettings(derivatives="fast")


def test_a_failing_compiler_leaves_no_library_and_says_why(sci_model, tmp_path, monkeypatch):
    """``false`` stands in for a compiler that fails: no library is cached, and the solve would go on."""
    from kafo_tuner.ocp.problem import NodeFunctions

    monkeypatch.setenv("KAFO_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    messages = []
    assert D.compiled_library(NodeFunctions(sci_model), FLAGS, log=messages.append) is None
    assert any("failed" in m for m in messages)
    assert not list((tmp_path / "compiled").glob("*.so"))
