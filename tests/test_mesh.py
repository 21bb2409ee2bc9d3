"""The collocation mesh: phase segments, the knee-cycle split of a leg swing, the halved finer meshes."""

from __future__ import annotations

import numpy as np
import pytest

from kafo_tuner import KneeTrajectory, PerLegKnee
from kafo_tuner.ocp import mesh as mesh_module
from kafo_tuner.ocp.mesh import add_study_mesh, build_mesh, coarser_mesh, finer_mesh
from kafo_tuner.gait.patterns import load_pattern

PATTERN = load_pattern("four_point_alternating")
CYCLE_S = 4.3  # about the default SCI subject's reference cycle


@pytest.mark.parametrize("knee", [None, KneeTrajectory(k_a=30), KneeTrajectory(k_a=40, t_c=0.5),
                                  PerLegKnee(right=KneeTrajectory(k_a=30), left=None)])
@pytest.mark.parametrize("coarser, finer", [("default", "fine"), ("fine", "very_fine"),
                                            ("dense_support", "dense_support_fine"),
                                            ("dense_support_fine", "dense_support_very_fine"),
                                            ("dense_swing", "dense_swing_fine")])
def test_each_finer_mesh_halves_every_interval_of_the_one_before(knee, coarser, finer):
    assert coarser_mesh(finer) == coarser and finer_mesh(coarser) == finer
    default = build_mesh(PATTERN, CYCLE_S, knee, coarser)
    fine = mesh_module._uniform_mesh(PATTERN, CYCLE_S, knee, finer, 0.3)  # before any cuts at the crutch strikes
    assert [2 * s.n for s in default.segments] == [s.n for s in fine.segments]
    assert [s.duration_bounds for s in default.segments] == [s.duration_bounds for s in fine.segments]
    durations = [s.duration_guess for s in default.segments]
    np.testing.assert_allclose(fine.node_times(durations)[::2], default.node_times(durations), atol=1e-12)


def test_meshes_without_a_halving_have_no_finer_mesh():
    assert finer_mesh("coarse") is None and finer_mesh("very_fine") is None
    assert finer_mesh("dense_support_very_fine") is None and coarser_mesh("dense_support") is None


def test_a_study_mesh_has_its_sizes_per_phase_and_its_halving(monkeypatch):
    """``add_study_mesh(16, 8)``: 16 intervals in every swing (knee cycle and rest), 8 per multiple support."""
    monkeypatch.setattr(mesh_module, "MESH_SIZES", dict(mesh_module.MESH_SIZES))
    monkeypatch.setattr(mesh_module, "_HALVED", dict(mesh_module._HALVED))
    name, halved = add_study_mesh(16, 8)
    assert (name, halved) == ("study_16x8", "study_16x8_halved") == add_study_mesh(16, 8)
    assert coarser_mesh(halved) == name and finer_mesh(name) == halved
    for knee in (None, KneeTrajectory(k_a=30, t_c=0.5)):
        coarse, fine = build_mesh(PATTERN, CYCLE_S, knee, name), build_mesh(PATTERN, CYCLE_S, knee, halved)
        per_phase: dict[int, int] = {}
        for seg in coarse.segments:
            per_phase[seg.phase] = per_phase.get(seg.phase, 0) + seg.n
        assert sorted(set(per_phase.values())) == [8, 16] and sum(per_phase.values()) == 4 * 16 + 4 * 8
        assert [2 * s.n for s in coarse.segments] == [s.n for s in fine.segments]
    for bad in ((0, 8), (16, -1), (16.0, 8)):
        with pytest.raises(ValueError, match="positive integers"):
            add_study_mesh(*bad)


@pytest.mark.parametrize("mesh", ["coarse", "default", "fine"])
def test_swing_after_the_knee_cycle_is_not_one_long_interval(mesh):
    """Each part of a flexed-knee swing gets intervals no longer than the swing's others by much."""
    m = build_mesh(PATTERN, CYCLE_S, KneeTrajectory(k_a=30), mesh)
    for cycle, rest in ((m.segments[i], m.segments[i + 1]) for i, s in enumerate(m.segments) if s.knee_side):
        assert cycle.duration_bounds == (0.7, 0.7) and cycle.n + rest.n == m.segments[0].n
        h_cycle = cycle.duration_bounds[1] / cycle.n
        h_rest_longest = rest.duration_bounds[1] / rest.n
        assert h_rest_longest <= 1.5 * h_cycle
        assert rest.n >= 2 if mesh != "coarse" else rest.n >= 1


@pytest.mark.parametrize("mesh", ["coarse", "default", "fine"])
def test_locked_knee_is_laid_out_like_the_default_trajectory(mesh):
    """Same segments as a default knee setting (one solver serves both), but both swing parts free."""
    locked, flexed = build_mesh(PATTERN, CYCLE_S, None, mesh), build_mesh(PATTERN, CYCLE_S, KneeTrajectory(k_a=30), mesh)
    assert [(s.n, dict(s.stance), s.knee_side) for s in locked.segments] == \
        [(s.n, dict(s.stance), s.knee_side) for s in flexed.segments]
    for lk, fx in zip(locked.segments, flexed.segments):
        if fx.knee_side:  # the knee cycle has t_c exactly when the knee moves, a free duration when locked
            assert fx.duration_bounds == (0.7, 0.7) and lk.duration_bounds[0] < lk.duration_bounds[1]


