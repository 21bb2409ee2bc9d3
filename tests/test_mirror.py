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

from kafo_tuner import KneeTrajectory, PerLegKnee, SolveSettings, predict
from kafo_tuner.model.dynamics import symbolic_model
from kafo_tuner.model.crutch_model import COORDINATES
from kafo_tuner.ocp.mirror import coordinate_mirror, grf_mirror, half_cycle_nodes, mirrored_name
from kafo_tuner.ocp.problem import GRF_SLICES, Guess, build_mesh
from kafo_tuner.gait.patterns import load_pattern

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
            jid = model.getJointId(symbolic_model(sci_model)._wrench_joint(body))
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


def _coarse_problems(model):
    """The coarse locked-knee problem over the whole cycle and over its first half (symmetric)."""
    from dataclasses import replace

    from kafo_tuner.ocp.problem import CrutchOCP, ProblemSpec, default_bounds

    mesh = build_mesh(load_pattern("four_point_alternating"), 4.0, None, "coarse")
    spec = ProblemSpec(mesh, None, default_bounds(model, 34.0), 0.1, 0.4)
    return CrutchOCP(model, spec), CrutchOCP(model, replace(spec, symmetric=True))


def test_symmetric_problem_solves_half_the_cycle_with_its_own_solver(sci_model):
    """Solvers are cached by structure, so the half-cycle problem needs its own key; it has the nodes of
    half the cycle (and one more), and the durations of half the segments."""
    full, sym = _coarse_problems(sci_model)
    assert full.structure_key() != sym.structure_key()
    per_node = 3 * 29 + 29 + 2 * 25 + 18  # q, qd, qdd, jerk of the free coordinates; tau, taud; ground reactions
    assert sym.N == full.N // 2
    assert full.x.shape[0] == (full.N + 1) * per_node + 10 + 1
    assert sym.x.shape[0] == (full.N // 2 + 1) * per_node + 5 + 1


def test_half_cycle_problem_is_the_whole_cycle_problem_mirrored(sci_model):
    """On any trajectory whose second half is its first mirrored, the half-cycle NLP has the whole-cycle
    NLP's objective (the cycle mean) and the same constraint violations, each counted once instead of twice."""
    import casadi as ca

    full, sym = _coarse_problems(sci_model)
    rng = np.random.default_rng(6)
    n = sym.N + 1
    perm, sign = coordinate_mirror()
    gperm, gsign = grf_mirror(GRF_SLICES)
    q = np.zeros((n, 31)) + rng.normal(0, 0.05, (n, 31))
    q[:, COORDINATES.index("pelvis_ty")] += 0.95
    q[:, COORDINATES.index("pelvis_tx")] = np.linspace(0.0, 0.2, n)
    rows = {"q": q, "qd": rng.normal(0, 0.3, (n, 31)), "qdd": rng.normal(0, 1.0, (n, 31)),
            "jerk": rng.normal(0, 5.0, (n, 31)), "tau": rng.normal(0, 10.0, (n, 25)),
            "taud": rng.normal(0, 20.0, (n, 25)), "grf": np.abs(rng.normal(0, 100.0, (n, 18)))}
    for name in ("q", "qd", "qdd", "jerk"):  # node N: node 0 mirrored (and half a stride on)
        rows[name][-1] = sign * rows[name][0][perm]
        rows[name][:, [COORDINATES.index("knee_angle_r"), COORDINATES.index("knee_angle_l")]] = 0.0
    rows["q"][-1, COORDINATES.index("pelvis_tx")] += 0.2
    rows["q"][[0, -1], COORDINATES.index("pelvis_tz")] = 0.0  # the whole-cycle problem pins it at node 0
    for name in ("tau", "taud"):
        rows[name][-1] = sign[6:] * rows[name][0][perm[6:] - 6]
    lo, hi = sym.grf_bounds
    rows["grf"] = np.clip(rows["grf"], lo.T, hi.T)
    rows["grf"][-1] = gsign * rows["grf"][0][gperm]
    half = Guess(**rows, durations=np.array([s.duration_guess for s in sym.mesh.segments]), stride_m=0.4)

    def evaluate(ocp, guess):
        x = ocp.pack(guess)
        f, g = ca.Function("fg", [ocp.x, ocp.p], [ocp.f, ocp.g])(x, ocp.p_value())
        g = np.asarray(g).ravel()
        violation = np.maximum(np.maximum(ocp.lbg - g, g - ocp.ubg), 0.0)
        per_point = sum(violation[b.start:b.stop].sum() for b in ocp.row_blocks if b.index is not None)
        return float(f), violation.max(), per_point

    f_full, worst_full, sum_full = evaluate(full, sym.whole_cycle(half))
    f_half, worst_half, sum_half = evaluate(sym, half)
    assert worst_half > 0.1  # a random trajectory: the comparison is not between zeros
    assert f_half == pytest.approx(f_full, rel=1e-12)
    assert worst_half == pytest.approx(worst_full, rel=1e-12)
    assert 2 * sum_half == pytest.approx(sum_full, rel=1e-12)


@pytest.fixture(scope="module")
def symmetric_locked(sci_subject):
    return predict(sci_subject, settings=SolveSettings(mesh="coarse", symmetric=True))


def test_symmetric_prediction_has_equal_sides(symmetric_locked):
    """The whole cycle rebuilt from the half passes the independent check at every node and has equal sides
    (between nodes the coarse mesh is a preview: its between-node figures are the mesh's, not the mirror's)."""
    p = symmetric_locked
    assert p.converged and all(f.startswith("between_nodes.") for f in p.check["failed"]), p.summary()
    m = p.measures
    assert m.foot_clearance_m.right == pytest.approx(m.foot_clearance_m.left, rel=1e-6)
    assert m.hip_flexion_rom_deg.right == pytest.approx(m.hip_flexion_rom_deg.left, rel=1e-6)
    assert p.summary()["symmetric"] is True


def test_symmetric_prediction_repeats_mirrored_half_a_cycle_later(symmetric_locked):
    """Half a cycle on, the pose and the ground reactions are the first half's, mirrored, and the cycle
    closes: the last node is the first a stride on."""
    p = symmetric_locked
    h = (p.q.shape[0] - 1) // 2
    tx = COORDINATES.index("pelvis_tx")
    q_shift = _mirror(p.q[:h])
    q_shift[:, tx] += p.stride_m / 2
    np.testing.assert_allclose(p.q[h:2 * h], q_shift, atol=1e-12)
    np.testing.assert_allclose(p.q[-1] - p.q[0], np.eye(31)[tx] * p.stride_m, atol=1e-6)
    np.testing.assert_allclose(p.time[h] - p.time[0], (p.time[-1] - p.time[0]) / 2, rtol=1e-12)
    for a, b in (("foot_l", "foot_r"), ("crutch_r", "crutch_l")):
        np.testing.assert_allclose(p.grf[a][h:2 * h], p.grf[b][:h] @ S, atol=1e-9)
