"""The independent check (``kafo_tuner.check_prediction``): numpy contact laws against the OCP's CasADi ones,
recomputation from a prediction's own arrays, and corrupted copies of real solutions failing it.

The coarse mesh is a preview: its nodes satisfy the dynamics, the motion between them does not (the check says
so). Here it serves for what holds at the nodes; a full pass, and a between-node corruption failing it, are in
test_predict_converged_mesh.py (the converged configuration) and on an exact free fall below.
"""

from __future__ import annotations

import numpy as np
import pytest

from corruptions import between_node_jolt, copy_of, dropped_contact, perturbed_q, shifted_knee
from kafo_tuner import KneeTrajectory, SolveSettings, check_prediction
from kafo_tuner.model import contact
from kafo_tuner.study.check import (BETWEEN_NODE_LIMITS, CHECK_LIMITS, UNLOADED_STANCE_BW, check_trajectory, midpoints,
                                    unloaded_stance)
from kafo_tuner.ocp.problem import GRF_SLICES, N_GRF, hermite_midpoints
from kafo_tuner.gait.patterns import CONTACTS
from kafo_tuner.study.predict import _guess_of
from kafo_tuner.study.results_store import ResultStore, cached_predict

G = 9.81
NODE_CHECKS = tuple(CHECK_LIMITS)


@pytest.fixture(scope="module")
def locked(sci_subject, kafo_cache):
    return cached_predict(sci_subject, settings=SolveSettings(mesh="coarse"), store=ResultStore(kafo_cache))


@pytest.fixture(scope="module")
def flexed(sci_subject, locked, kafo_cache):
    return cached_predict(sci_subject, knee=KneeTrajectory(k_a=30), settings=SolveSettings(mesh="coarse"), warm_start=locked,
                          store=ResultStore(kafo_cache))


def _node_failures(check: dict) -> list[str]:
    return [f for f in check["failed"] if not f.startswith("between_nodes")]


# ----------------------------------------------------------------------------- numpy contact laws

@pytest.mark.parametrize("group", contact.FOOT_GROUPS)
def test_numpy_foot_unit_force_equals_the_casadi_function(group):
    """Random points above, at and below the ground, moving every way: the numpy law is the OCP's law."""
    rng = np.random.default_rng(1)
    fn = contact.foot_unit_force_function(group)
    rest = contact.foot_unit_parameters(group).resting_length
    for _ in range(300):
        p = np.array([rng.normal(0, 0.3), rest + rng.uniform(-0.02, 0.2), rng.normal(0, 0.3)])
        v = rng.normal(0, 1.0, 3)
        expected = np.asarray(fn(p, v)).ravel()
        np.testing.assert_allclose(contact.foot_unit_force(group, p, v), expected, rtol=1e-12,
                                   atol=1e-12 * (1 + np.abs(expected).max()))


def test_numpy_crutch_tip_force_equals_the_casadi_function():
    rng = np.random.default_rng(2)
    for radius in (0.015, 0.02, 0.03):
        fn = contact.crutch_tip_force_function(radius)
        for _ in range(300):
            p = np.array([rng.normal(0, 0.3), radius + rng.uniform(-0.01, 0.2), rng.normal(0, 0.3)])
            v = rng.normal(0, 1.0, 3)
            expected = np.asarray(fn(p, v)).ravel()
            np.testing.assert_allclose(contact.crutch_tip_force(radius, p, v), expected, rtol=1e-12,
                                       atol=1e-12 * (1 + np.abs(expected).max()))


def test_numpy_laws_do_not_call_casadi(monkeypatch):
    """The check's contact forces are its own: with the CasADi functions gone they are still computed."""
    def gone(*args, **kwargs):
        raise AssertionError("the CasADi contact function was called")
    monkeypatch.setattr(contact, "foot_unit_force_function", gone)
    monkeypatch.setattr(contact, "crutch_tip_force_function", gone)
    assert contact.foot_unit_force("heel", [0, 0.0, 0], [0, -0.1, 0])[1] > 0
    assert contact.crutch_tip_force(0.02, [0, 0.015, 0], [0, 0, 0])[1] > 0


