"""Slow tier: a constant-rate prediction (coarse mesh, locked knee) as a user runs it.

It is solved in stages (a trapezoidal solution, then the constant-rate problem from it), and
the contact models hold halfway through every interval, where the independent check reads the
exact states of the scheme.
"""

from __future__ import annotations

import pytest

from kafo_tuner import SolveSettings, predict
from kafo_tuner.study.predict import CHECK_LIMITS
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = [pytest.mark.slow, pytest.mark.schemes]


@pytest.fixture(scope="module")
def pred(sci_subject):
    return predict(sci_subject, settings=SolveSettings(mesh="coarse", collocation="constant_rates"))


def test_solved_in_two_stages_and_reports_both(pred):
    assert pred.extra["collocation"] == "constant_rates"
    *_, stage = pred.extra["stages"]  # the trapezoidal full cycle (itself started from its half cycle)
    assert stage["collocation"] == "trapezoidal" and not stage["symmetric"] and stage["converged"]
    assert pred.iterations > stage["iterations"] > 0


def test_contact_holds_halfway_through_every_interval(pred):
    """The midpoint contact constraints, read back by the independent (Pinocchio) check."""
    assert pred.check["between_nodes"]["contact_mismatch_n"] <= CHECK_LIMITS["contact_mismatch_n"]
