"""Smooth foot-ground and crutch-ground contact forces as CasADi functions (SI units).

World frame as in OpenSim: x forward, y up, z right; the ground is the plane y = 0.

- Foot unit (a point on the sole): linear spring with nonlinear damping, the Jackson /
  Meyer-Fregly form ``Fn = k * d * (1 + c * d_dot)`` with ``d = resting_length - y``.
- Crutch tip (a sphere of radius r, centre p): Hunt-Crossley ``Fn = K * d**1.5 * (1 + 1.5 c d_dot)``
  with ``d = r - p_y``.
- Both: continuous friction ``|Ft| = mu * Fn * tanh(|v_t| / v_ref)`` against the slip velocity.

The switches are smoothed so that first and second derivatives are continuous everywhere (an
optimal-control solver needs them): the penetration goes through a softplus, the damping
factor through a second softplus (so the ground never pulls), the slip speed through a smooth
norm. Parameters are in ``models/contact/parameters.json``.

Each ``*_force_function`` returns a cached ``casadi.Function`` ``(p[3], v[3]) -> F[3]`` built from
SX symbols; call it with DM, SX or MX arguments inside larger graphs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from ..data import load_json

FOOT_GROUPS: tuple[str, ...] = ("heel", "midfoot", "metatarsal", "toes")
_UP = 1  # index of the vertical (y) axis
# d**1.5 is evaluated as d*sqrt(d + floor): the softplus underflows to exactly 0 far above the
# ground (> ~15 cm), where d**1.5 would have an infinite second derivative (0 * inf = NaN in a
# Hessian). The floor (m) changes the force by a relative floor/(2 d) < 1e-11 in contact.
_HERTZ_SQRT_FLOOR_M = 1e-15


# ----- parameters --------------------------------------------------------------------------

@dataclass(frozen=True)
class FootUnitParameters:
    """One foot-unit group: stiffness N/m, damping s/m, resting length m, friction coefficient."""

    stiffness: float
    damping: float
    resting_length: float
    friction: float


@dataclass(frozen=True)
class CrutchTipParameters:
    """Crutch tip: Hertz stiffness N/m^1.5, hysteresis damping s/m, friction coefficient."""

    stiffness: float
    damping: float
    friction: float


@dataclass(frozen=True)
class SmoothingParameters:
    """Smoothing constants: softplus sharpness 1/m and (dimensionless), v_ref m/s, slip eps m/s."""

    penetration_sharpness: float
    damping_sharpness: float
    friction_reference_velocity: float
    slip_epsilon: float


def _raw_parameters() -> dict[str, Any]:
    """Parsed ``models/contact/parameters.json`` (shared cache; do not mutate)."""
    return load_json("contact/parameters.json")


@lru_cache(maxsize=None)  # frozen, from a file read once: the check calls these per point
def foot_unit_parameters(group: str) -> FootUnitParameters:
    """Parameters of a foot-unit group ('heel', 'midfoot', 'metatarsal', 'toes')."""
    groups = _raw_parameters()["foot_units"]["groups"]
    if group not in groups:
        raise ValueError(f"unknown foot-unit group {group!r}; expected one of {sorted(groups)}")
    g = groups[group]
    return FootUnitParameters(stiffness=float(g["stiffness_n_per_m"]), damping=float(g["damping_s_per_m"]),
                              resting_length=float(g["resting_length_m"]),
                              friction=float(g["friction_coefficient"]))


@lru_cache(maxsize=None)  # frozen, from a file read once: the check calls these per point
def crutch_tip_parameters() -> CrutchTipParameters:
    """Parameters of the crutch-tip sphere contact (the radius is a device parameter)."""
    t = _raw_parameters()["crutch_tip"]
    return CrutchTipParameters(stiffness=float(t["stiffness_n_per_m1_5"]), damping=float(t["damping_s_per_m"]),
                               friction=float(t["friction_coefficient"]))


@lru_cache(maxsize=None)  # frozen, from a file read once: the check calls these per point
def smoothing_parameters() -> SmoothingParameters:
    """Smoothing constants shared by all contacts."""
    s = _raw_parameters()["smoothing"]
    return SmoothingParameters(penetration_sharpness=float(s["penetration_softplus_sharpness_per_m"]),
                               damping_sharpness=float(s["damping_softplus_sharpness"]),
                               friction_reference_velocity=float(s["friction_reference_velocity_m_per_s"]),
                               slip_epsilon=float(s["slip_velocity_epsilon_m_per_s"]))


# ----- smooth building blocks (SX in, SX out) ------------------------------------------------

def softplus(x: ca.SX, sharpness: float) -> ca.SX:
    """Smooth max(x, 0) = log(1 + exp(b x)) / b, overflow-free on both sides; units of x."""
    bx = sharpness * x
    # Both branches are the same analytic function; the split only avoids exp overflow.
    return ca.if_else(bx > 0, bx + ca.log1p(ca.exp(-bx)), ca.log1p(ca.exp(bx))) / sharpness


def smooth_penetration(depth: ca.SX, smoothing: SmoothingParameters) -> ca.SX:
    """Penetration depth made positive and C-infinity (m): softplus of the signed depth."""
    return softplus(depth, smoothing.penetration_sharpness)


def damping_factor(rate_term: ca.SX, smoothing: SmoothingParameters) -> ca.SX:
    """Smooth max(1 + rate_term, 0): the dissipative multiplier, never negative so contact never pulls."""
    return softplus(1.0 + rate_term, smoothing.damping_sharpness)


def friction_force(normal_force: ca.SX, v: ca.SX, mu: float, smoothing: SmoothingParameters) -> ca.SX:
    """Tangential force (N, world x and z) -mu*Fn*tanh(|v_t|/v_ref) * v_t/|v_t| against the slip."""
    vx, vz = v[0], v[2]
    slip = ca.sqrt(vx**2 + vz**2 + smoothing.slip_epsilon**2)  # smooth |v_t| > 0, m/s
    scale = -mu * normal_force * ca.tanh(slip / smoothing.friction_reference_velocity) / slip
    return ca.vertcat(scale * vx, scale * vz)


def _assemble(normal_force: ca.SX, tangential: ca.SX) -> ca.SX:
    """World force vector [Ft_x, Fn, Ft_z] (N) from the normal and tangential parts."""
    return ca.vertcat(tangential[0], normal_force, tangential[1])


def foot_unit_normal_force(p: ca.SX, v: ca.SX, par: FootUnitParameters, smoothing: SmoothingParameters) -> ca.SX:
    """Smoothed k*d*(1 + c*d_dot) (N) of a sole point at height p_y moving vertically at v_y."""
    depth = par.resting_length - p[_UP]
    depth_rate = -v[_UP]
    return par.stiffness * smooth_penetration(depth, smoothing) * damping_factor(par.damping * depth_rate, smoothing)


def crutch_tip_normal_force(p: ca.SX, v: ca.SX, radius: float, par: CrutchTipParameters,
                            smoothing: SmoothingParameters) -> ca.SX:
    """Smoothed Hunt-Crossley K*d^1.5*(1 + 1.5*c*d_dot) (N) of a sphere with centre height p_y."""
    depth = radius - p[_UP]
    depth_rate = -v[_UP]
    d = smooth_penetration(depth, smoothing)
    elastic = par.stiffness * d * ca.sqrt(d + _HERTZ_SQRT_FLOOR_M)
    return elastic * damping_factor(1.5 * par.damping * depth_rate, smoothing)


# ----- public CasADi functions (built once) ------------------------------------------------------

def _symbols() -> tuple[ca.SX, ca.SX]:
    """SX inputs p (3x1 position, m) and v (3x1 velocity, m/s)."""
    return ca.SX.sym("p", 3), ca.SX.sym("v", 3)


@lru_cache(maxsize=None)
def foot_unit_force_function(group: str) -> ca.Function:
    """casadi.Function (p[3] m, v[3] m/s) -> F[3] N: ground force on a foot unit of this group."""
    par, smoothing = foot_unit_parameters(group), smoothing_parameters()
    p, v = _symbols()
    fn = foot_unit_normal_force(p, v, par, smoothing)
    force = _assemble(fn, friction_force(fn, v, par.friction, smoothing))
    return ca.Function(f"foot_unit_force_{group}", [p, v], [force], ["p", "v"], ["F"])


@lru_cache(maxsize=None)
def crutch_tip_force_function(tip_radius_m: float) -> ca.Function:
    """casadi.Function (p[3] sphere centre m, v[3] m/s) -> F[3] N: ground force on a crutch tip.

    ``v`` is used both for the penetration rate (its y part) and as the slip velocity (x, z):
    pass the velocity of the sphere's lowest material point if the crutch's rotation matters
    (its y part equals the centre's), else the centre velocity.
    """
    radius = float(tip_radius_m)
    if not radius > 0.0:
        raise ValueError(f"crutch tip radius must be positive, got {tip_radius_m!r} m")
    par, smoothing = crutch_tip_parameters(), smoothing_parameters()
    p, v = _symbols()
    fn = crutch_tip_normal_force(p, v, radius, par, smoothing)
    force = _assemble(fn, friction_force(fn, v, par.friction, smoothing))
    return ca.Function("crutch_tip_force", [p, v], [force], ["p", "v"], ["F"])


def crutch_tip_contact_point(p: Any, tip_radius_m: float) -> Any:
    """Point where the tip force acts (m): the sphere's lowest point, centre minus r along y."""
    if isinstance(p, (ca.SX, ca.MX, ca.DM)):
        return p - ca.DM([0.0, tip_radius_m, 0.0])
    return np.asarray(p, dtype=float).reshape(3) - np.array([0.0, tip_radius_m, 0.0])


# ----- numeric helpers -----------------------------------------------------------------------------

def _vec3(x: Any) -> np.ndarray:
    """A length-3 float array from any 3-vector-like input."""
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"expected a 3-vector, got shape {np.shape(x)}")
    return arr