def test_dense_support_mesh_is_default_with_four_times_the_multiple_support_intervals():
    """Only the phases with both feet and both crutches down get more intervals; the swings stay."""
    for knee in (None, KneeTrajectory(k_a=30)):
        default, dense = build_mesh(PATTERN, CYCLE_S, knee, "default"), build_mesh(PATTERN, CYCLE_S, knee, "dense_support")
        factor = [4 if all(s.stance.values()) else 1 for s in default.segments]
        assert [f * s.n for f, s in zip(factor, default.segments)] == [s.n for s in dense.segments]
        assert sum(f == 4 for f in factor) == 4
        assert [s.duration_bounds for s in default.segments] == [s.duration_bounds for s in dense.segments]


def test_dense_swing_mesh_gives_leg_swings_and_crutch_swings_their_own_intervals():
    """A third size in ``MESH_SIZES`` is the leg swings' (knee cycle and rest together); crutch swings keep the
    first, multiple supports the second, and a two-size mesh gives both swings the first."""
    crutch, support, leg = mesh_module.mesh_sizes("dense_swing")
    assert mesh_module.mesh_sizes("dense_support") == (10, 8, 10)
    for knee in (None, KneeTrajectory(k_a=30)):
        per_phase: dict[int, int] = {}
        for seg in build_mesh(PATTERN, CYCLE_S, knee, "dense_swing").segments:
            per_phase[seg.phase] = per_phase.get(seg.phase, 0) + seg.n
        for i, ph in enumerate(PATTERN.phases):
            assert per_phase[i] == (support if not ph.swing else leg if ph.knee else crutch), ph.name


def test_a_stance_crutch_is_held_on_the_floor_on_the_clinician_path_and_not_on_the_preview():
    """Held where every multiple support has at least ``HOLDS_CRUTCH_STANCE_FROM`` intervals: the clinician mesh and
    the meshes its locked knee is staged through, not the coarse and default previews."""
    from kafo_tuner.ocp.mesh import holds_crutch_stance, locked_start_mesh

    route = ["dense_swing_fine"]
    while locked_start_mesh(route[-1]) is not None:
        route.append(locked_start_mesh(route[-1]))
    assert all(holds_crutch_stance(m) for m in route)
    assert not holds_crutch_stance("coarse") and not holds_crutch_stance("default")


def _strike_nodes(mesh) -> list[int]:
    """Node index of each crutch strike: the end of each crutch swing segment."""
    ends = np.cumsum([s.n for s in mesh.segments])
    return [int(e) for s, e in zip(mesh.segments, ends) if not (s.stance["crutch_r"] and s.stance["crutch_l"])]


@pytest.mark.parametrize("knee", [None, KneeTrajectory(k_a=30, t_c=0.5)])
def test_the_clinician_mesh_adds_a_node_inside_each_crutch_strikes_intervals_and_moves_none(knee):
    """Cut at the strikes, the clinician mesh keeps every node of its uniform halving and adds the midpoints of a
    crutch swing's last interval and of the first two of the multiple support after it, and no other node."""
    from kafo_tuner.ocp.mesh import STRIKE_GRADED

    assert "dense_swing_fine" in STRIKE_GRADED
    uniform = mesh_module._uniform_mesh(PATTERN, CYCLE_S, knee, "dense_swing_fine", 0.3)
    graded = build_mesh(PATTERN, CYCLE_S, knee, "dense_swing_fine")
    durations = [s.duration_guess for s in uniform.segments]
    t_u, t_g = uniform.node_times(durations), graded.node_times(durations)
    midpoints = [(t_u[i] + t_u[i + 1]) / 2 for k in _strike_nodes(uniform) for i in (k - 1, k, k + 1)]
    np.testing.assert_allclose(np.sort(t_g), np.sort(np.concatenate([t_u, midpoints])), atol=1e-12)
    assert all(seg.fractions().sum() == pytest.approx(1.0, abs=1e-12) for seg in graded.segments)


def test_a_problems_interval_lengths_are_its_meshs_node_time_steps_on_a_graded_mesh(sci_model):
    """The problem integrates over the graded mesh's own intervals: h is the step between its node times."""
    import casadi as ca

    from kafo_tuner.ocp.problem import CrutchOCP, ProblemSpec, default_bounds

    mesh = mesh_module.strike_graded(build_mesh(PATTERN, CYCLE_S, None, "coarse"))
    assert any(seg.widths is not None for seg in mesh.segments)
    ocp = CrutchOCP(sci_model, ProblemSpec(mesh, None, default_bounds(sci_model, 34.0), 0.12, 0.5))
    durations = np.array([s.duration_guess for s in mesh.segments]) * np.linspace(0.9, 1.1, len(mesh.segments))
    h = ca.Function("h", [ocp.x, ocp.p], [ocp.h])
    x = np.zeros(ocp.x.shape[0])
    x[-len(durations) - 1:-1] = durations  # the decision vector ends with the segment durations and the stride
    np.testing.assert_allclose(np.ravel(h(x, ocp.p_value())), np.diff(mesh.node_times(durations)), rtol=1e-12)
