"""Left-right mirror of the model's variables, for a gait whose second half mirrors its first.

The model's sagittal plane is z = 0 (x forward, y up, z to the right). Reflecting a pose through
it swaps every right coordinate with its left one; the left hip, shoulder, forearm and wrist axes
about x and y are built negated (``model.py``), so a bilateral pair keeps its sign. A rotation
about an axis in the plane (x or y) reverses, one about z does not: so the pelvis list and
rotation, the lumbar bending and rotation and the lateral position change sign. Forces reflect
as vectors (z component negated), the feet's moments as pseudovectors (x and y negated).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ..model.crutch_model import COORDINATES
from ..gait.patterns import CONTACTS

NEGATED = frozenset({"pelvis_list", "pelvis_rotation", "pelvis_tz", "lumbar_bending", "lumbar_rotation"})


def mirrored_name(name: str) -> str:
    """The other side's name: every ``r`` part of an underscore-separated name becomes ``l`` and back
    (``hip_flexion_r`` <-> ``hip_flexion_l``, ``foot_r_unit_3`` <-> ``foot_l_unit_3``); no side, no change."""
    swap = {"r": "l", "l": "r"}
    return "_".join(swap.get(part, part) for part in name.split("_"))


def coordinate_mirror(coordinates: Sequence[str] = COORDINATES) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign) with ``mirrored[i] = sign[i] * values[perm[i]]`` for vectors in ``coordinates`` order."""
    index = {c: i for i, c in enumerate(coordinates)}
    missing = [c for c in coordinates if mirrored_name(c) not in index]
    if missing:
        raise ValueError(f"coordinates without a mirrored partner: {missing}")
    perm = np.array([index[mirrored_name(c)] for c in coordinates])
    sign = np.array([-1.0 if c in NEGATED else 1.0 for c in coordinates])
    return perm, sign


def grf_mirror(slices: Mapping[str, slice]) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign) of the ground-reaction controls laid out by ``slices`` (contact -> its columns:
    force, then for a foot its moment about the foot's mid point)."""
    size = max(s.stop for s in slices.values())
    perm, sign = np.arange(size), np.ones(size)
    for contact in CONTACTS:
        own, other = slices[contact], slices[mirrored_name(contact)]
        perm[own] = np.arange(other.start, other.stop)
        n = own.stop - own.start
        flip = [1.0, 1.0, -1.0] + ([-1.0, -1.0, 1.0] if n == 6 else [])  # force z; moment x, y
        sign[own] = flip
    return perm, sign


def half_cycle_nodes(mesh: Any) -> int:
    """Node index where the mirrored half starts; ValueError when the mesh's second half does not
    mirror its first (same intervals and duration bounds, stance and knee cycle on the other side)."""
    segs = mesh.segments
    if len(segs) % 2:
        raise ValueError("a mirrored half cycle needs an even number of mesh segments")
    half = len(segs) // 2
    for a, b in zip(segs[:half], segs[half:]):
        same = a.n == b.n and np.allclose(a.duration_bounds, b.duration_bounds) and np.allclose(a.fractions(),
                                                                                                   b.fractions())
        stance = all(a.stance[c] == b.stance[mirrored_name(c)] for c in CONTACTS)
        knee = b.knee_side == {None: None, "r": "l", "l": "r"}[a.knee_side]
        if not (same and stance and knee):
            raise ValueError(f"segment {b.name!r} does not mirror {a.name!r}: the pattern or the knee "
                             "settings differ between the legs, so the gait cannot be symmetric")
    return sum(s.n for s in segs[:half])