def _softplus_np(x: np.ndarray | float, sharpness: float) -> np.ndarray:
    """numpy softplus log(1 + exp(b x)) / b, overflow-free (units of x)."""
    bx = sharpness * np.asarray(x, dtype=float)
    return np.where(bx > 0, bx + np.log1p(np.exp(-np.abs(bx))), np.log1p(np.exp(np.minimum(bx, 0.0)))) / sharpness


def _with_friction_np(normal: float, v: np.ndarray, mu: float, smoothing: SmoothingParameters) -> np.ndarray:
    """[Ft_x, Fn, Ft_z] (N): the normal force and the smooth Coulomb friction against the slip (numpy)."""
    slip = np.sqrt(v[0] ** 2 + v[2] ** 2 + smoothing.slip_epsilon ** 2)
    scale = -mu * normal * np.tanh(slip / smoothing.friction_reference_velocity) / slip
    return np.array([scale * v[0], normal, scale * v[2]])


def foot_unit_force(group: str, p: Any, v: Any) -> np.ndarray:
    """Ground force (N, world, shape (3,)) on a foot unit at position p (m) with velocity v (m/s).

    Plain numpy from the parameters, independent of the CasADi graph the OCP uses (same smooth law)."""
    p, v = _vec3(p), _vec3(v)
    par, sm = foot_unit_parameters(group), smoothing_parameters()
    depth = _softplus_np(par.resting_length - p[_UP], sm.penetration_sharpness)
    normal = float(par.stiffness * depth * _softplus_np(1.0 + par.damping * -v[_UP], sm.damping_sharpness))
    return _with_friction_np(normal, v, par.friction, sm)


def crutch_tip_force(radius: float, p: Any, v: Any) -> np.ndarray:
    """Ground force (N, world, shape (3,)) on a crutch tip of radius r (m), centre p, velocity v.

    Plain numpy from the parameters, independent of the CasADi graph the OCP uses (same smooth law)."""
    radius = float(radius)
    if not radius > 0.0:
        raise ValueError(f"crutch tip radius must be positive, got {radius!r} m")
    p, v = _vec3(p), _vec3(v)
    par, sm = crutch_tip_parameters(), smoothing_parameters()
    d = _softplus_np(radius - p[_UP], sm.penetration_sharpness)
    elastic = par.stiffness * d * np.sqrt(d + _HERTZ_SQRT_FLOOR_M)
    normal = float(elastic * _softplus_np(1.0 + 1.5 * par.damping * -v[_UP], sm.damping_sharpness))
    return _with_friction_np(normal, v, par.friction, sm)
