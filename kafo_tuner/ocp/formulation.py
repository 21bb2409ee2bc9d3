"""The problem a prediction solves, as the user chooses it: cost terms and weights, how the cost integral is
normalised, and how far the gait's timing may move from the patient's locked-knee walk.

The default is the study's (seed 004, Eq. 2 and Methods): the integral over the cycle of lumbar power,
segment angular momentum and knee motor torque, plus 0.01 x (jerk + torque change), with its tracking terms and
a trip-risk term of ours (docs/method.md); cycle duration, stride and relative phase durations free within the
observed walk's values +- a tolerance.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .problem import COST_TERMS, DEFAULT_COST

DEFAULT_TIMING_TOLERANCE = 0.2


class Formulation(BaseModel):
    """Cost and timing freedom of the prediction problem."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    cost: dict[str, float] = Field(default_factory=lambda: dict(DEFAULT_COST),
                                   description="Cost term -> weight (terms: " + ", ".join(COST_TERMS) + ").")
    cost_mode: Literal["integral", "per_distance", "mean"] = Field(
        "integral", description="The cost integral as is (the study's), per metre walked, or per second.")
    timing_tolerance: float = Field(
        DEFAULT_TIMING_TOLERANCE, ge=0.02, le=0.5,
        description="Cycle duration, stride and walking speed free within the observed walk's values +- this "
                    "fraction; each phase's duration within its share of the cycle +- this fraction on top.")

    @field_validator("cost")
    @classmethod
    def _known_terms(cls, v: dict[str, float]) -> dict[str, float]:
        unknown = sorted(set(v) - set(COST_TERMS))
        if unknown:
            raise ValueError(f"unknown cost terms {unknown}; known: {', '.join(COST_TERMS)}")
        if any(w < 0 for w in v.values()) or not any(w > 0 for w in v.values()):
            raise ValueError("cost weights must be >= 0 with at least one above 0")
        return v

    def key(self) -> dict:
        """What of it changes the solution (for cache keys)."""
        return self.model_dump()


DEFAULT_FORMULATION = Formulation()
