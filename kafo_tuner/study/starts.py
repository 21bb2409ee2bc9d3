"""Where a prediction starts: the reference or a previous prediction laid onto this problem's mesh, and the
previous solution's IPOPT multipliers when the problem's layout is the same."""

from __future__ import annotations

import numpy as np

from ..gait.knee import knee_setting_from_dict
from ..ocp.mesh import MESH_SIZES, Mesh, MeshFor
from ..ocp.problem import CrutchOCP, Guess, rates_from_states
from ..gait.patterns import CONTACTS
from .prediction import Prediction
from ..ocp.reference import resample


def _warm_multipliers(warm_start: Prediction | None, ocp: CrutchOCP, mesh_name: str,
                      collocation: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The previous solution's IPOPT multipliers when it was solved on the same problem layout."""
    if warm_start is None or warm_start.mesh != mesh_name or not warm_start.converged:
        return None, None
    if bool(warm_start.extra.get("symmetric", False)) != ocp.spec.symmetric:
        return None, None
    if warm_start.extra.get("collocation", "trapezoidal") != collocation:
        return None, None
    mult = warm_start.extra.get("multipliers") or {}
    lam_g, lam_x = np.asarray(mult.get("lam_g", []), float), np.asarray(mult.get("lam_x", []), float)
    if lam_g.shape != (ocp.g.shape[0],) or lam_x.shape != (ocp.x.shape[0],):
        return None, None
    return lam_g, lam_x


def _guess_of(pred: Prediction) -> Guess:
    """A prediction's nodes (and Hermite-Simpson midpoints, if it has them) as a ``Guess`` (physical units)."""
    mid = pred.extra.get("midpoints")
    return Guess(pred.q, pred.qd, pred.qdd, pred.tau,
                 np.column_stack([np.hstack([pred.grf[c], pred.grf_moments[c]]) if c.startswith("foot") else pred.grf[c]
                                  for c in CONTACTS]),
                 np.asarray(pred.extra.get("jerk", np.zeros_like(pred.q))),
                 np.asarray(pred.extra.get("taud", np.zeros_like(pred.tau))),
                 np.asarray(pred.durations), pred.stride_m,
                 {k: np.asarray(v, float) for k, v in mid.items()} if mid else None)


def _initial_guess(warm_start: Prediction | None, ref_on_mesh: Guess, mesh_for: MeshFor, problem_mesh: Mesh,
                   collocation: str = "trapezoidal") -> Guess:
    """The reference on this mesh, or a previous prediction's nodes, interpolated segment by segment
    when its mesh is laid out otherwise (another mesh, or a swing split differently by another t_c).
    ``mesh_for`` lays out the start's mesh as this problem would; a start solved on another layout (its
    ``segment_intervals``) is not used. For ``constant_rates`` a start from another scheme gets its rates
    from its node differences."""
    source = None
    if warm_start is not None and warm_start.mesh in MESH_SIZES:
        source = mesh_for(knee_setting_from_dict(warm_start.knee), warm_start.mesh)
        sizes = warm_start.extra.get("segment_intervals")
        if len(source.segments) != len(problem_mesh.segments) or source.n_intervals + 1 != warm_start.q.shape[0] \
                or (sizes is not None and list(sizes) != [seg.n for seg in source.segments]):
            source = None
    if source is None:
        g = Guess(**{k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in vars(ref_on_mesh).items()})
    elif [(s.n, s.widths) for s in source.segments] == [(s.n, s.widths) for s in problem_mesh.segments]:
        g = _guess_of(warm_start)
    else:
        g = resample(_guess_of(warm_start), source, problem_mesh,
                     constant_rates=collocation == warm_start.extra.get("collocation") == "constant_rates")
    if collocation == "constant_rates" and source is not None and warm_start.extra.get("collocation") != collocation:
        g = rates_from_states(g, problem_mesh.node_times(g.durations))
    # durations: keep the guess, but the knee-cycle segments take t_c exactly
    d = np.asarray(g.durations, float).copy()
    for i, seg in enumerate(problem_mesh.segments):
        lo, hi = seg.duration_bounds
        d[i] = min(max(d[i], lo), hi)
    g.durations = d
    return g
