"""Quiet standing on two feet and two crutches: the contact models carry the body at mm depths.

The pose is found by optimisation, not set by hand:

1. a nominal crutch-standing posture: legs straight and vertical (knees locked by the orthoses,
   ankles locked at 0 deg, so the soles are flat), trunk inclined forward, arms slightly flexed
   and abducted with the crutch tips placed beside the forefoot by a small inverse-kinematics
   solve (only arm coordinates move);
2. static equilibrium: the 31 coordinates closest (weighted squared distance) to that posture
   such that the pelvis residuals of inverse dynamics with zero velocity and acceleration and
   the contact forces applied vanish, with one third of the body weight on the crutches, equally
   shared.

Only three of the six pelvis residuals are imposed (tilt, list, vertical force): with zero
velocities the smooth friction is exactly zero, so every contact force is vertical and the two
horizontal-force residuals and the moment about the vertical are identically zero; imposing
them would make the constraint Jacobian rank-deficient. All six are checked afterwards.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from kafo_tuner import Subject, build_model
from kafo_tuner.model import contact
from kafo_tuner.model.dynamics import inverse_dynamics, symbolic_model
from kafo_tuner.model.crutch_model import point_wrench

G = 9.81
SIDES = ("r", "l")
TRUNK_LEAN_RAD = 0.30     # forward inclination of the pelvis (hips flexed by the same: legs vertical)
LUMBAR_FLEXION_RAD = 0.15
TIP_TARGET_FORWARD_M = 0.15   # tip sphere centres, world x (feet span about -0.06 .. 0.20 m)
TIP_TARGET_LATERAL_M = 0.30   # |z|, beside the feet (foot centre lines at +/-0.08 m)
TIP_TARGET_DEPTH_M = 0.0025   # for the IK only; the equilibrium solve sets the real depth
LEG_WEIGHT = 10.0             # pelvis and hip deviations cost 10x trunk and arm deviations
IPOPT = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-10}


class Standing:
    """The solved standing problem and everything the tests look at."""

    def __init__(self) -> None:
        self.model = model = build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))
        self.names = list(model.coordinates)
        self.radius = model.device.crutch_tip_radius_m
        self.weight = model.total_mass_kg * G
        self.q = ca.SX.sym("q", len(self.names))
        self.zero = ca.DM.zeros(len(self.names))
        self.lbx, self.ubx = self._bounds()
        self.nominal = self._nominal_posture()
        self.forces, self.wrenches = self._contact_forces()
        self.tau = symbolic_model(model).inverse_dynamics(self.q, self.zero, self.zero, self.wrenches)
        self.solution, self.stats = self._equilibrium()
        self.evaluate = ca.Function("evaluate", [self.q],
                                    [self.tau[:6], self.wrenches, ca.horzcat(*self.forces.values())])

    def index(self, name: str) -> int:
        """Position of a coordinate in the model's order."""
        return self.names.index(name)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Coordinate bounds: free, except the knees, locked straight by the orthoses."""
        lbx, ubx = np.full(len(self.names), -np.inf), np.full(len(self.names), np.inf)
        for s in SIDES:
            lbx[self.index(f"knee_angle_{s}")] = ubx[self.index(f"knee_angle_{s}")] = 0.0
        return lbx, ubx

    def _base_posture(self) -> np.ndarray:
        """Upright legs with soles ~3 mm in the ground, trunk leaning forward, arms slightly forward."""
        q = np.zeros(len(self.names))
        q[self.index("pelvis_ty")] = self.model.dimensions["leg_length_m"] - 0.003
        q[self.index("pelvis_tilt")] = -TRUNK_LEAN_RAD
        q[self.index("lumbar_extension")] = -LUMBAR_FLEXION_RAD
        for s in SIDES:
            q[self.index(f"hip_flexion_{s}")] = TRUNK_LEAN_RAD
            q[self.index(f"arm_flex_{s}")] = 0.3
            q[self.index(f"arm_add_{s}")] = -0.15
            q[self.index(f"elbow_flex_{s}")] = 0.3
            q[self.index(f"wrist_dev_{s}")] = -0.45
        return q

    def _nominal_posture(self) -> np.ndarray:
        """Base posture with the arm coordinates moved least so that the tips reach their targets."""
        base = self._base_posture()
        arm = [i for i, c in enumerate(self.names) if c.startswith(("arm_", "elbow_", "pro_sup_", "wrist_"))]
        lbx, ubx = base.copy(), base.copy()
        lbx[arm], ubx[arm] = -np.inf, np.inf
        residuals = []
        for s, lateral in zip(SIDES, (1.0, -1.0)):
            tip, _ = symbolic_model(self.model).point(self.model.crutch_tip_name(s))(self.q, self.zero)
            target = [TIP_TARGET_FORWARD_M, self.radius - TIP_TARGET_DEPTH_M, lateral * TIP_TARGET_LATERAL_M]
            residuals.append(tip - ca.DM(target))
        solver = ca.nlpsol("tips_ik", "ipopt", {"x": self.q, "f": ca.sumsqr(self.q - base),
                                                "g": ca.vertcat(*residuals)}, IPOPT)
        result = solver(x0=base, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        assert solver.stats()["success"], solver.stats()["return_status"]
        return np.asarray(result["x"]).ravel()

    def _contact_forces(self) -> tuple[dict[str, ca.SX], ca.SX]:
        """Contact force of every foot unit and tip (static), and the 6 x 4 wrench matrix."""
        model, forces, columns = self.model, {}, []
        for s in SIDES:
            wrench = ca.SX.zeros(6)
            for name in model.foot_unit_names(s):
                p, v = symbolic_model(model).point(name)(self.q, self.zero)
                forces[name] = contact.foot_unit_force_function(model.foot_unit_group(name))(p, v)
                wrench += point_wrench(forces[name], p)
            columns.append(wrench)
        for s in SIDES:
            name = model.crutch_tip_name(s)
            p, v = symbolic_model(model).point(name)(self.q, self.zero)
            forces[name] = contact.crutch_tip_force_function(self.radius)(p, v)
            columns.append(point_wrench(forces[name], contact.crutch_tip_contact_point(p, self.radius)))
        assert model.wrench_bodies == ("foot_r", "foot_l", "crutch_r", "crutch_l")
        return forces, ca.horzcat(*columns)

    def _equilibrium(self) -> tuple[np.ndarray, dict]:
        """Closest static pose to the nominal one with 1/3 of the weight on the crutches."""
        tips = [self.forces[self.model.crutch_tip_name(s)][1] for s in SIDES]
        pelvis = [self.index(c) for c in ("pelvis_tilt", "pelvis_list", "pelvis_ty")]
        g = ca.vertcat(self.tau[pelvis] / self.weight,
                       (tips[0] + tips[1]) / self.weight - 1.0 / 3.0,
                       (tips[0] - tips[1]) / self.weight)
        weights = np.ones(len(self.names))
        for c in self.names:
            if c.startswith(("pelvis_", "hip_")):
                weights[self.index(c)] = LEG_WEIGHT
        cost = ca.sum1(ca.DM(weights) * (self.q - self.nominal) ** 2)
        solver = ca.nlpsol("standing", "ipopt", {"x": self.q, "f": cost, "g": g}, IPOPT)
        result = solver(x0=self.nominal, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        return np.asarray(result["x"]).ravel(), solver.stats()

    # ----- what the tests read -----
    def penetration_mm(self) -> dict[str, float]:
        """Depth below the ground of every foot-unit point and of every tip sphere, mm."""
        out = {}
        for s in SIDES:
            for name in self.model.foot_unit_names(s):
                out[name] = -1e3 * self.model.point_position(name, self.solution)[1]
            tip = self.model.crutch_tip_name(s)
            out[tip] = 1e3 * (self.radius - self.model.point_position(tip, self.solution)[1])
        return out


@pytest.fixture(scope="module")
def standing() -> Standing:
    return Standing()


def test_the_optimiser_converged(standing):
    assert standing.stats["success"], standing.stats["return_status"]


def test_all_six_pelvis_residuals_vanish(standing):
    residual, _, _ = standing.evaluate(standing.solution)
    residual = np.asarray(residual).ravel()
    assert np.all(np.abs(residual[3:6]) < 1e-6 * standing.weight)  # forces, N
    assert np.all(np.abs(residual[0:3]) < 1e-6 * standing.weight)  # moments, N m (levers ~1 m)


def test_numeric_inverse_dynamics_agrees_that_the_pose_is_static(standing):
    """Independent path: Pinocchio point positions, numeric contact forces, model.inverse_dynamics."""
    model, q = standing.model, standing.solution
    wrenches = {}
    for s in SIDES:
        w = np.zeros(6)
        for name in model.foot_unit_names(s):
            p = model.point_position(name, q)
            w += point_wrench(contact.foot_unit_force(model.foot_unit_group(name), p, np.zeros(3)), p)
        wrenches[f"foot_{s}"] = w
        p = model.point_position(model.crutch_tip_name(s), q)
        f = contact.crutch_tip_force(standing.radius, p, np.zeros(3))
        wrenches[f"crutch_{s}"] = point_wrench(f, contact.crutch_tip_contact_point(p, standing.radius))
    tau = inverse_dynamics(model, q, np.zeros(len(q)), np.zeros(len(q)), wrenches)
    assert np.abs(tau[:6]).max() < 1e-5 * standing.weight


def test_contacts_carry_exactly_the_weight_with_a_third_on_the_crutches(standing):
    _, wrenches, _ = standing.evaluate(standing.solution)
    wrenches = np.asarray(wrenches)
    assert wrenches[1].sum() == pytest.approx(standing.weight, rel=1e-6)
    assert wrenches[1, 2] == pytest.approx(standing.weight / 6.0, rel=1e-6)
    assert wrenches[1, 3] == pytest.approx(standing.weight / 6.0, rel=1e-6)
    assert np.abs(wrenches[[0, 2]]).max() < 1e-9  # no slip, so no friction


def test_every_foot_unit_and_tip_sinks_between_half_a_millimetre_and_a_centimetre(standing):
    depths = standing.penetration_mm()
    print("standing penetrations, mm:", {k: round(float(v), 3) for k, v in depths.items()})
    assert len(depths) == 18
    for name, depth in depths.items():
        assert 0.5 <= depth <= 10.0, f"{name}: {depth:.3f} mm"


def test_the_pose_is_symmetric_and_close_to_the_nominal_posture(standing):
    model, q = standing.model, standing.solution
    for c in ("pelvis_list", "pelvis_rotation", "pelvis_tz", "lumbar_bending", "lumbar_rotation"):
        assert abs(q[standing.index(c)]) < 1e-6
    tips = [model.point_position(model.crutch_tip_name(s), q) for s in SIDES]
    assert tips[0][[0, 1]] == pytest.approx(tips[1][[0, 1]], abs=1e-6)
    assert tips[0][2] == pytest.approx(-tips[1][2], abs=1e-6)
    # Tips in front of the heels and beside the feet, not under them.
    heel_x = model.point_position(model.foot_unit_names("r")[0], q)[0]
    assert tips[0][0] > heel_x and abs(tips[0][2]) > 0.2
    assert np.abs(q - standing.nominal).max() < 0.15  # rad / m
