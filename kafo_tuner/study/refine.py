"""IPOPT multipliers of a solution carried onto the mesh that halves every one of its intervals.

A refined solve that starts from the coarse solution's states but from IPOPT's own multiplier
estimate often leaves that optimum (locked knee, fine -> very_fine: objective +67 %). With the
coarse multipliers mapped onto the finer problem, it starts from a primal-dual point near a KKT
point instead. The map follows how each multiplier scales with the interval length h:

- collocation defects and boundary conditions (periodicity, speed, symmetry) approximate the
  costate or a boundary value: copied (a halved interval takes its parent interval's);
- constraints posed at collocation points (dynamics, contact, swing height, slip, drift, widths)
  and the bounds of node variables weigh one point of an integral: halved, since there are twice
  as many points; a new node between two old ones takes their mean.

The refinement policy lives here too: when a prediction counts as a refinement of a coarser one, how far its
objective may rise before it is judged to have left that optimum, and the record of how the two compare.
"""

from __future__ import annotations

import numpy as np

from dataclasses import replace

from ..gait.knee import KneeSetting, knee_setting_from_dict
from ..ocp.mesh import MESH_SIZES, MeshFor
from ..model.crutch_model import CrutchModel
from ..ocp.problem import CrutchOCP, NodeFunctions, ProblemSpec, RowBlock
from .prediction import Prediction
from ..ocp.settings import SolveSettings

# A solve refined from a coarser mesh (same setting) whose objective ends this far above the coarser one has
# left that optimum for a worse one. Measured (SCI subject, trapezoidal): where the refinement stayed, the
# objective changed by at most 2 %; where it left (locked knee, fine -> very_fine), +67 %, clearance +68 %.
OBJECTIVE_RISE_LIMIT = 0.10  # then solved once more with the coarser solution's multipliers (refine.py)


def _check_halving(coarse: CrutchOCP, fine: CrutchOCP) -> None:
    cs, fs = coarse.spec.mesh.segments, fine.spec.mesh.segments
    if len(cs) != len(fs) or any(f.n != 2 * c.n for c, f in zip(cs, fs)):
        raise ValueError("the fine problem's mesh must halve every interval of the coarse one")
    if coarse.spec.collocation != fine.spec.collocation or coarse.hs:
        raise ValueError("multipliers carry over between trapezoidal or constant-rate problems of one scheme")
    if [lbl for lbl, _ in coarse.layout] != [lbl for lbl, _ in fine.layout]:
        raise ValueError("the two problems have different variable layouts")


def _columns(blocks: list[RowBlock], lam_g: np.ndarray) -> dict[str, dict[int, np.ndarray]]:
    """Multipliers per constraint label and column (node, interval, or 0 for a global block)."""
    out: dict[str, dict[int, np.ndarray]] = {}
    for b in blocks:
        vals = lam_g[b.start:b.stop].reshape(len(b.at), b.rows)  # g is stacked column by column
        out.setdefault(b.label, {}).update(zip(b.at, vals))
    return out