# ----------------------------------------------------------------------------- a real solution, recomputed

def test_check_prediction_recomputes_the_stored_check(locked):
    """From the prediction's own arrays the check gives the figures ``predict`` stored."""
    again = check_prediction(locked)
    for name in NODE_CHECKS:
        assert again[name] == pytest.approx(locked.check[name], rel=1e-6, abs=1e-9), name
    for name, value in locked.check["between_nodes"].items():
        if isinstance(value, float):
            assert again["between_nodes"][name] == pytest.approx(value, rel=1e-6, abs=1e-9), name
    assert again["failed"] == locked.check["failed"] and again["passed"] == locked.check["passed"]


def test_midpoints_are_the_collocated_curves_of_the_ocp(locked):
    """The check rebuilds the between-node states itself (numpy); they are the OCP's collocated curves."""
    sol = _guess_of(locked)
    ours = midpoints(locked.time, sol.q, sol.qd, sol.qdd, sol.tau, sol.grf, sol.jerk, sol.taud)
    theirs = hermite_midpoints(sol, locked.time)
    for name in ("q", "qd", "qdd", "tau", "grf"):
        np.testing.assert_allclose(ours[name], theirs[name], rtol=1e-12, atol=1e-12)


def test_coarse_solution_holds_at_the_nodes_and_reports_what_it_needs_between_them(locked):
    """The preview passes every node figure; between nodes its figures are reported against body-weight bounds,
    and ``passed`` is whatever they say (``usable`` follows it)."""
    check = check_prediction(locked)
    assert locked.converged and _node_failures(check) == []
    between = check["between_nodes"]
    assert set(BETWEEN_NODE_LIMITS) <= set(between)
    exceeded = [k for k, lim in BETWEEN_NODE_LIMITS.items() if between[k] > lim]
    assert check["passed"] == (not exceeded) and locked.usable == check["passed"]


@pytest.mark.parametrize("corrupt, expected", [
    (perturbed_q, {"torque_mismatch_nm"}),
    (dropped_contact, {"contact_mismatch_n", "pelvis_residual"}),
])
def test_a_corrupted_solution_fails_at_the_nodes(locked, corrupt, expected):
    bad = corrupt(locked)
    check = check_prediction(bad)
    assert not check["passed"] and expected <= set(_node_failures(check)), check["failed"]
    assert _node_failures(check_prediction(locked)) == []  # the original copy untouched


def test_a_shifted_knee_trajectory_fails(flexed):
    """The knee one node late: its angle no longer follows theta(t) from the setting and the node times."""
    assert _node_failures(check_prediction(flexed)) == []
    check = check_prediction(shifted_knee(flexed))
    assert not check["passed"] and "knee_error_rad" in check["failed"] and "knee_rate_error_rad_s" in check["failed"]


def test_the_knee_is_compared_with_the_setting_not_with_itself(flexed):
    """The same arrays checked as another setting (k_a 40 instead of 30) fail: the target comes from the setting."""
    other = copy_of(flexed)
    other.knee = KneeTrajectory(k_a=40).model_dump()
    assert "knee_error_rad" in check_prediction(other)["failed"]


def test_a_between_node_corruption_raises_the_between_node_force_by_the_weight_it_adds(locked):
    """Half a g more between two nodes of the coarse solution: its between-node pelvis force rises by at least
    0.5 BW less what it already needed there, and the node figures stay as they were."""
    before, after = check_prediction(locked), check_prediction(between_node_jolt(locked, 0.5))
    assert after["pelvis_residual"] == before["pelvis_residual"]
    assert after["between_nodes"]["pelvis_force_bw"] >= 0.5 - before["between_nodes"]["pelvis_force_bw"]


