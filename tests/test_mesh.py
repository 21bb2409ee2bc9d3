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
    default, fine = build_mesh(PATTERN, CYCLE_S, knee, coarser), build_mesh(PATTERN, CYCLE_S, knee, finer)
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
