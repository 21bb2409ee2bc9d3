"""The left-right mirror (mirror.py) against the model itself, and the symmetric gait it poses.

Reflecting a pose through the sagittal plane must reflect every point of the model (forward
kinematics), and reflecting a motion with its external wrenches must reflect the generalized
forces Pinocchio's RNEA computes. A symmetric prediction must then give equal left and right
measures, pass the independent check and repeat itself half a cycle later, mirrored.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kafo_tuner import KneeTrajectory, PerLegKnee, predict
from kafo_tuner.model import COORDINATES
from kafo_tuner.mirror import coordinate_mirror, grf_mirror, half_cycle_nodes, mirrored_name
from kafo_tuner.ocp import GRF_SLICES, build_mesh
from kafo_tuner.patterns import load_pattern

S = np.diag([1.0, 1.0, -1.0])  # reflection through the plane z = 0


def _mirror(values: np.ndarray) -> np.ndarray:
    perm, sign = coordinate_mirror()
    return sign * values[..., perm]


def test_mirror_is_an_involution_that_swaps_sides():
    perm, sign = coordinate_mirror()
    assert np.array_equal(perm[perm], np.arange(31)) and np.all(sign * sign[perm] == 1.0)
    gperm, gsign = grf_mirror(GRF_SLICES)
    assert np.array_equal(gperm[gperm], np.arange(18))
    assert mirrored_name("crutch_l") == "crutch_r" and mirrored_name("pelvis_tilt") == "pelvis_tilt"


def test_mirrored_pose_reflects_every_point(sci_model):
    """Forward kinematics: point p_r of the mirrored pose is point p_l of the pose, reflected (and shifted)."""
    rng = np.random.default_rng(3)
    names = sorted(sci_model.points)
    tx = sci_model.coordinates.index("pelvis_tx")
    for _ in range(10):
        q = rng.uniform(-0.8, 0.8, 31)
        qm = _mirror(q)
        qm[tx] += 0.37  # half a stride forward: a translation along the mirror plane
        p = sci_model.points_positions(names, q[None])[0]
        pm = sci_model.points_positions([mirrored_name(n) for n in names], qm[None])[0]
        np.testing.assert_allclose(pm, p @ S + [0.37, 0.0, 0.0], atol=1e-12)


def test_mirrored_motion_mirrors_pinocchio_inverse_dynamics(sci_model):
    """RNEA of the mirrored motion, with mirrored wrenches on the mirrored bodies, is the mirrored RNEA."""
    rng = np.random.default_rng(4)
    model, data = sci_model.pin, sci_model.pin.createData()
    bodies = list(sci_model.wrench_bodies)

    def rnea(q, qd, qdd, wrenches):
        pin.forwardKinematics(model, data, sci_model.to_pin(q))
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        for body, w in wrenches.items():
            jid = model.getJointId(sci_model.symbolic._wrench_joint(body))
            fext[jid] = fext[jid] + data.oMi[jid].actInv(pin.Force(w[:3], w[3:]))
        return sci_model.from_pin(pin.rnea(model, data, sci_model.to_pin(q), sci_model.to_pin(qd),
                                           sci_model.to_pin(qdd), fext))

    for _ in range(10):
        q, qd, qdd = rng.uniform(-0.8, 0.8, 31), rng.normal(0, 2, 31), rng.normal(0, 5, 31)
        wrenches = {b: rng.normal(0, 200.0, 6) for b in bodies}
        # force: a vector; moment about the origin: a pseudovector (x, y reverse under the reflection)
        mirrored = {mirrored_name(b): np.concatenate([S @ w[:3], -S @ w[3:]]) for b, w in wrenches.items()}
        tau = rnea(q, qd, qdd, wrenches)
        tau_m = rnea(_mirror(q), _mirror(qd), _mirror(qdd), mirrored)
        np.testing.assert_allclose(tau_m, _mirror(tau), atol=1e-8 * (1 + np.abs(tau).max()))


def test_mesh_halves_mirror_only_for_one_setting_on_both_legs():
    pat = load_pattern("four_point_alternating")
    mesh = build_mesh(pat, 4.0, KneeTrajectory(k_a=30), "coarse")
    assert 2 * half_cycle_nodes(mesh) == mesh.n_intervals
    with pytest.raises(ValueError, match="cannot be symmetric"):
        half_cycle_nodes(build_mesh(pat, 4.0, PerLegKnee(right=KneeTrajectory(k_a=30), left=None), "coarse"))


def test_symmetric_problem_has_its_own_solver(sci_model):
    """Solvers are cached by structure: the mirrored rows must give another key (and 1 row per mirrored value)."""
    from dataclasses import replace

    from kafo_tuner.ocp import CrutchOCP, ProblemSpec, default_bounds

    mesh = build_mesh(load_pattern("four_point_alternating"), 4.0, None, "coarse")
    spec = ProblemSpec(mesh, None, default_bounds(sci_model, 34.0), 0.1, 0.4)
    full, sym = CrutchOCP(sci_model, spec), CrutchOCP(sci_model, replace(spec, symmetric=True))
    assert full.structure_key() != sym.structure_key()
    per_node = 3 * 29 + 29 + 2 * 25 + 18  # q, qd, qdd, jerk of the free coordinates; tau, taud; ground reactions
    assert sym.g.shape[0] - full.g.shape[0] == per_node + len(mesh.segments) // 2


@pytest.fixture(scope="module")
def symmetric_locked(sci_subject):
    return predict(sci_subject, mesh="coarse", symmetric=True)


def test_symmetric_prediction_has_equal_sides(symmetric_locked):
    p = symmetric_locked
    assert p.converged and p.usable and p.check["passed"], p.summary()
    m = p.measures
    assert m.foot_clearance_m.right == pytest.approx(m.foot_clearance_m.left, rel=1e-4)
    assert m.hip_flexion_rom_deg.right == pytest.approx(m.hip_flexion_rom_deg.left, rel=1e-4)
    assert p.summary()["symmetric"] is True and p.summary()["mirror_gap_deg"] < 0.5


def test_symmetric_prediction_repeats_mirrored_half_a_cycle_later(symmetric_locked):
    """Half a cycle on, the pose and the ground reactions are the first half's, mirrored: exactly at the
    half's first node (a constraint), within the solver's tolerance inside (only the boundary values are
    mirrored; each half solves the other's problem mirrored). Measured at IPOPT's 1e-4: 2.5e-3 rad."""
    p = symmetric_locked
    h = (p.q.shape[0] - 1) // 2
    tx = COORDINATES.index("pelvis_tx")
    q_shift = _mirror(p.q[:h])
    q_shift[:, tx] += p.stride_m / 2
    np.testing.assert_allclose(p.q[h], q_shift[0], atol=1e-6)
    np.testing.assert_allclose(p.q[h:2 * h], q_shift, atol=0.01)
    np.testing.assert_allclose(p.time[h] - p.time[0], (p.time[-1] - p.time[0]) / 2, rtol=1e-6)
    weight = sum(p.grf["foot_r"][:, 1] + p.grf["foot_l"][:, 1] + p.grf["crutch_r"][:, 1] + p.grf["crutch_l"][:, 1]) / len(p.time)
    for a, b in (("foot_l", "foot_r"), ("crutch_r", "crutch_l")):
        np.testing.assert_allclose(p.grf[a][h], p.grf[b][0] @ S, atol=1e-6 * weight)
        np.testing.assert_allclose(p.grf[a][h:2 * h], p.grf[b][:h] @ S, atol=0.02 * weight)


def test_halves_that_part_are_measured_and_flagged():
    """mirror_gap_rad is the largest rotational difference between the halves; a sweep warns above 2 deg."""
    from types import SimpleNamespace

    from kafo_tuner.mirror import halves_gap_rad
    from kafo_tuner.sweep import Thresholds, _warnings_for

    rng = np.random.default_rng(5)
    h = 6
    first = rng.uniform(-0.5, 0.5, (h, 31))
    q = np.vstack([first, _mirror(first), first[:1]])
    assert halves_gap_rad(q, h) == pytest.approx(0.0, abs=1e-15)
    q[h + 2, COORDINATES.index("hip_flexion_l")] += 0.05
    q[h + 3, COORDINATES.index("pelvis_tz")] += 0.5  # a translation is not an angle
    assert halves_gap_rad(q, h) == pytest.approx(0.05)

    def codes(gap):
        pred = SimpleNamespace(converged=True, infeasible_reason=None, check={"passed": True}, measures=None,
                               knee_peak_torque_nm=None, knee_torque_limit_nm=None, extra={"mirror_gap_rad": gap})
        return [w.code for w in _warnings_for(pred, Thresholds())]

    assert codes(np.radians(2.5)) == ["halves_differ"] and codes(np.radians(1.5)) == [] and codes(None) == []
