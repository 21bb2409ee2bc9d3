"""The independent check of a prediction: dynamics by ``pinocchio.rnea``, contact forces in plain numpy
(``contact.foot_unit_force``, ``contact.crutch_tip_force``), the knee from its setting, at the nodes and
halfway between them. ``check_prediction`` recomputes it from a ``Prediction``'s own arrays.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Mapping

import numpy as np
import pinocchio as pin

from ..model.contact import crutch_tip_force, foot_unit_force
from ..model.dynamics import symbolic_model
from ..gait.interpolation import hermite
from ..gait.knee import KneeSetting, describe_setting, knee_for_side, knee_setting_from_dict
from ..model.crutch_model import CrutchModel, build_model
from ..ocp.problem import GRF_SLICES, HIPS, KNEES
from ..gait.patterns import CONTACTS
from ..model.subject import Device, Subject

# At the nodes, where the OCP imposes the pelvis residuals within +-1 (N, N m), the joint torques equal to tau
# within 0.5 N m and the ground reactions equal to the contact model: these limits only allow for round-off
# and the solver tolerance, so they hold the implementations (Pinocchio against the OCP's CasADi graph, numpy
# contact laws against the CasADi ones) and the solution's own arrays to each other. Knee errors compare the
# prediction's knee columns with theta(t) recomputed from the setting and the node times (round-off only).
CHECK_LIMITS = {"pelvis_residual": 1.05, "torque_mismatch_nm": 0.6, "contact_mismatch_n": 2.5, "knee_error_rad": 1e-6,
                "knee_rate_error_rad_s": 1e-5, "knee_acceleration_error_rad_s2": 1e-4, "swing_contact_force_n": 5.0}

# Halfway between nodes the trapezoidal OCP imposes nothing: what is left there is the discretisation error
# of the dynamics on the collocated curves (a force or moment the motion needs that no one applies, or a ground
# reaction the contact model does not produce there). Bounds relative to body weight BW (forces, N / N) and to
# BW x height (moments and torques, N m / N m), so they mean the same for every subject. Chosen by measurement
# (SCI subject, 72 kg, 1.72 m; python benchmarks/between_nodes.py): formulation 3's converged configuration
# (dense_support_fine, symmetric, tolerance 1e-8: the mesh whose measures move < 2 % on halving) needs at most
# pelvis force 0.007 / 0.022 BW, contact-force mismatch 0.026 / 0.021 BW, pelvis moment 0.0014 / 0.0062 BW h,
# joint-torque mismatch 0.0009 / 0.0066 BW h, foot-moment mismatch 0.0018 / 0.0019 BW h (locked knee / k_a 30
# deg); the coarse preview 0.59 / 0.69 BW, 1.9 / 8.1 BW, 0.060 / 0.081, 0.034 / 0.051, 0.032 / 0.045 BW h.
# Formulation 4 (2026-12-21) walks with longer leg swings: on dense_support_fine it needs 0.08-0.14 BW of pelvis force
# and 0.10-0.16 BW of contact mismatch; on the clinician mesh dense_swing_fine, 0.034-0.044 and 0.038-0.10, the optima a
# sweep keeps 0.034-0.038 and 0.038-0.045 (2026-12-22; docs/mesh.md).
# The bounds sit 2-3 times above the converged figures (room for larger flexion, whose knee acceleration jumps
# at the end of the knee cycle) and below the coarse ones (forces 12-160 times, moments and torques 1.7-4):
#   - forces 0.05 BW (38 N for the SCI subject with devices, 759 N): no more than 5 % of the weight unaccounted for at any time;
#   - moments and torques 0.02 BW x height (26 N m): the moment of 5 % BW at a lever of 0.4 height;
#   - a swinging foot or crutch tip pressing on the ground between nodes: 0.02 BW (measured: below 0.001 BW).
BETWEEN_NODE_LIMITS = {"pelvis_force_bw": 0.05, "pelvis_moment_bwh": 0.02, "torque_bwh": 0.02,
                       "contact_force_bw": 0.05, "contact_moment_bwh": 0.02, "swing_contact_force_bw": 0.02}

# The contact pattern says where a foot or crutch may bear load, not that it does: a stance contact may lift a few
# millimetres off its penalty contact and leave the weight to the others. Below 1 % BW (7.6 N for the SCI subject
# with devices) a contact is counted as bearing nothing; what share of its stance nodes that holds is reported, not
# judged (docs/method.md).
UNLOADED_STANCE_BW = 0.01


# ----------------------------------------------------------------------------- one time point

def point_errors(model: CrutchModel, data, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray,
                 grf: np.ndarray, on_ground: Mapping[str, bool]) -> tuple[dict[str, float], np.ndarray]:
    """Pelvis residual, torque and contact mismatches at one time point (``pinocchio.rnea``, numpy contact laws).

    ``grf`` is the stacked ground-reaction vector (``ocp.GRF_SLICES``: per foot force and moment about the sole
    midpoint, per crutch force). Returns the errors and the generalized forces the motion demands (31, N m / N).
    """
    radius = model.device.crutch_tip_radius_m
    qp, vp, ap = model.to_pin(q), model.to_pin(qd), model.to_pin(qdd)
    pin.forwardKinematics(model.pin, data, qp, vp)
    fext = pin.StdVec_Force()
    for _ in range(model.pin.njoints):
        fext.append(pin.Force.Zero())
    err = {"contact_force_mismatch_n": 0.0, "contact_moment_mismatch_nm": 0.0, "swing_contact_force_n": 0.0}
    for c in CONTACTS:
        sl = GRF_SLICES[c]
        side = c[-1]
        F = np.asarray(grf[sl.start:sl.start + 3], float)
        moment_mismatch = 0.0
        if c.startswith("foot"):
            mid, _ = model.point_state(data, model.foot_mid_name(side))
            M = grf[sl.start + 3:sl.start + 6] + np.cross(mid, F)
            model_f, model_m = np.zeros(3), np.zeros(3)
            for n in model.foot_unit_names(side):
                p, v = model.point_state(data, n)
                f = foot_unit_force(model.foot_unit_group(n), p, v)
                model_f += f
                model_m += np.cross(p - mid, f)
            moment_mismatch = float(np.max(np.abs(model_m - grf[sl.start + 3:sl.start + 6])))
        else:
            tip, v = model.point_state(data, model.crutch_tip_name(side))
            M = np.cross(tip - np.array([0.0, radius, 0.0]), F)
            model_f = crutch_tip_force(radius, tip, v)
        if on_ground[c]:
            err["contact_force_mismatch_n"] = max(err["contact_force_mismatch_n"], float(np.max(np.abs(model_f - F))))
            err["contact_moment_mismatch_nm"] = max(err["contact_moment_mismatch_nm"], moment_mismatch)
        else:
            err["swing_contact_force_n"] = max(err["swing_contact_force_n"], float(np.max(np.abs(model_f))))
        jid = model.pin.getJointId(symbolic_model(model)._wrench_joint(c))
        fext[jid] = fext[jid] + data.oMi[jid].actInv(pin.Force(F, M))
    demanded = model.from_pin(pin.rnea(model.pin, data, qp, vp, ap, fext))
    err["contact_mismatch_n"] = max(err["contact_force_mismatch_n"], err["contact_moment_mismatch_nm"])
    err["pelvis_moment_nm"] = float(np.max(np.abs(demanded[:3])))  # pelvis tilt, list, rotation
    err["pelvis_force_n"] = float(np.max(np.abs(demanded[3:6])))   # pelvis tx, ty, tz
    err["pelvis_residual"] = max(err["pelvis_moment_nm"], err["pelvis_force_n"])
    err["torque_mismatch_nm"] = float(np.max(np.abs(demanded[6:] - tau)))
    return err, demanded


_point_errors = point_errors  # the name the tests and older modules import


# ----------------------------------------------------------------------------- the knee

def knee_targets(setting: KneeSetting, time: np.ndarray, stance: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """theta, theta-dot, theta-ddot (3, N+1) per knee from each foot's swing start (from the contact schedule and
    the node times), 0 elsewhere; at the node that ends the knee cycle the knee is locked again (rates 0)."""
    time = np.asarray(time, float)
    T = time[-1] - time[0]
    out = {}
    for side in ("r", "l"):
        target = np.zeros((3, len(time)))
        knee = knee_for_side(setting, side)
        if knee is not None:
            on = np.asarray(stance[f"foot_{side}"], bool)
            starts = np.where(on[:-1] & ~on[1:])[0] + 1
            t_rel = np.mod(time - time[starts[0]], T)
            eps = 1e-9 * T
            inside = t_rel < knee.t_c - eps  # the cycle's end node is locked: theta-ddot jumps to 0 there
            at_end = np.abs(t_rel - knee.t_c) <= eps
            t = np.minimum(t_rel, knee.t_c)
            target[0] = np.where(inside | at_end, knee.theta(t), 0.0)
            target[1] = np.where(inside, knee.theta_dot(t), 0.0)
            target[2] = np.where(inside, knee.theta_ddot(t), 0.0)
        out[f"knee_angle_{side}"] = target
    return out


def _knee_targets(setting: KneeSetting, time: np.ndarray, stance: Mapping[str, np.ndarray]) -> dict:
    """theta(t) per knee at the nodes (``knee_targets``' angles)."""
    return {k: v[0] for k, v in knee_targets(setting, time, stance).items()}


def knee_errors(model: CrutchModel, setting: KneeSetting, time: np.ndarray, stance: Mapping[str, np.ndarray],
                q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, float]:
    """Largest difference of the knee columns of q, q-dot, q-ddot from the setting's theta(t) (rad, rad/s, rad/s^2)."""
    target = knee_targets(setting, time, stance)
    err = {"knee_error_rad": 0.0, "knee_rate_error_rad_s": 0.0, "knee_acceleration_error_rad_s2": 0.0}
    for k in KNEES:
        col = model.coordinate_index(k)
        for row, (name, x) in enumerate(zip(err, (q, qd, qdd))):
            err[name] = max(err[name], float(np.max(np.abs(np.asarray(x)[:, col] - target[k][row]))))
    return err


def unloaded_stance(model: CrutchModel, stance: Mapping[str, np.ndarray], grf: np.ndarray) -> dict[str, float]:
    """Per contact, the share of its stance nodes (the cycle's last node left out: it is the first) at which it
    bears less than ``UNLOADED_STANCE_BW`` of body weight upwards: the support the pattern gives and the gait leaves."""
    floor = UNLOADED_STANCE_BW * model.body_weight_n
    out = {}
    for c in CONTACTS:
        on = np.asarray(stance[c], bool)[:-1]
        if on.any():
            vertical = np.asarray(grf, float)[:-1, GRF_SLICES[c].start + 1]
            out[c] = round(float(np.mean(vertical[on] < floor)), 4)
    return out


# ----------------------------------------------------------------------------- between nodes

def midpoints(time: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray, grf: np.ndarray,
              jerk: np.ndarray, taud: np.ndarray, collocation: str = "trapezoidal") -> dict[str, np.ndarray]:
    """States halfway through every interval on the curves the collocation defines (numpy).

    Trapezoidal: the cubic Hermite through each state and its rate (q by q-dot, ..., tau by tau-dot), the
    ground reactions linear. Constant rates: q-ddot and tau linear in the interval (their rates held).
    """
    t = np.asarray(time, float)
    t_mid = 0.5 * (t[:-1] + t[1:])
    mid = {name: hermite(t, x, rate, t_mid) for name, x, rate in
           (("q", q, qd), ("qd", qd, qdd), ("qdd", qdd, jerk), ("tau", tau, taud))}
    mid["grf"] = 0.5 * (grf[:-1] + grf[1:])
    if collocation == "constant_rates":
        mid["qdd"], mid["tau"] = 0.5 * (qdd[:-1] + qdd[1:]), 0.5 * (tau[:-1] + tau[1:])
    return mid


def _between(model: CrutchModel, mid: Mapping[str, np.ndarray], stance: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The largest errors over the midpoints (stance is the interval's), in N and N m and relative to
    body weight BW and BW x height."""
    data = model.pin.createData()
    names = ("pelvis_residual", "pelvis_force_n", "pelvis_moment_nm", "torque_mismatch_nm", "contact_mismatch_n",
             "contact_force_mismatch_n", "contact_moment_mismatch_nm", "swing_contact_force_n")
    worst = dict.fromkeys(names, 0.0)
    for k in range(len(mid["q"])):
        err, _ = point_errors(model, data, mid["q"][k], mid["qd"][k], mid["qdd"][k], mid["tau"][k], mid["grf"][k],
                              {c: bool(stance[c][k]) for c in CONTACTS})
        for name in names:
            worst[name] = max(worst[name], err[name])
    bw = model.body_weight_n
    bwh = bw * model.subject.height_m
    out = {k: round(v, 6) for k, v in worst.items()}
    out.update(pelvis_force_bw=worst["pelvis_force_n"] / bw, pelvis_moment_bwh=worst["pelvis_moment_nm"] / bwh,
               torque_bwh=worst["torque_mismatch_nm"] / bwh, contact_force_bw=worst["contact_force_mismatch_n"] / bw,
               contact_moment_bwh=worst["contact_moment_mismatch_nm"] / bwh,
               swing_contact_force_bw=worst["swing_contact_force_n"] / bw)
    return {k: round(v, 6) for k, v in out.items()}


def between_node_errors(model: CrutchModel, sol: Any, time: np.ndarray, stance: Mapping[str, np.ndarray],
                        constant_rates: bool = False) -> dict[str, float]:
    """The errors at every interval midpoint of a ``Guess`` (its Hermite-Simpson midpoints if it has them)."""
    mid = sol.mid if getattr(sol, "mid", None) is not None else midpoints(
        time, sol.q, sol.qd, sol.qdd, sol.tau, sol.grf, sol.jerk, sol.taud,
        "constant_rates" if constant_rates else "trapezoidal")
    return _between(model, mid, stance)


# ----------------------------------------------------------------------------- the whole check

def check_trajectory(model: CrutchModel, setting: KneeSetting, time: np.ndarray, stance: Mapping[str, np.ndarray],
                     q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray, grf: np.ndarray,
                     jerk: np.ndarray | None, taud: np.ndarray | None, collocation: str = "trapezoidal",
                     mid: Mapping[str, np.ndarray] | None = None) -> dict:
    """The check of one solved cycle from its arrays (node rows; ``grf`` stacked as ``ocp.GRF_SLICES``).

    Node errors against ``CHECK_LIMITS``; between-node errors against ``BETWEEN_NODE_LIMITS`` (and, where the
    midpoints are collocation points, ``mid`` of Hermite-Simpson, against ``CHECK_LIMITS`` too). ``passed`` is
    False if any exceeds its limit; ``failed`` names them.
    """
    data = model.pin.createData()
    worst = dict.fromkeys(("pelvis_residual", "torque_mismatch_nm", "contact_mismatch_n", "swing_contact_force_n"), 0.0)
    demand: dict[str, float] = {}
    for k in range(len(time) - 1):  # node N is node 0 a cycle on
        err, tau_k = point_errors(model, data, q[k], qd[k], qdd[k], tau[k], grf[k], {c: bool(stance[c][k]) for c in CONTACTS})
        for name in worst:
            worst[name] = max(worst[name], err[name])
        for name in KNEES + HIPS:
            demand[name] = max(demand.get(name, 0.0), float(abs(tau_k[model.coordinate_index(name)])))
    worst.update(knee_errors(model, setting, time, stance, q, qd, qdd))
    result: dict[str, Any] = {k: round(v, 9) for k, v in worst.items()}
    failed = [k for k, lim in CHECK_LIMITS.items() if not worst[k] <= lim]  # a NaN fails
    if mid is None and (jerk is None or taud is None):
        between: dict[str, Any] = {"error": "no rates (jerk, torque rate) to rebuild the motion between nodes"}
        failed.append("between_nodes")
    else:
        if mid is None:
            mid = midpoints(time, q, qd, qdd, tau, grf, np.asarray(jerk, float), np.asarray(taud, float), collocation)
        between = _between(model, mid, stance)
        failed += [f"between_nodes.{k}" for k, lim in BETWEEN_NODE_LIMITS.items() if not between[k] <= lim]
        if collocation == "hermite_simpson":  # the midpoints are collocation points: node limits hold there
            failed += [f"between_nodes.{k}" for k in ("pelvis_residual", "torque_mismatch_nm", "contact_mismatch_n")
                       if not between[k] <= CHECK_LIMITS[k]]
        between["limits"] = dict(BETWEEN_NODE_LIMITS)
    result["limits"] = dict(CHECK_LIMITS)
    result["torque_demand_nm"] = {k: round(v, 3) for k, v in demand.items()}
    result["unloaded_stance"] = unloaded_stance(model, stance, grf)
    result["between_nodes"] = between
    result["failed"] = failed
    result["passed"] = not failed
    return result


def independent_check(model: CrutchModel, ocp: Any, sol: Any, time: np.ndarray,
                      stance: Mapping[str, np.ndarray]) -> dict:
    """The check of a solved ``Guess`` of ``ocp`` (the OCP is read for its knee setting and scheme only)."""
    return check_trajectory(model, ocp.spec.knee, time, stance, sol.q, sol.qd, sol.qdd, sol.tau, sol.grf, sol.jerk,
                            sol.taud, ocp.spec.collocation, sol.mid)


@lru_cache(maxsize=8)
def _model(subject_json: str, device_json: str) -> CrutchModel:
    return build_model(Subject.model_validate_json(subject_json), Device.model_validate_json(device_json))


def stacked_grf(prediction: Any) -> np.ndarray:
    """The prediction's ground reactions as one row per node in ``ocp.GRF_SLICES`` order (N, N m)."""
    n = np.asarray(prediction.q).shape[0]
    out = np.zeros((n, max(sl.stop for sl in GRF_SLICES.values())))
    for c, sl in GRF_SLICES.items():
        out[:, sl.start:sl.start + 3] = np.asarray(prediction.grf[c], float)
        if sl.stop - sl.start == 6:
            out[:, sl.start + 3:sl.stop] = np.asarray(prediction.grf_moments[c], float)
    return out


def check_prediction(prediction: Any) -> dict:
    """Recompute the independent check from a ``Prediction``'s own arrays (q, qd, qdd, tau, grf, grf_moments,
    time, stance, knee, subject, device; the rates in ``extra``), the model rebuilt with ``build_model``.

    Returns the check dict; ``passed`` is False for a solution whose dynamics, contact forces or knee do not
    hold, at the nodes or between them. Corrupt a copy and watch it fail.
    """
    p = prediction
    model = _model(Subject.model_validate(p.subject).model_dump_json(), Device.model_validate(p.device).model_dump_json())
    extra = p.extra or {}
    jerk, taud = extra.get("jerk"), extra.get("taud")
    raw_mid = extra.get("midpoints")
    mid = {k: np.asarray(v, float) for k, v in raw_mid.items()} if raw_mid else None
    return check_trajectory(model, knee_setting_from_dict(p.knee), np.asarray(p.time, float),
                            {c: np.asarray(v, bool) for c, v in p.stance.items()}, np.asarray(p.q, float),
                            np.asarray(p.qd, float), np.asarray(p.qdd, float), np.asarray(p.tau, float),
                            stacked_grf(p), None if jerk is None else np.asarray(jerk, float),
                            None if taud is None else np.asarray(taud, float),
                            extra.get("collocation", "trapezoidal"), mid)


# ----------------------------------------------------------------------------- infeasibility

def infeasibility_evidence(status: str, check: Mapping, device: Device, limits: Mapping[str, float],
                           knee: KneeSetting, max_violation: float | None = None) -> str | None:
    """Why a solve says no feasible gait was found, or None ("not converged") when nothing proves it.

    Only IPOPT's ``Infeasible_Problem_Detected`` is evidence (``solve.INFEASIBLE_STATUSES``): IPOPT converged
    to a point that locally minimises the constraint violation with the violation left above its tolerance.
    A stop for iterations, time, a too-small step or a failed restoration says where IPOPT ended, which
    depends on where it started (docs/mesh.md, Local optima); the torque such an iterate demands is no
    proof. With the proof, the torques over their bounds at that point are named as its evidence.
    """
    from ..ocp.solve import INFEASIBLE_STATUSES

    if status not in INFEASIBLE_STATUSES:
        return None
    over = torques_over_bounds(check.get("torque_demand_nm", {}), device, limits)
    parts = ["a local minimum of the constraint violation" + (f" ({max_violation:.3g} left)" if max_violation else "")]
    parts.append("; ".join(over) if over else "no torque above its bound at the last iterate")
    return f"no feasible gait found for {describe_setting(knee)} (IPOPT: {status}); " + "; ".join(parts)


def torques_over_bounds(demand: Mapping[str, float], device: Device, limits: Mapping[str, float]) -> list[str]:
    """Each knee or hip torque the motion demands above the motor limit or the hip capacity bound (N m) by more
    than the check's torque tolerance (``CHECK_LIMITS["torque_mismatch_nm"]``)."""
    margin = CHECK_LIMITS["torque_mismatch_nm"]
    over = []
    for k in KNEES:
        need = demand.get(k, 0.0)
        if need > device.knee_motor_peak_torque_nm + margin:
            over.append(f"{k} needs {need:.1f} N m, above the motor limit {device.knee_motor_peak_torque_nm:g} N m")
    for h, bound in limits.items():
        need = demand.get(h, 0.0)
        lim = max(abs(b) for b in bound) if isinstance(bound, (list, tuple)) else bound  # [lower, upper] or |bound|
        if need > lim + margin:
            over.append(f"{h} needs {need:.1f} N m, above the hip capacity bound {lim:.1f} N m")
    return over
