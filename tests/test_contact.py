"""Foot-unit and crutch-tip contact forces: physical behaviour and smoothness."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from kafo_tuner.model import contact
from kafo_tuner.data import load_json

GROUPS = contact.FOOT_GROUPS
RADIUS = 0.02  # m, the default crutch tip (models/devices/default.json)
G = 9.81
# Quiet standing of the 72 kg subject with ~5 kg of devices: 1/3 of the weight on the crutches,
# the rest on 2 x 8 foot units.
WEIGHT = (72.0 + 5.0) * G
UNIT_LOAD = WEIGHT * 2.0 / 3.0 / 16.0
TIP_LOAD = WEIGHT / 3.0 / 2.0
ZERO = np.zeros(3)


def unit_height(group: str, depth: float) -> float:
    """Height (m) of a foot-unit point whose spring is compressed by ``depth`` (m)."""
    return contact.foot_unit_parameters(group).resting_length - depth


def tip_height(depth: float) -> float:
    """Height (m) of a tip-sphere centre penetrating the ground by ``depth`` (m)."""
    return RADIUS - depth


def foot(group: str, depth: float, v=ZERO) -> np.ndarray:
    """Force on a foot unit at spring compression ``depth`` moving with ``v``."""
    return contact.foot_unit_force(group, [0.1, unit_height(group, depth), -0.05], v)


def tip(depth: float, v=ZERO) -> np.ndarray:
    """Force on a crutch tip at penetration ``depth`` moving with ``v``."""
    return contact.crutch_tip_force(RADIUS, [0.3, tip_height(depth), 0.2], v)


CASES = [("foot", g) for g in GROUPS] + [("tip", None)]
IDS = [f"foot-{g}" for g in GROUPS] + ["tip"]


def force(kind: str, group: str | None, depth: float, v=ZERO) -> np.ndarray:
    """Dispatch to the foot unit or the tip."""
    return foot(group, depth, v) if kind == "foot" else tip(depth, v)


def mu(kind: str, group: str | None) -> float:
    """Friction coefficient of the contact."""
    if kind == "foot":
        return contact.foot_unit_parameters(group).friction
    return contact.crutch_tip_parameters().friction


# ----- parameter file ------------------------------------------------------------------------------

def test_parameter_file_documents_every_block_and_covers_the_layout_groups():
    raw = load_json("contact/parameters.json")
    for block in ("foot_units", "crutch_tip", "smoothing"):
        assert raw[block]["_source"].strip()
    layout_groups = {u["group"] for u in load_json("contact/foot_layout.json")["units"]}
    assert layout_groups == set(raw["foot_units"]["groups"]) == set(GROUPS)


def test_unknown_group_is_refused_with_the_valid_names():
    with pytest.raises(ValueError, match="heel"):
        contact.foot_unit_force_function("forefoot")


# ----- normal force ------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_no_force_well_above_the_ground(kind, group):
    for v in (ZERO, np.array([0.5, -1.0, 0.3]), np.array([-0.5, 1.0, 0.0])):
        f = force(kind, group, -0.05, v)
        assert np.linalg.norm(f) < 1e-3


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_normal_force_grows_monotonically_with_penetration(kind, group):
    depths = np.linspace(-0.002, 0.02, 221)
    fn = np.array([force(kind, group, d)[1] for d in depths])
    assert np.all(fn > 0.0)
    assert np.all(np.diff(fn) > 0.0)


def test_far_from_the_onset_the_published_laws_hold():
    d, rate = 0.004, 0.05  # m, m/s (moving into the ground)
    for g in GROUPS:
        par = contact.foot_unit_parameters(g)
        expected = par.stiffness * d * (1.0 + par.damping * rate)
        assert foot(g, d, [0, -rate, 0])[1] == pytest.approx(expected, rel=1e-6)
    tp = contact.crutch_tip_parameters()
    expected = tp.stiffness * d**1.5 * (1.0 + 1.5 * tp.damping * rate)
    assert tip(d, [0, -rate, 0])[1] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_damping_resists_approach_but_never_pulls(kind, group):
    for d in (0.0005, 0.003, 0.008):
        static = force(kind, group, d)[1]
        down = force(kind, group, d, [0, -0.2, 0])[1]
        assert down > static * 1.01
        for vy in (0.01, 0.2, 1.0, 10.0):  # separating, slowly to very fast
            up = force(kind, group, d, [0, vy, 0])[1]
            assert 0.0 <= up <= static


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_normal_force_is_never_negative(kind, group):
    for d in np.linspace(-0.05, 0.03, 41):
        for vy in (-5.0, -0.5, 0.0, 0.5, 5.0):
            assert force(kind, group, d, [0.3, vy, -0.2])[1] >= 0.0


# ----- friction ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_friction_opposes_slip_and_is_bounded_by_mu_fn(kind, group):
    rng = np.random.default_rng(3)
    for _ in range(50):
        vt = rng.normal(scale=0.2, size=2)
        v = np.array([vt[0], rng.normal(scale=0.05), vt[1]])
        f = force(kind, group, 0.004, v)
        ft = f[[0, 2]]
        assert f[1] > 0.0
        assert ft @ vt < 0.0  # against the slip
        assert abs(ft[0] * vt[1] - ft[1] * vt[0]) <= 1e-9 * np.linalg.norm(ft) * np.linalg.norm(vt)  # collinear
        assert np.linalg.norm(ft) <= mu(kind, group) * f[1] * (1.0 + 1e-12)


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_friction_vanishes_without_slip_and_saturates_at_mu_fn(kind, group):
    f0 = force(kind, group, 0.004, [0.0, -0.01, 0.0])
    assert np.allclose(f0[[0, 2]], 0.0, atol=1e-12)
    fast = force(kind, group, 0.004, [2.0, 0.0, -1.0])
    assert np.linalg.norm(fast[[0, 2]]) == pytest.approx(mu(kind, group) * fast[1], rel=1e-6)


# ----- smoothness -------------------------------------------------------------------------------------

def _derivatives(fun: ca.Function):
    """Function (p, v) -> (F, dF/d[p;v] 3x6, Hessians of each F component 6x6)."""
    x = ca.SX.sym("x", 6)
    f = fun(x[:3], x[3:])
    hessians = [ca.hessian(f[i], x)[0] for i in range(3)]
    return ca.Function("d", [x], [f, ca.jacobian(f, x)] + hessians)


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
@pytest.mark.parametrize("velocity", [(0.0, 0.0, 0.0), (0.05, -0.1, 0.02), (-0.03, 0.4, 0.0)])
def test_first_and_second_derivatives_are_continuous_at_contact_onset(kind, group, velocity):
    if kind == "foot":
        fun, onset = contact.foot_unit_force_function(group), unit_height(group, 0.0)
    else:
        fun, onset = contact.crutch_tip_force_function(RADIUS), tip_height(0.0)
    d = _derivatives(fun)
    below = [np.array(m) for m in d(np.r_[0.2, onset - 1e-7, 0.1, velocity])]
    above = [np.array(m) for m in d(np.r_[0.2, onset + 1e-7, 0.1, velocity])]
    for lo, hi in zip(below[1:], above[1:]):
        assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
        scale = max(np.abs(lo).max(), 1.0)
        assert np.abs(lo - hi).max() <= 1e-3 * scale
    # The onset is really where contact starts: stiffness there is a sizeable part of full stiffness.
    assert below[1][1, 1] < 0.0


@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
@pytest.mark.parametrize("height", [0.2, 0.5, 2.0, 50.0])
def test_derivatives_stay_finite_far_from_the_ground(kind, group, height):
    """Swing phases put points tens of cm up: no NaN/inf may reach the optimiser's Hessian."""
    fun = contact.foot_unit_force_function(group) if kind == "foot" else contact.crutch_tip_force_function(RADIUS)
    for values in _derivatives(fun)(np.r_[0.2, height, 0.1, 0.3, -0.4, 0.2]):
        assert np.all(np.isfinite(np.array(values)))
        assert np.abs(np.array(values)).max() < 1e-6


