"""Request and response bodies of the REST API (pydantic; they make the OpenAPI schema)."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema

from kafo_tuner.ocp.formulation import Formulation
from kafo_tuner.gait.observed import ObservedGait
from kafo_tuner.gait.knee import KneeTrajectory
from kafo_tuner.gait.patterns import available_patterns
from kafo_tuner.ocp.settings import SolveSettings
from kafo_tuner.model.subject import Device, Subject
from kafo_tuner.study.sweep import (DEFAULT_PATTERN, KNEE_DEFAULTS, MAX_SETTINGS, MESHES, LegGrid, SweepGrid, SweepResult,
                              Thresholds, planned_predictions, require_valid)

JobStatusName = Literal["queued", "running", "done", "failed", "cancelled"]
MAX_ITERATIONS = 5000  # per solve; the default is 1,500
STRICT = ConfigDict(strict=True)  # request numbers are JSON numbers: no true/false, no "72"


class SubjectInput(Subject):
    """The patient (request side: strict numbers)."""

    model_config = STRICT


class DeviceInput(Device):
    """Orthosis and crutches (request side: strict numbers)."""

    model_config = STRICT


class ThresholdsInput(Thresholds):
    """When to warn (request side: strict numbers)."""

    model_config = STRICT


def _knee_error(params: dict[str, float]) -> str | None:
    try:
        KneeTrajectory(**params)
    except ValidationError as err:
        return "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors())
    return None


def _check_each_value(values: list[float] | None, field_name: str) -> list[float] | None:
    for i, v in enumerate(values or []):
        error = _knee_error({**KNEE_DEFAULTS, field_name: v})
        if error:
            raise ValueError(f"value {i} ({v:g}) is not allowed: {error}")
    return values


def _document_grid_rules(schema: dict[str, Any]) -> None:
    """Put the per-list rules the validators apply into the JSON schema: non-empty, distinct, k_a in [0, 90],
    t_c > 0. (Rules across values, such as a monotonic knee phase, are checked and reported as 422.)"""
    bounds = {"k_a": {"minimum": 0, "maximum": 90}, "t_c": {"exclusiveMinimum": 0}}
    for name, prop in (schema.get("properties") or {}).items():
        for alt in prop.get("anyOf", ()):
            if alt.get("type") == "array":
                alt.update(minItems=1, uniqueItems=True)
                alt.setdefault("items", {}).update(bounds.get(name, {}))


GRID_TEXT: dict[str, Any] = {
    "description": (f"Values to try per knee-trajectory parameter (Cartesian product, at most {MAX_SETTINGS} "
                    f"settings). Omitted parameters keep their default: k_a {KNEE_DEFAULTS['k_a']:g} deg, "
                    f"k_s {KNEE_DEFAULTS['k_s']:g}, k_w {KNEE_DEFAULTS['k_w']:g}, t_c {KNEE_DEFAULTS['t_c']:g} s. "
                    "Every combination must keep the knee phase monotonic (one flexion peak). With `left`, one "
                    "trajectory per leg."),
    "examples": [{"k_a": [20, 30, 40, 50]}, {"k_a": [30, 40], "t_c": [0.6, 0.7]},
                 {"k_a": [30, 40], "left": {"k_a": [20]}}]}


def _grid_schema(schema: dict[str, Any]) -> None:
    schema.update(GRID_TEXT)
    _document_grid_rules(schema)


class StrictLegGrid(LegGrid):
    """One leg's values, each checked on its own (k_a in [0, 90] deg, t_c > 0)."""

    model_config = ConfigDict(strict=True, json_schema_extra=_document_grid_rules)

    @field_validator("k_a", "t_c")
    @classmethod
    def _each_value(cls, values: list[float] | None, info: Any) -> list[float] | None:
        return _check_each_value(values, info.field_name)


class StrictSweepGrid(SweepGrid):
    """A grid whose every setting must be a valid knee trajectory (the API refuses, not reports)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True,
                              json_schema_extra=lambda schema: _grid_schema(schema))

    left: StrictLegGrid | None = Field(None, description="The left leg's values, when its trajectory differs from "
                                                         "the right leg's; the top-level lists are then the right "
                                                         "leg's (every right setting meets every left setting).")

    @field_validator("k_a", "t_c")
    @classmethod
    def _each_value(cls, values: list[float] | None, info: Any) -> list[float] | None:
        return _check_each_value(values, info.field_name)

    @model_validator(mode="after")
    def _every_setting_valid(self) -> "StrictSweepGrid":
        require_valid(self)
        return self


LEGACY_SETTINGS = ("mesh", "symmetric", "tolerance", "restarts", "max_iterations")


class SettingsInput(SolveSettings):
    """How to solve, as the API offers it: the sweep's meshes, trapezoidal collocation, at most
    ``MAX_ITERATIONS`` per solve; no raw IPOPT options (they can write files)."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    mesh: Literal[MESHES] = Field("default", description=SolveSettings.model_fields["mesh"].description)  # type: ignore[valid-type]
    collocation: Literal["trapezoidal"] = Field("trapezoidal", description="A sweep solves trapezoidal.")
    via_mesh: SkipJsonSchema[None] = None
    max_iterations: int | None = Field(None, ge=1, le=MAX_ITERATIONS, description=(
        f"IPOPT iterations per solve (default 1,500, at most {MAX_ITERATIONS:,}). A knee setting stopped "
        "unconverged is solved once more from the locked knee (or its next neighbour), and both are reported."))
    ipopt_options: SkipJsonSchema[dict[str, float | int | str]] = Field(default_factory=dict)

    @field_validator("ipopt_options")
    @classmethod
    def _no_raw_options(cls, value: dict) -> dict:
        if value:
            raise ValueError("raw IPOPT options are not offered by the API")
        return value

    @field_validator("linear_solver")
    @classmethod
    def _loadable(cls, value: str) -> str:
        from kafo_tuner.ocp.solve import linear_solver_options

        linear_solver_options(value)  # an HSL solver without the site's library: 422 now, not a failed sweep
        return value


