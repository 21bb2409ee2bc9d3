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

from kafo_tuner.ocp import CrutchOCP, Guess, N_GRF, ProblemSpec, build_mesh, default_bounds
from kafo_tuner.patterns import load_pattern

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
