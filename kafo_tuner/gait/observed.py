"""What a clinic knows of the patient's own locked-knee walk, from which the reference cycle is shaped.

The local optimum a prediction reaches is the one near its start, so the start should be the patient's
walk (DESIGN.md section 5). ``ObservedGait`` holds any subset of the measures a clinic takes on a
locked-knee walk with crutches, named like ``ClinicalMeasures``, or a recorded OpenSim inverse-kinematics
trial (``from_mot``). Without either, ``typical_gait`` gives a documented typical SCI crutch gait.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from .measures import Bilateral
from ..model.crutch_model import COORDINATES
from ..model.opensim_files import parse_storage
from ..model.subject import Subject

# coordinates of OpenSim's standard gait models (gait2392, Rajagopal 2015) that this model locks at 0
# (ankle, subtalar and toes are held by the orthosis): accepted in a recorded trial, and ignored
LOCKED_COORDINATES = ("ankle_angle_r", "ankle_angle_l", "subtalar_angle_r", "subtalar_angle_l", "mtp_angle_r",
                      "mtp_angle_l")
TRANSLATIONS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")
MIN_ROWS = 10
# a recorded cycle ends where it began: every angle within this of its start, rad (10 deg)
PERIODIC_TOLERANCE_RAD = np.radians(10.0)


# per-side measures: allowed range and how the error names it
_SIDE_RANGES = {"hip_flexion_rom_deg": (5.0, 90.0, "hip flexion ROM", "deg"),
                "foot_clearance_m": (0.0, 0.2, "foot clearance", "m")}


def _pair(value: Any) -> Any:
    """A ``(right, left)`` pair or list is read as a ``Bilateral``."""
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError("give two values, right and left")
        return {"right": value[0], "left": value[1]}
    return value


class RecordedTrial(BaseModel):
    """One recorded locked-knee cycle: time (s) and coordinates (radians, metres) in this model's names."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

    source: str
    time: list[float]
    coordinates: dict[str, list[float]]

    def as_array(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 31) coordinates at ``times`` (from the trial's start), linear interpolation; absent
        coordinates are 0, pelvis_tx continues by the trial's advance after its end."""
        t = np.asarray(self.time) - self.time[0]
        out = np.zeros((len(times), len(COORDINATES)))
        for j, name in enumerate(COORDINATES):
            if name in self.coordinates:
                out[:, j] = np.interp(times, t, np.asarray(self.coordinates[name]))
        return out


class ObservedGait(BaseModel):
    """A clinic's measures of the patient's locked-knee walk with crutches; every field optional."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              json_schema_extra={"examples": [
                                  {"cadence_steps_per_min": 30.2, "stride_length_m": 0.51,
                                   "hip_flexion_rom_deg": {"right": 58, "left": 54},
                                   "foot_clearance_m": {"right": 0.036, "left": 0.015}}]})

    walking_speed_m_s: float | None = Field(None, gt=0.02, le=1.5, strict=True,
                                            description="Mean walking speed (10-metre walk test), m/s.")
    cadence_steps_per_min: float | None = Field(None, ge=10.0, le=90.0, strict=True,
                                                description="Steps per minute, two steps per gait cycle.")
    stride_length_m: float | None = Field(None, ge=0.15, le=1.5, strict=True,
                                          description="Forward displacement of each foot over one cycle, m.")
    hip_flexion_rom_deg: Bilateral | None = Field(
        None, description="Hip flexion range of motion over the cycle, right and left, deg (5 to 90).")
    foot_clearance_m: Bilateral | None = Field(
        None, description="Lowest toe height in mid-swing, right and left, m (0 to 0.2).")
    recording: RecordedTrial | None = Field(None, description="A recorded trial's kinematics (from_mot).")
    source: str = Field("clinic", max_length=200, description="Where the values come from.")

    _pair_fields = field_validator("hip_flexion_rom_deg", "foot_clearance_m", mode="before")(_pair)

    @field_validator("hip_flexion_rom_deg", "foot_clearance_m")
    @classmethod
    def _per_side_range(cls, v: Bilateral | None, info: ValidationInfo) -> Bilateral | None:
        lo, hi, text, unit = _SIDE_RANGES[info.field_name]
        if v is not None and not all(lo <= x <= hi for x in (v.right, v.left)):
            raise ValueError(f"{text} must be between {lo:g} and {hi:g} {unit} on each side")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "ObservedGait":
        s, c, v = self.stride_length_m, self.cadence_steps_per_min, self.walking_speed_m_s
        if None not in (s, c, v):
            implied = s * c / 120.0
            if abs(implied - v) > 0.15 * v:
                raise ValueError(f"walking speed {v:g} m/s disagrees with stride x cadence / 2 = {implied:.3f} m/s "
                                 "by more than 15 %; give two of the three")
        return self

    # ----- what the reference is shaped to ---------------------------------------------
    def cycle_s(self, default: float) -> float:
        """Cycle duration: from cadence, else from speed and stride, else ``default`` (s)."""
        if self.cadence_steps_per_min is not None:
            return 120.0 / self.cadence_steps_per_min
        if self.walking_speed_m_s is not None and self.stride_length_m is not None:
            return self.stride_length_m / self.walking_speed_m_s
        return default

    def stride_m(self, default: float, default_cycle_s: float) -> float:
        """Stride: as given, else speed x cycle duration, else ``default`` (m)."""
        if self.stride_length_m is not None:
            return self.stride_length_m
        if self.walking_speed_m_s is not None:
            return self.walking_speed_m_s * self.cycle_s(default_cycle_s)
        return default

    def key(self) -> dict[str, Any]:
        """What of it shapes the reference (for its content hash)."""
        return self.model_dump(exclude={"source"})

    def overlaid(self, clinic: "ObservedGait | None") -> "ObservedGait":
        """This walk (a recorded trial's) with every field ``clinic`` sets laid over it: a recording completed
        or corrected by what the clinic measured (foot clearance, which a recording does not give)."""
        if clinic is None:
            return self
        if clinic.recording is not None and self.recording is not None:
            raise ValueError("give one recorded trial, not two")
        return ObservedGait.model_validate({**self.model_dump(), **clinic.model_dump(exclude_unset=True)})

    # ----- a recorded trial ------------------------------------------------------------
    @classmethod
    def from_mot(cls, path: str | Path) -> "ObservedGait":
        """A recorded locked-knee cycle from an OpenSim inverse-kinematics ``.mot`` file (``from_mot_bytes``)."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as err:
            raise ValueError(f"{path.name}: cannot be read: {err.strerror or err}") from None
        return cls.from_mot_bytes(data, path.name)

    @classmethod
    def from_mot_bytes(cls, content: bytes, name: str) -> "ObservedGait":
        """A recorded locked-knee cycle from the content of an OpenSim inverse-kinematics ``.mot`` (coordinates
        by name); ``name`` is the file's, for messages and the source (an upload has no path).

        The file must hold one gait cycle starting at left crutch off (the pattern's first event). Its
        stride, cadence and hip flexion ROM are measured from it; foot clearance needs the model and is
        left to the reference. Raises ValueError naming what is wrong with the file."""
        try:
            labels, data, in_degrees = parse_storage(content.decode("utf-8"))
        except (StopIteration, ValueError, IndexError) as err:  # UnicodeDecodeError is a ValueError
            detail = "no 'endheader' line" if isinstance(err, StopIteration) else str(err) or type(err).__name__
            raise ValueError(f"{name}: not an OpenSim storage file (header ending in 'endheader', then a "
                             f"row of column labels and rows of numbers): {detail}") from None
        labels = [lb.strip() for lb in labels]
        if not labels or labels[0] != "time":
            raise ValueError(f"{name}: the first column must be 'time', found {labels[:1]}")
        if len(data) < MIN_ROWS:  # before the shape check: a file of no rows reads as a 1-d empty array
            raise ValueError(f"{name}: {len(data)} rows; one gait cycle needs at least {MIN_ROWS}")
        if data.ndim != 2 or data.shape[1] != len(labels):
            raise ValueError(f"{name}: rows do not have one value per column label")
        if not np.all(np.isfinite(data)):  # a NaN would pass every check below and spread into the reference
            row, col = np.argwhere(~np.isfinite(data))[0]
            raise ValueError(f"{name}: {labels[col]} at row {row + 1} is {data[row, col]}, not a finite number")
        unknown = [lb for lb in labels[1:] if lb not in COORDINATES and lb not in LOCKED_COORDINATES]
        if unknown:
            raise ValueError(f"{name}: unknown coordinates {unknown[:5]}{' ...' if len(unknown) > 5 else ''}; "
                             f"expected this model's names ({', '.join(COORDINATES[:4])}, ...)")
        missing = [c for c in ("pelvis_tx", "hip_flexion_r", "hip_flexion_l") if c not in labels]
        if missing:
            raise ValueError(f"{name}: the trial needs the coordinates {missing}")
        time = data[:, 0]
        if not np.all(np.diff(time) > 0):
            raise ValueError(f"{name}: time must increase from row to row")
        coords: dict[str, list[float]] = {}
        for j, coord in enumerate(labels[1:], start=1):
            if coord in LOCKED_COORDINATES:
                continue
            col = data[:, j]
            coords[coord] = (np.radians(col) if in_degrees and coord not in TRANSLATIONS else col).tolist()
        advance = coords["pelvis_tx"][-1] - coords["pelvis_tx"][0]
        if advance <= 0.05:
            raise ValueError(f"{name}: the pelvis advances {advance:.3f} m; a gait cycle must move forward")
        drift = {n: abs(v[-1] - v[0]) for n, v in coords.items() if n not in TRANSLATIONS}
        worst = max(drift, key=drift.get)
        if drift[worst] > PERIODIC_TOLERANCE_RAD:
            raise ValueError(f"{name}: not one gait cycle: {worst} ends {np.degrees(drift[worst]):.1f} deg from "
                             f"where it began (at most {np.degrees(PERIODIC_TOLERANCE_RAD):.0f} deg)")
        duration = float(time[-1] - time[0])
        rom = {s: float(np.degrees(np.ptp(coords[f"hip_flexion_{s}"]))) for s in ("r", "l")}
        try:
            return cls(cadence_steps_per_min=120.0 / duration, stride_length_m=float(advance),
                       hip_flexion_rom_deg=Bilateral(right=rom["r"], left=rom["l"]),
                       recording=RecordedTrial(source=name, time=time.tolist(), coordinates=coords),
                       source=f"recorded trial {name}")
        except ValueError as err:  # pydantic's range checks, which do not name the file or the measured values
            why = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'hip_flexion_rom_deg'}: {e['msg']}"
                            for e in err.errors()) if hasattr(err, "errors") else str(err)
            raise ValueError(f"{name}: not a locked-knee crutch cycle: cadence {120.0 / duration:.1f} steps/min, "
                             f"stride {advance:.3f} m, hip flexion ROM {rom['r']:.1f}/{rom['l']:.1f} deg (right/left) "
                             f"({why})") from None


