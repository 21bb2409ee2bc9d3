"""Symbolic rigid-body dynamics in CasADi SX, read from the Pinocchio model.

The PyPI ``pin`` wheel has no ``pinocchio.casadi``, so this is our own recursive Newton-Euler
algorithm (Featherstone's RNEA, in the same local-frame convention as Pinocchio) over the model's
1-DOF joints. It yields exact derivatives for the optimal control problem; tests hold it
against ``pinocchio.rnea`` and OpenSim's inverse dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Mapping
from weakref import WeakKeyDictionary

import casadi as ca
import numpy as np
import pinocchio as pin

if TYPE_CHECKING:  # pragma: no cover
    from .crutch_model import CrutchModel


@dataclass(frozen=True)
class _JointSpec:
    """What RNEA needs of one 1-DOF joint: parent, fixed placement, kind and unit axis."""

    parent: int
    rotation: np.ndarray      # placement of the joint frame in the parent joint frame at q = 0
    translation: np.ndarray
    revolute: bool
    axis: np.ndarray
    q_index: int              # index in Pinocchio's q


def _joint_specs(model: pin.Model) -> list[_JointSpec]:
    """Read parents, placements and motion axes of every joint (all must be 1-DOF)."""
    specs = []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        if joint.nq != 1 or joint.nv != 1:
            raise ValueError(f"joint {model.names[jid]!r} is not 1-DOF")
        jdata = joint.createData()
        joint.calc(jdata, np.zeros(1))
        s = np.asarray(jdata.S).reshape(6)
        lin, ang = s[:3], s[3:]
        revolute = bool(np.linalg.norm(ang) > 0.5)
        placement = model.jointPlacements[jid]
        specs.append(_JointSpec(model.parents[jid], placement.rotation.copy(), placement.translation.copy(),
                                revolute, (ang if revolute else lin).copy(), joint.idx_q))
    return specs


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _joint_rotation(axis: np.ndarray, angle: ca.SX) -> ca.SX:
    """Rotation matrix of angle about a constant unit axis (Rodrigues); exact zeros fold away."""
    k = _skew(axis)
    return ca.DM(np.eye(3)) + ca.sin(angle) * ca.DM(k) + (1 - ca.cos(angle)) * ca.DM(k @ k)


class SymbolicModel:
    """CasADi functions of a ``CrutchModel``: inverse dynamics, named points, momenta, CoM.

    Inputs and outputs use the model's coordinate order (``CrutchModel.coordinates``).
    """

    def __init__(self, model: "CrutchModel") -> None:
        self.model = model
        self._specs = _joint_specs(model.pin)
        self._perm = model.pin_index  # coordinate k -> pin index
        self.nq = model.nq

    # ----- the kinematic pass ------------------------------------------------------------
    def _kinematics(self, q_c, qd_c, qdd_c, gravity: bool):
        """World placements, local spatial velocities and accelerations of every joint frame."""
        nj = len(self._specs)
        # coordinates -> pinocchio order
        q = [None] * self.nq
        qd = [None] * self.nq
        qdd = [None] * self.nq
        for k in range(self.nq):
            i = int(self._perm[k])
            q[i], qd[i], qdd[i] = q_c[k], qd_c[k], qdd_c[k]
        R_w = [None] * (nj + 1)
        p_w = [None] * (nj + 1)
        v = [None] * (nj + 1)   # (linear, angular) in local frame
        a = [None] * (nj + 1)
        R_w[0] = ca.SX.eye(3)
        p_w[0] = ca.SX.zeros(3)
        v[0] = (ca.SX.zeros(3), ca.SX.zeros(3))
        g = np.asarray(self.model.pin.gravity.linear) if gravity else np.zeros(3)
        a[0] = (ca.SX(-g), ca.SX.zeros(3))
        rel = [None] * (nj + 1)
        for j, s in enumerate(self._specs, start=1):
            qi, qdi, qddi = q[s.q_index], qd[s.q_index], qdd[s.q_index]
            if s.revolute:
                R = ca.DM(s.rotation) @ _joint_rotation(s.axis, qi)
                p = ca.DM(s.translation)
                S_lin, S_ang = ca.DM.zeros(3), ca.DM(s.axis)
            else:
                R = ca.DM(s.rotation)
                p = ca.DM(s.translation) + ca.DM(s.rotation @ s.axis) * qi
                S_lin, S_ang = ca.DM(s.axis), ca.DM.zeros(3)
            rel[j] = (R, p)
            R_w[j] = R_w[s.parent] @ R
            p_w[j] = p_w[s.parent] + R_w[s.parent] @ p
            vl_p, va_p = v[s.parent]
            al_p, aa_p = a[s.parent]
            Rt = R.T
            # transform parent motion into this frame: w = R^T w_p ; v = R^T (v_p + w_p x p)
            va = Rt @ va_p
            vl = Rt @ (vl_p + ca.cross(va_p, p))
            aa = Rt @ aa_p
            al = Rt @ (al_p + ca.cross(aa_p, p))
            # add the joint's own motion
            vj_l, vj_a = S_lin * qdi, S_ang * qdi
            al = al + S_lin * qddi + ca.cross(vl, vj_a) + ca.cross(va, vj_l)
            aa = aa + S_ang * qddi + ca.cross(va, vj_a)
            v[j] = (vl + vj_l, va + vj_a)
            a[j] = (al, aa)
        return R_w, p_w, v, a, rel

    # ----- inverse dynamics --------------------------------------------------------------
    def _rnea(self, q_c, qd_c, qdd_c, W) -> ca.SX:
        """Generalized forces in coordinate order; W is 6 x len(wrench_bodies), world frame, about origin."""
        R_w, p_w, v, a, rel = self._kinematics(q_c, qd_c, qdd_c, gravity=True)
        mdl = self.model.pin
        nj = len(self._specs)
        f = [None] * (nj + 1)
        for j in range(1, nj + 1):
            I = mdl.inertias[j]
            m, c, Ic = I.mass, np.asarray(I.lever), np.asarray(I.inertia)
            vl, va = v[j]
            al, aa = a[j]
            if m == 0.0:
                f[j] = (ca.SX.zeros(3), ca.SX.zeros(3))
                continue
            # spatial momentum h = I v about the joint origin, then f = I a + v x* h
            h_l = m * (vl + ca.cross(va, ca.DM(c)))
            h_a = ca.DM(Ic) @ va + ca.cross(ca.DM(c), h_l)
            fi_l = m * (al + ca.cross(aa, ca.DM(c)))
            fi_a = ca.DM(Ic) @ aa + ca.cross(ca.DM(c), fi_l)
            f_l = fi_l + ca.cross(va, h_l)
            f_a = fi_a + ca.cross(va, h_a) + ca.cross(vl, h_l)
            f[j] = (f_l, f_a)
        # external wrenches, world -> local: f_loc = R^T f ; n_loc = R^T (n - p x f)
        for k, body in enumerate(self.model.wrench_bodies):
            j = mdl.getJointId(self._wrench_joint(body))
            fw, nw = W[0:3, k], W[3:6, k]
            Rt = R_w[j].T
            f_l, f_a = f[j]
            f[j] = (f_l - Rt @ fw, f_a - Rt @ (nw - ca.cross(p_w[j], fw)))
        tau_pin = [None] * self.nq
        for j in range(nj, 0, -1):
            s = self._specs[j - 1]
            f_l, f_a = f[j]
            if s.revolute:
                tau_pin[s.q_index] = ca.dot(ca.DM(s.axis), f_a)
            else:
                tau_pin[s.q_index] = ca.dot(ca.DM(s.axis), f_l)
            if s.parent > 0:
                R, p = rel[j]
                pf_l = R @ f_l
                pf_a = R @ f_a + ca.cross(p, pf_l)
                fp_l, fp_a = f[s.parent]
                f[s.parent] = (fp_l + pf_l, fp_a + pf_a)
        return ca.vertcat(*[tau_pin[int(self._perm[k])] for k in range(self.nq)])

    def _wrench_joint(self, body: str) -> str:
        """Pinocchio joint carrying a wrench body (feet ride on the knee, crutches on the wrist)."""
        side = body[-1]
        return f"knee_angle_{side}" if body.startswith("foot") else f"wrist_dev_{side}"

    def _symbols(self):
        q = ca.SX.sym("q", self.nq)
        qd = ca.SX.sym("qd", self.nq)
        qdd = ca.SX.sym("qdd", self.nq)
        return q, qd, qdd

    @cached_property
    def inverse_dynamics(self) -> ca.Function:
        """(q, qd, qdd, W[6 x 4]) -> tau[31]: generalized forces with gravity and external wrenches."""
        q, qd, qdd = self._symbols()
        W = ca.SX.sym("W", 6, len(self.model.wrench_bodies))
        tau = self._rnea(q, qd, qdd, W)
        return ca.Function("inverse_dynamics", [q, qd, qdd, W], [tau],
                           ["q", "qd", "qdd", "W"], ["tau"])

    # ----- kinematics of points, momenta, centre of mass --------------------------------
    def _point_expr(self, R_w, p_w, v, name: str):
        pt = self.model.points[name]
        j = self.model.pin.getJointId(pt.joint)
        r = ca.DM(pt.offset)
        pos = p_w[j] + R_w[j] @ r
        vl, va = v[j]
        vel = R_w[j] @ (vl + ca.cross(va, r))
        return pos, vel

    def point(self, name: str) -> ca.Function:
        """(q, qd) -> (p[3], v[3]): world position and velocity of a named point."""
        cache = self.__dict__.setdefault("_point_cache", {})
        if name not in cache:
            q, qd, qdd = self._symbols()
            R_w, p_w, v, _, _ = self._kinematics(q, qd, ca.SX.zeros(self.nq), gravity=False)
            pos, vel = self._point_expr(R_w, p_w, v, name)
            cache[name] = ca.Function(f"point_{name}", [q, qd], [pos, vel], ["q", "qd"], ["p", "v"])
        return cache[name]

    def points(self, names: tuple[str, ...]) -> ca.Function:
        """(q, qd) -> (P[3 x n], V[3 x n]) for several named points in one kinematic pass."""
        q, qd, _ = self._symbols()
        R_w, p_w, v, _, _ = self._kinematics(q, qd, ca.SX.zeros(self.nq), gravity=False)
        pv = [self._point_expr(R_w, p_w, v, n) for n in names]
        return ca.Function("points", [q, qd], [ca.horzcat(*[p for p, _ in pv]), ca.horzcat(*[w for _, w in pv])],
                           ["q", "qd"], ["P", "V"])

    def _body_momenta(self, R_w, p_w, v):
        """Per carrying joint: world CoM, world linear momentum, world angular momentum about its CoM."""
        out = []
        mdl = self.model.pin
        for j in range(1, len(self._specs) + 1):
            I = mdl.inertias[j]
            if I.mass == 0.0:
                continue
            c = ca.DM(np.asarray(I.lever))
            vl, va = v[j]
            com_w = p_w[j] + R_w[j] @ c
            lin_w = I.mass * (R_w[j] @ (vl + ca.cross(va, c)))
            ang_w = R_w[j] @ (ca.DM(np.asarray(I.inertia)) @ va)  # about the body's own CoM
            out.append((mdl.names[j], I.mass, com_w, lin_w, ang_w))
        return out

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        """Pinocchio joints that carry mass (one rigid body each, welded parts merged), in order."""
        mdl = self.model.pin
        return tuple(mdl.names[j] for j in range(1, mdl.njoints) if mdl.inertias[j].mass > 0.0)

    @cached_property
    def segment_angular_momenta(self) -> ca.Function:
        """(q, qd) -> L[3 x n_bodies]: each rigid body's angular momentum about its own CoM, world frame."""
        q, qd, _ = self._symbols()
        R_w, p_w, v, _, _ = self._kinematics(q, qd, ca.SX.zeros(self.nq), gravity=False)
        L = ca.horzcat(*[ang for (_, _, _, _, ang) in self._body_momenta(R_w, p_w, v)])
        return ca.Function("segment_angular_momenta", [q, qd], [L], ["q", "qd"], ["L"])

    @cached_property
    def center_of_mass(self) -> ca.Function:
        """(q, qd) -> (com[3], vcom[3]) of the whole model (subject and devices), world frame."""
        q, qd, _ = self._symbols()
        R_w, p_w, v, _, _ = self._kinematics(q, qd, ca.SX.zeros(self.nq), gravity=False)
        parts = self._body_momenta(R_w, p_w, v)
        mass = sum(m for (_, m, _, _, _) in parts)
        com = sum((m * c for (_, m, c, _, _) in parts), ca.SX.zeros(3)) / mass
        vcom = sum((lin for (_, _, _, lin, _) in parts), ca.SX.zeros(3)) / mass
        return ca.Function("center_of_mass", [q, qd], [com, vcom], ["q", "qd"], ["com", "vcom"])

    @cached_property
    def centroidal_angular_momentum(self) -> ca.Function:
        """(q, qd) -> h[3]: whole-body angular momentum about the centre of mass, world frame."""
        q, qd, _ = self._symbols()
        R_w, p_w, v, _, _ = self._kinematics(q, qd, ca.SX.zeros(self.nq), gravity=False)
        parts = self._body_momenta(R_w, p_w, v)
        mass = sum(m for (_, m, _, _, _) in parts)
        com = sum((m * c for (_, m, c, _, _) in parts), ca.SX.zeros(3)) / mass
        h = ca.SX.zeros(3)
        for (_, _, c, lin, ang) in parts:
            h = h + ang + ca.cross(c - com, lin)
        return ca.Function("centroidal_angular_momentum", [q, qd], [h], ["q", "qd"], ["h"])