class SweepRequest(BaseModel):
    """What to predict: the patient, the devices, the knee settings to try and the crutch pattern."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={"examples": [{
        "subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male", "hip_capacity": 0.8},
        "device": {"knee_motor_peak_torque_nm": 34.0},
        "grid": {"k_a": [20, 30, 40, 50]},
        "pattern": DEFAULT_PATTERN, "settings": {"preset": "preview"}}]})

    subject: SubjectInput
    device: DeviceInput = Field(default_factory=DeviceInput,
                                description="Orthosis and crutches; defaults for omitted fields.")
    grid: StrictSweepGrid
    pattern: str = Field(DEFAULT_PATTERN, description="Crutch gait pattern.",
                         json_schema_extra={"enum": available_patterns() or [DEFAULT_PATTERN]})
    settings: SettingsInput = Field(default_factory=lambda: SettingsInput(preset="clinician"), description=(
        "How every prediction is solved: a preset ('preview', 'clinician', 'study') and any field changed from "
        "it, or fields alone (on the library's defaults: default mesh, whole cycle, tolerance 1e-4). Omitted: the "
        "clinician path. Anything coarser or looser is a preview (``preview`` in the result)."))
    thresholds: ThresholdsInput = Field(default_factory=ThresholdsInput,
                                        description="When to warn (not part of the solve).")
    observed: ObservedGait | None = Field(None, description=(
        "What the clinic measured of the patient's own locked-knee walk with crutches (any subset): the reference "
        "cycle is shaped to it and the timing bounds are centred on it. Omitted: the study's measured walk for the "
        "study's subjects, else a typical SCI crutch gait."))
    formulation: Formulation | None = Field(None, description=(
        "Cost terms and weights, cost mode and timing tolerance; omitted: the study's (integral cost, +-20 %)."))
    recording: str | None = Field(None, pattern=r"^[0-9a-f]{32}$", description=(
        "Id of a recorded locked-knee trial uploaded with POST /v1/recordings: the reference tracks it. Fields "
        "given in ``observed`` are laid over what is measured from it (foot clearance, which it does not give)."))

    @model_validator(mode="before")
    @classmethod
    def _settings_from_top_level(cls, data: Any) -> Any:
        """Requests of API 0.1 (and jobs queued by it) gave the settings at the top level: move them in."""
        if isinstance(data, dict) and any(k in data for k in LEGACY_SETTINGS):
            if "settings" in data:
                raise ValueError(f"give {', '.join(k for k in LEGACY_SETTINGS if k in data)} inside settings")
            data = dict(data)
            data["settings"] = {k: data.pop(k) for k in LEGACY_SETTINGS if k in data}
        return data

    @field_validator("settings")
    @classmethod
    def _symmetric_needs_one_trajectory(cls, value: SettingsInput, info: ValidationInfo) -> SettingsInput:
        grid = info.data.get("grid")
        if value.symmetric and grid is not None and grid.per_leg:
            raise ValueError("a mirrored gait (settings.symmetric) takes one knee trajectory for both legs; "
                             "drop grid.left")
        return value

    @field_validator("pattern")
    @classmethod
    def _known_pattern(cls, value: str) -> str:
        known = available_patterns()
        if value not in known:
            raise ValueError(f"unknown crutch pattern {value!r}; known patterns: {', '.join(known)}")
        return value

    @property
    def total_predictions(self) -> int:
        """Locked-knee baseline plus one per setting, and with restarts their further starts (``planned_predictions``)."""
        return planned_predictions(self.grid.size, self.settings.restarts, self.settings.mesh)


class RecordingCreated(BaseModel):
    """An uploaded recorded trial: its id for ``SweepRequest.recording`` and what was read from it."""

    id: str = Field(..., description="Give it as ``recording`` in a sweep request.")
    source: str = Field(..., description="The file's name.")
    rows: int = Field(..., description="Samples over the cycle.")
    duration_s: float = Field(..., description="The cycle's duration, s.")
    coordinates: list[str] = Field(..., description="The model's coordinates the trial gives (others are held at 0).")
    observed: ObservedGait = Field(..., description="Stride, cadence and hip flexion ROM measured from the trial "
                                                    "(without its samples).")


class Progress(BaseModel):
    """Predictions finished of those to do (the locked-knee baseline counts as one)."""

    done: int = Field(..., ge=0)
    total: int = Field(..., ge=0)
    current: str | None = Field(None, description="What is being solved now.")


class JobLinks(BaseModel):
    """Where to find the job's parts."""

    self: str
    cancel: str
    figures: str
    page: str = Field(..., description="The web dashboard of this job.")


