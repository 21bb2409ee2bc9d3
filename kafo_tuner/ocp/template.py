"""Kinematic template of a crutch pattern for a subject, and inverse kinematics onto the model.

Without lab data we build the reference walk ourselves: the pelvis advances at the mean speed,
stance feet and crutch tips stay on their footprints, swinging ones move forward on a smooth arc
that clears the ground. Inverse kinematics (one least-squares NLP over all nodes, periodic)
turns the point targets into joint angles with the knees locked; a locked knee then needs pelvic
hike and hip circumduction, which the solver finds by itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline

from ..model.dynamics import inverse_dynamics, symbolic_model
from ..model.crutch_model import CrutchModel, point_wrench
from ..gait.observed import ObservedGait
from .problem import GRF_SLICES, KNEES, N_GRF, Guess, Mesh
from ..gait.patterns import CONTACTS, CrutchPattern

DEG = np.pi / 180
_SMOOTH_MIN_M = 0.001  # temperature of the smooth minimum over sole-point heights, m


@dataclass(frozen=True)
class GaitTargets:
    """Reference walk settings: stride (m), cycle (s) and the template's geometry."""

    stride_m: float
    cycle_s: float
    crutch_lateral_offset_m: float
    crutch_forward_offset_m: float
    foot_lift_m: float
    crutch_lift_m: float
    foot_lift_per_side_m: tuple[float, float] | None = None   # (right, left), from an observed clearance
    hip_rom_rad: tuple[float, float] | None = None            # (right, left) hip flexion ROM to shape towards

    @property
    def speed_m_s(self) -> float:
        return self.stride_m / self.cycle_s

    def foot_lift(self, side: str) -> float:
        """Peak height of that foot's lowest sole point in swing, m."""
        if self.foot_lift_per_side_m is None:
            return self.foot_lift_m
        return self.foot_lift_per_side_m[0 if side == "r" else 1]


# clearance (toe, mid-swing) per metre of the template's sole lift: measured on the default SCI subject's
# template, whose 5 cm lift gave 3.0 cm clearance (the foot pitches and the toe is not the lowest sole point)
_CLEARANCE_PER_LIFT = 0.6
_MIN_FOOT_LIFT_M = 0.02


def gait_targets(model: CrutchModel, pattern: CrutchPattern, observed: ObservedGait | None = None) -> GaitTargets:
    """The walk the reference is shaped to: the observed one where it is known, else the pattern's typical SCI
    gait (stride per stature and cadence, ``models/patterns/*.json``, two steps per cycle)."""
    ref = pattern.reference
    cycle = 120.0 / ref["cadence_steps_per_min"]
    stride = ref["stride_per_height"] * model.subject.height_m
    lift, rom = None, None
    if observed is not None:
        cycle, stride = observed.cycle_s(cycle), observed.stride_m(stride, cycle)
        if observed.foot_clearance_m is not None:
            c = observed.foot_clearance_m
            lift = tuple(max(v / _CLEARANCE_PER_LIFT, _MIN_FOOT_LIFT_M) for v in (c.right, c.left))
        if observed.hip_flexion_rom_deg is not None:
            h = observed.hip_flexion_rom_deg
            rom = (float(np.radians(h.right)), float(np.radians(h.left)))
    return GaitTargets(stride_m=stride, cycle_s=cycle,
                       crutch_lateral_offset_m=ref["crutch_lateral_offset_m"],
                       crutch_forward_offset_m=ref["crutch_forward_offset_m"],
                       foot_lift_m=ref["foot_lift_m"], crutch_lift_m=ref["crutch_lift_m"],
                       foot_lift_per_side_m=lift, hip_rom_rad=rom)


def contact_paths(model: CrutchModel, mesh: Mesh, targets: GaitTargets, times: np.ndarray) -> dict[str, np.ndarray]:
    """World target (N+1, 3) of each foot midpoint (on the sole) and crutch-tip contact point."""
    S, v = targets.stride_m, targets.speed_m_s
    q0 = np.zeros(model.nq)
    out = {}
    for c in CONTACTS:
        stance = mesh.node_stance(c)
        swing_nodes = np.where(~stance[:-1])[0]
        t_a = times[swing_nodes[0]]
        t_b = times[swing_nodes[-1] + 1]
        side = c[-1]
        sign = 1.0 if side == "r" else -1.0
        if c.startswith("foot"):
            base = model.point_position(model.foot_mid_name(side), q0)
            offset_x, z, lift = base[0], base[2], targets.foot_lift(side)
        else:
            offset_x = targets.crutch_forward_offset_m
            z = sign * (model.dimensions["hip_half_width_m"] + targets.crutch_lateral_offset_m)
            lift = targets.crutch_lift_m
        x_before = v * 0.5 * (t_a + t_b) - 0.5 * S + offset_x
        s = np.clip((times - t_a) / (t_b - t_a), 0.0, 1.0)
        x = x_before + S * (s - np.sin(2 * np.pi * s) / (2 * np.pi))
        y = lift * np.sin(np.pi * s) ** 2
        out[c] = np.column_stack([x, y, np.full_like(x, z)])
    return out


