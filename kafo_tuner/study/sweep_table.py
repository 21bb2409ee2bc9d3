"""A sweep's results as a flat table: one row per prediction (``csv_rows``), written as CSV (``write_csv``)."""

from __future__ import annotations

import os
from typing import Any

from .restarts import _LOCKED_PARAMS, spread_text
from .sweep_grid import PARAMETERS
from .sweep_results import SweepResult

_INTERVAL_COLUMNS = {"foot_clearance_right_m": "foot_clearance_m.right", "foot_clearance_left_m": "foot_clearance_m.left",
                     "stride_length_m": "stride_length_m", "cadence_steps_per_min": "cadence_steps_per_min",
                     "hip_flexion_rom_right_deg": "hip_flexion_rom_deg.right",
                     "hip_flexion_rom_left_deg": "hip_flexion_rom_deg.left"}
CSV_COLUMNS = ("label", "index", *PARAMETERS, "status", "converged", "iterations", "solve_time_s",
               "foot_clearance_right_m", "foot_clearance_left_m", "stride_length_m", "cadence_steps_per_min",
               "hip_flexion_rom_right_deg", "hip_flexion_rom_left_deg",
               "change_foot_clearance_right_pct", "change_foot_clearance_left_pct", "change_stride_length_pct",
               "change_cadence_pct", "change_hip_flexion_rom_right_pct", "change_hip_flexion_rom_left_pct",
               "knee_peak_torque_nm", "knee_torque_limit_nm", "crutch_peak_load_bw", "score_pct", "score_low_pct",
               "score_high_pct", "recommended", "indistinguishable", "bound_limited",
               *(f"{m}_{end}" for m in _INTERVAL_COLUMNS for end in ("low", "high")),
               "warnings", "prediction_id", "starts", "accuracy")


def csv_rows(result: SweepResult) -> list[dict[str, Any]]:
    """One flat row per prediction (baseline first), columns ``CSV_COLUMNS``."""
    rows = []
    for s in [result.baseline, *result.settings]:
        params = s.parameters or _LOCKED_PARAMS
        row: dict[str, Any] = {"label": s.label, "index": "" if s.index is None else s.index,
                               **{p: params[p] for p in PARAMETERS}, "status": s.status,
                               "converged": s.converged, "iterations": s.iterations, "solve_time_s": s.solve_time_s}
        m, ch = s.measures, s.change or {}
        if m is not None:
            row.update(foot_clearance_right_m=m.foot_clearance_m.right, foot_clearance_left_m=m.foot_clearance_m.left,
                       stride_length_m=m.stride_length_m, cadence_steps_per_min=m.cadence_steps_per_min,
                       hip_flexion_rom_right_deg=m.hip_flexion_rom_deg.right,
                       hip_flexion_rom_left_deg=m.hip_flexion_rom_deg.left)
        for name in ("foot_clearance", "hip_flexion_rom"):
            full = {"foot_clearance": "foot_clearance_m", "hip_flexion_rom": "hip_flexion_rom_deg"}[name]
            for side in ("right", "left"):
                row[f"change_{name}_{side}_pct"] = ch.get(full, {}).get(side, {}).get("percent")
        row["change_stride_length_pct"] = ch.get("stride_length_m", {}).get("percent")
        row["change_cadence_pct"] = ch.get("cadence_steps_per_min", {}).get("percent")
        row.update(knee_peak_torque_nm=s.knee_peak_torque_nm, knee_torque_limit_nm=s.knee_torque_limit_nm,
                   crutch_peak_load_bw=s.crutch_peak_load_bw, score_pct=result.recommendation.scores.get(s.label),
                   recommended=s.label == result.recommendation.label,
                   indistinguishable=s.label in result.recommendation.indistinguishable,
                   bound_limited=" ".join(s.bound_limited) or None,
                   warnings=" | ".join(w.message for w in s.warnings), prediction_id=s.prediction_id,
                   starts=spread_text(s) if s.starts else None,
                   accuracy="preview" if result.preview else "clinician")
        band = result.recommendation.score_intervals.get(s.label)
        if band is not None:
            row.update(score_low_pct=band[0], score_high_pct=band[1])
        for column, flat in _INTERVAL_COLUMNS.items():
            if s.intervals and flat in s.intervals:
                row[f"{column}_low"], row[f"{column}_high"] = s.intervals[flat]
        rows.append({c: ("" if row.get(c) is None else row.get(c)) for c in CSV_COLUMNS})
    return rows


def write_csv(result: SweepResult, path: str | os.PathLike[str]) -> None:
    """Write ``csv_rows`` to a CSV file."""
    import csv

    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        writer.writeheader()
        writer.writerows(csv_rows(result))
