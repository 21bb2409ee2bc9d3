"""Slow tier: the clinician path's predictions for the default SCI subject.

The locked knee and k_a = 20 deg (from the locked knee, as a sweep reaches it) on ``dense_swing_fine`` (30
intervals per crutch swing, 48 per leg swing, 32 per multiple support), the half cycle mirrored, IPOPT tolerance
1e-8: the same physical checks as every prediction (prediction_checks), what the configuration promises (equal
sides, the tolerance reached, the locked knee staged through ``dense_swing`` at the default tolerance), the check
between the nodes, and the mesh criterion: every clinical measure of the locked knee within a stated bound of its
solution on the mesh this one halves.
"""

from __future__ import annotations

import pytest

from corruptions import between_node_jolt, dropped_contact, perturbed_q, shifted_knee
from kafo_tuner import KneeTrajectory, SolveSettings, check_prediction, predict
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = [pytest.mark.slow, pytest.mark.clinician]
MESH = "dense_swing_fine"
TIGHT = SolveSettings(mesh=MESH, symmetric=True, tolerance=1e-8)  # the clinician preset's

# Halving the mesh: the locked knee is solved on dense_swing (at 1e-8) before it is refined onto this mesh, so each
# run compares the two itself. The bound is the mesh study's for the knee settings of formulation 3 (halving
# dense_support moved them by up to 4.6 %; docs/mesh.md).
HALVING_TOLERANCE = 0.05


@pytest.fixture(scope="module")
def locked(sci_subject):
    return predict(sci_subject, settings=TIGHT)


@pytest.fixture(scope="module")
def flexed(sci_subject, locked):
    """k_a = 20 deg from the locked knee, the first step of a sweep."""
    return predict(sci_subject, knee=KneeTrajectory(k_a=20), settings=TIGHT, warm_start=locked)


@pytest.fixture(params=["locked", "flexed"])
def pred(request):
    return request.getfixturevalue(request.param)


def test_tolerance_reached_and_sides_equal(pred):
    assert pred.converged and pred.extra["max_constraint_violation"] <= 1e-7
    m = pred.measures
    assert m.foot_clearance_m.right == pytest.approx(m.foot_clearance_m.left, rel=1e-9)
    assert m.hip_flexion_rom_deg.right == pytest.approx(m.hip_flexion_rom_deg.left, rel=1e-9)


def test_locked_knee_is_staged_through_the_coarser_mesh_at_the_default_tolerance(locked):
    """From the reference: dense_swing to 1e-4, then to 1e-8, then refined onto the halved mesh."""
    loose, tight = locked.extra["stages"]
    assert [s["mesh"] for s in (loose, tight)] == ["dense_swing", "dense_swing"]
    assert loose["converged"] and tight["converged"]
    assert locked.extra["refinement"]["from_mesh"] == "dense_swing"
    assert locked.iterations > loose["iterations"] + tight["iterations"]  # the stages count as the prediction's


def test_halving_the_interval_moves_no_measure_more_than_the_mesh_studys_bound(locked):
    """The locked knee on this mesh against its own stage on the mesh it halves (same tolerance, 1e-8)."""
    coarse = locked.extra["stages"][-1]
    assert coarse["mesh"] == "dense_swing" and coarse["converged"]
    fine, half = locked.measures.flat(), coarse["measures"]
    flat_half = {"foot_clearance_m.right": half["foot_clearance_m"]["right"], "stride_length_m": half["stride_length_m"],
                 "cadence_steps_per_min": half["cadence_steps_per_min"],
                 "hip_flexion_rom_deg.right": half["hip_flexion_rom_deg"]["right"]}
    for name, value in flat_half.items():
        assert fine[name] == pytest.approx(value, rel=HALVING_TOLERANCE), (name, fine[name], value)


@pytest.mark.xfail(strict=True, reason=(
    "formulation 4 on dense_swing_fine (2026-12-21): the pelvis force between nodes is down to 0.036-0.052 BW, but in "
    "two intervals of each leg swing, where one crutch takes up to 1 BW from the other within 50 ms, the crutch forces "
    "differ from the contact model's by 0.06-0.09 BW, above the check's 0.05 BW (docs/mesh.md; issues 26 and 29)"))
def test_passes_the_check_between_nodes_too(pred):
    """The converged configuration holds the dynamics and contact forces between nodes within the body-weight
    bounds (check.py, BETWEEN_NODE_LIMITS): usable."""
    assert pred.check["passed"] and pred.usable, pred.check["failed"]


def test_a_corrupted_copy_fails_the_check(pred):
    """Each corrupted copy fails the check recomputed from its arrays: a hip angle moved at one node, the right
    foot's ground reaction dropped, the knee one node late, the motion between two nodes made to need half the
    body weight more."""
    assert check_prediction(pred)["passed"] == pred.check["passed"]
    corrupted = [perturbed_q(pred), dropped_contact(pred)]
    if pred.knee is not None:
        corrupted.append(shifted_knee(pred))
    for bad in corrupted:  # each fails at the nodes, where the solution itself holds
        check = check_prediction(bad)
        assert not check["passed"] and [f for f in check["failed"] if not f.startswith("between_nodes")], check
    jolt = check_prediction(between_node_jolt(pred, 0.5))  # the nodes untouched: it fails between them only
    assert "between_nodes.pelvis_force_bw" in jolt["failed"] and all(f.startswith("between_nodes.") for f in jolt["failed"])
    assert abs(jolt["between_nodes"]["pelvis_force_bw"] - 0.5) <= pred.check["between_nodes"]["pelvis_force_bw"] + 1e-6