class JobCreated(BaseModel):
    """Answer to a submitted sweep."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10", "status": "queued",
        "url": "/v1/sweeps/3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10", "progress": {"done": 0, "total": 5},
        "links": {"self": "/v1/sweeps/3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10",
                  "cancel": "/v1/sweeps/3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10/cancel",
                  "figures": "/v1/sweeps/3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10/figures",
                  "page": "/?job=3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10"}}]})

    id: str
    status: JobStatusName
    url: str
    progress: Progress
    links: JobLinks


class JobSummary(BaseModel):
    """A job without its results."""

    id: str
    status: JobStatusName
    request: dict[str, Any] = Field(..., description="The submitted sweep request (subject, device, grid, ...).")
    progress: Progress
    error: str | None = Field(None, description="Why the job failed or was cancelled.")
    attempts: int = Field(..., description="Times a service instance started it (more than 1 after a restart).")
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    links: JobLinks


class JobStatus(JobSummary):
    """A job with its request and, once done, its results."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10", "status": "running",
        "progress": {"done": 2, "total": 5, "current": "k_a=30 deg"}, "error": None, "attempts": 1,
        "cancel_requested": False, "created_at": "2025-01-01T10:00:00Z", "started_at": "2025-01-01T10:00:01Z",
        "finished_at": None, "links": {"self": "/v1/sweeps/3f1c…", "cancel": "/v1/sweeps/3f1c…/cancel",
                                       "figures": "/v1/sweeps/3f1c…/figures", "page": "/?job=3f1c…"},
        "request": {"subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [20, 30]}},
        "result": None}]})

    result: SweepResult | None = Field(None, description="Present when status is 'done' (partial if cancelled).")


class JobList(BaseModel):
    """A page of jobs, newest first."""

    items: list[JobSummary]
    total: int
    limit: int
    offset: int


class ValidationReport(BaseModel):
    """A request that would be accepted."""

    valid: Literal[True] = True
    settings: int = Field(..., description="Number of knee settings in the grid.")
    predictions: int = Field(..., description="Settings plus the locked-knee baseline.")
    labels: list[str]


class FigureSet(BaseModel):
    """Plotly figures as JSON (``Plotly.newPlot(div, fig.data, fig.layout)``)."""

    figures: dict[str, dict[str, Any]]


class Health(BaseModel):
    """Is the service able to take and run jobs."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "status": "ok", "version": "0.1.0", "auth": "token", "database": "ok", "engine_available": True, "runs_jobs": True,
        "workers": 2, "scheduler": None, "jobs": {"queued": 0, "running": 1, "done": 3, "failed": 0,
                                                   "cancelled": 0},
        "max_grid_settings": MAX_SETTINGS, "patterns": ["four_point_alternating"], "meshes": list(MESHES),
        "knee_defaults": KNEE_DEFAULTS}]})

    status: Literal["ok", "degraded"]
    version: str
    auth: Literal["open", "token"] = Field(..., description="'token': every other /v1 route needs a bearer token.")
    database: Literal["ok", "unreachable"]
    engine_available: bool = Field(..., description="The prediction engine can be imported.")
    runs_jobs: bool = Field(..., description="False for an API-only instance (KAFO_WORKERS=0, no scheduler).")
    workers: int
    scheduler: str | None
    jobs: dict[str, int]
    max_grid_settings: int
    patterns: list[str]
    meshes: list[str]
    knee_defaults: dict[str, float] = Field(..., description="Values used for knee parameters left out of a grid.")


class ErrorBody(BaseModel):
    """An error that is not a validation error."""

    detail: str


class FieldError(BaseModel):
    """One refused field: where (loc), the rule (msg), and a short excerpt of what was sent."""

    loc: list[str | int]
    msg: str
    type: str
    input: str | None = Field(None, description="The refused value, as JSON, cut to at most 80 characters.")


class ValidationErrorBody(BaseModel):
    """Why a request was refused, per field."""

    detail: list[FieldError]


def iso(dt: datetime | None) -> datetime | None:
    """Stored naive UTC as an aware datetime."""
    return None if dt is None else dt.replace(tzinfo=timezone.utc)
