"""When a solve refined onto a finer mesh counts as having left the coarser optimum (``predict``'s guard).

The guard compares IPOPT's objectives of the same setting on two meshes; these tests pin its rules
on solver outcomes written out by hand, since a solve that wanders takes ~10 minutes to reproduce.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from kafo_tuner.knee import KneeTrajectory
from kafo_tuner.predict import OBJECTIVE_RISE_LIMIT, _is_refinement, refinement_record


def _pred(mesh="default", knee=None, objective=0.011, converged=True, collocation="trapezoidal"):
    return SimpleNamespace(mesh=mesh, knee=None if knee is None else knee.model_dump(), converged=converged,
                           extra={"objective": objective, "collocation": collocation})


def _outcome(objective, converged=True):
    return SimpleNamespace(objective=objective, converged=converged)


def test_only_the_same_setting_on_another_mesh_is_a_refinement():
    ka30 = KneeTrajectory(k_a=30)
    assert _is_refinement(_pred(), None, "fine", "trapezoidal")
    assert _is_refinement(_pred(knee=ka30), ka30, "fine", "trapezoidal")
    assert not _is_refinement(_pred(), None, "default", "trapezoidal")  # same mesh: a warm start
    assert not _is_refinement(_pred(), ka30, "fine", "trapezoidal")  # locked knee starting a knee setting
    assert not _is_refinement(_pred(knee=KneeTrajectory(k_a=40)), ka30, "fine", "trapezoidal")
    assert not _is_refinement(_pred(converged=False), None, "fine", "trapezoidal")
    assert not _is_refinement(_pred(collocation="constant_rates"), None, "fine", "trapezoidal")
    assert not _is_refinement(None, None, "fine", "trapezoidal")


@pytest.mark.parametrize("fine, flagged", [(0.0108, False), (0.011 * (1 + OBJECTIVE_RISE_LIMIT) * 0.999, False),
                                           (0.011 * (1 + OBJECTIVE_RISE_LIMIT) * 1.001, True), (0.0183, True)])
def test_a_rise_beyond_the_limit_is_flagged(fine, flagged):
    rec = refinement_record(_pred(objective=0.011), _outcome(fine), None, _outcome(fine))
    assert rec["left_coarser_optimum"] is flagged and rec["objective_rise"] == pytest.approx(fine / 0.011 - 1)
    assert rec["from_mesh"] == "default" and not rec["retried"]


def test_the_retry_is_kept_when_better_and_reported_either_way():
    first, retry = _outcome(0.0183), _outcome(0.0110)
    rec = refinement_record(_pred(objective=0.011), first, retry, retry)
    assert rec["retried"] and rec["first_objective"] == 0.0183 and rec["retry_objective"] == 0.0110
    assert rec["objective"] == 0.0110 and not rec["left_coarser_optimum"]
    worse = refinement_record(_pred(objective=0.011), first, _outcome(0.02), first)
    assert worse["retried"] and worse["left_coarser_optimum"] and worse["objective"] == 0.0183
