"""Slow tier: a Hermite-Simpson prediction (coarse mesh, locked knee) against the trapezoidal one.

The same physical checks as the trapezoidal tests (from prediction_checks), and what the
scheme is for: the dynamics and contact forces also hold halfway between nodes, where the
trapezoidal solution of the same problem is not held to them.
"""

from __future__ import annotations

import pytest

from kafo_tuner import SolveSettings, predict
from kafo_tuner.study.predict import CHECK_LIMITS
from kafo_tuner.study.results_store import ResultStore, cached_predict
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = [pytest.mark.slow, pytest.mark.schemes]


@pytest.fixture(scope="module")
def pred(sci_subject):
    return predict(sci_subject, settings=SolveSettings(mesh="coarse", collocation="hermite_simpson"))


def test_midpoints_are_collocation_points_and_pass_the_check(pred):
    assert pred.extra["collocation"] == "hermite_simpson"
    assert len(pred.extra["midpoints"]["q"]) == pred.q.shape[0] - 1
    mid = pred.check["between_nodes"]
    for name in ("pelvis_residual", "torque_mismatch_nm", "contact_mismatch_n"):
        assert mid[name] <= CHECK_LIMITS[name], (name, mid[name])


def test_trapezoidal_solution_drifts_between_nodes_where_hermite_simpson_does_not(pred, sci_subject, kafo_cache):
    trapezoidal = cached_predict(sci_subject, settings=SolveSettings(mesh="coarse"), store=ResultStore(kafo_cache))
    # converged and holding at its nodes; between them it is a preview (the check does not pass it there)
    assert trapezoidal.converged and trapezoidal.extra["collocation"] == "trapezoidal"
    assert all(f.startswith("between_nodes.") for f in trapezoidal.check["failed"]), trapezoidal.check["failed"]
    drift = trapezoidal.check["between_nodes"]["contact_mismatch_n"]
    assert drift > CHECK_LIMITS["contact_mismatch_n"] >= pred.check["between_nodes"]["contact_mismatch_n"]
