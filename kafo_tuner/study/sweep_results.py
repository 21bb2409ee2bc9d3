"""What a sweep reports: one ``SettingResult`` per prediction, the ``Recommendation`` and the whole
``SweepResult`` (JSON-serialisable), and its progress events."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, Field

from ..gait.measures import ClinicalMeasures
from ..ocp.settings import SolveSettings
from ..model.subject import Device, Subject
from .sweep_grid import Thresholds

BASELINE_LABEL = "locked"

class SweepWarning(BaseModel):
    """A finding the physiotherapist must see next to the setting."""

    code: Literal["invalid_setting", "solve_failed", "not_converged", "infeasible", "check_failed",
                  "motor_at_limit", "low_clearance", "baseline_unavailable", "left_coarser_optimum"]
    message: str


SettingStatus = Literal["solved", "not_converged", "infeasible", "invalid", "failed", "cancelled"]


class StartRecord(BaseModel):
    """One solve of a setting from one start (``restarts``): where it started and which optimum it reached."""

    start: str = Field(..., description="'reference' (the stored reference cycle), 'locked' or a setting's label.")
    status: SettingStatus
    converged: bool | None = None
    usable: bool | None = Field(None, description="Converged and passed the dynamic-consistency check.")
    objective: float | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    measures: ClinicalMeasures | None = None
    kept: bool = Field(False, description="The lowest objective of the usable solves: the setting's result.")
    error: str | None = None


class SettingResult(BaseModel):
    """Outcome of one prediction of the sweep (the locked-knee baseline or a grid setting)."""

    index: int | None = Field(..., description="Position in the grid; null for the locked-knee baseline.")
    label: str
    parameters: dict[str, float] | None = Field(..., description="k_a (deg), k_s, k_w, t_c (s); null when locked.")
    status: SettingStatus
    converged: bool | None = None
    solver_status: str | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    measures: ClinicalMeasures | None = None
    change: dict[str, Any] | None = Field(None, description="ClinicalMeasures.change_against(locked knee).")
    knee_peak_torque_nm: float | None = None
    knee_torque_limit_nm: float | None = None
    crutch_peak_load_bw: float | None = None
    warnings: list[SweepWarning] = Field(default_factory=list)
    error: str | None = None
    prediction_id: str | None = Field(None, description="Content hash of the stored prediction.")
    from_cache: bool = False
    warm_start_from: str | None = None
    solved_on: str | None = Field(None, description="Where it was solved: 'process:host:pid' or 'dask:address'.")
    starts: list[StartRecord] = Field(default_factory=list, description=(
        "With restarts, or when a first solve stopped unconverged and the setting was solved again from a "
        "second start: every start this setting was solved from, the kept one marked."))
    spread: dict[str, float] | None = Field(None, description=(
        "With restarts: largest minus smallest value of each measure over the usable starts, by "
        "ClinicalMeasures.flat names, in their units (m, steps/min, deg)."))
    intervals: dict[str, list[float]] | None = Field(None, description=(
        "Each measure's interval [low, high] by ClinicalMeasures.flat names: over the usable starts whose objective "
        "is within OBJECTIVE_MARGIN of the best, widened to at least MEASURE_FLOOR of the kept value each way."))
    bound_limited: list[str] = Field(default_factory=list, description=(
        "Measures (ClinicalMeasures.flat names) that an active bound of the formulation decides: artefacts, "
        "left out of the score."))
    active_bounds: list[dict[str, Any]] = Field(default_factory=list, description="Prediction.active_bounds.")
    cost_shares: dict[str, float | None] | None = Field(None, description=(
        "Each cost term's share of the kept solution's objective (weighted, scaled, normalised)."))


class Recommendation(BaseModel):
    """The recommended setting and why (the rule is always shown)."""

    label: str | None = Field(..., description="Recommended setting's label, 'locked', or null if none.")
    index: int | None = None
    parameters: dict[str, float] | None = None
    rule: str
    reason: str
    scores: dict[str, float | None] = Field(default_factory=dict, description="Score per label, %; null = ineligible.")
    score_intervals: dict[str, list[float]] = Field(default_factory=dict, description=(
        "Score interval [low, high] per eligible label, %, from the measures' intervals and the baseline's."))
    indistinguishable: list[str] = Field(default_factory=list, description=(
        "Labels whose score intervals overlap the best one's: the model cannot tell them apart."))
    ineligible: dict[str, str] = Field(default_factory=dict, description="Why a setting was not eligible.")


class SweepResult(BaseModel):
    """Everything a sweep found, JSON-serialisable."""

    subject: Subject
    device: Device
    pattern: str
    mesh: str
    grid: dict[str, list[float]]
    swept: list[str]
    thresholds: Thresholds
    baseline: SettingResult
    settings: list[SettingResult]
    recommendation: Recommendation
    version: dict[str, str]
    wall_time_s: float
    cancelled: bool = False
    symmetric: bool = False  # every prediction solved over half the cycle, the other half its mirror image
    tolerance: float | None = None  # IPOPT's tolerance when not the library's (1e-4)
    solve_settings: SolveSettings = Field(default_factory=SolveSettings)  # how every prediction was solved
    preview: bool = False  # solved coarser or looser than the clinician path (SolveSettings.is_preview): not for decisions

    def find(self, label: str | int) -> SettingResult:
        """The baseline ('locked'/'baseline') or a setting by grid index (int or digit string)."""
        if label in (BASELINE_LABEL, "baseline"):
            return self.baseline
        try:
            index = int(label)
        except (TypeError, ValueError):
            raise KeyError(f"unknown setting {label!r}: use 'baseline' or a grid index") from None
        for s in self.settings:
            if s.index == index:
                return s
        raise KeyError(f"no setting with index {index} (grid has {len(self.settings)})")


@dataclass
class SweepEvent:
    """Progress report: predictions done of total, plus what just happened."""

    kind: Literal["started", "iteration", "finished"]
    done: int
    total: int
    label: str
    setting: SettingResult | None = None
    iteration: int | None = None
