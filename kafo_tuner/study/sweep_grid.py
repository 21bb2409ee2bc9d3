"""A sweep's grid of knee settings: the values to combine, each combination planned with its trajectory or the
reason it is invalid, and the thresholds its results are judged by."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..gait.knee import KneeTrajectory, PerLegKnee

PARAMETERS: tuple[str, ...] = ("k_a", "k_s", "k_w", "t_c")
MAX_SETTINGS = 48
# k_a has no device default; 30 deg (mid-range of the study's 20-50 deg) is used when only others are swept.
KNEE_DEFAULTS: dict[str, float] = {"k_a": 30.0, **{p: float(KneeTrajectory.model_fields[p].default)
                                                   for p in ("k_s", "k_w", "t_c")}}
_UNITS = {"k_a": "deg", "k_s": "", "k_w": "", "t_c": "s"}
DEFAULT_PATTERN = "four_point_alternating"
# meshes a sweep offers: coarse = quick preview; fine = every default interval halved (several minutes a setting);
# dense_support = four times the intervals per multiple support (the mesh study's, with symmetric and tolerance 1e-8)
# dense_support_fine = dense_support halved; dense_swing_fine = more intervals in the leg swings and after each
# strike, the clinician's, mesh-converged for formulation 4 (docs/mesh.md); dense_swing, the mesh it halves (a route
# of its locked knee's further start), is not offered
MESHES = ("default", "coarse", "fine", "dense_support", "dense_support_fine", "dense_swing_fine")

class LegGrid(BaseModel):
    """Values to try per knee-trajectory parameter; omitted parameters keep their default value."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    k_a: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description="Maximum knee flexion values, degrees (0 to 90; 30 if omitted).")
    k_s: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Peak displacement values (default {KNEE_DEFAULTS['k_s']}).")
    k_w: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Peak width values (default {KNEE_DEFAULTS['k_w']}).")
    t_c: list[float] | None = Field(None, max_length=MAX_SETTINGS,
                                    description=f"Flexion-extension durations, s (default {KNEE_DEFAULTS['t_c']}).")

    @field_validator(*PARAMETERS)
    @classmethod
    def _non_empty_distinct(cls, values: list[float] | None) -> list[float] | None:
        if values is None:
            return None
        if not values:
            raise ValueError("list is empty: give at least one value or leave the parameter out")
        if len(set(values)) != len(values):
            dup = sorted({v for v in values if values.count(v) > 1})
            raise ValueError(f"values must be distinct, {', '.join(f'{v:g}' for v in dup)} given more than once")
        return values

    @property
    def given(self) -> list[str]:
        return [p for p in PARAMETERS if getattr(self, p) is not None]

    def values(self) -> dict[str, list[float]]:
        """Every parameter's values, defaults filled in for omitted ones."""
        return {p: list(getattr(self, p)) if getattr(self, p) is not None else [float(KNEE_DEFAULTS[p])]
                for p in PARAMETERS}

    def _swept(self) -> list[str]:
        """Parameters that take more than one value; for a single setting k_a and any non-default value."""
        multi = [p for p in self.given if len(getattr(self, p)) > 1]
        if multi:
            return multi
        return [p for p in self.given if p == "k_a" or getattr(self, p)[0] != KNEE_DEFAULTS[p]] or self.given

    @property
    def combinations(self) -> int:
        """Settings of this leg alone."""
        return math.prod(len(v) for v in LegGrid.values(self).values())


