"""The patient and the devices as validated inputs (SI units).

``Subject`` and ``Device`` are pydantic models so that the library, the REST API and the
command line refuse the same bad values with the same message (field name and allowed range).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ..data import load_json

_DEVICE_DEFAULTS = load_json("devices/default.json")


class Subject(BaseModel):
    """The person: mass, height and sex scale the segments; hip capacity bounds hip torques.

    ``hip_capacity`` is the fraction of the patient's hip torque capacity used when walking the
    locked-knee reference (the study assumed 0.8): hip torque bounds are the reference peaks
    divided by it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              json_schema_extra={"examples": [
                                  {"mass_kg": 72.0, "height_m": 1.72, "sex": "male",
                                   "hip_capacity": 0.8}]})

    mass_kg: float = Field(..., gt=25.0, le=200.0, description="Body mass without devices, kg (25 < m <= 200).")
    height_m: float = Field(..., ge=1.2, le=2.2, description="Standing height, m (1.2 to 2.2).")
    sex: Literal["male", "female"] = Field(..., description="Selects the segment-parameter table column.")
    hip_capacity: float = Field(0.8, gt=0.0, le=1.0,
                                description="Fraction of hip capacity used in the reference walk (0 < f <= 1).")


class Device(BaseModel):
    """Active KAFO (one per leg) and forearm crutches; defaults in ``models/devices/default.json``."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    knee_motor_peak_torque_nm: float = Field(
        _DEVICE_DEFAULTS["knee_motor_peak_torque_nm"], gt=0.0, le=300.0,
        description="Peak torque of the knee motor, N m; bounds the knee torque (0 < T <= 300).")
    orthosis_thigh_mass_kg: float = Field(
        _DEVICE_DEFAULTS["orthosis_thigh_mass_kg"], ge=0.0, le=10.0,
        description="Mass of the orthosis thigh link, kg (0 to 10).")
    orthosis_thigh_com_fraction: float = Field(
        _DEVICE_DEFAULTS["orthosis_thigh_com_fraction"], ge=0.0, le=1.0,
        description="Thigh-link centre of mass, fraction of thigh length from the hip (0 to 1).")
    orthosis_shank_foot_mass_kg: float = Field(
        _DEVICE_DEFAULTS["orthosis_shank_foot_mass_kg"], ge=0.0, le=10.0,
        description="Mass of the orthosis shank-foot link, kg (0 to 10).")
    orthosis_shank_foot_com_fraction: float = Field(
        _DEVICE_DEFAULTS["orthosis_shank_foot_com_fraction"], ge=0.0, le=1.0,
        description="Shank-foot-link centre of mass, fraction of shank length from the knee (0 to 1).")
    orthosis_radius_of_gyration_fraction: float = Field(
        _DEVICE_DEFAULTS["orthosis_radius_of_gyration_fraction"], gt=0.0, le=1.0,
        description="Transverse radius of gyration of both links, fraction of their length (0 to 1).")
    crutch_mass_kg: float = Field(
        _DEVICE_DEFAULTS["crutch_mass_kg"], gt=0.0, le=5.0,
        description="Mass of one forearm crutch, kg (0 < m <= 5).")
    crutch_length_m: float | None = Field(
        None, gt=0.4, le=1.4,
        description="Handle-to-tip length, m (0.4 to 1.4); default from the subject's height.")
    crutch_tip_radius_m: float = Field(
        _DEVICE_DEFAULTS["crutch_tip_radius_m"], gt=0.005, le=0.1,
        description="Radius of the crutch tip sphere, m (0.005 to 0.1).")

    def crutch_length_for(self, subject: Subject) -> float:
        """Handle-to-tip length for this subject, m (explicit value, else the fitting rule)."""
        if self.crutch_length_m is not None:
            return self.crutch_length_m
        return _DEVICE_DEFAULTS["crutch_length_fraction_of_height"] * subject.height_m
