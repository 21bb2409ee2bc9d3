"""A predicted gait cycle: trajectories, ground reactions, check, measures, and its file forms."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..gait.measures import ClinicalMeasures
from ..model.crutch_model import COORDINATES
from ..model.opensim_files import write_storage
from ..gait.patterns import CONTACTS

TORQUE_NAMES = COORDINATES[6:]
ROTATIONAL = tuple(c for c in COORDINATES if c not in ("pelvis_tx", "pelvis_ty", "pelvis_tz"))


@dataclass
class Prediction:
    """One solved (or failed) prediction. Arrays have one row per collocation node (time in s).

    ``converged`` and ``check['passed']`` must both be true before the numbers are used; a result
    that fails either is kept for inspection but flagged.
    """

    converged: bool
    status: str
    iterations: int
    solve_time_s: float
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    grf: dict[str, np.ndarray]
    grf_moments: dict[str, np.ndarray]
    grf_points: dict[str, np.ndarray]
    stance: dict[str, np.ndarray]
    check: dict[str, Any]
    measures: ClinicalMeasures | None
    knee: dict[str, float] | None
    knee_peak_torque_nm: float
    knee_torque_limit_nm: float
    crutch_peak_load_bw: float
    hip_torque_limits_nm: dict[str, float]
    subject: dict[str, Any]
    device: dict[str, Any]
    pattern: str
    mesh: str
    durations: np.ndarray
    stride_m: float
    infeasible_reason: str | None = None
    active_bounds: list[dict[str, Any]] = field(default_factory=list)  # active_bounds.active_bounds at the solution
    bound_limited: list[str] = field(default_factory=list)  # ClinicalMeasures.flat names an active bound decides
    coordinates: tuple[str, ...] = COORDINATES
    torque_names: tuple[str, ...] = TORQUE_NAMES
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        """Converged and passed the independent check."""
        return bool(self.converged and self.check.get("passed", False))

    # ----- JSON form ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (lists of floats); ``from_dict`` reverses it exactly.

        Full precision, not rounded: a sweep hands each setting its warm start in this form, and on
        ``dense_support_fine`` a start rounded to 1e-9 took k_a = 20 deg from 288 iterations to none
        converged in 1,500 (the solves are that sensitive to their start: docs/mesh.md, Local optima).
        """
        arr = lambda a: np.asarray(a, float).tolist()  # noqa: E731
        return {
            "converged": self.converged, "status": self.status, "iterations": self.iterations,
            "solve_time_s": self.solve_time_s, "usable": self.usable, "infeasible_reason": self.infeasible_reason,
            "subject": self.subject, "device": self.device, "knee": self.knee, "pattern": self.pattern,
            "mesh": self.mesh, "coordinates": list(self.coordinates), "torque_names": list(self.torque_names),
            "time": arr(self.time), "q": arr(self.q), "qd": arr(self.qd), "qdd": arr(self.qdd), "tau": arr(self.tau),
            "grf": {k: arr(v) for k, v in self.grf.items()},
            "grf_moments": {k: arr(v) for k, v in self.grf_moments.items()},
            "grf_points": {k: arr(v) for k, v in self.grf_points.items()},
            "stance": {k: np.asarray(v, bool).tolist() for k, v in self.stance.items()},
            "check": self.check, "measures": self.measures.model_dump() if self.measures else None,
            "knee_peak_torque_nm": self.knee_peak_torque_nm, "knee_torque_limit_nm": self.knee_torque_limit_nm,
            "crutch_peak_load_bw": self.crutch_peak_load_bw, "hip_torque_limits_nm": self.hip_torque_limits_nm,
            "durations": arr(self.durations), "stride_m": self.stride_m, "active_bounds": self.active_bounds,
            "bound_limited": self.bound_limited, "extra": self.extra,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Prediction":
        a = np.asarray
        return cls(
            converged=d["converged"], status=d["status"], iterations=d["iterations"], solve_time_s=d["solve_time_s"],
            time=a(d["time"]), q=a(d["q"]), qd=a(d["qd"]), qdd=a(d["qdd"]), tau=a(d["tau"]),
            grf={k: a(v) for k, v in d["grf"].items()}, grf_moments={k: a(v) for k, v in d["grf_moments"].items()},
            grf_points={k: a(v) for k, v in d["grf_points"].items()},
            stance={k: a(v, bool) for k, v in d["stance"].items()}, check=d["check"],
            measures=ClinicalMeasures.model_validate(d["measures"]) if d.get("measures") else None,
            knee=d["knee"], knee_peak_torque_nm=d["knee_peak_torque_nm"],
            knee_torque_limit_nm=d["knee_torque_limit_nm"], crutch_peak_load_bw=d["crutch_peak_load_bw"],
            hip_torque_limits_nm=d["hip_torque_limits_nm"], subject=d["subject"], device=d["device"],
            pattern=d["pattern"], mesh=d["mesh"], durations=a(d["durations"]), stride_m=d["stride_m"],
            infeasible_reason=d.get("infeasible_reason"), active_bounds=d.get("active_bounds", []),
            bound_limited=d.get("bound_limited", []), extra=d.get("extra", {}))

    # ----- OpenSim files -------------------------------------------------------------------
    def write_mot(self, path: str | Path) -> Path:
        """Kinematics as an OpenSim motion file (degrees for rotations, metres for translations)."""
        q = self.q.copy()
        rot = [i for i, c in enumerate(self.coordinates) if c in ROTATIONAL]
        q[:, rot] = np.degrees(q[:, rot])
        return write_storage(path, "kafo_tuner_kinematics", self.time, list(self.coordinates), q, in_degrees=True)

    def write_sto(self, path: str | Path) -> Path:
        """Ground reactions as an OpenSim external-loads storage: force, point and torque per contact (N, m, N m)."""
        labels, cols = [], []
        for c in CONTACTS:
            moments = self.grf_moments.get(c, np.zeros_like(self.grf[c]))
            for stem, data in ((f"{c}_force_v", self.grf[c]), (f"{c}_force_p", self.grf_points[c]),
                               (f"{c}_torque_", moments)):
                labels += [stem + axis for axis in "xyz"]
                cols += list(np.asarray(data).T)
        return write_storage(path, "kafo_tuner_ground_reactions", self.time, labels, np.column_stack(cols),
                             in_degrees=False)

    def write_json(self, path: str | Path) -> Path:
        """The JSON form of ``to_dict`` in a file."""
        import json

        path = Path(path)
        path.write_text(json.dumps(self.to_dict()))
        return path

    def summary(self) -> dict[str, Any]:
        """Small JSON-safe summary: status, check, measures, device demands."""
        return {"converged": self.converged, "usable": self.usable, "status": self.status,
                "iterations": self.iterations, "solve_time_s": round(self.solve_time_s, 2),
                "infeasible_reason": self.infeasible_reason, "knee": self.knee,
                "measures": self.measures.model_dump() if self.measures else None,
                "knee_peak_torque_nm": round(self.knee_peak_torque_nm, 2),
                "knee_torque_limit_nm": self.knee_torque_limit_nm,
                "crutch_peak_load_bw": round(self.crutch_peak_load_bw, 3),
                "cycle_s": round(float(self.time[-1] - self.time[0]), 3), "stride_m": round(self.stride_m, 4),
                "mesh": self.mesh, "collocation": self.extra.get("collocation", "trapezoidal"),
                "symmetric": bool(self.extra.get("symmetric", False)), "check": self.check,
                "bound_limited": self.bound_limited, "active_bounds": self.active_bounds,
                "cost_terms": self.extra.get("cost_terms"),
                "refinement": self.extra.get("refinement")}
