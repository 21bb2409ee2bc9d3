"""The crutch-orthosis optimal control problem: direct collocation with implicit dynamics.

States q, qd, qdd (free coordinates) and joint torques tau; controls jerk, tau rate and the
ground reactions of every contact (per foot a force and a moment about the foot midpoint, per
crutch a force). Trapezoidal or Hermite-Simpson collocation on a multi-segment mesh: one duration
variable per segment, so relative phase durations are free while the contact schedule stays on
fixed nodes. Hermite-Simpson (separated form) adds every interval's midpoint as a collocation
point with its own states and controls, where the same path constraints hold.

The knees are not free: in stance and after the knee cycle they are locked at 0, during the knee
cycle they follow theta(t). Their q, qd, qdd are therefore known numbers at every node (the
knee cycle segment has the fixed duration t_c), and only their torques are unknown.

Over 400 lines because ``CrutchOCP``'s variables, constraints and cost terms share one layout (the packing of
x and the row blocks of g) that the mirror, the refinement map and the check all read; the mesh is in mesh.py.

A symmetric problem (``ProblemSpec.symmetric``) has the nodes of the first half cycle only: its last
node is its first mirrored left to right (``mirror.py``) and half a stride on, and ``whole_cycle``
rebuilds the second half as the first one's mirror image.

This module builds the problem (``CrutchOCP``); ``solve.py`` runs IPOPT on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from ..model.contact import crutch_tip_force_function, foot_unit_force_function
from ..model.dynamics import symbolic_model
from ..gait.interpolation import hermite
from ..gait.knee import KneeSetting
from .mesh import (KNEES, MESH_SIZES, Mesh, MeshSegment, _stance_runs, add_study_mesh, build_mesh,  # noqa: F401
                   coarser_mesh, finer_mesh, prescribed_knee_midpoints, prescribed_knees, swing_runs)
from .mirror import coordinate_mirror, grf_mirror, half_cycle_nodes, mirrored_name
from ..model.crutch_model import CrutchModel, point_wrench
from ..gait.patterns import CONTACTS

FORMULATION_VERSION = "4"  # bump whenever the problem changes: stored references and cached results depend on it

HIP_FLEXION = ("hip_flexion_r", "hip_flexion_l")
HIPS = ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "hip_flexion_l", "hip_adduction_l", "hip_rotation_l")
LUMBAR = ("lumbar_extension", "lumbar_bending", "lumbar_rotation")

COST_TERMS = ("angular_momentum", "lumbar_power", "joint_power", "knee_torque",
              "jerk", "torque_change", "track_torques", "track_upper_limbs", "track_all", "trip_risk")
# trip risk (``CrutchOCP._trip_risk``): the front of a swinging shoe near the floor, exp(-height / this), m
TRIP_RISK_HEIGHT_M = 0.01
FOREFOOT_GROUPS = ("metatarsal", "toes")  # foot contact-unit groups at the front of the shoe (foot_layout.json)
# the study's chosen function (seed 004, Results): lumbar power, angular momentum, knee torque, 0.01 regularisation
STUDY_COST = {"lumbar_power": 1.0, "angular_momentum": 1.0, "knee_torque": 1.0, "jerk": 0.01, "torque_change": 0.01}
# the default adds the study's tracking terms (Table 1, J_track: hip-flexion and lumbar torques, upper-limb angles
# against the patient's reference), weighted so that they are of the effort terms' size at the solution. Measured
# on the study's SCI subject, locked knee, coarse mesh (docs/performance.md): without them hip ROM shrank to 12 deg
# with stride and speed on their lower bounds; at 0.1, 1 and 10 stride stayed on (or 0.5 % above) its lower
# bound; at 100, stride and cadence inside their bounds, hip ROM 32 deg, tracking 21 % of the objective;
# and trip risk (the front of the swinging shoe near the floor) at weight 1, of the effort terms' size at the
# patient's reference: without it the shoe's front sat on the 2 mm minimum swing height in mid-swing from k_a 30 deg,
# so the bound, not the model, decided clearance (clinician path, 2026-12-22, docs/validation.md)
DEFAULT_COST = {**STUDY_COST, "track_torques": 100.0, "track_upper_limbs": 100.0, "trip_risk": 1.0}
# how the cost integral is normalised: "integral" (the study's Eq. 2), "per_distance" (integral / stride),
# "mean" (integral / the free cycle duration); each also divided by a constant so the objective is order one
COST_MODES = ("integral", "per_distance", "mean")


@dataclass(frozen=True)
class RowBlock:
    """The constraint rows (of ``CrutchOCP.g``) added together: ``rows`` per column, one column per entry of ``at``.

    ``index`` says what a column stands for ("node", "interval", or None for one global column);
    ``per_length`` marks constraints posed at collocation points, whose multipliers scale with the
    interval length (a refined mesh halves them), unlike the defects' and the boundary conditions'.
    """

    label: str
    index: str | None
    rows: int
    at: tuple[int, ...]
    start: int
    per_length: bool

    @property
    def stop(self) -> int:
        """One past the block's last row in ``g``."""
        return self.start + self.rows * len(self.at)


@dataclass
class Bounds:
    """Physical bounds used by the problem (SI; angles in radians)."""

    q_lower: np.ndarray
    q_upper: np.ndarray
    tau_lower: np.ndarray
    tau_upper: np.ndarray
    residual_n: float = 1.0
    residual_nm: float = 1.0
    contact_tolerance_n: float = 2.0
    torque_tolerance_nm: float = 0.5
    stance_slip_m_s: float = 0.05
    stance_drift_m: float = 0.01
    speed_tolerance: float = 0.15
    stride_bounds_m: tuple[float, float] = (0.2, 1.0)
    swing_clearance_m: float = 0.002
    stance_tip_height_m: float = 0.002
    min_foot_width_m: float = 0.08
    min_crutch_foot_width_m: float = 0.08


