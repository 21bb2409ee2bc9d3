"""The active KAFO's knee flexion-extension trajectory during a leg's swing (DESIGN.md section 4).

After the stance-to-swing transition the orthosis drives the knee through one flexion and one
extension (Equation 1 of the KAFO study, seed 004). With ``s = t / t_c``::

    phi(s)   = 2*pi*s - k_s*sin(pi*s) - k_w*sin(2*pi*s)
    theta(t) = k_a/2 * (1 - cos(phi(t / t_c)))        0 <= t <= t_c

and the knee is locked at 0 in stance and once ``t > t_c``. The knee is at maximum flexion
``k_a`` where ``phi = pi``. ``k_s`` moves that peak (``phi(1/2) = pi - k_s``: a negative value
brings it forward) and ``k_w`` changes how quickly the phase passes through the peak
(``dphi/ds = 2*pi*(1 + k_w)`` at mid-duration: a negative value keeps the knee near the peak
longer).

The shape has a single peak only while the phase rises monotonically from 0 to 2*pi. In terms of
``c = cos(pi*s)``, which covers [-1, 1] once as ``s`` covers [0, 1],

    dphi/ds = 2*pi*(1 + k_w) - pi*k_s*c - 4*pi*k_w*c**2,

a quadratic, so its minimum over the swing is found exactly: at the ends (``s = 0``: ``2*pi -
pi*k_s - 2*pi*k_w``; ``s = 1``: ``2*pi + pi*k_s - 2*pi*k_w``) or, for ``k_w < 0``, at the vertex
``c = -k_s / (8*k_w)`` if it lies inside. Settings where the minimum is not positive are refused.

Units: ``k_a`` is given in degrees (as on the device's interface); every trajectory method returns
radians, rad/s and rad/s^2.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy.optimize import brentq

from ..data import load_json

_DEFAULTS = load_json("devices/knee_trajectory_defaults.json")
_FIELD_ORDER = ("k_a", "k_s", "k_w", "t_c")
DEFAULT_KNEE_CYCLE_S = float(_DEFAULTS["t_c"])  # the default trajectory's t_c; the locked knee's mesh is split by it
_K_A_MAX_DEG = 90.0
_T_C_MAX_S = 3.0


def _phase_rate_minimum(k_s: float, k_w: float) -> tuple[float, float]:
    """Exact minimum of dphi/ds over s in [0, 1] and the s where it occurs."""
    two_pi = 2.0 * math.pi
    candidates = [
        (two_pi - math.pi * k_s - two_pi * k_w, 0.0),  # s = 0 (c = +1)
        (two_pi + math.pi * k_s - two_pi * k_w, 1.0),  # s = 1 (c = -1)
    ]
    if k_w < 0.0:  # convex in c: the vertex may be the minimum
        c_star = -k_s / (8.0 * k_w)
        if -1.0 < c_star < 1.0:
            value = two_pi * (1.0 + k_w) - math.pi * k_s * c_star - 4.0 * math.pi * k_w * c_star**2
            candidates.append((value, math.acos(c_star) / math.pi))
    return min(candidates)


class KneeTrajectory(BaseModel):
    """One knee-trajectory setting of the active KAFO; ``KneeTrajectory(30)`` or ``(30, k_s, k_w, t_c)``.

    Defaults for ``k_s``, ``k_w`` and ``t_c`` are read from
    ``models/devices/knee_trajectory_defaults.json`` (its ``_source`` explains them).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              json_schema_extra={"examples": [
                                  {"k_a": 30.0, "k_s": _DEFAULTS["k_s"], "k_w": _DEFAULTS["k_w"],
                                   "t_c": _DEFAULTS["t_c"]}]})

    k_a: float = Field(..., title="Maximum knee flexion (deg)",
                       description="Maximum knee flexion during swing, degrees (0 to 90; 0 = locked knee).",
                       json_schema_extra={"minimum": 0.0, "maximum": _K_A_MAX_DEG})
    k_s: float = Field(_DEFAULTS["k_s"], title="Peak displacement k_s",
                       description="Peak displacement (flexion/extension duration ratio), dimensionless; "
                                   "negative brings the peak earlier.")
    k_w: float = Field(_DEFAULTS["k_w"], title="Peak width k_w",
                       description="Peak width, dimensionless; negative keeps the knee near the peak longer.")
    t_c: float = Field(_DEFAULTS["t_c"], title="Flexion-extension duration (s)",
                       description="Duration of the flexion-extension cycle from swing start, s (0 < t_c <= 3); "
                                   "the leg's swing must last at least t_c.",
                       json_schema_extra={"exclusiveMinimum": 0.0, "maximum": _T_C_MAX_S})

    def __init__(self, *args: Any, **data: Any) -> None:
        if len(args) > len(_FIELD_ORDER):
            raise TypeError(f"KneeTrajectory takes at most {len(_FIELD_ORDER)} positional arguments "
                            f"{_FIELD_ORDER}, got {len(args)}")
        for name, value in zip(_FIELD_ORDER, args):
            if name in data:
                raise TypeError(f"KneeTrajectory got two values for {name!r} (positional and keyword)")
            data[name] = value
        super().__init__(**data)

    # ----------------------------------------------------------------- validation
    @field_validator("k_a")
    @classmethod
    def _check_k_a(cls, value: float) -> float:
        if not 0.0 <= value <= _K_A_MAX_DEG:
            raise ValueError(f"k_a={value:g} deg: maximum knee flexion must lie in [0, {_K_A_MAX_DEG:g}] degrees")
        return value

    @field_validator("t_c")
    @classmethod
    def _check_t_c(cls, value: float) -> float:
        if not 0.0 < value <= _T_C_MAX_S:
            raise ValueError(f"t_c={value:g} s: flexion-extension duration must satisfy 0 < t_c <= {_T_C_MAX_S:g} s")
        return value

    @model_validator(mode="after")
    def _check_single_peak(self) -> "KneeTrajectory":
        rate, s_min = _phase_rate_minimum(self.k_s, self.k_w)
        if not rate > 0.0:
            need = "need dphi/ds > 0 on the whole swing: |k_s| < 2*(1 - k_w) at the ends"
            if 0.0 < s_min < 1.0:
                need = ("need dphi/ds > 0 on the whole swing: for k_w < 0 with an interior minimum "
                        "that means k_s**2 < 32*|k_w|*(1 + k_w), and |k_s| < 2*(1 - k_w) at the ends")
            raise ValueError(
                f"k_s={self.k_s:g}, k_w={self.k_w:g}: knee phase is not monotonic "
                f"(dphi/ds = {rate:.4g} at s={s_min:.3g}), the trajectory would have more than one peak; "
                f"{need}")
        return self

    # ----------------------------------------------------------------- constructors / properties
    @classmethod
    def locked(cls) -> "KneeTrajectory":
        """The locked knee (k_a = 0; theta is 0 throughout)."""
        return cls(k_a=0.0)

    @property
    def is_locked(self) -> bool:
        return self.k_a == 0.0

    @property
    def k_a_rad(self) -> float:
        """Maximum knee flexion in radians."""
        return math.radians(self.k_a)

    @property
    def phase_rate_margin(self) -> float:
        """Minimum of dphi/ds over the swing (positive for every accepted setting)."""
        return _phase_rate_minimum(self.k_s, self.k_w)[0]

    @property
    def peak_time_s(self) -> float:
        """Time after swing start at which the knee reaches k_a (where phi = pi), s."""
        s_peak = brentq(lambda s: self._phi(s) - math.pi, 0.0, 1.0, xtol=1e-15, rtol=4 * np.finfo(float).eps)
        return s_peak * self.t_c

    # ----------------------------------------------------------------- phase (works for floats, numpy and CasADi)
    def _phi(self, s, sin=np.sin):
        return 2.0 * math.pi * s - self.k_s * sin(math.pi * s) - self.k_w * sin(2.0 * math.pi * s)

    def _dphi_ds(self, s, cos=np.cos):
        return (2.0 * math.pi - self.k_s * math.pi * cos(math.pi * s)
                - 2.0 * math.pi * self.k_w * cos(2.0 * math.pi * s))

    def _d2phi_ds2(self, s, sin=np.sin):
        return (self.k_s * math.pi**2 * sin(math.pi * s)
                + 4.0 * math.pi**2 * self.k_w * sin(2.0 * math.pi * s))

    def _theta_expr(self, t, sin, cos):
        s = t / self.t_c
        return 0.5 * self.k_a_rad * (1.0 - cos(self._phi(s, sin)))

    def _theta_dot_expr(self, t, sin, cos):
        s = t / self.t_c
        return 0.5 * self.k_a_rad * sin(self._phi(s, sin)) * self._dphi_ds(s, cos) / self.t_c

    def _theta_ddot_expr(self, t, sin, cos):
        s = t / self.t_c
        phi = self._phi(s, sin)
        rate = self._dphi_ds(s, cos)
        return 0.5 * self.k_a_rad * (cos(phi) * rate**2 + sin(phi) * self._d2phi_ds2(s, sin)) / self.t_c**2

    # ----------------------------------------------------------------- numeric (vectorised, 0 outside the swing cycle)
    def _numeric(self, expr, t):
        t_arr = np.asarray(t, dtype=float)
        inside = (t_arr >= 0.0) & (t_arr <= self.t_c)
        out = np.where(inside, expr(np.where(inside, t_arr, 0.0), np.sin, np.cos), 0.0)
        return float(out) if out.ndim == 0 else out

    def theta(self, t):
        """Knee flexion angle, rad, at time(s) ``t`` after swing start (0 outside [0, t_c])."""
        return self._numeric(self._theta_expr, t)

    def theta_dot(self, t):
        """Knee flexion velocity, rad/s (0 outside [0, t_c])."""
        return self._numeric(self._theta_dot_expr, t)

    def theta_ddot(self, t):
        """Knee flexion acceleration, rad/s^2 (0 outside [0, t_c]; it jumps at t = 0 and t = t_c)."""
        return self._numeric(self._theta_ddot_expr, t)

    # ----------------------------------------------------------------- symbolic (CasADi SX/MX), valid on 0 <= t <= t_c
    def theta_sym(self, t):
        """theta(t) as a CasADi expression of ``t`` (no clamping: valid for 0 <= t <= t_c)."""
        import casadi as ca
        return self._theta_expr(t, ca.sin, ca.cos)

    def theta_dot_sym(self, t):
        """Analytic d theta / dt as a CasADi expression (valid for 0 <= t <= t_c)."""
        import casadi as ca
        return self._theta_dot_expr(t, ca.sin, ca.cos)

    def theta_ddot_sym(self, t):
        """Analytic d2 theta / dt2 as a CasADi expression (valid for 0 <= t <= t_c)."""
        import casadi as ca
        return self._theta_ddot_expr(t, ca.sin, ca.cos)


