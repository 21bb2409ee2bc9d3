"""Slow tier: full-mesh locked-knee and k_a = 30 deg predictions for the default SCI subject.

The same physical checks as the coarse-mesh tests (from prediction_checks), on the default mesh.
"""

from __future__ import annotations

import pytest

from kafo_tuner import KneeTrajectory, SolveSettings, predict
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def locked(sci_subject):
    return predict(sci_subject, settings=SolveSettings(mesh="default"))


@pytest.fixture(scope="module")
def flexed(sci_subject, locked):
    return predict(sci_subject, knee=KneeTrajectory(k_a=30), settings=SolveSettings(mesh="default"), warm_start=locked)


@pytest.fixture(params=["locked", "flexed"])
def pred(request):
    return request.getfixturevalue(request.param)
