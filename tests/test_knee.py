"""Knee trajectory of the active KAFO (Equation 1 of seed 004; DESIGN.md section 4)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from pydantic import ValidationError

from kafo_tuner.data import load_json
from kafo_tuner.gait.knee import KneeTrajectory

SETTINGS = [
    KneeTrajectory(30),                      # device defaults
    KneeTrajectory(30, 0.2, 0.1, 0.7),       # positional
    KneeTrajectory(k_a=50, k_s=-0.5, k_w=-0.3, t_c=0.9),
    KneeTrajectory(k_a=20, k_s=0.0, k_w=0.0, t_c=0.6),
    KneeTrajectory(k_a=90, k_s=1.0, k_w=0.45, t_c=3.0),
]


def _rate_on_grid(k_s, k_w, n=200001):
    s = np.linspace(0.0, 1.0, n)
    return 2 * np.pi - k_s * np.pi * np.cos(np.pi * s) - 2 * np.pi * k_w * np.cos(2 * np.pi * s)


# ------------------------------------------------------------------ construction

def test_defaults_come_from_the_device_file():
    data = load_json("devices/knee_trajectory_defaults.json")
    knee = KneeTrajectory(30)
    assert (knee.k_s, knee.k_w, knee.t_c) == (data["k_s"], data["k_w"], data["t_c"])
    assert data["_source"]
    assert 0.0 < knee.t_c < 0.88  # fits inside the ~0.88 s swing of the SCI reference


def test_positional_and_keyword_construction_agree():
    assert KneeTrajectory(30, 0.2, 0.1, 0.7) == KneeTrajectory(k_a=30, k_s=0.2, k_w=0.1, t_c=0.7)
    assert KneeTrajectory(40, 0.1) == KneeTrajectory(k_a=40, k_s=0.1)
    with pytest.raises(TypeError):
        KneeTrajectory(30, k_a=40)
    with pytest.raises(TypeError):
        KneeTrajectory(30, 0.1, 0.1, 0.7, 1.0)


def test_frozen_and_extra_forbidden():
    knee = KneeTrajectory(30)
    with pytest.raises(ValidationError):
        knee.k_a = 40
    with pytest.raises(ValidationError):
        KneeTrajectory(k_a=30, k_b=1.0)


def test_locked():
    knee = KneeTrajectory.locked()
    assert knee.k_a == 0.0 and knee.is_locked
    t = np.linspace(-0.1, knee.t_c + 0.1, 50)
    assert np.all(knee.theta(t) == 0.0)
    assert np.all(knee.theta_dot(t) == 0.0)
    assert np.all(knee.theta_ddot(t) == 0.0)


def test_json_round_trip_and_schema_bounds():
    knee = KneeTrajectory(35, -0.2, 0.05, 0.8)
    assert KneeTrajectory.model_validate_json(knee.model_dump_json()) == knee
    props = KneeTrajectory.model_json_schema()["properties"]
    assert props["k_a"]["minimum"] == 0 and props["k_a"]["maximum"] == 90
    assert props["t_c"]["exclusiveMinimum"] == 0 and props["t_c"]["maximum"] == 3


# ------------------------------------------------------------------ shape

@pytest.mark.parametrize("knee", SETTINGS, ids=str)
def test_ends_are_straight_and_still(knee):
    assert knee.theta(0.0) == pytest.approx(0.0, abs=1e-15)
    assert knee.theta(knee.t_c) == pytest.approx(0.0, abs=1e-14)
    assert knee.theta_dot(0.0) == pytest.approx(0.0, abs=1e-15)
    assert knee.theta_dot(knee.t_c) == pytest.approx(0.0, abs=1e-13)


@pytest.mark.parametrize("knee", SETTINGS, ids=str)
def test_maximum_is_k_a(knee):
    t_peak = knee.peak_time_s
    assert 0.0 < t_peak < knee.t_c
    assert knee.theta(t_peak) == pytest.approx(knee.k_a_rad, abs=1e-9)
    grid = knee.theta(np.linspace(0.0, knee.t_c, 20001))
    assert grid.max() <= knee.k_a_rad + 1e-12
    assert grid.max() == pytest.approx(knee.k_a_rad, abs=1e-6)
    assert knee.theta_dot(t_peak) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("knee", SETTINGS, ids=str)
def test_single_peak(knee):
    theta = knee.theta(np.linspace(0.0, knee.t_c, 20001))
    d = np.diff(theta)
    # rises, then falls: the sign of the slope changes exactly once
    signs = np.sign(d[np.abs(d) > 1e-15])
    assert np.count_nonzero(np.diff(signs)) == 1


def test_peak_at_half_duration_without_shape_parameters():
    for t_c in (0.4, 0.7, 2.0):
        knee = KneeTrajectory(k_a=40, k_s=0.0, k_w=0.0, t_c=t_c)
        assert knee.peak_time_s == pytest.approx(t_c / 2, abs=1e-12)
    # analytic: phi(1/2) = pi - k_s, so the peak is earlier for k_s < 0 and later for k_s > 0
    assert KneeTrajectory(40, -0.3, 0.0, 1.0).peak_time_s < 0.5 < KneeTrajectory(40, 0.3, 0.0, 1.0).peak_time_s
    # k_w does not move a symmetric peak
    assert KneeTrajectory(40, 0.0, 0.4, 1.0).peak_time_s == pytest.approx(0.5, abs=1e-12)


def test_pure_cosine_closed_form():
    knee = KneeTrajectory(k_a=60, k_s=0.0, k_w=0.0, t_c=0.8)
    t = np.linspace(0.0, 0.8, 101)
    a = math.radians(60)
    w = 2 * math.pi / 0.8
    np.testing.assert_allclose(knee.theta(t), a / 2 * (1 - np.cos(w * t)), atol=1e-15)
    np.testing.assert_allclose(knee.theta_dot(t), a / 2 * w * np.sin(w * t), atol=1e-13)
    np.testing.assert_allclose(knee.theta_ddot(t), a / 2 * w**2 * np.cos(w * t), atol=1e-11)


def test_zero_outside_the_flexion_cycle_and_vectorised():
    knee = KneeTrajectory(30)
    t = np.array([-1.0, -1e-9, knee.t_c + 1e-9, 5.0])
    for f in (knee.theta, knee.theta_dot, knee.theta_ddot):
        assert np.all(f(t) == 0.0)
    grid = np.linspace(0.0, knee.t_c, 12).reshape(3, 4)
    assert knee.theta(grid).shape == (3, 4)
    assert isinstance(knee.theta(0.2), float)


# ------------------------------------------------------------------ derivatives

@pytest.mark.parametrize("knee", SETTINGS, ids=str)
def test_derivatives_match_central_differences(knee):
    h = 1e-6 * knee.t_c
    t = np.linspace(0.01, 0.99, 97) * knee.t_c
    fd1 = (knee.theta(t + h) - knee.theta(t - h)) / (2 * h)
    fd2 = (knee.theta_dot(t + h) - knee.theta_dot(t - h)) / (2 * h)
    scale1 = max(1.0, np.abs(knee.theta_dot(t)).max())
    scale2 = max(1.0, np.abs(knee.theta_ddot(t)).max())
    np.testing.assert_allclose(knee.theta_dot(t) / scale1, fd1 / scale1, atol=1e-6)
    np.testing.assert_allclose(knee.theta_ddot(t) / scale2, fd2 / scale2, atol=1e-6)


@pytest.mark.parametrize("knee", SETTINGS, ids=str)
@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_symbolic_equals_numeric(knee, sym):
    t = sym.sym("t")
    f = ca.Function("knee", [t], [knee.theta_sym(t), knee.theta_dot_sym(t), knee.theta_ddot_sym(t)])
    grid = np.linspace(0.0, knee.t_c, 41)
    out = [np.asarray(v).ravel() for v in f.map(grid.size)(grid.reshape(1, -1))]
    np.testing.assert_allclose(out[0], knee.theta(grid), atol=1e-13)
    np.testing.assert_allclose(out[1], knee.theta_dot(grid), atol=1e-12)
    np.testing.assert_allclose(out[2], knee.theta_ddot(grid), atol=1e-10)


def test_symbolic_derivatives_are_the_exact_derivatives():
    knee = KneeTrajectory(45, -0.4, 0.2, 0.75)
    t = ca.SX.sym("t")
    d1 = ca.jacobian(knee.theta_sym(t), t)
    d2 = ca.jacobian(knee.theta_dot_sym(t), t)
    f = ca.Function("d", [t], [d1 - knee.theta_dot_sym(t), d2 - knee.theta_ddot_sym(t)])
    for tv in np.linspace(0.0, knee.t_c, 23):
        e1, e2 = f(tv)
        assert abs(float(e1)) < 1e-12 and abs(float(e2)) < 1e-10


# ------------------------------------------------------------------ validation

@pytest.mark.parametrize("kwargs, field, words", [
    ({"k_a": -1}, "k_a", "maximum knee flexion must lie in [0, 90]"),
    ({"k_a": 95}, "k_a", "maximum knee flexion must lie in [0, 90]"),
    ({"k_a": 30, "t_c": 0}, "t_c", "0 < t_c <= 3"),
    ({"k_a": 30, "t_c": -0.5}, "t_c", "0 < t_c <= 3"),
    ({"k_a": 30, "t_c": 3.5}, "t_c", "0 < t_c <= 3"),
])
def test_out_of_range_rejected_with_rule(kwargs, field, words):
    with pytest.raises(ValidationError) as info:
        KneeTrajectory(**kwargs)
    errors = info.value.errors()
    assert errors[0]["loc"] == (field,)
    assert words in errors[0]["msg"]


@pytest.mark.parametrize("kwargs", [
    {"k_a": float("nan")}, {"k_a": 30, "k_s": float("nan")}, {"k_a": 30, "k_w": float("inf")},
    {"k_a": 30, "t_c": float("nan")},
])
def test_non_finite_rejected(kwargs):
    with pytest.raises(ValidationError, match="finite"):
        KneeTrajectory(**kwargs)


@pytest.mark.parametrize("k_s, k_w", [
    (1.5, 0.3),    # dphi/ds < 0 at s = 0
    (-1.5, 0.3),   # dphi/ds < 0 at s = 1
    (0.0, 1.2),    # both ends
    (2.0, 0.0),    # dphi/ds = 0 at s = 0 exactly: not strictly rising
    (1.3, -0.95),  # interior minimum (k_w < 0)
    (0.0, -1.0),   # dphi/ds = 0 at s = 1/2
])
def test_non_monotonic_phase_rejected(k_s, k_w):
    assert _rate_on_grid(k_s, k_w).min() <= 1e-12  # the grid agrees that these fail
    with pytest.raises(ValidationError) as info:
        KneeTrajectory(k_a=30, k_s=k_s, k_w=k_w, t_c=0.7)
    msg = str(info.value)
    assert "knee phase is not monotonic" in msg
    assert "more than one peak" in msg
    assert f"k_s={k_s:g}, k_w={k_w:g}" in msg
    assert "need" in msg


@pytest.mark.parametrize("k_s, k_w", [
    (0.0, 0.6), (0.0, 0.99), (1.99, 0.0), (-1.99, 0.0), (1.0, 0.45), (-1.0, 0.45),
    (0.0, -0.99), (0.5, -0.9), (0.2, 0.1),
])
def test_valid_near_the_boundary_accepted(k_s, k_w):
    knee = KneeTrajectory(k_a=30, k_s=k_s, k_w=k_w, t_c=0.7)
    assert _rate_on_grid(k_s, k_w).min() > 0.0
    assert knee.phase_rate_margin == pytest.approx(_rate_on_grid(k_s, k_w).min(), abs=1e-6)
    test_single_peak(knee)


def test_range_limits_accepted():
    assert KneeTrajectory(0).k_a == 0 and KneeTrajectory(90).k_a == 90
    assert KneeTrajectory(30, t_c=3.0).t_c == 3.0
    assert KneeTrajectory(30, t_c=1e-3).t_c == 1e-3


def test_exact_minimum_matches_dense_grid():
    rng = np.random.default_rng(4)
    for k_s, k_w in rng.uniform([-2.5, -1.2], [2.5, 1.2], size=(400, 2)):
        grid_min = _rate_on_grid(k_s, k_w, n=20001).min()
        try:
            knee = KneeTrajectory(k_a=30, k_s=k_s, k_w=k_w)
        except ValidationError:
            assert grid_min <= 1e-6
        else:
            assert grid_min > 0.0
            assert knee.phase_rate_margin == pytest.approx(grid_min, abs=1e-6)
