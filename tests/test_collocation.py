"""The collocation schemes on their own: which trajectories each one integrates exactly.

Hermite-Simpson (separated form) is exact when each state is a cubic in time: its midpoint lies on
the interval's cubic Hermite and Simpson's rule integrates the rates (polynomials of degree <= 3)
exactly. The trapezoidal rule is exact only for states of degree <= 2; on a cubic its defect is
h^3 / 12 times the third derivative.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from kafo_tuner.ocp.problem import (GRF_SLICES, N_GRF, CrutchOCP, Guess, ProblemSpec, build_mesh, constant_rate_samples, default_bounds,
                            rates_from_states)
from kafo_tuner.gait.patterns import CONTACTS, load_pattern
from kafo_tuner.study.predict import _point_errors
from kafo_tuner.ocp.reference import get_reference, resample

PATTERN = load_pattern("four_point_alternating")


def _polynomial_guess(ocp: CrutchOCP, durations: np.ndarray) -> tuple[Guess, np.ndarray]:
    """Every free coordinate a cubic in time (q, its derivatives and jerk exact), torques linear."""
    t = ocp.spec.mesh.node_times(durations)
    c = 0.02 * (1 + np.arange(31)) / 31
    q = np.outer(t**3, c)  # 0 at the cycle start, where pelvis_tx and pelvis_tz are pinned
    qd, qdd, jerk = np.outer(3 * t**2, c), np.outer(6 * t, c), np.outer(np.full_like(t, 6.0), c)
    knees = ocp.knee_cols
    for m in (q, qd, qdd, jerk):
        m[:, knees] = 0.0  # the locked knees are prescribed at 0
    tau, taud = np.outer(t, np.full(25, 3.0)) + 1.0, np.full((len(t), 25), 3.0)
    guess = Guess(q, qd, qdd, tau, np.zeros((len(t), N_GRF)), jerk, taud, durations, 0.5)
    return guess, np.diff(t)


@pytest.fixture(scope="module")
def problems(sci_model):
    mesh = build_mesh(PATTERN, 4.3, None, "coarse")
    bounds = default_bounds(sci_model, 34.0)
    bounds.q_lower[:], bounds.q_upper[:] = -50.0, 50.0  # no clipping of the test curve by joint ranges
    make = {name: CrutchOCP(sci_model, ProblemSpec(mesh, None, bounds, 0.1, 0.5, collocation=name))
            for name in ("trapezoidal", "hermite_simpson", "constant_rates")}
    return make


def _defects(ocp: CrutchOCP, guess: Guess) -> np.ndarray:
    """The collocation rows of g (the first block: scaled defects of q, qd, qdd and tau), physical units."""
    x = ocp.pack(guess)
    g = np.array(ca.Function("g", [ocp.x, ocp.p], [ocp.g])(x, ocp.p_value())).ravel()
    nf = len(ocp.free)
    n_rows = (3 * nf + 25) * ocp.N * (2 if ocp.hs else 1)
    return g[:n_rows]


@pytest.mark.parametrize("scheme", ["hermite_simpson", "constant_rates"])
def test_exact_on_cubic_states(problems, scheme):
    """Hermite-Simpson and the constant-rate scheme integrate cubic states (constant jerk) exactly."""
    ocp = problems[scheme]
    durations = np.array([s.duration_guess for s in ocp.spec.mesh.segments])
    guess, _ = _polynomial_guess(ocp, durations)
    np.testing.assert_allclose(_defects(ocp, guess), 0.0, atol=1e-10)


def test_trapezoidal_defect_on_a_cubic_is_h3_over_12_times_the_third_derivative(problems):
    ocp = problems["trapezoidal"]
    durations = np.array([s.duration_guess for s in ocp.spec.mesh.segments])
    guess, h = _polynomial_guess(ocp, durations)
    nf, N = len(ocp.free), ocp.N
    q_defect = _defects(ocp, guess)[:nf * N].reshape((N, nf))  # scaled by 1 (angles) per coordinate
    c = 0.02 * (1 + np.arange(31)) / 31
    expected = -np.outer(h**3 / 12, 6 * c[ocp.free]) / ocp.var_scale["q"]
    np.testing.assert_allclose(q_defect, expected, rtol=1e-8, atol=1e-14)
    assert np.abs(q_defect).max() > 1e-6  # 10^4 times the Hermite-Simpson tolerance above: the scheme differs


def test_midpoints_of_a_hermite_simpson_guess_come_back_unchanged(problems):
    ocp = problems["hermite_simpson"]
    durations = np.array([s.duration_guess for s in ocp.spec.mesh.segments])
    guess, _ = _polynomial_guess(ocp, durations)
    back = ocp.unpack(ocp.pack(guess))
    t = ocp.spec.mesh.node_times(durations)
    mid_t = 0.5 * (t[:-1] + t[1:])
    c = 0.02 * (1 + np.arange(31)) / 31
    exact = np.outer(mid_t**3, c)
    exact[:, ocp.knee_cols] = 0.0
    np.testing.assert_allclose(back.mid["q"], exact, atol=1e-12)


def _piecewise_constant_rate_guess(mesh, rng: np.random.Generator) -> tuple[Guess, np.ndarray]:
    """A trajectory that the constant-rate scheme integrates exactly: random jerk and torque rate held
    over each interval, states carried from node to node by their Taylor polynomials."""
    durations = np.array([s.duration_guess for s in mesh.segments])
    t = mesh.node_times(durations)
    n = len(t)
    jerk, taud = rng.normal(0, 20.0, (n, 31)), rng.normal(0, 50.0, (n, 25))
    q, qd, qdd, tau = (np.zeros((n, 31)), np.zeros((n, 31)), np.zeros((n, 31)), np.zeros((n, 25)))
    qd[0], qdd[0], tau[0] = rng.normal(0, 0.5, 31), rng.normal(0, 2.0, 31), rng.normal(0, 10.0, 25)
    for k, h in enumerate(np.diff(t)):
        q[k + 1] = q[k] + h * qd[k] + h**2 / 2 * qdd[k] + h**3 / 6 * jerk[k]
        qd[k + 1] = qd[k] + h * qdd[k] + h**2 / 2 * jerk[k]
        qdd[k + 1] = qdd[k] + h * jerk[k]
        tau[k + 1] = tau[k] + h * taud[k]
    grf = rng.normal(0, 100.0, (n, N_GRF))
    return Guess(q, qd, qdd, tau, grf, jerk, taud, durations, 0.5), t


def _taylor_residuals(g: Guess, t: np.ndarray) -> float:
    """Largest mismatch of the constant-rate chain between consecutive nodes (0 on an exact trajectory)."""
    h = np.diff(t)[:, None]
    j = g.jerk[:-1]
    parts = [g.q[1:] - (g.q[:-1] + h * g.qd[:-1] + h**2 / 2 * g.qdd[:-1] + h**3 / 6 * j),
             g.qd[1:] - (g.qd[:-1] + h * g.qdd[:-1] + h**2 / 2 * j), g.qdd[1:] - (g.qdd[:-1] + h * j),
             g.tau[1:] - (g.tau[:-1] + h * g.taud[:-1])]
    return max(float(np.abs(p).max()) for p in parts)


def test_a_constant_rate_solution_resampled_onto_the_halved_mesh_is_the_same_trajectory():
    """Refining a constant-rate solution loses nothing: the halved mesh gets the same piecewise
    polynomials (chain exact between its nodes, every old node kept, each old interval's rates twice)."""
    coarse, fine = build_mesh(PATTERN, 4.3, None, "default"), build_mesh(PATTERN, 4.3, None, "fine")
    guess, t = _piecewise_constant_rate_guess(coarse, np.random.default_rng(3))
    assert _taylor_residuals(guess, t) < 1e-9
    out = resample(guess, coarse, fine, constant_rates=True)
    t_fine = fine.node_times(guess.durations)
    assert _taylor_residuals(out, t_fine) < 1e-9
    for name in ("q", "qd", "qdd", "tau", "grf"):
        np.testing.assert_allclose(getattr(out, name)[::2], getattr(guess, name), atol=1e-12)
    np.testing.assert_array_equal(out.jerk[:-1:2], guess.jerk[:-1])
    np.testing.assert_array_equal(out.jerk[1::2], guess.jerk[:-1])
    # the scheme's own curves through the Hermite resampling of other schemes do not keep it exact
    assert _taylor_residuals(resample(guess, coarse, fine), t_fine) > 1e-3


def test_rates_from_states_make_a_guess_of_another_scheme_consistent():
    """Jerk and torque rate from the node differences of q-ddot and tau close those two links exactly."""
    mesh = build_mesh(PATTERN, 4.3, None, "default")
    guess, t = _piecewise_constant_rate_guess(mesh, np.random.default_rng(5))
    ringing = Guess(guess.q, guess.qd, guess.qdd, guess.tau, guess.grf, guess.jerk * (-1.0) ** np.arange(len(t))[:, None],
                    guess.taud + 7.0, guess.durations, guess.stride_m)
    fixed = rates_from_states(ringing, t)
    h = np.diff(t)[:, None]
    np.testing.assert_allclose(fixed.qdd[1:], fixed.qdd[:-1] + h * fixed.jerk[:-1], atol=1e-9)
    np.testing.assert_allclose(fixed.tau[1:], fixed.tau[:-1] + h * fixed.taud[:-1], atol=1e-9)
    np.testing.assert_allclose(fixed.jerk[:-1], guess.jerk[:-1], atol=1e-8)  # the true rates come back
    np.testing.assert_allclose(fixed.taud[:-1], guess.taud[:-1], atol=1e-8)


def test_constant_rate_midpoint_contact_rows_agree_with_the_independent_check(sci_model):
    """The contact constraints the constant-rate scheme adds halfway through each interval read the
    same states and forces as the independent check there (Pinocchio kinematics, numeric contact
    models): the OCP's symbolic midpoint and the check's numeric one are the same point."""
    ref = get_reference(sci_model, PATTERN)
    mesh = build_mesh(PATTERN, ref.cycle_s, None, ref.mesh)
    bounds = default_bounds(sci_model, 34.0)
    ocp = CrutchOCP(sci_model, ProblemSpec(mesh, None, bounds, 0.1, 0.5, collocation="constant_rates"))
    t = mesh.node_times(ref.guess.durations)
    guess = rates_from_states(ref.guess, t)
    x = ocp.pack(guess)
    symbolic = np.array(ca.Function("mid_contact", [ocp.x, ocp.p], [ocp.mid_out[2]])(x, ocp.p_value()))
    mid = constant_rate_samples(ocp.unpack(x), t, 0.5 * (t[:-1] + t[1:]))
    data = sci_model.pin.createData()
    worst = 0.0
    for k in range(ocp.N):
        on = {c: bool(mesh.node_stance(c)[k]) for c in CONTACTS}
        err, _ = _point_errors(sci_model, data, mid["q"][k], mid["qd"][k], mid["qdd"][k], mid["tau"][k], mid["grf"][k], on)
        rows = [np.abs(symbolic[GRF_SLICES[c], k]).max() for c in CONTACTS if on[c]]
        np.testing.assert_allclose(max(rows, default=0.0), err["contact_mismatch_n"], rtol=1e-6, atol=1e-6)
        worst = max(worst, err["contact_mismatch_n"])
    assert worst > 1.0  # the reference was solved on nodes only: a real mismatch was compared, not zeros
