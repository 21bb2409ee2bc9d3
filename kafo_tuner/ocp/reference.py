"""The reference locked-knee cycle: template -> inverse kinematics -> tracking OCP (stored, versioned).

Stages are separate functions so a failure says where and why. The tracking OCP starts with loose
residual and contact tolerances and tightens them, each solve warm-started from the last.
References for the default subjects are stored in ``models/references``; any other subject's is
computed on first use and cached (``$KAFO_CACHE_DIR``, default ``~/.cache/kafo-tuner``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..data import cache_root, models_dir
from ..gait.interpolation import hermite
from ..model.crutch_model import CrutchModel
from ..gait.observed import ObservedGait
from .problem import (FORMULATION_VERSION, HIPS, MESH_SIZES, CrutchOCP, Guess, Mesh, NodeFunctions, ProblemSpec, build_mesh,
                  constant_rate_samples, default_bounds)
from ..gait.patterns import CrutchPattern
from .solve import solve_ocp
from .template import balanced_guess, gait_targets, inverse_kinematics

REFERENCE_MESH = "coarse"  # the reference is resampled onto the prediction mesh; coarse keeps first use to minutes
TRACK_COST = {"track_all": 1.0, "jerk": 0.01, "torque_change": 0.01}
PROGRESS_EVERY = 50  # iterations between progress lines of a tracking stage
HOMOTOPY = ((50.0, 50.0, 5.0), (1.0, 2.0, 0.5))  # (pelvis residual N|Nm, contact tolerance N, torque tolerance N m)


class ReferenceError(RuntimeError):
    """The reference cycle could not be made; ``stage`` names the step that failed."""

    def __init__(self, stage: str, detail: str) -> None:
        super().__init__(f"reference cycle failed at stage '{stage}': {detail}")
        self.stage = stage


@dataclass
class ReferenceCycle:
    """A dynamically consistent locked-knee cycle on a mesh, with the hip-torque peaks it needs."""

    key: str
    pattern: str
    mesh: str
    guess: Guess
    hip_peak_torques_nm: dict[str, list[float]]  # per hip coordinate: [peak negative, peak positive] torque, N m
    stages: list[dict]
    version: str = FORMULATION_VERSION
    observed: dict | None = None  # the ObservedGait it was shaped to (None: the pattern's typical gait)

    @property
    def cycle_s(self) -> float:
        return float(np.sum(self.guess.durations))

    def save(self, path: Path) -> None:
        """Write as ``.npz`` (arrays) with the metadata as a JSON string."""
        meta = {"key": self.key, "pattern": self.pattern, "mesh": self.mesh, "version": self.version,
                "hip_peak_torques_nm": self.hip_peak_torques_nm, "stages": self.stages,
                "stride_m": self.guess.stride_m, "observed": self.observed}
        g = self.guess
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, q=g.q, qd=g.qd, qdd=g.qdd, tau=g.tau, grf=g.grf, jerk=g.jerk, taud=g.taud,
                            durations=g.durations, meta=json.dumps(meta))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> "ReferenceCycle":
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            g = Guess(z["q"], z["qd"], z["qdd"], z["tau"], z["grf"], z["jerk"], z["taud"], z["durations"],
                      float(meta["stride_m"]))
        return cls(meta["key"], meta["pattern"], meta["mesh"], g, meta["hip_peak_torques_nm"], meta["stages"],
                   meta["version"], meta.get("observed"))


def reference_key(model: CrutchModel, pattern: CrutchPattern, mesh: str, observed: ObservedGait | None = None) -> str:
    """Content hash of everything that determines the reference (the observed gait shapes it)."""
    payload = {"subject": model.subject.model_dump(), "device": model.device.model_dump(),
               "pattern": pattern.name, "mesh": [mesh, list(MESH_SIZES[mesh])], "formulation": FORMULATION_VERSION,
               "observed": None if observed is None else observed.key()}
    payload["subject"].pop("hip_capacity")  # the reference walk does not depend on it
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _stored_paths(key: str) -> list[Path]:
    return [models_dir() / "references" / f"{key}.npz", cache_root() / "references" / f"{key}.npz"]


HIP_SAMPLES_PER_INTERVAL = 8  # the torque curve between the reference's nodes is sampled this often for its peaks


def hip_peaks(model: CrutchModel, guess: Guess, times: np.ndarray) -> dict[str, list[float]]:
    """Peak hip torque in each direction, [most negative, most positive] per hip coordinate, N m, on the
    collocated curve between the nodes (cubic Hermite through tau and its rate), not the nodes alone."""
    names = model.coordinates[6:]
    t = np.asarray(times, float)
    fine = np.concatenate([np.linspace(a, b, HIP_SAMPLES_PER_INTERVAL, endpoint=False) for a, b in zip(t[:-1], t[1:])])
    tau = hermite(t, guess.tau, guess.taud, fine)
    return {h: [float(min(tau[:, names.index(h)].min(), 0.0)), float(max(tau[:, names.index(h)].max(), 0.0))]
            for h in HIPS}


def make_reference(model: CrutchModel, pattern: CrutchPattern, mesh_name: str = REFERENCE_MESH,
                   log: Callable[[str], None] = print, nodes: NodeFunctions | None = None,
                   observed: ObservedGait | None = None) -> ReferenceCycle:
    """Run the reference stages (template and IK, or a recorded trial; tracking homotopy); raise ReferenceError
    on failure. ``observed`` shapes the template (stride, cadence, clearance, hip ROM) or is the trial tracked."""
    stages = []
    targets = gait_targets(model, pattern, observed)
    mesh = build_mesh(pattern, targets.cycle_s, None, mesh_name)
    times = mesh.node_times([s.duration_guess for s in mesh.segments])
    source = observed.source if observed is not None else "typical gait"
    log(f"reference: {source}, {pattern.name}, stride {targets.stride_m:.3f} m, cycle {targets.cycle_s:.2f} s, "
        f"{mesh.n_intervals} intervals")
    if observed is not None and observed.recording is not None:
        q_ik = observed.recording.as_array(times - times[0])
        tx = model.coordinate_index("pelvis_tx")
        q_ik[:, tx] -= q_ik[0, tx]
        q_ik[-1] = q_ik[0]
        q_ik[-1, tx] = targets.stride_m
        stages.append({"stage": "recorded_trial", "converged": True, "status": observed.recording.source})
    else:
        q_ik, info = inverse_kinematics(model, mesh, targets, times)
        stages.append({"stage": "inverse_kinematics", **info})
        log(f"reference: inverse kinematics: {info['status']} in {info['iterations']} iterations")
        if not info["converged"]:
            raise ReferenceError("inverse_kinematics", info["status"])
    guess = balanced_guess(model, mesh, times, q_ik, targets.stride_m)
    nodes = nodes or NodeFunctions(model)
    x = None
    for residual, contact_tol, torque_tol in HOMOTOPY:
        b = default_bounds(model, model.device.knee_motor_peak_torque_nm)
        b.residual_n = b.residual_nm = residual
        b.contact_tolerance_n = contact_tol
        b.torque_tolerance_nm = torque_tol
        b.stance_tip_height_m = np.inf  # the patient's walk as tracked; the pattern's crutch heights bind predictions
        # tracking error per unit time: an integral would be smallest on the shortest cycle the bounds allow
        spec = ProblemSpec(mesh, None, b, targets.speed_m_s, targets.stride_m, cost=dict(TRACK_COST), q_track=q_ik,
                           cost_mode="mean")
        ocp = CrutchOCP(model, spec, nodes)
        x0 = ocp.pack(guess) if x is None else x
        stage = f"tracking (residual {residual:g}, contact {contact_tol:g} N)"

        def progress(iteration: int, info: dict, stage: str = stage) -> None:
            if iteration % PROGRESS_EVERY == 0:
                log(f"reference: {stage}: iteration {iteration}, objective {info['objective']:.4g}")

        out = solve_ocp(ocp, x0, progress=progress)
        stages.append({"stage": stage, "converged": out.converged, "status": out.status,
                       "iterations": out.iterations, "solve_time_s": out.solve_time_s})
        log(f"reference: {stage}: {out.status} in {out.iterations} iterations, {out.solve_time_s:.1f} s")
        if not out.converged:
            raise ReferenceError(stage, out.status)
        x = out.x
        guess = ocp.unpack(x)
    return ReferenceCycle(reference_key(model, pattern, mesh_name, observed), pattern.name, mesh_name, guess,
                          hip_peaks(model, guess, mesh.node_times(guess.durations)), stages,
                          observed=None if observed is None else observed.model_dump(mode="json"))


def get_reference(model: CrutchModel, pattern: CrutchPattern, log: Callable[[str], None] = print,
                  nodes: NodeFunctions | None = None, observed: ObservedGait | None = None,
                  before_computing: Callable[[], object] | None = None) -> ReferenceCycle:
    """Stored reference if there is one for this subject/device/pattern/observed gait, else compute and cache it
    (``before_computing`` is called first: work to start beside the reference stage)."""
    key = reference_key(model, pattern, REFERENCE_MESH, observed)
    for path in _stored_paths(key):
        if path.is_file():
            return ReferenceCycle.load(path)
    if before_computing is not None:
        before_computing()
    ref = make_reference(model, pattern, REFERENCE_MESH, log, nodes, observed)
    ref.save(_stored_paths(key)[1])
    return ref


def resample(guess: Guess, source: Mesh, target: Mesh, constant_rates: bool = False) -> Guess:
    """Interpolate a trajectory segment by segment onto another mesh of the same pattern.

    States follow the collocation's own curves: q by its Hermite cubic through q and q-dot, q-dot
    through q-dot and q-ddot, q-ddot through q-ddot and jerk, tau through tau and its rate; the
    controls (jerk, tau rate, ground reactions) are interpolated linearly. Segment durations are kept.
    A ``constant_rates`` solution is piecewise polynomial, and is sampled exactly instead: refined, it
    is the same trajectory, so the finer problem starts where the coarser one ended.
    """
    if len(source.segments) != len(target.segments):
        raise ValueError("meshes of different patterns cannot be resampled onto each other")
    durations = np.asarray(guess.durations, float)
    if constant_rates:  # a constant-rate solution is piecewise polynomial: sample it exactly
        t_src, t_dst = source.node_times(durations), target.node_times(durations)
        at = constant_rate_samples(guess, t_src, t_dst[:-1])
        last = {n: getattr(guess, n)[-1:] for n in at}
        rows = {n: np.vstack([at[n], last[n]]) for n in at}
        return Guess(rows["q"], rows["qd"], rows["qdd"], rows["tau"], rows["grf"], rows["jerk"], rows["taud"],
                     durations.copy(), guess.stride_m)

    def along(m: np.ndarray, rate: np.ndarray | None = None) -> np.ndarray:
        rows, k0 = [], 0
        for a, b, d in zip(source.segments, target.segments, durations):
            src = a.node_fractions()
            dst = b.node_fractions()[:-1]
            block = m[k0:k0 + a.n + 1]
            if rate is None:
                rows.append(np.column_stack([np.interp(dst, src, block[:, j]) for j in range(m.shape[1])]))
            else:  # rate per unit of segment fraction = physical rate x segment duration
                rows.append(hermite(src, block, d * rate[k0:k0 + a.n + 1], dst))
            k0 += a.n
        rows.append(m[-1:])
        return np.vstack(rows)

    return Guess(along(guess.q, guess.qd), along(guess.qd, guess.qdd), along(guess.qdd, guess.jerk),
                 along(guess.tau, guess.taud), along(guess.grf), along(guess.jerk), along(guess.taud),
                 guess.durations.copy(), guess.stride_m)


def reference_summary(ref: ReferenceCycle) -> dict:
    """JSON-safe description of a reference (for reports)."""
    return {"key": ref.key, "pattern": ref.pattern, "mesh": ref.mesh, "version": ref.version,
            "cycle_s": ref.cycle_s, "stride_m": ref.guess.stride_m,
            "hip_peak_torques_nm": ref.hip_peak_torques_nm, "stages": ref.stages}


__all__ = ["ReferenceCycle", "ReferenceError", "get_reference", "make_reference", "resample", "asdict"]