class PerLegKnee(BaseModel):
    """A separate knee trajectory per leg (``None`` = that knee stays locked), e.g. after an asymmetric injury."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    right: KneeTrajectory | None = Field(None, description="Right knee's trajectory in its swing; null = locked.")
    left: KneeTrajectory | None = Field(None, description="Left knee's trajectory in its swing; null = locked.")

    def side(self, side: str) -> KneeTrajectory | None:
        """The trajectory of side ``'r'`` or ``'l'``."""
        return {"r": self.right, "l": self.left}[side]


KneeSetting = KneeTrajectory | PerLegKnee | None
"""What a prediction imposes on the knees: one trajectory for both legs, one per leg, or locked (None)."""


def knee_for_side(setting: KneeSetting, side: str) -> KneeTrajectory | None:
    """The moving trajectory of one leg (``'r'``/``'l'``) under a setting; None when that knee is locked."""
    knee = setting.side(side) if isinstance(setting, PerLegKnee) else setting
    return None if knee is None or knee.is_locked else knee


def is_locked_setting(setting: KneeSetting) -> bool:
    """True when neither knee moves."""
    return knee_for_side(setting, "r") is None and knee_for_side(setting, "l") is None


def knee_setting_from_dict(data: dict[str, Any] | None) -> KneeSetting:
    """Inverse of ``model_dump`` for either kind of setting (a dict with ``right``/``left`` is per leg)."""
    if not data:
        return None
    if "right" in data or "left" in data:
        return PerLegKnee.model_validate(data)
    return KneeTrajectory.model_validate(data)


def describe_setting(setting: KneeSetting) -> str:
    """Short human description, e.g. 'k_a=30 deg, t_c=0.7 s' or 'right k_a=30 deg, t_c=0.7 s; left locked'."""
    def one(k: KneeTrajectory | None) -> str:
        return "locked" if k is None or k.is_locked else f"k_a={k.k_a:g} deg, t_c={k.t_c:g} s"

    if isinstance(setting, PerLegKnee):
        return f"right {one(setting.right)}; left {one(setting.left)}"
    return "locked knee" if setting is None or setting.is_locked else one(setting)
