"""The CasADi RNEA against Pinocchio: inverse dynamics, points, momenta, centre of mass."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from kafo_tuner.model.crutch_model import COORDINATES, point_wrench
from kafo_tuner.model.dynamics import inverse_dynamics, symbolic_model


def _random_state(rng, n=31):
    q = rng.uniform(-1.0, 1.0, n)
    return q, rng.normal(0, 2.0, n), rng.normal(0, 5.0, n)


def _pin_fext(model, data, W):
    """World wrenches (about origin) -> Pinocchio's per-joint local forces."""
    fext = pin.StdVec_Force()
    for _ in range(model.pin.njoints):
        fext.append(pin.Force.Zero())
    for k, body in enumerate(model.wrench_bodies):
        jid = model.pin.getJointId(symbolic_model(model)._wrench_joint(body))
        fext[jid] = fext[jid] + data.oMi[jid].actInv(pin.Force(W[:3, k], W[3:, k]))
    return fext


@pytest.mark.parametrize("model_name", ["sci_model", "healthy_model"])
def test_rnea_matches_pinocchio_with_external_wrenches(model_name, request):
    model = request.getfixturevalue(model_name)
    rng = np.random.default_rng(1)
    data = model.pin.createData()
    for _ in range(20):
        q, qd, qdd = _random_state(rng)
        W = rng.normal(0, 200.0, (6, 4))
        tau = inverse_dynamics(model, q, qd, qdd, dict(zip(model.wrench_bodies, W.T)))
        pin.forwardKinematics(model.pin, data, model.to_pin(q))
        ref = pin.rnea(model.pin, data, model.to_pin(q), model.to_pin(qd), model.to_pin(qdd),
                       _pin_fext(model, data, W))
        np.testing.assert_allclose(tau, model.from_pin(ref), rtol=0, atol=1e-9)


def test_coordinates_named_and_ordered(sci_model):
    assert sci_model.coordinates == COORDINATES and len(COORDINATES) == 31
    for name in COORDINATES:
        jid = sci_model.pin.getJointId(name)
        assert jid < sci_model.pin.njoints and sci_model.pin.joints[jid].nq == 1
    # pelvis translations are first in Pinocchio's chain, rotations first in our order
    assert list(sci_model.pin_index[:6]) == [3, 4, 5, 0, 1, 2]


def test_static_weight_is_carried_by_pelvis_residual(sci_model):
    """Standing still with no contact: the pelvis vertical residual equals the total weight."""
    z = np.zeros(31)
    tau = inverse_dynamics(sci_model, z, z, z)
    assert tau[COORDINATES.index("pelvis_ty")] == pytest.approx(sci_model.body_weight_n, rel=1e-12)
    assert abs(tau[COORDINATES.index("pelvis_tx")]) < 1e-9 and abs(tau[COORDINATES.index("pelvis_tz")]) < 1e-9


def test_ground_reaction_equal_to_weight_cancels_pelvis_force(sci_model):
    """Newton: a vertical force equal to the weight under the CoM leaves no pelvis force or moment."""
    z = np.zeros(31)
    com, _ = symbolic_model(sci_model).center_of_mass(z, z)
    f = np.array([0.0, sci_model.body_weight_n, 0.0])
    wrench = point_wrench(f, np.array(com).ravel())
    tau = inverse_dynamics(sci_model, z, z, z, {"foot_r": wrench})
    np.testing.assert_allclose(tau[:6], 0.0, atol=1e-9)


def test_points_and_momenta_match_pinocchio(sci_model):
    model = sci_model
    rng = np.random.default_rng(2)
    data = model.pin.createData()
    names = tuple(model.points)
    pts = symbolic_model(model).points(names)
    for _ in range(10):
        q, qd, _ = _random_state(rng)
        P, V = (np.array(x) for x in pts(q, qd))
        for k, name in enumerate(names):
            np.testing.assert_allclose(P[:, k], model.point_position(name, q), atol=1e-12)
            np.testing.assert_allclose(V[:, k], model.point_velocity(name, q, qd), atol=1e-12)
        qp, vp = model.to_pin(q), model.to_pin(qd)
        pin.forwardKinematics(model.pin, data, qp, vp)
        for k, name in enumerate(names):  # every point read from one kinematics pass (the check's way)
            p, v = model.point_state(data, name)
            np.testing.assert_allclose(p, P[:, k], atol=1e-12)
            np.testing.assert_allclose(v, V[:, k], atol=1e-12)
        L = np.array(symbolic_model(model).segment_angular_momenta(q, qd))
        for k, body in enumerate(symbolic_model(model).body_names):
            jid = model.pin.getJointId(body)
            inertia = model.pin.inertias[jid]
            h = inertia * data.v[jid]                       # local momentum about joint origin
            ang_com = h.angular - np.cross(inertia.lever, h.linear)
            np.testing.assert_allclose(L[:, k], data.oMi[jid].rotation @ ang_com, atol=1e-10)
        pin.computeCentroidalMomentum(model.pin, data, qp, vp)
        com, vcom = symbolic_model(model).center_of_mass(q, qd)
        np.testing.assert_allclose(np.array(com).ravel(), pin.centerOfMass(model.pin, data, qp), atol=1e-12)
        np.testing.assert_allclose(np.array(vcom).ravel() * model.total_mass_kg, data.hg.linear, atol=1e-10)
        hg = np.array(symbolic_model(model).centroidal_angular_momentum(q, qd)).ravel()
        np.testing.assert_allclose(hg, data.hg.angular, atol=1e-10)


def test_total_mass_is_subject_plus_devices(sci_model, sci_subject):
    d = sci_model.device
    devices = 2 * (d.orthosis_thigh_mass_kg + d.orthosis_shank_foot_mass_kg + d.crutch_mass_kg)
    assert sci_model.total_mass_kg == pytest.approx(sci_subject.mass_kg + devices, rel=1e-12)


def test_symbolic_dynamics_has_exact_derivatives(sci_model):
    """The Jacobian of the SX RNEA equals the mass matrix (d tau / d qdd = M(q)) from Pinocchio's CRBA."""
    f = symbolic_model(sci_model).inverse_dynamics
    q = ca.SX.sym("q", 31)
    qd = ca.SX.sym("qd", 31)
    qdd = ca.SX.sym("qdd", 31)
    W = ca.SX.zeros(6, 4)
    J = ca.Function("J", [q, qd, qdd], [ca.jacobian(f(q, qd, qdd, W), qdd)])
    rng = np.random.default_rng(3)
    qn, qdn, qddn = _random_state(rng)
    M = pin.crba(sci_model.pin, sci_model.pin.createData(), sci_model.to_pin(qn))
    M = np.triu(M) + np.triu(M, 1).T
    idx = sci_model.pin_index
    np.testing.assert_allclose(np.array(J(qn, qdn, qddn)), M[np.ix_(idx, idx)], atol=1e-10)