# The study's SCI subject (Febrer-Nafria et al. 2022, Frontiers in Bioengineering and Biotechnology 10:826018,
# Results): male, 72 kg, 1.72 m, measured walking locked-knee with crutches and KAFOs.
STUDY_SCI_SUBJECT = Subject(mass_kg=72.0, height_m=1.72, sex="male")
STUDY_SCI_GAIT = ObservedGait(stride_length_m=0.51, cadence_steps_per_min=30.23,
                              hip_flexion_rom_deg=Bilateral(right=58.0, left=54.0),
                              foot_clearance_m=Bilateral(right=0.036, left=0.015),
                              source="measured locked-knee walk of the study's SCI subject (seed 004)")


# The study's healthy subject (same paper): female, 54 kg, 1.62 m, measured walking locked-knee with crutches
# and KAFOs: stride 0.51 m, cadence 37 steps/min (Discussion).
STUDY_HEALTHY_SUBJECT = Subject(mass_kg=54.0, height_m=1.62, sex="female")
STUDY_HEALTHY_GAIT = ObservedGait(stride_length_m=0.51, cadence_steps_per_min=37.0,
                                  source="measured locked-knee walk of the study's healthy subject (seed 004)")


def typical_gait(subject: Subject, stride_per_height: float, cadence_steps_per_min: float) -> ObservedGait:
    """A typical SCI four-point crutch gait when nothing of the patient's walk is known: the pattern file's
    stride per height and cadence (``models/patterns/*.json``, with their source), no hip or clearance target."""
    return ObservedGait(stride_length_m=round(stride_per_height * subject.height_m, 4),
                        cadence_steps_per_min=cadence_steps_per_min,
                        source="typical SCI crutch gait (pattern file)")


def default_observed(subject: Subject) -> ObservedGait | None:
    """The study's measured gait for either of the study's subjects (any hip capacity), else None: the pattern's
    typical gait."""
    body = subject.model_dump(exclude={"hip_capacity"})
    for known, gait in ((STUDY_SCI_SUBJECT, STUDY_SCI_GAIT), (STUDY_HEALTHY_SUBJECT, STUDY_HEALTHY_GAIT)):
        if body == known.model_dump(exclude={"hip_capacity"}):
            return gait
    return None
