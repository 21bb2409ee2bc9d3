"""Slow tier: the mesh study's configuration (README, Known limitations (4)) for the default SCI subject.

The locked knee and k_a = 30 deg on the ``dense_support`` mesh, the half cycle mirrored, IPOPT tolerance
1e-8: the same physical checks as every prediction (prediction_checks), plus what the configuration
promises: equal sides, the tolerance reached, and the tight solve staged through the default tolerance.
"""

from __future__ import annotations

import pytest

from kafo_tuner import KneeTrajectory, predict
from kafo_tuner.solve import tolerance_options
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = pytest.mark.slow
TIGHT = tolerance_options(1e-8)


@pytest.fixture(scope="module")
def locked(sci_subject):
    return predict(sci_subject, mesh="dense_support", symmetric=True, ipopt_options=TIGHT)


@pytest.fixture(scope="module")
def flexed(sci_subject, locked):
    return predict(sci_subject, knee=KneeTrajectory(k_a=30), mesh="dense_support", warm_start=locked,
                   symmetric=True, ipopt_options=TIGHT)


@pytest.fixture(params=["locked", "flexed"])
def pred(request):
    return request.getfixturevalue(request.param)


def test_tolerance_reached_and_sides_equal(pred):
    assert pred.converged and pred.extra["max_constraint_violation"] <= 1e-7
    m = pred.measures
    assert m.foot_clearance_m.right == pytest.approx(m.foot_clearance_m.left, rel=1e-9)
    assert m.hip_flexion_rom_deg.right == pytest.approx(m.hip_flexion_rom_deg.left, rel=1e-9)


def test_tight_locked_knee_from_the_reference_is_staged_at_the_default_tolerance(locked):
    (stage,) = locked.extra["stages"]
    assert stage["converged"] and stage["mesh"] == "dense_support"
    assert locked.iterations > stage["iterations"]  # the stage's iterations count as the prediction's