def default_bounds(model: CrutchModel, motor_limit_nm: float,
                   hip_limits_nm: Mapping[str, float | Sequence[float]] | None = None) -> Bounds:
    """Joint ranges (degrees converted to radians), the knee motor limit and optional hip bounds."""
    deg = np.pi / 180
    rng = {
        "pelvis_tilt": (-30, 30), "pelvis_list": (-20, 20), "pelvis_rotation": (-30, 30),
        "pelvis_tx": (-1.0 / deg, 5.0 / deg), "pelvis_ty": (-2.0 / deg, 2.0 / deg), "pelvis_tz": (-0.5 / deg, 0.5 / deg),
        "hip_flexion_r": (-30, 90), "hip_adduction_r": (-30, 20), "hip_rotation_r": (-30, 30),
        "hip_flexion_l": (-30, 90), "hip_adduction_l": (-30, 20), "hip_rotation_l": (-30, 30),
        "knee_angle_r": (0, 90), "knee_angle_l": (0, 90),
        "lumbar_extension": (-45, 30), "lumbar_bending": (-30, 30), "lumbar_rotation": (-30, 30),
    }
    for s in ("r", "l"):
        rng.update({f"arm_flex_{s}": (-60, 90), f"arm_add_{s}": (-90, 30), f"arm_rot_{s}": (-60, 60),
                    f"elbow_flex_{s}": (0, 120), f"pro_sup_{s}": (-90, 90),
                    f"wrist_flex_{s}": (-60, 60), f"wrist_dev_{s}": (-40, 40)})
    lo = np.array([rng[c][0] * deg for c in model.coordinates])
    hi = np.array([rng[c][1] * deg for c in model.coordinates])
    names = model.coordinates[6:]
    big = 5.0 * model.body_weight_n * model.subject.height_m
    tau_lo, tau_hi = np.full(25, -big), np.full(25, big)
    for k in KNEES:
        i = names.index(k)
        tau_lo[i], tau_hi[i] = -motor_limit_nm, motor_limit_nm
    for name, lim in (hip_limits_nm or {}).items():  # [lower, upper], or a magnitude for both directions
        i = names.index(name)
        tau_lo[i], tau_hi[i] = (lim[0], lim[1]) if isinstance(lim, (list, tuple)) else (-lim, lim)
    return Bounds(lo, hi, tau_lo, tau_hi)