# ----- use in larger graphs ---------------------------------------------------------------------------

@pytest.mark.parametrize("kind,group", CASES, ids=IDS)
def test_functions_compose_in_sx_and_mx_graphs(kind, group):
    fun = contact.foot_unit_force_function(group) if kind == "foot" else contact.crutch_tip_force_function(RADIUS)
    p0, v0 = np.array([0.1, -0.002, 0.3]), np.array([0.02, -0.05, 0.01])
    if kind == "tip":
        p0[1] += RADIUS
    ref = np.array(fun(p0, v0)).ravel()
    for sym in (ca.SX, ca.MX):
        s = sym.sym("s")
        out = fun(ca.vertcat(p0[0], p0[1] + s, p0[2]), v0 * (1 + s))
        graph = ca.Function("g", [s], [out, ca.jacobian(out, s)])
        val, jac = graph(0.0)
        assert np.allclose(np.array(val).ravel(), ref, rtol=1e-12, atol=1e-12)
        assert np.all(np.isfinite(np.array(jac)))


def test_functions_are_built_once():
    assert contact.foot_unit_force_function("heel") is contact.foot_unit_force_function("heel")
    assert contact.crutch_tip_force_function(RADIUS) is contact.crutch_tip_force_function(RADIUS)


def test_tip_contact_point_is_the_bottom_of_the_sphere():
    p = np.array([0.3, 0.021, -0.2])
    assert np.allclose(contact.crutch_tip_contact_point(p, RADIUS), [0.3, 0.001, -0.2])
    sym = contact.crutch_tip_contact_point(ca.MX.sym("p", 3), RADIUS)
    assert sym.shape == (3, 1)


# ----- the numbers make sense ---------------------------------------------------------------------------

def _depth_at(load: float, fn_of_depth) -> float:
    """Static penetration (m) at which the normal force equals ``load`` (N)."""
    return brentq(lambda d: fn_of_depth(d) - load, -0.01, 0.2, xtol=1e-12)


@pytest.mark.parametrize("group", GROUPS)
def test_foot_unit_sinks_a_few_millimetres_in_quiet_standing(group):
    depth = _depth_at(UNIT_LOAD, lambda d: foot(group, d)[1])
    geometric = -unit_height(group, depth)  # below the ground plane
    assert 1e-3 <= depth <= 8e-3
    assert 1e-3 <= geometric <= 8e-3


def test_crutch_tip_sinks_a_few_millimetres_in_quiet_standing():
    depth = _depth_at(TIP_LOAD, lambda d: tip(d)[1])
    assert 1e-3 <= depth <= 8e-3


def test_seed_crutch_stiffness_would_sink_centimetres():
    """Why the published 9.35e3 N/m^1.5 was replaced: static Hertz depth (F/K)^(2/3)."""
    assert (TIP_LOAD / 9.35e3) ** (2.0 / 3.0) > 0.04
    assert (TIP_LOAD / contact.crutch_tip_parameters().stiffness) ** (2.0 / 3.0) < 8e-3
