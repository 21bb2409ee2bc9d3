"""Template, inverse kinematics and the stored reference cycles."""

from __future__ import annotations

import numpy as np
import pytest

from kafo_tuner.ocp.problem import build_mesh
from kafo_tuner.gait.patterns import load_pattern
from kafo_tuner.gait.observed import default_observed
from kafo_tuner.ocp.reference import REFERENCE_MESH, ReferenceCycle, _stored_paths, reference_key
from kafo_tuner.ocp.template import contact_paths, gait_targets, inverse_kinematics

PATTERN = load_pattern("four_point_alternating")


def test_unknown_pattern_is_refused():
    with pytest.raises(ValueError, match="unknown crutch pattern 'hop'.*four_point_alternating"):
        load_pattern("hop")


def test_pattern_order_starts_at_left_crutch_off():
    swings = [sorted(p.swing) for p in PATTERN.phases if p.swing]
    assert swings == [["crutch_l"], ["foot_r"], ["crutch_r"], ["foot_l"]]
    assert sum(p.fraction for p in PATTERN.phases) == pytest.approx(1.0)


def test_inverse_kinematics_reaches_the_template(sci_model):
    """Stance feet stay on their footprints, swinging ones clear the ground, with locked knees."""
    targets = gait_targets(sci_model, PATTERN)
    mesh = build_mesh(PATTERN, targets.cycle_s, None, "coarse")
    times = mesh.node_times([s.duration_guess for s in mesh.segments])
    q, info = inverse_kinematics(sci_model, mesh, targets, times)
    assert info["converged"]
    paths = contact_paths(sci_model, mesh, targets, times)
    for side in ("r", "l"):
        mid = sci_model.points_positions([sci_model.foot_mid_name(side)], q)[:, 0]
        on = mesh.node_stance(f"foot_{side}")
        np.testing.assert_allclose(mid[on, 0], paths[f"foot_{side}"][on, 0], atol=0.01)
        sole = sci_model.points_positions(sci_model.foot_unit_names(side) + [f"heel_{side}"], q)[:, :, 1]
        assert np.all(np.abs(sole[on].min(axis=1) + 0.003) < 0.002)  # lowest sole point ~3 mm deep
        assert mid[~on, 1].max() > 0.02
        assert np.all(q[:, sci_model.coordinate_index(f"knee_angle_{side}")] == 0.0)
    tx = sci_model.coordinate_index("pelvis_tx")
    assert q[-1, tx] - q[0, tx] == pytest.approx(targets.stride_m)


@pytest.mark.parametrize("fixture", ["sci_model", "healthy_model"])
def test_default_subjects_have_a_stored_reference(fixture, request):
    model = request.getfixturevalue(fixture)
    key = reference_key(model, PATTERN, REFERENCE_MESH, default_observed(model.subject))
    stored = _stored_paths(key)[0]
    assert stored.is_file(), f"missing stored reference {stored}; run python -m kafo_tuner.ocp.store_references"
    ref = ReferenceCycle.load(stored)
    assert ref.key == key and ref.mesh == REFERENCE_MESH
    assert all(s.get("converged", True) for s in ref.stages)
    # each hip direction's peak, from the torque curve between the nodes: at least the largest node value
    names = model.coordinates[6:]
    for hip, (neg, pos) in ref.hip_peak_torques_nm.items():
        tau = ref.guess.tau[:, names.index(hip)]
        assert neg <= min(tau.min(), 0.0) + 1e-9 and pos >= max(tau.max(), 0.0) - 1e-9
        assert max(-neg, pos) > 1.0
    tx = model.coordinate_index("pelvis_tx")
    assert ref.guess.q[-1, tx] - ref.guess.q[0, tx] == pytest.approx(ref.guess.stride_m, abs=1e-9)