def nominal_pose(model: CrutchModel) -> np.ndarray:
    """Standing-with-crutches pose the inverse kinematics is drawn towards (radians, metres)."""
    q = np.zeros(model.nq)
    for s in ("r", "l"):
        q[model.coordinate_index(f"arm_flex_{s}")] = 10 * DEG
        q[model.coordinate_index(f"arm_add_{s}")] = -8 * DEG
        q[model.coordinate_index(f"elbow_flex_{s}")] = 20 * DEG
        q[model.coordinate_index(f"wrist_dev_{s}")] = -10 * DEG
    q[model.coordinate_index("pelvis_ty")] = model.dimensions["leg_length_m"] - 0.004
    return q


def inverse_kinematics(model: CrutchModel, mesh: Mesh, targets: GaitTargets, times: np.ndarray,
                       penetration_m: float = 0.003) -> tuple[np.ndarray, dict]:
    """Joint angles (N+1, 31) reaching the contact paths with locked knees; periodic with the stride shift."""
    paths = contact_paths(model, mesh, targets, times)
    N = len(times) - 1
    free = np.array([i for i, c in enumerate(model.coordinates) if c not in KNEES])
    nf = len(free)
    Qf = ca.SX.sym("q", nf, N)  # node N is node 0 shifted by the stride
    sel = np.zeros((31, nf))
    sel[free, np.arange(nf)] = 1.0
    radius = model.device.crutch_tip_radius_m
    sole = {s: model.foot_unit_names(s) + [f"heel_{s}"] for s in ("r", "l")}
    names = tuple(sole["r"] + sole["l"] + ["foot_mid_r", "foot_mid_l", "toe_r", "toe_l", "heel_r", "heel_l",
                                           "crutch_tip_r", "crutch_tip_l"])
    col = {n: i for i, n in enumerate(names)}
    fk = symbolic_model(model).points(names)
    qnom = nominal_pose(model)
    v = targets.speed_m_s
    tx = model.coordinate_index("pelvis_tx")
    J = 0
    for k in range(N):
        q = ca.DM(sel) @ Qf[:, k]
        P, _ = fk(q, ca.DM.zeros(31))
        for s in ("r", "l"):
            path = paths[f"foot_{s}"][k]
            mid = P[:, col[f"foot_mid_{s}"]]
            J += 100.0 * ((mid[0] - path[0]) ** 2 + (mid[2] - path[2]) ** 2)
            # foot points forward: heel and toe at the same lateral position
            J += 100.0 * (P[2, col[f"toe_{s}"]] - P[2, col[f"heel_{s}"]]) ** 2
            # the lowest sole point (smooth minimum) at the path height minus the stance penetration:
            # with locked knee and ankle the foot rolls over heel and toe instead of staying flat
            heights = ca.vertcat(*[P[1, col[n]] for n in sole[s]])
            smin = -_SMOOTH_MIN_M * ca.log(ca.sum1(ca.exp(-heights / _SMOOTH_MIN_M)))
            J += 1000.0 * (smin - (path[1] - penetration_m)) ** 2
        for s in ("r", "l"):
            tgt = paths[f"crutch_{s}"][k] + np.array([0.0, radius - penetration_m, 0.0])
            J += 100.0 * ca.sumsqr(P[:, col[f"crutch_tip_{s}"]] - ca.DM(tgt))
        ref = qnom.copy()
        ref[tx] = v * times[k]
        w = np.full(31, 0.05)
        w[tx] = 1.0
        w[model.coordinate_index("pelvis_tz")] = 1.0
        w[model.coordinate_index("pelvis_ty")] = 0.01
        J += ca.sumsqr(ca.DM(np.sqrt(w)) * (q - ca.DM(ref)))
    J += _hip_rom_term(model, paths, targets, times, [ca.DM(sel) @ Qf[:, k] for k in range(N)])
    shift = np.zeros(nf)
    shift[list(free).index(tx)] = targets.stride_m
    for k in range(N):
        nxt = Qf[:, k + 1] if k + 1 < N else Qf[:, 0] + ca.DM(shift)
        dt = times[k + 1] - times[k]
        J += 0.02 * ca.sumsqr((nxt - Qf[:, k]) / dt) * dt
    init = np.tile(qnom[free][:, None], (1, N))
    init[list(free).index(tx)] = v * times[:-1]
    solver = ca.nlpsol("ik", "ipopt", {"x": ca.vec(Qf), "f": J},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": 500, "ipopt.tol": 1e-8})
    sol = solver(x0=init.ravel(order="F"))
    stats = solver.stats()
    qf = np.array(sol["x"]).reshape((nf, N), order="F")
    q = np.zeros((N + 1, 31))
    q[:N, free] = qf.T
    q[N] = q[0]
    q[N, tx] += targets.stride_m
    return q, {"converged": bool(stats["success"]), "status": stats["return_status"],
               "iterations": int(stats["iter_count"]), "cost": float(sol["f"])}


# per node and rad^2, below the contact targets' (100 per m^2, 1000 on sole height); on the study's SCI subject
# 1.0 brought the template's hip ROM from 21 to 37 deg (target 58) without moving the feet off their paths
HIP_ROM_WEIGHT = 1.0


def _hip_rom_term(model: CrutchModel, paths: dict[str, np.ndarray], targets: GaitTargets, times: np.ndarray,
                  q: list) -> ca.SX | float:
    """Draw each hip's flexion towards the observed ROM: its deviation from its own cycle mean follows the foot's
    forward position relative to the advancing pelvis, scaled to half the ROM (0 without an observed ROM)."""
    if targets.hip_rom_rad is None:
        return 0.0
    J = 0.0
    N = len(q)
    for rom, side in zip(targets.hip_rom_rad, ("r", "l")):
        rel = paths[f"foot_{side}"][:N, 0] - targets.speed_m_s * times[:N]
        u = (rel - 0.5 * (rel.max() + rel.min())) / (0.5 * (rel.max() - rel.min()))
        i = model.coordinate_index(f"hip_flexion_{side}")
        h = ca.vertcat(*[qk[i] for qk in q])
        J += HIP_ROM_WEIGHT * ca.sumsqr(h - ca.sum1(h) / N - 0.5 * rom * ca.DM(u))
    return J


def periodic_derivatives(times: np.ndarray, q: np.ndarray, stride_m: float, tx: int):
    """qd, qdd, jerk (N+1, 31) of a periodic trajectory (pelvis_tx advancing by the stride), by splines."""
    T = times[-1] - times[0]
    trend = np.zeros(q.shape[1])
    trend[tx] = stride_m / T
    y = q - np.outer(times - times[0], trend)
    y[-1] = y[0]
    sp = CubicSpline(times, y, bc_type="periodic")
    return sp(times, 1) + trend, sp(times, 2), sp(times, 3)


def balanced_guess(model: CrutchModel, mesh: Mesh, times: np.ndarray, q: np.ndarray, stride_m: float) -> Guess:
    """Full OCP guess: kinematics from the template, ground reactions sharing M(g + a_com), torques by ID."""
    tx = model.coordinate_index("pelvis_tx")
    qd, qdd, jerk = periodic_derivatives(times, q, stride_m, tx)
    N = len(times) - 1
    com = np.array([np.array(symbolic_model(model).center_of_mass(q[k], qd[k])[0]).ravel() for k in range(N + 1)])
    T = times[-1] - times[0]
    com_detr = com.copy()
    com_detr[:, 0] -= stride_m / T * (times - times[0])
    com_detr[-1] = com_detr[0]
    a_com = CubicSpline(times, com_detr, bc_type="periodic")(times, 2)
    total = model.total_mass_kg * (a_com - model.pin.gravity.linear)  # (N+1, 3) ground force needed
    share = {"foot_r": 2.0, "foot_l": 2.0, "crutch_r": 1.0, "crutch_l": 1.0}
    stance = {c: mesh.node_stance(c) for c in CONTACTS}
    grf = np.zeros((N + 1, N_GRF))
    tau = np.zeros((N + 1, 25))
    for k in range(N + 1):
        on = [c for c in CONTACTS if stance[c][k]]
        wsum = sum(share[c] for c in on)
        W = {}
        for c in on:
            F = total[k] * share[c] / wsum
            sl = GRF_SLICES[c]
            grf[k, sl.start:sl.start + 3] = F
            side = c[-1]
            if c.startswith("foot"):
                W[c] = point_wrench(F, model.point_position(model.foot_mid_name(side), q[k]))
            else:
                tip = model.point_position(model.crutch_tip_name(side), q[k])
                W[c] = point_wrench(F, tip - np.array([0, model.device.crutch_tip_radius_m, 0]))
        tau[k] = inverse_dynamics(model, q[k], qd[k], qdd[k], W)[6:]
    taud = periodic_derivatives(times, np.column_stack([tau, np.zeros((N + 1, 6))]), 0.0, 25)[0][:, :25]
    durations = np.array([times[sum(s.n for s in mesh.segments[:i + 1])] - times[sum(s.n for s in mesh.segments[:i])]
                          for i in range(len(mesh.segments))])
    return Guess(q, qd, qdd, tau, grf, jerk, taud, durations, stride_m)
