"""The between-node check: errors halfway between nodes, on the curves the collocation defines."""

from __future__ import annotations

import numpy as np

from kafo_tuner.ocp.problem import N_GRF, Guess, hermite_midpoints
from kafo_tuner.gait.patterns import CONTACTS
from kafo_tuner.study.predict import between_node_errors

G = 9.81


def test_midpoints_exact_for_a_cubic_and_off_by_h4_over_16_for_a_quartic(sci_model):
    """The collocated curve at a midpoint: exact when q is a cubic in time, h^4 / 16 low when q = t^4."""
    t = np.array([0.0, 0.3, 0.7])
    h, mid = np.diff(t), 0.5 * (t[:-1] + t[1:])
    cubic = _airborne(sci_model, t, 2 * t**3 - t**2 + 3, 6 * t**2 - 2 * t, 12 * t - 2, np.full(3, 12.0))
    ty = sci_model.coordinate_index("pelvis_ty")
    np.testing.assert_allclose(hermite_midpoints(cubic, t)["q"][:, ty], 2 * mid**3 - mid**2 + 3, atol=1e-14)
    quartic = _airborne(sci_model, t, t**4, 4 * t**3, 12 * t**2, 24 * t)
    np.testing.assert_allclose(hermite_midpoints(quartic, t)["q"][:, ty], mid**4 - h**4 / 16, atol=1e-14)


def _airborne(model, time, pelvis_ty, pelvis_ty_d, pelvis_ty_dd, pelvis_ty_ddd) -> Guess:
    """The standing posture moved vertically, nothing on the ground, joint torques from Pinocchio at the nodes."""
    n = len(time)
    q, qd, qdd, jerk = (np.zeros((n, 31)) for _ in range(4))
    ty = model.coordinate_index("pelvis_ty")
    q[:, ty], qd[:, ty], qdd[:, ty], jerk[:, ty] = pelvis_ty, pelvis_ty_d, pelvis_ty_dd, pelvis_ty_ddd
    return Guess(q=q, qd=qd, qdd=qdd, tau=np.zeros((n, 25)), grf=np.zeros((n, N_GRF)), jerk=jerk,
                 taud=np.zeros((n, 25)), durations=np.array([time[-1]]), stride_m=0.0)


def test_free_fall_needs_no_force_between_nodes(sci_model):
    """Falling freely, the body needs no pelvis force and no joint torque, at nodes and in between."""
    time = np.array([0.0, 0.2, 0.5])
    sol = _airborne(sci_model, time, 1.0 - G * time**2 / 2, -G * time, np.full(3, -G), np.zeros(3))
    airborne = {c: np.zeros(3, bool) for c in CONTACTS}
    errors = between_node_errors(sci_model, sol, time, airborne)
    assert errors["pelvis_residual"] < 1e-6 and errors["torque_mismatch_nm"] < 1e-6


def test_between_node_pelvis_force_is_the_mass_times_the_acceleration_above_free_fall(sci_model):
    """y = 1 - g t^2 / 2 + c t^5 with no ground contact: at the midpoint of [0, h] the collocated curve
    (exact here: q-ddot is cubic) accelerates 20 c (h/2)^3 above free fall, which only the pelvis
    residual can supply: m times that (N)."""
    c, h = 2.0, 0.4
    time = np.array([0.0, h])
    y = 1.0 - G * time**2 / 2 + c * time**5
    yd, ydd, yddd = -G * time + 5 * c * time**4, -G + 20 * c * time**3, 60 * c * time**2
    sol = _airborne(sci_model, time, y, yd, ydd, yddd)
    errors = between_node_errors(sci_model, sol, time, {k: np.zeros(2, bool) for k in CONTACTS})
    mass_kg = sci_model.body_weight_n / G
    np.testing.assert_allclose(errors["pelvis_residual"], mass_kg * 20 * c * (h / 2) ** 3, rtol=1e-6)