@dataclass
class Scales:
    """Nominal magnitudes: every decision variable is divided by these so IPOPT sees order one."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    tau: float
    taud: float
    force: float
    moment: float


def default_scales(model: CrutchModel) -> Scales:
    trans = np.array([c in ("pelvis_tx", "pelvis_ty", "pelvis_tz") for c in model.coordinates])
    q = np.where(trans, 1.0, 1.0)
    return Scales(q=q, qd=np.full(31, 1.0), qdd=np.full(31, 5.0), jerk=np.full(31, 50.0),
                  tau=0.05 * model.body_weight_n * model.subject.height_m,
                  taud=0.5 * model.body_weight_n * model.subject.height_m,
                  force=model.body_weight_n, moment=0.1 * model.body_weight_n * model.subject.height_m)


GRF_SLICES = {"foot_r": slice(0, 6), "foot_l": slice(6, 12), "crutch_r": slice(12, 15), "crutch_l": slice(15, 18)}
N_GRF = 18


class NodeFunctions:
    """Per-node CasADi functions of the model: dynamics residuals, contact forces, kinematics, costs."""

    def __init__(self, model: CrutchModel) -> None:
        self.model = model
        sym = symbolic_model(model)
        q = ca.SX.sym("q", 31)
        qd = ca.SX.sym("qd", 31)
        qdd = ca.SX.sym("qdd", 31)
        tau = ca.SX.sym("tau", 25)
        grf = ca.SX.sym("grf", N_GRF)
        self.unit_names = {s: model.foot_unit_names(s) for s in ("r", "l")}
        names = tuple(self.unit_names["r"] + self.unit_names["l"]
                      + [model.crutch_tip_name("r"), model.crutch_tip_name("l"),
                         model.foot_mid_name("r"), model.foot_mid_name("l"),
                         model.toe_name("r"), model.toe_name("l"), "heel_r", "heel_l"])
        P, V = sym.points(names)(q, qd)
        col = {n: i for i, n in enumerate(names)}
        radius = model.device.crutch_tip_radius_m

        # contact-model forces and the wrenches the ground-reaction controls apply
        model_grf = []
        wrench_cols = []
        for s in ("r", "l"):
            mid = P[:, col[model.foot_mid_name(s)]]
            F = ca.SX.zeros(3)
            M = ca.SX.zeros(3)
            for n in self.unit_names[s]:
                fi = foot_unit_force_function(model.foot_unit_group(n))(P[:, col[n]], V[:, col[n]])
                F += fi
                M += ca.cross(P[:, col[n]] - mid, fi)
            model_grf += [F, M]
            gF, gM = grf[GRF_SLICES[f"foot_{s}"]][0:3], grf[GRF_SLICES[f"foot_{s}"]][3:6]
            wrench_cols.append(ca.vertcat(gF, gM + ca.cross(mid, gF)))
        for s in ("r", "l"):
            tip = P[:, col[model.crutch_tip_name(s)]]
            model_grf.append(crutch_tip_force_function(radius)(tip, V[:, col[model.crutch_tip_name(s)]]))
            contact_point = tip - ca.vertcat(0, radius, 0)
            wrench_cols.append(point_wrench(grf[GRF_SLICES[f"crutch_{s}"]], contact_point))
        W = ca.horzcat(*wrench_cols)  # order: foot_r, foot_l, crutch_r, crutch_l = model.wrench_bodies
        tau_id = sym.inverse_dynamics(q, qd, qdd, W)
        contact = ca.vertcat(*model_grf)

        heights_r = ca.vertcat(*[P[1, col[n]] for n in self.unit_names["r"]], P[1, col["toe_r"]], P[1, col["heel_r"]])
        heights_l = ca.vertcat(*[P[1, col[n]] for n in self.unit_names["l"]], P[1, col["toe_l"]], P[1, col["heel_l"]])
        tip_h = ca.vertcat(P[1, col["crutch_tip_r"]] - radius, P[1, col["crutch_tip_l"]] - radius)
        slip = {}
        for c, n in (("foot_r", "foot_mid_r"), ("foot_l", "foot_mid_l"),
                     ("crutch_r", "crutch_tip_r"), ("crutch_l", "crutch_tip_l")):
            slip[c] = ca.vertcat(V[0, col[n]], V[2, col[n]])
        lateral = ca.vertcat(P[2, col["foot_mid_r"]], P[2, col["foot_mid_l"]],
                             P[2, col["crutch_tip_r"]], P[2, col["crutch_tip_l"]])
        forward = ca.vertcat(P[0, col["foot_mid_r"]], P[0, col["foot_mid_l"]],
                             P[0, col["crutch_tip_r"]], P[0, col["crutch_tip_l"]])

        L = sym.segment_angular_momenta(q, qd)
        ang_mom = ca.sumsqr(L)
        qd_j = qd[6:]
        lum = [model.coordinates.index(c) - 6 for c in LUMBAR]
        lumbar_power = ca.sumsqr(qd_j[lum] * tau[lum])
        joint_power = ca.sumsqr(qd_j * tau)
        knee_idx = [model.coordinates.index(k) - 6 for k in KNEES]
        knee_torque = ca.sumsqr(tau[knee_idx])

        self.eval = ca.Function(
            "node", [q, qd, qdd, tau, grf],
            [tau_id[:6], tau_id[6:] - tau, grf - contact, heights_r, heights_l, tip_h,
             ca.vertcat(slip["foot_r"], slip["foot_l"], slip["crutch_r"], slip["crutch_l"]), lateral, forward,
             ca.vertcat(ang_mom, lumbar_power, joint_power, knee_torque)],
            ["q", "qd", "qdd", "tau", "grf"],
            ["pelvis_residual", "torque_mismatch", "contact_mismatch", "heights_r", "heights_l", "tip_heights",
             "slip", "lateral", "forward", "costs"])
        self.cost_index = {"angular_momentum": 0, "lumbar_power": 1, "joint_power": 2, "knee_torque": 3}
        self.contact_only = ca.Function("contact", [q, qd], [contact])


@dataclass
class Guess:
    """A full trajectory to start from (physical units): nodes as rows, coordinate order."""

    q: np.ndarray       # (N+1, 31)
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray     # (N+1, 25)
    grf: np.ndarray     # (N+1, 18)
    jerk: np.ndarray    # (N+1, 31)
    taud: np.ndarray    # (N+1, 25)
    durations: np.ndarray
    stride_m: float
    mid: dict[str, np.ndarray] | None = None  # Hermite-Simpson midpoints, N rows: same keys as the nodes


COLLOCATION = ("trapezoidal", "hermite_simpson", "constant_rates")


def hermite_midpoints(guess: Guess, t_nodes: np.ndarray, constant_rates: bool = False) -> dict[str, np.ndarray]:
    """Midpoint states on the cubic Hermite through each state and its rate; controls averaged.

    With ``constant_rates`` (jerk and torque rate held over each interval) q-ddot and tau are linear
    in an interval and the rates at its start hold throughout.
    """
    t = np.asarray(t_nodes, float)
    t_mid = 0.5 * (t[:-1] + t[1:])
    states = {"q": (guess.q, guess.qd), "qd": (guess.qd, guess.qdd), "qdd": (guess.qdd, guess.jerk),
              "tau": (guess.tau, guess.taud)}
    mid = {name: hermite(t, x, rate, t_mid) for name, (x, rate) in states.items()}
    mid.update({name: 0.5 * (u[:-1] + u[1:]) for name, u in (("jerk", guess.jerk), ("taud", guess.taud),
                                                             ("grf", guess.grf))})
    if constant_rates:
        mid.update(qdd=0.5 * (guess.qdd[:-1] + guess.qdd[1:]), tau=0.5 * (guess.tau[:-1] + guess.tau[1:]),
                   jerk=guess.jerk[:-1], taud=guess.taud[:-1])
    return mid


def rates_from_states(guess: Guess, t_nodes: np.ndarray) -> Guess:
    """The same nodes with jerk and torque rate made constant-rate consistent: each interval's
    q-ddot and tau change divided by its length (a guess from another scheme rings node to node)."""
    h = np.diff(np.asarray(t_nodes, float))[:, None]
    jerk, taud = np.diff(guess.qdd, axis=0) / h, np.diff(guess.tau, axis=0) / h
    return replace(guess, jerk=np.vstack([jerk, jerk[:1]]), taud=np.vstack([taud, taud[:1]]), mid=None)


def constant_rate_samples(guess: Guess, t_nodes: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
    """States and rates at times ``t`` on a constant-rate solution: each interval's Taylor polynomial
    from its first node (exact), ground reactions linear."""
    t_nodes = np.asarray(t_nodes, float)
    eps = 1e-9 * (t_nodes[-1] - t_nodes[0])  # a time on a node (to rounding) starts that node's interval
    k = np.clip(np.searchsorted(t_nodes, np.asarray(t, float) + eps, side="right") - 1, 0, len(t_nodes) - 2)
    s = (np.asarray(t, float) - t_nodes[k])[:, None]
    q, qd, qdd, j = guess.q[k], guess.qd[k], guess.qdd[k], guess.jerk[k]
    w = s / (t_nodes[k + 1] - t_nodes[k])[:, None]
    return {"q": q + s * qd + s**2 / 2 * qdd + s**3 / 6 * j, "qd": qd + s * qdd + s**2 / 2 * j, "qdd": qdd + s * j,
            "jerk": j, "tau": guess.tau[k] + s * guess.taud[k], "taud": guess.taud[k],
            "grf": (1 - w) * guess.grf[k] + w * guess.grf[k + 1]}


@dataclass
class ProblemSpec:
    """Everything that defines one problem besides the model: mesh, knee, bounds, targets, cost."""

    mesh: Mesh
    knee: KneeSetting
    bounds: Bounds
    speed_ref_m_s: float
    stride_ref_m: float
    cost: dict[str, float] = field(default_factory=lambda: dict(STUDY_COST))  # tracking terms need targets
    q_track: np.ndarray | None = None     # (N+1, 31) tracking targets
    tau_track: np.ndarray | None = None   # (N+1, 25)
    track_weights: np.ndarray | None = None  # (31,) for track_all
    collocation: str = "trapezoidal"      # or "hermite_simpson", "constant_rates"
    symmetric: bool = False               # solve the first half cycle only; the second is its mirror (mirror.py)
    cost_mode: str = "integral"           # one of COST_MODES
    cycle_bounds_s: tuple[float, float] | None = None  # whole-cycle duration bounds (None: the segments' alone)


class CrutchOCP:
    """Builds the NLP of one prediction (or tracking) problem; ``solve.py`` solves it."""

    def __init__(self, model: CrutchModel, spec: ProblemSpec, nodes: NodeFunctions | None = None) -> None:
        unknown = set(spec.cost) - set(COST_TERMS)
        if unknown:
            raise ValueError(f"unknown cost terms {sorted(unknown)}; known: {', '.join(COST_TERMS)}")
        if spec.cost_mode not in COST_MODES:
            raise ValueError(f"unknown cost mode {spec.cost_mode!r}; choose one of {', '.join(COST_MODES)}")
        if spec.collocation not in COLLOCATION:
            raise ValueError(f"unknown collocation {spec.collocation!r}; choose one of {', '.join(COLLOCATION)}")
        self.model = model
        self.spec = spec
        self.nodes = nodes or NodeFunctions(model)
        self.scales = default_scales(model)
        # symmetric: only the first half cycle is a decision variable; the second is its mirror image
        if spec.symmetric:
            half_cycle_nodes(spec.mesh)  # refuses a mesh whose halves do not mirror (a knee setting per leg)
        self.mesh = Mesh(spec.mesh.segments[:len(spec.mesh.segments) // 2]) if spec.symmetric else spec.mesh
        self.N = self.mesh.n_intervals
        self.hs = spec.collocation == "hermite_simpson"
        # jerk and torque rate held over each interval, the chain q <- qd <- qdd <- jerk integrated exactly
        self.constant_rates = spec.collocation == "constant_rates"
        self.free = np.array([i for i, c in enumerate(model.coordinates) if c not in KNEES])
        self.knee_cols = np.array([model.coordinates.index(k) for k in KNEES])
        self.knees = {k: v[:, :self.N + 1] for k, v in prescribed_knees(spec.mesh, spec.knee).items()}
        self.knees_mid = {k: v[:, :self.N] for k, v in prescribed_knee_midpoints(spec.mesh, spec.knee).items()}
        # stance at nodes 0..N; the last node starts the next half (its mirror) or the next cycle
        self.node_stance = {c: spec.mesh.node_stance(c)[:self.N + 1] for c in CONTACTS}
        self._build()

    # ----- variable layout ---------------------------------------------------------------
    def _build(self) -> None:
        N, nf = self.N, len(self.free)
        S = self.scales
        blocks = [("q", nf), ("qd", nf), ("qdd", nf), ("tau", 25), ("jerk", nf), ("taud", 25), ("grf", N_GRF)]
        self.layout = blocks
        syms = {name: ca.MX.sym(name, n, N + 1) for name, n in blocks}
        # Hermite-Simpson: every interval's midpoint has its own states and controls (separated form)
        msyms = {name: ca.MX.sym(name + "_mid", n, N if self.hs else 0) for name, n in blocks}
        nseg = len(self.mesh.segments)
        dur = ca.MX.sym("durations", nseg)
        stride = ca.MX.sym("stride")
        self.x = ca.vertcat(*[ca.vec(syms[n]) for n, _ in blocks], *[ca.vec(msyms[n]) for n, _ in blocks], dur, stride)
        self.syms, self.dur, self.stride = syms, dur, stride

        sf = self.free
        sc = {"q": S.q[sf], "qd": S.qd[sf], "qdd": S.qdd[sf], "tau": np.full(25, S.tau),
              "jerk": S.jerk[sf], "taud": np.full(25, S.taud),
              "grf": np.array([S.force] * 3 + [S.moment] * 3 + [S.force] * 3 + [S.moment] * 3 + [S.force] * 6)}
        self.var_scale = sc
        phys = {n: ca.diag(ca.DM(sc[n])) @ syms[n] for n, _ in blocks}
        mphys = {n: ca.diag(ca.DM(sc[n])) @ msyms[n] for n, _ in blocks}
        self.phys, self.mphys = phys, mphys

        # full coordinate matrices: free rows from variables, knee rows prescribed
        sel = np.zeros((31, nf))
        sel[sf, np.arange(nf)] = 1.0
        ksel = np.zeros((31, 2))
        ksel[self.knee_cols, [0, 1]] = 1.0

        # prescribed knee q, qd, qdd are NLP parameters, so one solver serves every knee setting
        self.p_knee = ca.MX.sym("knee", 6, N + 1)  # rows: (q, qd, qdd) x (right, left)
        self.p_knee_mid = ca.MX.sym("knee_mid", 6, N if self.hs or self.constant_rates else 0)

        def full(values: dict, name: str, row: int, known_all: ca.MX) -> ca.MX:
            known = known_all[2 * row:2 * row + 2, :]
            return ca.DM(sel) @ values[name] + ca.DM(ksel) @ known

        Q, QD, QDD = (full(phys, n, r, self.p_knee) for r, n in enumerate(("q", "qd", "qdd")))
        self.Q, self.QD, self.QDD = Q, QD, QDD
        TAU, GRF = phys["tau"], phys["grf"]

        g, lbg, ubg = [], [], []
        self.row_blocks: list[RowBlock] = []

        def add(expr, lo, hi, label: str = "", index: str | None = None, at=None, per_length: bool = False):
            cols = expr.shape[1]
            at = tuple(int(a) for a in (range(cols) if at is None else at)) if index is not None else (0,)
            assert index is None or len(at) == cols, (label, len(at), cols)
            start = self.row_blocks[-1].stop if self.row_blocks else 0
            self.row_blocks.append(RowBlock(label, index, expr.shape[0] if index is not None else expr.numel(),
                                            at, start, per_length))
            expr = ca.vec(expr)
            g.append(expr)
            n = expr.shape[0]
            lbg.append(np.broadcast_to(np.asarray(lo, float), (n,)).copy() if np.ndim(lo) == 0 else np.asarray(lo, float).ravel())
            ubg.append(np.broadcast_to(np.asarray(hi, float), (n,)).copy() if np.ndim(hi) == 0 else np.asarray(hi, float).ravel())

        # collocation defects, scaled by the state's nominal value
        seg_of = self.mesh.segment_of_interval
        segs, frac = self.mesh.segments, self.mesh.interval_fractions
        h = ca.vertcat(*[dur[seg_of[k]] / segs[seg_of[k]].n if segs[seg_of[k]].widths is None
                         else dur[seg_of[k]] * frac[k] for k in range(N)]).T  # 1 x N
        self.h = h
        if self.constant_rates:  # Taylor polynomials, exact for a jerk constant over the interval
            J, H = phys["jerk"][:, :N], ca.repmat(h, nf, 1)
            q, qd, qdd = phys["q"], phys["qd"], phys["qdd"]
            for name, X, expected in (("q", q, q[:, :N] + H * qd[:, :N] + H**2 / 2 * qdd[:, :N] + H**3 / 6 * J),
                                      ("qd", qd, qd[:, :N] + H * qdd[:, :N] + H**2 / 2 * J),
                                      ("qdd", qdd, qdd[:, :N] + H * J)):
                add(ca.diag(ca.DM(1.0 / sc[name])) @ (X[:, 1:] - expected), 0.0, 0.0, f"defect:{name}", "interval")
            T_ = phys["tau"]
            add((T_[:, 1:] - T_[:, :N] - ca.repmat(h, 25, 1) * phys["taud"][:, :N]) / S.tau, 0.0, 0.0, "defect:tau",
                "interval")
        chain = (("q", "qd"), ("qd", "qdd"), ("qdd", "jerk"), ("tau", "taud"))
        for state, rate in () if self.constant_rates else chain:  # trapezoidal or Hermite-Simpson
            X, Xd = phys[state], phys[rate]
            H = ca.repmat(h, X.shape[0], 1)
            inv = ca.diag(ca.DM(1.0 / sc[state]))
            if not self.hs:  # trapezoidal
                add(inv @ (X[:, 1:] - X[:, :-1] - 0.5 * (Xd[:, 1:] + Xd[:, :-1]) * H), 0.0, 0.0, f"defect:{state}",
                    "interval")
                continue
            Xm, Xdm = mphys[state], mphys[rate]
            # midpoint on the cubic Hermite of the interval, and Simpson's rule across it
            add(inv @ (Xm - 0.5 * (X[:, :-1] + X[:, 1:]) - H / 8 * (Xd[:, :-1] - Xd[:, 1:])), 0.0, 0.0,
                f"hermite:{state}", "interval")
            add(inv @ (X[:, 1:] - X[:, :-1] - H / 6 * (Xd[:, :-1] + 4 * Xdm + Xd[:, 1:])), 0.0, 0.0,
                f"simpson:{state}", "interval")

        # per-node model functions, mapped over nodes 0..N-1 (node N is node 0, or its mirror, by periodicity)
        nodes = self.nodes.eval.map(N, "serial")
        node_in = (Q[:, :N], QD[:, :N], QDD[:, :N], TAU[:, :N], GRF[:, :N])
        out = nodes(*node_in)
        # every call of the node function (inputs, outputs): derivatives.py differentiates through them by hand
        self.node_calls = [(node_in, out)]
        (pelvis_res, tau_mis, grf_mis, h_r, h_l, tip_h, slip, lateral, forward, costs) = out
        self.node_out = out
        b = self.spec.bounds
        stance = {c: on[:N] for c, on in self.node_stance.items()}  # node k's stance is its interval's
        grf_lo, grf_hi = self._grf_bounds()
        self.grf_bounds = (grf_lo, grf_hi)
        self._point_constraints(out, stance, add, where="node")
        mid_costs = None
        if self.hs:
            Qm, QDm, QDDm = (full(mphys, n, r, self.p_knee_mid) for r, n in enumerate(("q", "qd", "qdd")))
            self.Qm = Qm
            mid_in = (Qm, QDm, QDDm, mphys["tau"], mphys["grf"])
            mid_out = nodes(*mid_in)
            self.node_calls.append((mid_in, mid_out))
            self._point_constraints(mid_out, stance, add, where="interval")
            mid_costs = mid_out[9]
        if self.constant_rates:
            self._midpoint_contact(phys, h, full, nodes, stance, add)

        self._no_sliding(forward, lateral, stride, add)
        # no crossing: feet apart, crutch tips lateral to the feet
        add(lateral[0, :] - lateral[1, :], b.min_foot_width_m, np.inf, "feet apart", "node", per_length=True)
        add(lateral[2, :] - lateral[0, :], b.min_crutch_foot_width_m, np.inf, "right crutch out", "node",
            per_length=True)
        add(lateral[1, :] - lateral[3, :], b.min_crutch_foot_width_m, np.inf, "left crutch out", "node",
            per_length=True)
        # symmetry of foot-crutch lateral distance at the cycle start
        add((lateral[2, 0] - lateral[0, 0]) - (lateral[1, 0] - lateral[3, 0]), 0.0, 0.0, "symmetry")

        # periodicity: node N is node 0 advanced by the stride (pelvis_tx), or, solving a half cycle,
        # node 0 mirrored and advanced by half the stride
        tx = list(self.free).index(self.model.coordinates.index("pelvis_tx"))
        shift = np.zeros(nf)
        shift[tx] = 0.5 if self.spec.symmetric else 1.0
        maps = self._mirror_maps() if self.spec.symmetric else {}
        for name in ("q", "qd", "qdd", "tau", "grf", "jerk", "taud"):
            X = phys[name]
            d = X[:, N] - (ca.DM(maps[name]) @ X[:, 0] if maps else X[:, 0])
            if name == "q":
                d = d - ca.DM(shift) * stride
            add(d / ca.DM(sc[name]), 0.0, 0.0, f"periodic {name}")
        T = ca.sum1(dur)
        self.T = T  # of the span solved: the cost is its mean over it
        cycle_s = 2 * T if self.spec.symmetric else T
        add(stride / cycle_s, (1 - b.speed_tolerance) * self.spec.speed_ref_m_s,
            (1 + b.speed_tolerance) * self.spec.speed_ref_m_s, "speed")
        if self.spec.cycle_bounds_s is not None:
            add(cycle_s, self.spec.cycle_bounds_s[0], self.spec.cycle_bounds_s[1], "cycle duration")

        self.g = ca.vertcat(*g)
        assert self.row_blocks[-1].stop == self.g.shape[0]
        self.lbg = np.concatenate(lbg)
        self.ubg = np.concatenate(ubg)
        self.f, self.cost_parts = self._cost(costs, h, mid_costs)
        self._variable_bounds()

    def _midpoint_contact(self, phys: dict, h: ca.MX, full, nodes: ca.Function, stance, add) -> None:
        """Constant rates: contact, swing-height and slip constraints also at every interval's midpoint.

        The states there are exact (each interval's Taylor polynomial), the ground reactions linear. The
        stiff contact models are what drifts most between nodes once the dynamics are integrated exactly
        (88-141 N on the default mesh, against 2 N at the nodes); the dynamics stay node-wise.
        """
        N, nf = self.N, len(self.free)
        Hh = 0.5 * ca.repmat(h, nf, 1)
        J, q, qd, qdd = (phys[n][:, :N] for n in ("jerk", "q", "qd", "qdd"))
        half = {"q": q + Hh * qd + Hh**2 / 2 * qdd + Hh**3 / 6 * J, "qd": qd + Hh * qdd + Hh**2 / 2 * J,
                "qdd": qdd + Hh * J}
        Qm, QDm, QDDm = (full(half, n, r, self.p_knee_mid) for r, n in enumerate(("q", "qd", "qdd")))
        tau = phys["tau"][:, :N] + 0.5 * ca.repmat(h, 25, 1) * phys["taud"][:, :N]
        grf = 0.5 * (phys["grf"][:, :N] + phys["grf"][:, 1:])
        self.mid_out = nodes(Qm, QDm, QDDm, tau, grf)
        self.node_calls.append(((Qm, QDm, QDDm, tau, grf), self.mid_out))
        self._point_constraints(self.mid_out, stance, add, dynamics=False, where="interval")

    def _point_constraints(self, out, stance: Mapping[str, np.ndarray], add, dynamics: bool = True,
                           where: str = "node") -> None:
        """Dynamics, contact and swing constraints at N collocation points (nodes, or midpoints) of known stance.

        ``where`` says which: "node" (columns are nodes) or "interval" (columns are interval midpoints)."""
        (pelvis_res, tau_mis, grf_mis, h_r, h_l, tip_h, slip, _lateral, _forward, _costs) = out
        b, S = self.spec.bounds, self.scales
        tag = "" if where == "node" else "mid "
        if dynamics:
            add(pelvis_res[0:3, :], -b.residual_n, b.residual_n, tag + "pelvis force", where, per_length=True)
            add(pelvis_res[3:6, :], -b.residual_nm, b.residual_nm, tag + "pelvis moment", where, per_length=True)
            add(tau_mis / S.tau, -b.torque_tolerance_nm / S.tau, b.torque_tolerance_nm / S.tau, tag + "torque", where,
                per_length=True)
        tol_f = b.contact_tolerance_n
        heights = {"foot_r": h_r, "foot_l": h_l, "crutch_r": tip_h[0, :], "crutch_l": tip_h[1, :]}
        slip_rows = {"foot_r": slice(0, 2), "foot_l": slice(2, 4), "crutch_r": slice(4, 6), "crutch_l": slice(6, 8)}
        for c in CONTACTS:
            st = np.where(stance[c])[0]
            if len(st):
                # contact model = ground-reaction control in stance (force rows in N, moments in N m)
                add(grf_mis[GRF_SLICES[c], st] / S.force, -tol_f / S.force, tol_f / S.force, f"{tag}contact {c}", where,
                    st, per_length=True)
                if c.startswith("crutch") and np.isfinite(b.stance_tip_height_m):  # no higher than a swing's least
                    add(heights[c][:, st], -np.inf, b.stance_tip_height_m, f"{tag}stance height {c}", where, st,
                        per_length=True)
            sw = np.where(~stance[c])[0]
            if len(sw):
                add(heights[c][:, sw], b.swing_clearance_m, np.inf, f"{tag}swing height {c}", where, sw, per_length=True)
        for c in CONTACTS:
            st = np.where(stance[c])[0]
            if len(st):
                add(slip[slip_rows[c], st], -b.stance_slip_m_s, b.stance_slip_m_s, f"{tag}slip {c}", where, st,
                    per_length=True)

    def _grf_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-reaction control bounds (physical): zero in swing, normal force >= 0 in stance."""
        N = self.N
        big = 3.0 * self.model.body_weight_n
        lo = np.full((N_GRF, N + 1), -big)
        hi = np.full((N_GRF, N + 1), big)
        for c in CONTACTS:
            rows = GRF_SLICES[c]
            st = self.node_stance[c]
            idx = np.arange(rows.start, rows.stop)
            lo[rows.start + 1, st] = 0.0       # vertical force pushes only
            lo[np.ix_(idx, ~st)] = 0.0
            hi[np.ix_(idx, ~st)] = 0.0
        return lo, hi

    def _cost(self, costs: ca.MX, h: ca.MX, mid_costs: ca.MX | None = None):
        """Weighted cost: the chosen terms integrated over the cycle, each normalised by its scale, over T.

        Trapezoidal weights on the nodes; with Hermite-Simpson, Simpson's rule (nodes 1/6, midpoint
        4/6 of each interval). The study minimises the integral itself. Divided by the free cycle
        duration T it is the cycle mean: measured on the default mesh (SCI subject, locked knee from
        the reference), the integral took 856 IPOPT iterations (405 s) against 217 (100 s), and the
        integral over a constant reference duration wandered past 450. Both end with the durations on
        their bounds (the integral at the shortest cycle, the mean at the longest), so neither follows
        the study's trends.
        """
        spec = self.spec
        N = self.N
        self.p_qtrack = ca.MX.sym("q_track", 31, N + 1)
        self.p_tautrack = ca.MX.sym("tau_track", 25, N + 1)
        w_node = 0.5 * (ca.horzcat(h, 0) + ca.horzcat(0, h))  # 1 x (N+1) trapezoid weights
        # node N folds onto node 0 (for a half cycle, onto its mirror image: every term is mirror-invariant)
        w_node = w_node[:, :N] + ca.horzcat(w_node[:, N], ca.MX.zeros(1, N - 1))
        nodes = {"costs": costs, "trip": self._trip_risk(h), "Q": self.Q[:, :N], "tau": self.phys["tau"][:, :N], "jerk": self.phys["jerk"][:, :N],
                 "taud": self.phys["taud"][:, :N], "q_track": self.p_qtrack[:, :N], "tau_track": self.p_tautrack[:, :N]}
        if mid_costs is not None:
            m = self.mphys
            mids = {"costs": mid_costs, "trip": 0.5 * (nodes["trip"] + ca.horzcat(nodes["trip"][:, 1:], 0)), "Q": self.Qm, "tau": m["tau"], "jerk": m["jerk"], "taud": m["taud"],
                    "q_track": 0.5 * (self.p_qtrack[:, :N] + self.p_qtrack[:, 1:]),
                    "tau_track": 0.5 * (self.p_tautrack[:, :N] + self.p_tautrack[:, 1:])}
        parts = {}
        for term, weight in spec.cost.items():
            if weight == 0:
                continue
            vals, norm = self._term(term, nodes)
            if self.constant_rates and term in ("jerk", "torque_change"):  # one value per interval
                parts[term] = ca.mtimes(h, vals.T) / norm
            elif mid_costs is None:
                parts[term] = ca.mtimes(w_node, vals.T) / norm
            else:  # Simpson: a node carries h/6 of each interval it bounds (a third of its trapezoid weight)
                mid_vals, _ = self._term(term, mids)
                parts[term] = (ca.mtimes(w_node, vals.T) / 3 + ca.mtimes(h, mid_vals.T) * (2 / 3)) / norm
        self.term_names = tuple(parts)
        self.p_weight = ca.MX.sym("weights", len(parts))
        self.p_scale = ca.MX.sym("term_scales", len(parts))
        self.term_scales = {t: 1.0 for t in parts}
        f = sum((self.p_weight[i] * parts[t] / self.p_scale[i] for i, t in enumerate(parts)), ca.MX(0)) / self.normaliser
        return f, parts

    def _trip_risk(self, h: ca.MX) -> ca.MX:
        """Trip risk at nodes 0..N-1 (1 x N): for each swinging foot, the sum over the front of its shoe (forefoot
        units and toe) of exp(-height / ``TRIP_RISK_HEIGHT_M``), weighted by sin^2 of the node's fraction of its
        swing, so that it counts in mid-swing (where clearance is measured) and not where the foot leaves or meets
        the ground. A patient who fears catching the toe keeps a margin this term prices against effort."""
        N = self.N
        total = ca.MX.zeros(1, N)
        for out_i, side in ((3, "r"), (4, "l")):
            units = self.model.foot_unit_names(side)
            rows = [i for i, n in enumerate(units) if self.model.foot_unit_group(n) in FOREFOOT_GROUPS] + [len(units)]
            risk = ca.sum1(ca.exp(-self.node_out[out_i][rows, :] / TRIP_RISK_HEIGHT_M))
            for k, j in swing_runs(self.node_stance[f"foot_{side}"], N):
                since = [ca.MX(0)]  # time from the swing's first node (a running sum: no call to a CasADi Function,
                for m in range(k, j):  # which the compiled derivatives could not see through)
                    since.append(since[-1] + h[:, m])
                weight = ca.sin(np.pi * ca.horzcat(*since[:-1]) / since[-1]) ** 2
                total[:, k:j] = total[:, k:j] + weight * risk[:, k:j]
        return total

    @property
    def normaliser(self) -> ca.MX:
        """What the cost integral is divided by (``cost_mode``): a constant, the stride, or the free duration.

        The constants are the reference's span duration and stride, so all modes agree at the reference and
        the objective there is the weighted sum of term ratios (order one)."""
        span_ref = self.spec.stride_ref_m / self.spec.speed_ref_m_s * (0.5 if self.spec.symmetric else 1.0)
        if self.spec.cost_mode == "integral":
            return ca.MX(span_ref)
        if self.spec.cost_mode == "per_distance":
            return span_ref * self.stride / self.spec.stride_ref_m
        return self.T

    def _term(self, term: str, at: Mapping[str, ca.MX]) -> tuple[ca.MX, float]:
        """One cost term's integrand (1 x points) at a set of collocation points, and its normalising scale."""
        spec, S = self.spec, self.scales
        mass_scale = self.model.body_weight_n * self.model.subject.height_m
        if term in self.nodes.cost_index:
            norm = {"angular_momentum": (0.02 * mass_scale) ** 2 / 9.81, "lumbar_power": (0.01 * mass_scale) ** 2,
                    "joint_power": (0.05 * mass_scale) ** 2, "knee_torque": 25.0 ** 2}[term]
            return at["costs"][self.nodes.cost_index[term], :], norm
        if term == "trip_risk":
            return at["trip"], 1.0
        if term == "jerk":
            return ca.sum1((at["jerk"] / ca.DM(self.var_scale["jerk"])) ** 2), float(len(self.free))
        if term == "torque_change":
            return ca.sum1((at["taud"] / S.taud) ** 2), 25.0
        if term == "track_all":
            wq = ca.DM(spec.track_weights if spec.track_weights is not None else np.ones(31))
            return ca.sum1(ca.diag(wq) @ (at["Q"] - at["q_track"]) ** 2), (3 * np.pi / 180) ** 2 * 31
        if term == "track_upper_limbs":
            idx = list(range(17, 31))
            return ca.sum1((at["Q"][idx, :] - at["q_track"][idx, :]) ** 2), (5 * np.pi / 180) ** 2 * len(idx)
        if term == "track_torques":
            names = self.model.coordinates[6:]
            idx = [names.index(c) for c in LUMBAR + HIP_FLEXION]
            return ca.sum1((at["tau"][idx, :] - at["tau_track"][idx, :]) ** 2), (0.02 * mass_scale) ** 2 * len(idx)
        raise ValueError(term)  # pragma: no cover - guarded in __init__

    @property
    def p(self) -> ca.MX:
        """All NLP parameters: prescribed knees (nodes, midpoints), tracking targets, cost weights and term scales."""
        return ca.vertcat(ca.vec(self.p_knee), ca.vec(self.p_knee_mid), ca.vec(self.p_qtrack), ca.vec(self.p_tautrack),
                          self.p_weight, self.p_scale)

    def p_value(self) -> np.ndarray:
        """Numeric parameter vector for this problem (same order as ``p``)."""
        N = self.N
        knee = np.vstack([self.knees[k][row] for row in range(3) for k in KNEES])
        with_mid = self.hs or self.constant_rates
        knee_mid = (np.vstack([self.knees_mid[k][row] for row in range(3) for k in KNEES]) if with_mid
                    else np.zeros((6, 0)))
        # tracking targets of the span solved (a half-cycle problem tracks the first half of a whole-cycle target)
        qt = self.spec.q_track[:N + 1].T if self.spec.q_track is not None else np.zeros((31, N + 1))
        tt = self.spec.tau_track[:N + 1].T if self.spec.tau_track is not None else np.zeros((25, N + 1))
        w = [self.spec.cost[t] for t in self.term_names]
        sc = [self.term_scales[t] for t in self.term_names]
        return np.concatenate([knee.ravel(order="F"), knee_mid.ravel(order="F"), qt.ravel(order="F"),
                               tt.ravel(order="F"), w, sc])

    def structure_key(self) -> str:
        """Everything that fixes the NLP's symbolic structure (not its bounds or parameters)."""
        m = self.model
        segs = tuple((seg.n, tuple(sorted(seg.stance.items())), seg.knee_side, seg.widths)
                     for seg in self.spec.mesh.segments)
        return repr((m.subject.model_dump_json(), m.device.model_dump_json(), segs, self.term_names,
                     self.spec.collocation, self.spec.symmetric, self.spec.cost_mode, self.spec.cycle_bounds_s is None,
                     None if self.spec.track_weights is None else tuple(np.round(self.spec.track_weights, 12))))

    def term_values(self, x: np.ndarray) -> dict[str, float]:
        """Value of every cost term (time-averaged, before weights and scales) at a scaled decision vector."""
        fn = ca.Function("cost_terms", [self.x, self.p], [ca.vertcat(*[v / self.T for v in self.cost_parts.values()])])
        vals = np.array(fn(x, self.p_value())).ravel()
        return dict(zip(self.cost_parts, vals))

    def term_contributions(self, x: np.ndarray) -> dict[str, float]:
        """Each cost term's part of the objective at a scaled decision vector (weighted, scaled, normalised:
        they add up to the objective)."""
        parts = [self.p_weight[i] * self.cost_parts[t] / self.p_scale[i] / self.normaliser
                 for i, t in enumerate(self.term_names)]
        fn = ca.Function("cost_contributions", [self.x, self.p], [ca.vertcat(*parts)])
        return dict(zip(self.term_names, np.array(fn(x, self.p_value())).ravel().tolist()))

    def _mirror_maps(self) -> dict[str, np.ndarray]:
        """Per variable block, the matrix that mirrors one node's values left to right (mirror.py)."""
        perm, sign = coordinate_mirror(self.model.coordinates)
        free = list(self.free)
        if any(perm[i] not in free for i in free):
            raise ValueError("a prescribed coordinate mirrors a free one")
        fperm = np.array([free.index(perm[i]) for i in free])
        fsign = sign[self.free]
        tperm, tsign = perm[6:] - 6, sign[6:]  # joint torques: every coordinate after the pelvis' six
        gperm, gsign = grf_mirror(GRF_SLICES)
        out = {}
        for name, (pm, sg) in {"q": (fperm, fsign), "qd": (fperm, fsign), "qdd": (fperm, fsign),
                               "tau": (tperm, tsign), "grf": (gperm, gsign), "jerk": (fperm, fsign),
                               "taud": (tperm, tsign)}.items():
            M = np.zeros((len(pm), len(pm)))
            M[np.arange(len(pm)), pm] = sg
            out[name] = M
        return out

    def _no_sliding(self, forward: ca.MX, lateral: ca.MX, stride: ca.MX, add) -> None:
        """In each stance the foot midpoint / crutch tip stays (within the drift bound) where it touched down.

        Runs are found on the whole cycle. Solving a half cycle, node j of the second half is node j - N
        of the first with the other side's contact, mirrored (lateral position negated) and half a stride
        on; a run is posed once, by the contact whose run starts in the first half.
        """
        N, b = self.N, self.spec.bounds
        half = self.spec.symmetric
        row = {c: i for i, c in enumerate(CONTACTS)}

        def position(c: str, j: int) -> tuple[ca.MX, ca.MX, int]:
            if j < N:
                return forward[row[c], j], lateral[row[c], j], j
            m = row[mirrored_name(c)]
            return forward[m, j - N] + stride / 2, -lateral[m, j - N], j - N

        for c in CONTACTS:
            on = self.spec.mesh.node_stance(c)[:2 * N if half else N]
            for run in _stance_runs(on):
                anchor = run[0]
                if anchor >= N:  # a second-half run: the mirrored contact's first-half run
                    continue
                x0, z0, _ = position(c, anchor)
                for j in run[1:]:
                    x, z, col = position(c, j)
                    wrapped = j < anchor  # after the cycle end: node j is node j + 2N (or N), a stride on
                    label = f"drift {c}" if j < N else f"drift {c} (mirrored)"
                    add(ca.vertcat(x + (stride if wrapped else 0) - x0, z - z0), -b.stance_drift_m,
                        b.stance_drift_m, label, "node", [col], per_length=True)

    def set_term_scales(self, scales: dict[str, float], floor: float = 1e-8) -> None:
        """Divide every cost term by its scale (terms of similar magnitude, as in the study)."""
        self.term_scales = {t: max(abs(scales.get(t, 1.0)), floor) for t in self.term_names}

    def _variable_bounds(self) -> None:
        """Box bounds of the scaled decision vector: node blocks, midpoint blocks, durations, stride."""
        N, sf, b = self.N, self.free, self.spec.bounds
        ql, qu = np.repeat(b.q_lower[sf][:, None], N + 1, axis=1), np.repeat(b.q_upper[sf][:, None], N + 1, axis=1)
        free_names = [self.model.coordinates[i] for i in sf]
        # fix the pelvis' forward and lateral position at the cycle start (translation invariance)
        # (with a mirrored half cycle the plane z = 0 is the mirror plane, which already fixes the lateral position)
        for name in ("pelvis_tx",) if self.spec.symmetric else ("pelvis_tx", "pelvis_tz"):
            i = free_names.index(name)
            ql[i, 0] = qu[i, 0] = 0.0
        gl, gu = self.grf_bounds
        common = {"qd": (-20.0, 20.0), "qdd": (-200.0, 200.0), "tau": (b.tau_lower[:, None], b.tau_upper[:, None]),
                  "jerk": (-5000.0, 5000.0), "taud": (-1e4, 1e4)}
        at_nodes = dict(common, q=(ql, qu), grf=(gl, gu))
        # a midpoint has its interval's stance; the cycle-start pin is node 0's alone
        at_mids = dict(common, q=(b.q_lower[sf][:, None], b.q_upper[sf][:, None]), grf=(gl[:, :N], gu[:, :N]))
        lo, hi = [], []
        for limits, ncol in ((at_nodes, N + 1),) + (((at_mids, N),) if self.hs else ()):
            for name, n in self.layout:
                s = self.var_scale[name][:, None]
                for side, out in zip(limits[name], (lo, hi)):
                    out.append((np.broadcast_to(side, (n, ncol)) / s).ravel(order="F"))
        segs = self.mesh.segments
        lo.append(np.array([s.duration_bounds[0] for s in segs]))
        hi.append(np.array([s.duration_bounds[1] for s in segs]))
        lo.append(np.array([b.stride_bounds_m[0]]))
        hi.append(np.array([b.stride_bounds_m[1]]))
        self.lbx = np.concatenate(lo)
        self.ubx = np.concatenate(hi)

    # ----- packing ------------------------------------------------------------------------
    def _free_columns(self, values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The decision-variable columns of each block (coordinate blocks without the prescribed knees)."""
        sf = self.free
        return {n: values[n][:, sf] if n in ("q", "qd", "qdd", "jerk") else values[n] for n, _ in self.layout}

    def pack(self, guess: Guess) -> np.ndarray:
        """Scaled decision vector from a physical guess (node rows; midpoints from ``guess.mid`` or its curves).

        A whole-cycle guess for a half-cycle problem gives its first half."""
        guess = self.first_half(guess)
        mats = self._free_columns(vars(guess))
        parts = [(mats[n].T / self.var_scale[n][:, None]).ravel(order="F") for n, _ in self.layout]
        if self.hs:
            mid = guess.mid
            if mid is None or mid["q"].shape[0] != self.N:
                mid = hermite_midpoints(guess, self.mesh.node_times(guess.durations))
            mats = self._free_columns(mid)
            parts += [(mats[n].T / self.var_scale[n][:, None]).ravel(order="F") for n, _ in self.layout]
        parts.append(np.asarray(guess.durations, float))
        parts.append(np.array([guess.stride_m]))
        return np.clip(np.concatenate(parts), self.lbx, self.ubx)

    def unpack(self, x: np.ndarray) -> Guess:
        """Physical trajectories (node rows, all 31 coordinates; midpoints in ``mid``) from a scaled decision vector."""
        x = np.asarray(x, float).ravel()
        N, sf = self.N, self.free
        k = 0

        def read(ncol: int, knees: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            nonlocal k
            out = {}
            for name, n in self.layout:
                m = (x[k:k + n * ncol].reshape((n, ncol), order="F") * self.var_scale[name][:, None]).T
                k += n * ncol
                if name in ("q", "qd", "qdd", "jerk"):  # all 31 coordinates, knees prescribed (jerk: zero)
                    full = np.zeros((ncol, 31))
                    full[:, sf] = m
                    row = ("q", "qd", "qdd").index(name) if name != "jerk" else None
                    for j, kname in enumerate(KNEES):
                        if row is not None:
                            full[:, self.knee_cols[j]] = knees[kname][row]
                    m = full
                out[name] = m
            return out

        nodes = read(N + 1, self.knees)
        mid = read(N, self.knees_mid) if self.hs else None
        durations = x[k:k + len(self.mesh.segments)]
        stride = float(x[-1])
        return Guess(nodes["q"], nodes["qd"], nodes["qdd"], nodes["tau"], nodes["grf"], nodes["jerk"], nodes["taud"],
                     durations, stride, mid)

    # ----- half cycle <-> whole cycle -----------------------------------------------------
    def first_half(self, guess: Guess) -> Guess:
        """The nodes (and midpoints, durations) of the span this problem solves: all of a whole-cycle
        guess, or of a half-cycle problem its first half."""
        N, k = self.N, len(self.mesh.segments)
        if not self.spec.symmetric or guess.q.shape[0] == N + 1:
            return guess
        rows = {n: getattr(guess, n)[:N + 1] for n in ("q", "qd", "qdd", "tau", "grf", "jerk", "taud")}
        mid = None if guess.mid is None else {n: v[:N] for n, v in guess.mid.items()}
        return Guess(**rows, durations=np.asarray(guess.durations, float)[:k], stride_m=guess.stride_m, mid=mid)

    def whole_cycle(self, sol: Guess) -> Guess:
        """The whole cycle of a solution: for a half-cycle problem, its second half is the first mirrored
        (left and right swapped, mirror.py) and half a stride on; otherwise ``sol`` itself."""
        if not self.spec.symmetric:
            return sol
        perm, sign = coordinate_mirror(self.model.coordinates)
        gperm, gsign = grf_mirror(GRF_SLICES)
        maps = {"q": (perm, sign), "qd": (perm, sign), "qdd": (perm, sign), "jerk": (perm, sign),
                "tau": (perm[6:] - 6, sign[6:]), "taud": (perm[6:] - 6, sign[6:]), "grf": (gperm, gsign)}
        tx = self.model.coordinates.index("pelvis_tx")

        def mirrored(name: str, values: np.ndarray) -> np.ndarray:
            pm, sg = maps[name]
            out = sg * np.asarray(values, float)[:, pm]
            if name == "q":
                out[:, tx] += sol.stride_m / 2
            return out

        rows = {n: np.vstack([getattr(sol, n), mirrored(n, getattr(sol, n)[1:])]) for n in maps}
        mid = None if sol.mid is None else {n: np.vstack([v, mirrored(n, v)]) for n, v in sol.mid.items()}
        durations = np.concatenate([sol.durations, sol.durations])
        return Guess(**rows, durations=durations, stride_m=sol.stride_m, mid=mid)