# ----------------------------------------------------------------------------- between nodes, exactly

def _free_fall(model, time, extra_jerk: float = 0.0) -> dict:
    """Falling freely in the standing posture, nothing on the ground: the exact solution, at nodes and between
    them; ``extra_jerk`` added to the vertical pelvis jerk at the first node changes only the midpoint."""
    n = len(time)
    q, qd, qdd, jerk = (np.zeros((n, 31)) for _ in range(4))
    ty = model.coordinate_index("pelvis_ty")
    q[:, ty], qd[:, ty], qdd[:, ty] = 2.5 - G * time**2 / 2, -G * time, -G  # the feet stay off the ground
    jerk[0, ty] = extra_jerk
    airborne = {c: np.zeros(n, bool) for c in CONTACTS}
    return check_trajectory(model, None, time, airborne, q, qd, qdd, np.zeros((n, 25)), np.zeros((n, N_GRF)), jerk,
                            np.zeros((n, 25)))


def test_free_fall_passes_and_a_jolt_between_its_nodes_fails_by_the_body_weight_bound(sci_model):
    """The midpoint of q-ddot moves by h/8 times the jerk change: a change that needs just under the bound's
    force there passes, just over it fails, and the nodes pass throughout."""
    time = np.array([0.0, 0.2, 0.5])
    h, bound = 0.2, BETWEEN_NODE_LIMITS["pelvis_force_bw"]
    assert _free_fall(sci_model, time)["passed"]
    for factor, passes in ((0.9, True), (1.1, False)):
        check = _free_fall(sci_model, time, extra_jerk=8 * factor * bound * G / h)
        assert _node_failures(check) == []
        assert check["between_nodes"]["pelvis_force_bw"] == pytest.approx(factor * bound, rel=1e-6)
        assert check["passed"] == passes, check["failed"]


def test_a_prediction_without_rates_cannot_pass(locked):
    """Without its jerk and torque rate the motion between nodes is unknown: the check does not pass it."""
    bare = copy_of(locked)
    del bare.extra["jerk"]
    check = check_prediction(bare)
    assert not check["passed"] and "between_nodes" in check["failed"]


# ----------------------------------------------------------------------------- support the gait leaves

def test_a_stance_is_unloaded_where_its_contact_bears_less_than_the_floor(sci_model):
    """Ten stance nodes of the right crutch, three of them just under 1 % BW: three tenths unloaded; a low force in
    swing and on the cycle's last node (its first again) does not count; a contact never in stance is not listed."""
    n, bw = 12, sci_model.body_weight_n
    stance = {c: np.zeros(n, bool) for c in CONTACTS}
    stance["crutch_r"][:10] = True
    stance["crutch_r"][-1] = True
    stance["foot_l"][:] = True
    grf = np.zeros((n, N_GRF))
    col = GRF_SLICES["crutch_r"].start + 1  # its vertical force
    grf[:, col] = 2 * UNLOADED_STANCE_BW * bw
    grf[[2, 5, 7], col] = 0.99 * UNLOADED_STANCE_BW * bw
    grf[[10, 11], col] = 0.0
    grf[:, GRF_SLICES["foot_l"].start + 1] = 0.5 * bw  # foot_l bears half the weight throughout
    shares = unloaded_stance(sci_model, stance, grf)
    assert shares == {"crutch_r": 0.3, "foot_l": 0.0}


def test_a_dropped_contact_leaves_its_whole_stance_and_nothing_else(locked):
    """The right crutch's ground reaction removed: all of its stance is unloaded, the others' shares are as they were."""
    before = check_prediction(locked)["unloaded_stance"]
    after = check_prediction(dropped_contact(locked, "crutch_r"))["unloaded_stance"]
    assert after["crutch_r"] == 1.0
    assert {c: v for c, v in after.items() if c != "crutch_r"} == {c: v for c, v in before.items() if c != "crutch_r"}
