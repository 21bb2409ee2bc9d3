"""Segment inertial parameters scaled to a subject from de Leva (1996).

The table lives in ``models/anthropometry/de_leva_1996.json``; this module only scales it
(lengths by stature, masses by body mass) and turns radii of gyration into principal moments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data import load_json
from .subject import Subject

TABLE_FILE = "anthropometry/de_leva_1996.json"


@dataclass(frozen=True)
class SegmentParameters:
    """One de Leva segment for one subject: mass (kg), length (m), CoM fraction, radii fractions."""

    mass_kg: float
    length_m: float
    com_fraction: float
    r_sagittal: float
    r_transverse: float
    r_longitudinal: float

    def principal_moments(self, long_axis: str = "y") -> np.ndarray:
        """Moments of inertia about the CoM along (x, y, z), kg m^2, for a segment whose long axis is ``long_axis``.

        Sagittal radius -> z (medio-lateral axis), transverse -> the remaining horizontal axis,
        longitudinal -> the long axis.
        """
        m, length = self.mass_kg, self.length_m
        i_sag = m * (self.r_sagittal * length) ** 2
        i_trans = m * (self.r_transverse * length) ** 2
        i_long = m * (self.r_longitudinal * length) ** 2
        if long_axis == "y":
            return np.array([i_trans, i_long, i_sag])
        if long_axis == "x":
            return np.array([i_long, i_trans, i_sag])
        raise ValueError(f"long_axis must be 'x' or 'y', got {long_axis!r}")


def segment_parameters(subject: Subject) -> dict[str, SegmentParameters]:
    """All de Leva segments scaled to ``subject`` (SI units)."""
    table = load_json(TABLE_FILE)
    stature_ref_m = table["reference_stature_mm"][subject.sex] / 1000.0
    scale = subject.height_m / stature_ref_m
    out: dict[str, SegmentParameters] = {}
    for name, by_sex in table["segments"].items():
        row = by_sex[subject.sex]
        out[name] = SegmentParameters(
            mass_kg=row["mass"] / 100.0 * subject.mass_kg,
            length_m=row["length"] / 1000.0 * scale,
            com_fraction=row["com"] / 100.0,
            r_sagittal=row["r_sag"] / 100.0,
            r_transverse=row["r_trans"] / 100.0,
            r_longitudinal=row["r_long"] / 100.0,
        )
    return out


def joint_geometry(subject: Subject) -> dict[str, float]:
    """Joint-centre offsets not in de Leva's table, scaled to ``subject`` (m, or fractions where named so)."""
    geom = load_json(TABLE_FILE)["joint_geometry"]
    h = subject.height_m
    return {
        "hip_half_width": geom["hip_half_width"] * h,
        "shoulder_half_width": geom["shoulder_half_width"] * h,
        "shoulder_drop_below_c7": geom["shoulder_drop_below_c7"] * h,
        "ankle_height": geom["ankle_height"] * h,
        "ankle_from_heel_fraction_of_foot": geom["ankle_from_heel_fraction_of_foot"],
        "mtp_from_heel_fraction_of_foot": geom["mtp_from_heel_fraction_of_foot"],
        "mtp_height": geom["mtp_height"] * h,
    }