_SYMBOLIC: "WeakKeyDictionary[CrutchModel, SymbolicModel]" = WeakKeyDictionary()


def symbolic_model(model: "CrutchModel") -> SymbolicModel:
    """The model's CasADi functions (inverse dynamics, points, momenta), built once per model instance."""
    sym = _SYMBOLIC.get(model)
    if sym is None:
        sym = _SYMBOLIC[model] = SymbolicModel(model)
    return sym


def inverse_dynamics(model: "CrutchModel", q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                     wrenches: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
    """Generalized forces (31, coordinate order; N and N m) for a motion and external wrenches, gravity included.

    ``wrenches`` maps a name of ``model.wrench_bodies`` to a world-frame ``[fx, fy, fz, mx, my, mz]`` with the
    moment about the world origin. Evaluated through the CasADi function the optimal control problem uses."""
    w = np.zeros((6, len(model.wrench_bodies)))
    for name, wrench in (wrenches or {}).items():
        if name not in model.wrench_bodies:
            raise ValueError(f"unknown wrench body {name!r}; expected one of {model.wrench_bodies}")
        w[:, model.wrench_bodies.index(name)] = np.asarray(wrench, dtype=float).reshape(6)
    tau = symbolic_model(model).inverse_dynamics(q, qd, qdd, w)
    return np.asarray(tau, dtype=float).reshape(-1)
