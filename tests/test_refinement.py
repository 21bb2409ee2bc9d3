"""When a solve refined onto a finer mesh counts as having left the coarser optimum (``predict``'s guard).

The guard compares IPOPT's objectives of the same setting on two meshes; these tests pin its rules
on solver outcomes written out by hand, since a solve that wanders takes ~10 minutes to reproduce.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from kafo_tuner.gait.knee import KneeTrajectory
from kafo_tuner.study.predict import OBJECTIVE_RISE_LIMIT, _is_refinement, refinement_record
from kafo_tuner.ocp.settings import SolveSettings


def _pred(mesh="default", knee=None, objective=0.011, converged=True, collocation="trapezoidal"):
    return SimpleNamespace(mesh=mesh, knee=None if knee is None else knee.model_dump(), converged=converged,
                           extra={"objective": objective, "collocation": collocation})


def _outcome(objective, converged=True):
    return SimpleNamespace(objective=objective, converged=converged)


def test_only_the_same_setting_on_another_mesh_is_a_refinement():
    ka30, fine = KneeTrajectory(k_a=30), SolveSettings(mesh="fine")
    assert _is_refinement(_pred(), None, fine)
    assert _is_refinement(_pred(knee=ka30), ka30, fine)
    assert not _is_refinement(_pred(), None, SolveSettings(mesh="default"))  # same mesh: a warm start
    assert not _is_refinement(_pred(), ka30, fine)  # locked knee starting a knee setting
    assert not _is_refinement(_pred(knee=KneeTrajectory(k_a=40)), ka30, fine)
    assert not _is_refinement(_pred(converged=False), None, fine)
    assert not _is_refinement(_pred(collocation="constant_rates"), None, fine)
    assert not _is_refinement(None, None, fine)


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


# ----------------------------------------------------------------------------- multipliers onto a halved mesh

@pytest.fixture(scope="module", params=["locked", "k_a 30"])
def ocp_pair(request, sci_model):
    """The coarse problem and the one that halves each of its intervals (symbolic only, nothing solved)."""
    from dataclasses import replace

    from kafo_tuner.ocp.problem import DEFAULT_COST, CrutchOCP, Mesh, ProblemSpec, build_mesh, default_bounds
    from kafo_tuner.gait.patterns import load_pattern
    from kafo_tuner.study.predict import _nodes_for
    from kafo_tuner.ocp.template import gait_targets

    pat = load_pattern("four_point_alternating")
    targets = gait_targets(sci_model, pat)
    knee = None if request.param == "locked" else KneeTrajectory(k_a=30)
    coarse_mesh = build_mesh(pat, targets.cycle_s, knee, "coarse")
    fine_mesh = Mesh(tuple(replace(s, n=2 * s.n) for s in coarse_mesh.segments))
    bounds = default_bounds(sci_model, 34.0)
    nodes = _nodes_for(sci_model)
    return tuple(CrutchOCP(sci_model, ProblemSpec(m, knee, bounds, targets.speed_m_s, targets.stride_m,
                                                  cost=dict(DEFAULT_COST)), nodes) for m in (coarse_mesh, fine_mesh))


def test_row_blocks_tile_the_constraints_in_order(ocp_pair):
    for ocp in ocp_pair:
        ends = [(b.start, b.start + b.rows * len(b.at)) for b in ocp.row_blocks]
        assert ends[0][0] == 0 and ends[-1][1] == ocp.g.shape[0]
        assert all(a[1] == b[0] for a, b in zip(ends, ends[1:]))  # contiguous, no gap, no overlap
    coarse, fine = ocp_pair
    assert {b.label for b in coarse.row_blocks} == {b.label for b in fine.row_blocks}


def _index_valued(ocp):
    """Multipliers whose value in each column is that column's node or interval index (1 for global rows)."""
    lam = np.zeros(ocp.g.shape[0])
    for b in ocp.row_blocks:
        for i, a in enumerate(b.at):
            lam[b.start + i * b.rows:b.start + (i + 1) * b.rows] = a if b.index is not None else 1.0
    return lam


def test_constraint_multipliers_follow_their_scaling_with_the_interval(ocp_pair):
    """Index-linear multipliers map exactly: point constraints halve (node j of the fine mesh sits at coarse
    index j/2), defects take the costate at their own half interval ((i - 0.5) / 2), global rows are copied."""
    from kafo_tuner.study.refine import halved_constraint_multipliers

    coarse, fine = ocp_pair
    lam = halved_constraint_multipliers(coarse, fine, _index_valued(coarse))
    coarse_cols = {b.label: set(b.at) for b in coarse.row_blocks}
    checked = {"node": 0, "interval": 0, None: 0}
    for b in fine.row_blocks:
        for i, a in enumerate(b.at):
            got = lam[b.start + i * b.rows:b.start + (i + 1) * b.rows]
            if b.index is None:
                expected = 1.0
            elif b.index == "node":
                around = {a // 2} if a % 2 == 0 else {(a - 1) // 2, (a + 1) // 2}
                if not around <= coarse_cols[b.label] or (a + 1) // 2 >= coarse.N:
                    continue  # a stance or swing edge, or the cycle's wrap: fewer neighbours
                expected = 0.5 * a / 2
            elif b.per_length:
                expected = 0.5 * (a // 2)
            else:
                if a in (0, fine.N - 1):
                    continue  # the neighbouring interval is across the cycle's wrap
                expected = (a - 0.5) / 2
            np.testing.assert_allclose(got, expected, atol=1e-12, err_msg=f"{b.label} column {a}")
            checked[b.index] += 1
    assert all(checked.values()), checked


def test_bound_multipliers_halve_at_nodes_and_keep_durations(ocp_pair):
    from kafo_tuner.study.refine import halved_bound_multipliers

    coarse, fine = ocp_pair
    parts = [np.repeat(np.arange(coarse.N + 1, dtype=float), n) for _, n in coarse.layout]
    n_tail = coarse.x.shape[0] - sum(len(p) for p in parts)
    lam = halved_bound_multipliers(coarse, fine, np.concatenate(parts + [np.full(n_tail, 7.0)]))
    k = 0
    for _, n in fine.layout:
        block = lam[k:k + n * (fine.N + 1)].reshape(fine.N + 1, n)
        k += n * (fine.N + 1)
        np.testing.assert_allclose(block, 0.5 * np.arange(fine.N + 1)[:, None] / 2 * np.ones((1, n)), atol=1e-12)
    np.testing.assert_array_equal(lam[k:], 7.0)  # segment durations and stride


def test_only_a_halving_mesh_takes_the_multipliers(ocp_pair, sci_model):
    from kafo_tuner.study.refine import halved_constraint_multipliers

    coarse, fine = ocp_pair
    with pytest.raises(ValueError, match="halve every interval"):
        halved_constraint_multipliers(fine, coarse, np.zeros(fine.g.shape[0]))
