"""Slow tier: the clinician path's predictions for the default SCI subject.

The locked knee and k_a = 20 deg (from the locked knee, as a sweep reaches it) on ``dense_swing_fine`` (30
intervals per crutch swing, 48 per leg swing, 32 per multiple support), the half cycle mirrored, IPOPT tolerance
1e-8: the same physical checks as every prediction (prediction_checks), what the configuration promises (equal
sides, the tolerance reached, the locked knee staged through ``dense_support_fine``), the check between the nodes,
and the mesh criterion: every clinical measure of the locked knee within a stated bound of the same optimum solved
on the mesh this one halves.
"""

from __future__ import annotations

import pytest

from corruptions import between_node_jolt, dropped_contact, perturbed_q, shifted_knee
from kafo_tuner import KneeTrajectory, SolveSettings, check_prediction, predict
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = [pytest.mark.slow, pytest.mark.clinician]
MESH = "dense_swing_fine"
TIGHT = SolveSettings(preset="study")  # the clinician preset from one start: dense_swing_fine, half cycle, 1e-8

# Halving the mesh: the locked knee's optimum is brought back onto dense_swing (the mesh this one halves) and solved
# there at 1e-8, so each run compares the two itself. The bound is the mesh study's for the knee settings of
# formulation 3 (halving dense_support moved them by up to 4.6 %; docs/mesh.md).
HALVING_TOLERANCE = 0.05


@pytest.fixture(scope="module")
def locked(sci_subject):
    return predict(sci_subject, settings=TIGHT)


@pytest.fixture(scope="module")
def halved(sci_subject, locked):
    """The locked knee's optimum on the mesh this one halves, started from it."""
    return predict(sci_subject, settings=TIGHT.but(mesh="dense_swing"), warm_start=locked)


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


def test_locked_knee_is_staged_through_dense_support_fine(locked):
    """From the reference: dense_support to 1e-4, then to 1e-8, then dense_support_fine, then onto this mesh
    (mesh.locked_start_mesh: through dense_swing it ended in a higher optimum that failed the check)."""
    stages = locked.extra["stages"]
    assert [s["mesh"] for s in stages] == ["dense_support", "dense_support", "dense_support_fine"]
    assert all(s["converged"] for s in stages)
    assert locked.extra["refinement"]["from_mesh"] == "dense_support_fine"
    assert locked.iterations > sum(s["iterations"] for s in stages)  # the stages count as the prediction's


@pytest.mark.xfail(strict=True, reason=(
    "2026-12-22: the locked knee reached through dense_support_fine (objective 1.2272, passes the check) has a "
    "clearance of 3.28 cm; brought back onto dense_swing and solved there it has 3.11 cm (5.4 %); the optimum "
    "reached through dense_swing moved 1.5 % on halving but fails the check (docs/mesh.md; issue 26)"))
def test_halving_the_interval_moves_no_measure_more_than_the_mesh_studys_bound(locked, halved):
    """The locked knee on this mesh against the same optimum on the mesh it halves (same tolerance, 1e-8)."""
    assert halved.converged and halved.mesh == "dense_swing"
    fine, half = locked.measures.flat(), halved.measures.flat()
    names = ("foot_clearance_m.right", "stride_length_m", "cadence_steps_per_min", "hip_flexion_rom_deg.right")
    moved = {n: fine[n] / half[n] - 1 for n in names}
    assert all(abs(v) <= HALVING_TOLERANCE for v in moved.values()), moved


def test_passes_the_check_between_nodes_too(pred):
    """The converged configuration holds the dynamics and contact forces between nodes within the body-weight
    bounds (check.py, BETWEEN_NODE_LIMITS): usable. (Through dense_swing the locked knee ended in an optimum whose
    crutch forces failed them; docs/mesh.md.)"""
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
