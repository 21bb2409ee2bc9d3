"""Slow tier: full-mesh locked-knee and k_a = 30 deg predictions for the default SCI subject.

The same physical checks as the coarse-mesh tests (imported from test_predict), on the default mesh.
"""

from __future__ import annotations

import pytest

from kafo_tuner import KneeTrajectory, predict
from test_predict import (  # noqa: F401  (collected here with this module's fixtures)
    test_converges_and_passes_independent_check,
    test_cycle_is_periodic_with_stride_shift,
    test_ground_reactions_zero_in_swing_and_carry_the_weight,
    test_knee_follows_trajectory_in_swing_and_is_locked_in_stance,
    test_measures_in_physiological_ranges,
    test_motor_and_hip_bounds_hold,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def locked(sci_subject):
    return predict(sci_subject, mesh="default")


@pytest.fixture(scope="module")
def flexed(sci_subject, locked):
    return predict(sci_subject, knee=KneeTrajectory(k_a=30), mesh="default", warm_start=locked)


@pytest.fixture(params=["locked", "flexed"])
def pred(request):
    return request.getfixturevalue(request.param)
