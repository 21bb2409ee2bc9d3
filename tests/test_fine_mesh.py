"""Slow tier: a fine-mesh locked-knee prediction as a user runs it (continued from the default mesh, whose full
cycle starts from its own half cycle).

The fine mesh halves every interval of the default one. Started from the stored reference it took
1,242 iterations, so ``predict`` solves the default mesh first and refines that solution. The stage
record keeps the default mesh's measures: one prediction shows what halving the interval changed.
"""

from __future__ import annotations

import pytest

from kafo_tuner import SolveSettings, predict
from kafo_tuner.gait.knee import describe_setting
from kafo_tuner.gait.measures import ClinicalMeasures
from prediction_checks import *  # noqa: F401,F403  (the physical checks, run on this module's ``pred``)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pred(sci_subject):
    return predict(sci_subject, settings=SolveSettings(mesh="fine"))


def _values(m: ClinicalMeasures) -> dict[str, float]:
    return {"clearance R": m.foot_clearance_m.right, "clearance L": m.foot_clearance_m.left,
            "stride": m.stride_length_m, "cadence": m.cadence_steps_per_min,
            "hip ROM R": m.hip_flexion_rom_deg.right, "hip ROM L": m.hip_flexion_rom_deg.left}


def test_continued_from_the_default_mesh_and_reports_that_stage(pred):
    half, stage = pred.extra["stages"]  # the default mesh's full cycle, started from its own half cycle
    assert half["mesh"] == "default" and half["symmetric"] and half["converged"]
    assert stage["mesh"] == "default" and not stage["symmetric"]
    assert stage["knee"] == describe_setting(None) and stage["converged"]
    assert pred.mesh == "fine" and pred.q.shape[0] - 1 == 96  # every one of the default mesh's 48 intervals halved
    assert pred.iterations > stage["iterations"] + half["iterations"] > stage["iterations"] > 0
    assert pred.solve_time_s > stage["solve_time_s"] > 0


# The default mesh is a preview: halving it moves the swing's shape (clearance, hip ROM) by up to 10.6 % in the mesh
# study (docs/mesh.md, full cycle 10/2 -> 20/4), and its locked knee has two fine-mesh optima whose clearances differ
# by about 10 %; which one a refinement reaches follows its start down to round-off. Timing is resolved on it.
# The clinician mesh's 5 % halving criterion is asserted in test_predict_converged_mesh.py.
SHAPE_LIMIT = 0.15   # clearance and hip ROM
TIMING_LIMIT = 0.05  # stride and cadence


def test_halving_the_interval_moves_the_locked_knee_within_the_preview_meshs_error(pred):
    """Mesh convergence of the preview mesh's locked knee: timing within 5 %, the swing's shape within 15 %."""
    coarse = _values(ClinicalMeasures.model_validate(pred.extra["stages"][-1]["measures"]))
    fine = _values(pred.measures)
    changes = {k: abs(fine[k] - coarse[k]) / abs(coarse[k]) for k in fine}
    assert max(changes["stride"], changes["cadence"]) < TIMING_LIMIT, changes
    assert max(changes.values()) < SHAPE_LIMIT, changes


def test_refinement_stayed_with_the_default_mesh_optimum(pred):
    """The objective (each mesh scaled by its own reference) moved by a few per cent, not to a worse optimum."""
    ref = pred.extra["refinement"]
    assert ref["from_mesh"] == "default" and ref["objective_from"] == pred.extra["stages"][-1]["objective"]
    assert ref["objective"] == pred.extra["objective"]
    assert abs(ref["objective_rise"]) < 0.05 and not ref["left_coarser_optimum"], ref  # -1.8 % measured