def _fine_column(src: dict[int, np.ndarray], block: RowBlock, col: int, n_coarse: int) -> np.ndarray | None:
    """The coarse multipliers a fine column takes: same node, parent interval, or mean of the nodes around it."""
    if block.index is None:
        return src.get(0)
    if block.index == "interval":
        parent = src.get(col // 2)
        side = src.get((col // 2 + (1 if col % 2 else -1)) % n_coarse)
        if block.per_length or parent is None or side is None:
            return parent
        # a defect's multiplier is the costate over its interval: each half takes it a quarter interval
        # towards the neighbour, so the jump between two coarse intervals is shared by the new node
        return 0.75 * parent + 0.25 * side
    if col % 2 == 0:
        return src.get(col // 2)
    around = [v for v in (src.get((col - 1) // 2 % n_coarse), src.get((col + 1) // 2 % n_coarse)) if v is not None]
    return np.mean(around, axis=0) if around else None


def halved_constraint_multipliers(coarse: CrutchOCP, fine: CrutchOCP, lam_g: np.ndarray) -> np.ndarray:
    """``lam_g`` of the coarse problem mapped onto the rows of the fine one (0 where nothing corresponds)."""
    _check_halving(coarse, fine)
    src = _columns(coarse.row_blocks, np.asarray(lam_g, float))
    out = np.zeros(fine.g.shape[0])
    for b in fine.row_blocks:
        cols = src.get(b.label, {})
        for i, col in enumerate(b.at):
            v = _fine_column(cols, b, col, coarse.N)
            if v is not None and v.shape == (b.rows,):
                out[b.start + i * b.rows:b.start + (i + 1) * b.rows] = 0.5 * v if b.per_length else v
    return out


def halved_bound_multipliers(coarse: CrutchOCP, fine: CrutchOCP, lam_x: np.ndarray) -> np.ndarray:
    """``lam_x`` of the coarse problem on the fine one: node blocks halved (new nodes the mean of their
    neighbours), segment durations and stride copied."""
    _check_halving(coarse, fine)
    lam_x = np.asarray(lam_x, float)
    Nc, parts, k = coarse.N, [], 0
    for _, n in coarse.layout:
        block = lam_x[k:k + n * (Nc + 1)].reshape(Nc + 1, n)  # one row per node (column-major vec of n x (N+1))
        k += n * (Nc + 1)
        finer = np.empty((2 * Nc + 1, n))
        finer[0::2] = block
        finer[1::2] = 0.5 * (block[:-1] + block[1:])
        parts.append(0.5 * finer.ravel())
    parts.append(lam_x[k:])  # durations (one per segment) and stride
    out = np.concatenate(parts)
    if out.shape != (fine.x.shape[0],):
        raise ValueError(f"bound multipliers: mapped {out.shape[0]} entries for {fine.x.shape[0]} variables")
    return out


def _halved_multipliers(coarse: Prediction, model: CrutchModel, spec: ProblemSpec, mesh_for: MeshFor,
                        ocp: CrutchOCP, nodes: NodeFunctions) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The coarse solution's multipliers on this problem, when its mesh halves the coarse one (else None)."""
    mult = coarse.extra.get("multipliers") or {}
    if not mult or coarse.mesh not in MESH_SIZES:
        return None, None
    coarse_spec = replace(spec, mesh=mesh_for(knee_setting_from_dict(coarse.knee), coarse.mesh))
    coarse_ocp = CrutchOCP(model, coarse_spec, nodes)
    lam_g, lam_x = np.asarray(mult["lam_g"], float), np.asarray(mult["lam_x"], float)
    if lam_g.shape != (coarse_ocp.g.shape[0],) or lam_x.shape != (coarse_ocp.x.shape[0],):
        return None, None
    try:
        return halved_constraint_multipliers(coarse_ocp, ocp, lam_g), halved_bound_multipliers(coarse_ocp, ocp, lam_x)
    except ValueError:
        return None, None


def _is_refinement(warm_start: Prediction | None, knee: KneeSetting, settings: SolveSettings) -> bool:
    """True when the start is a converged solution of this same problem on another mesh."""
    if warm_start is None or warm_start.mesh == settings.mesh or not warm_start.converged:
        return False
    if bool(warm_start.extra.get("symmetric", False)) != settings.symmetric:
        return False
    same_knee = warm_start.knee == (None if knee is None else knee.model_dump())
    return same_knee and warm_start.extra.get("collocation", "trapezoidal") == settings.collocation \
        and warm_start.extra.get("objective") is not None


def _objective_rise(coarser: Prediction, objective: float) -> float:
    """Relative change of the objective from the coarser solution (each mesh scaled by its own reference)."""
    base = float(coarser.extra["objective"])
    return (objective - base) / abs(base) if base else 0.0


def refinement_record(coarser: Prediction, first, retry, kept) -> dict:
    """How a solve refined from a coarser mesh compares with it; ``left_coarser_optimum`` flags a worse optimum."""
    rise = _objective_rise(coarser, kept.objective)
    return {"from_mesh": coarser.mesh, "objective_from": float(coarser.extra["objective"]),
            "objective": float(kept.objective), "objective_rise": rise,
            "first_objective": float(first.objective), "retried": retry is not None,
            "retry_objective": None if retry is None else float(retry.objective),
            "retry_converged": None if retry is None else bool(retry.converged),
            "left_coarser_optimum": bool(kept.converged and rise > OBJECTIVE_RISE_LIMIT)}