class SweepGrid(LegGrid):
    """Knee settings to try: the product of the listed values, the same trajectory on both legs.

    With ``left`` given, the top-level lists are the right leg's and ``left`` lists the left leg's
    values: every right setting is combined with every left setting (one trajectory per leg).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              json_schema_extra={"examples": [{"k_a": [20, 30, 40, 50]},
                                                              {"k_a": [30, 40], "t_c": [0.6, 0.7]},
                                                              {"k_a": [30, 40], "left": {"k_a": [20]}}]})

    left: LegGrid | None = Field(None, description="The left leg's values, when its trajectory differs from the "
                                                   "right leg's; the top-level lists are then the right leg's.")

    @model_validator(mode="after")
    def _size(self) -> "SweepGrid":
        if not self.given:
            raise ValueError(f"grid is empty: give a list of values for at least one of {', '.join(PARAMETERS)}")
        if self.left is not None and not self.left.given:
            raise ValueError(f"left grid is empty: give values for at least one of {', '.join(PARAMETERS)}")
        n = self.size
        if n > MAX_SETTINGS:
            raise ValueError(f"grid has {n} settings (product of the list lengths); at most {MAX_SETTINGS} allowed")
        return self

    @property
    def per_leg(self) -> bool:
        return self.left is not None

    def values(self) -> dict[str, list[float]]:
        """Every parameter's values (defaults filled in); per leg, the left leg's under ``left_<name>``."""
        out = super().values()
        if self.left is not None:
            out.update({f"left_{p}": v for p, v in self.left.values().items()})
        return out

    @property
    def swept(self) -> list[str]:
        """Parameters that take more than one value (the left leg's as ``left_<name>``)."""
        if self.left is None:
            return self._swept()
        right = [p for p in self.given if len(getattr(self, p)) > 1]
        left = [f"left_{p}" for p in self.left.given if len(getattr(self.left, p)) > 1]
        return right + left or self._swept() + [f"left_{p}" for p in self.left._swept()]

    @property
    def size(self) -> int:
        """Number of settings."""
        return self.combinations * (self.left.combinations if self.left is not None else 1)


@dataclass(frozen=True)
class PlannedSetting:
    """One grid point: its parameters and either a valid trajectory or the reason it is invalid."""

    index: int
    label: str
    parameters: dict[str, float]
    knee: KneeTrajectory | PerLegKnee | None
    error: str | None


def _fmt(p: str, v: float) -> str:
    base = p.removeprefix("left_")
    return f"{base}={v:g}{' ' + _UNITS[base] if _UNITS[base] else ''}"


def _validation_message(err: ValidationError) -> str:
    return "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors())


def _trajectory(params: Mapping[str, float]) -> tuple[KneeTrajectory | None, str | None]:
    try:
        return KneeTrajectory(**params), None
    except ValidationError as err:
        return None, _validation_message(err)


def expand_grid(grid: SweepGrid | Mapping[str, Any]) -> list[PlannedSetting]:
    """The grid's settings in order (last parameter fastest), invalid ones carrying their reason."""
    grid = grid if isinstance(grid, SweepGrid) else SweepGrid.model_validate(
        {k: (dict(v) if isinstance(v, Mapping) else list(v)) for k, v in dict(grid).items()})
    swept = grid.swept
    right_combos = [dict(zip(PARAMETERS, map(float, c)))
                    for c in itertools.product(*(LegGrid.values(grid)[p] for p in PARAMETERS))]
    if grid.left is None:
        out = []
        for index, params in enumerate(right_combos):
            knee, error = _trajectory(params)
            out.append(PlannedSetting(index, ", ".join(_fmt(p, params[p]) for p in swept), params, knee, error))
        return out
    left_combos = [dict(zip(PARAMETERS, map(float, c)))
                   for c in itertools.product(*(grid.left.values()[p] for p in PARAMETERS))]
    shown_r = [p for p in swept if not p.startswith("left_")] or ["k_a"]
    shown_l = [p.removeprefix("left_") for p in swept if p.startswith("left_")] or ["k_a"]
    out = []
    for index, (r, l) in enumerate(itertools.product(right_combos, left_combos)):
        (kr, er), (kl, el) = _trajectory(r), _trajectory(l)
        error = "; ".join(f"{side} leg: {e}" for side, e in (("right", er), ("left", el)) if e) or None
        label = (f"right {', '.join(_fmt(p, r[p]) for p in shown_r)} / "
                 f"left {', '.join(_fmt(p, l[p]) for p in shown_l)}")
        params = {**r, **{f"left_{p}": v for p, v in l.items()}}
        knee = PerLegKnee(right=kr, left=kl) if error is None else None
        out.append(PlannedSetting(index, label, params, knee, error))
    return out


def require_valid(grid: SweepGrid | Mapping[str, Any]) -> list[PlannedSetting]:
    """The grid's settings; ValueError naming the rule if any setting is not a valid trajectory."""
    plans = expand_grid(grid)
    bad = [p for p in plans if p.error]
    if bad:
        by_reason: dict[str, list[str]] = {}
        for p in bad:
            by_reason.setdefault(str(p.error), []).append(p.label)
        parts = []
        for reason, labels in list(by_reason.items())[:3]:
            shown = ", ".join(labels[:3]) + (f" and {len(labels) - 3} more" if len(labels) > 3 else "")
            parts.append(f"{reason} (settings {shown})")
        raise ValueError(f"{len(bad)} of {len(plans)} settings are not valid knee trajectories: " + "; ".join(parts))
    return plans


class Thresholds(BaseModel):
    """Warning thresholds (do not change predictions, only how they are judged)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    clearance_min_m: float = Field(0.02, ge=0.0, le=0.2,
                                   description="Warn when a foot clearance is below this, m (default 0.02).")
    motor_limit_fraction: float = Field(0.98, gt=0.0, le=1.0,
                                        description="Warn when the knee motor's peak reaches this fraction of "
                                                    "its limit (default 0.98).")
