"""The collocation mesh: phases of the crutch pattern cut into intervals, one duration variable per segment, the
named mesh sizes and their halvings, and the knees' prescribed motion on the nodes."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from ..gait.knee import DEFAULT_KNEE_CYCLE_S, KneeSetting, knee_for_side
from ..gait.patterns import CONTACTS, CrutchPattern

KNEES = ("knee_angle_r", "knee_angle_l")


@dataclass(frozen=True)
class MeshSegment:
    """A run of collocation intervals inside one phase, with its own duration variable."""

    phase: int
    name: str
    n: int
    stance: Mapping[str, bool]
    knee_side: str | None          # knee cycle of this leg runs during this segment
    duration_guess: float
    duration_bounds: tuple[float, float]
    widths: tuple[float, ...] | None = None  # each interval's share of the segment's duration; None: equal shares

    def fractions(self) -> np.ndarray:
        """(n,) each interval's share of the segment's duration (they sum to 1)."""
        return np.full(self.n, 1.0 / self.n) if self.widths is None else np.asarray(self.widths, float)

    def node_fractions(self) -> np.ndarray:
        """(n+1,) where the segment's nodes lie as fractions of its duration, 0 to 1."""
        if self.widths is None:
            return np.linspace(0.0, 1.0, self.n + 1)
        return np.concatenate([[0.0], np.cumsum(self.fractions())])

    def node_offsets(self, duration: float) -> np.ndarray:
        """(n+1,) node times from the segment's start for this duration, s (equal intervals: as computed before
        widths existed, to the last bit, so that uniform meshes solve exactly as they did)."""
        if self.widths is None:
            return np.arange(self.n + 1) * duration / self.n
        return self.node_fractions() * duration


@dataclass(frozen=True)
class Mesh:
    """The segments of one cycle; node k of the cycle lies in segment ``segment_of_interval[k]``."""

    segments: tuple[MeshSegment, ...]

    @property
    def n_intervals(self) -> int:
        return sum(s.n for s in self.segments)

    @property
    def segment_of_interval(self) -> np.ndarray:
        return np.concatenate([[i] * s.n for i, s in enumerate(self.segments)]).astype(int)

    def node_stance(self, contact: str) -> np.ndarray:
        """(N+1,) booleans: contact on the ground at each node (last node = first node)."""
        per_interval = np.array([self.segments[i].stance[contact] for i in self.segment_of_interval])
        return np.append(per_interval, per_interval[0])

    def node_times(self, durations: Sequence[float]) -> np.ndarray:
        """Times (N+1,) of all nodes for given segment durations, s."""
        t = [0.0]
        for seg, d in zip(self.segments, durations):
            t.extend(t[-1] + (d * (np.arange(1, seg.n + 1) / seg.n) if seg.widths is None
                              else d * seg.node_fractions()[1:]))
        return np.array(t)

    @property
    def interval_fractions(self) -> np.ndarray:
        """(N,) each interval's share of its segment's duration."""
        return np.concatenate([seg.fractions() for seg in self.segments])


# lays out a problem's mesh for a knee setting and a mesh name (its tolerances fixed)
MeshFor = Callable[[KneeSetting, str], Mesh]


# intervals per swing, per multiple support (and per leg swing, where a third number is given; else the swings
# share the first); "very_fine" is for mesh studies (a k_a = 30 deg solve takes ~10 min).
# "dense_support" (and its halvings): the default mesh's swings with four times its intervals per multiple
# support (both feet and both crutches down), where the default mesh's stride, cadence and hip ROM move most
# on halving (formulation 3; docs/mesh.md).
# "dense_swing_fine", the clinician mesh of formulation 4: between the nodes of dense_support_fine its gait needs
# up to 0.14 BW of pelvis force, in the long leg swings (54 ms intervals) and after each strike, and halving moved
# hip ROM by 11.6 %; on these sizes halving moved every measure under 2 % (the locked knee through dense_swing; the
# one through dense_support_fine moves clearance 5.4 %) and the forces between nodes stay within the check's bounds
# (check.BETWEEN_NODE_LIMITS) at the optima a sweep keeps (docs/mesh.md).
MESH_SIZES = {"coarse": (6, 1), "default": (10, 2), "fine": (20, 4), "very_fine": (40, 8),
              "dense_support": (10, 8), "dense_support_fine": (20, 16),
              "dense_support_very_fine": (40, 32), "dense_swing": (15, 16, 24), "dense_swing_fine": (30, 32, 48)}
# meshes cut further at each crutch strike (``strike_graded``): between the nodes of the uniform clinician mesh the
# 80 kg subject outside the tests needed 0.06 BW of pelvis force there (docs/mesh.md)
STRIKE_GRADED = {"dense_swing_fine"}
# this mesh is that mesh with every interval cut in two
_HALVED = {"fine": "default", "very_fine": "fine", "dense_support_fine": "dense_support",
           "dense_support_very_fine": "dense_support_fine", "dense_swing_fine": "dense_swing"}


def mesh_sizes(mesh: str) -> tuple[int, int, int]:
    """Intervals per crutch swing, per multiple support and per leg swing of a named mesh (a two-number entry of
    ``MESH_SIZES`` gives every swing the same)."""
    sizes = MESH_SIZES[mesh]
    return (sizes[0], sizes[1], sizes[2] if len(sizes) > 2 else sizes[0])


# A stance crutch's tip is held within reach of the floor (``Bounds.stance_tip_height_m``) on meshes whose multiple
# supports have at least this many intervals, the clinician path and its stages: on the coarse preview (one interval
# per multiple support) the SCI locked knee had not converged with it after 9 minutes, against 123 s without
# (2026-12-24, docs/mesh.md).
HOLDS_CRUTCH_STANCE_FROM = 8


def holds_crutch_stance(mesh: str) -> bool:
    """Whether predictions on ``mesh`` hold a stance crutch's tip on the floor (``HOLDS_CRUTCH_STANCE_FROM``)."""
    return mesh_sizes(mesh)[1] >= HOLDS_CRUTCH_STANCE_FROM


def add_study_mesh(n_swing: int, n_support: int) -> tuple[str, str]:
    """Make a mesh of these sizes and the mesh halving it known by name, for mesh studies; returns both names.

    The names are ``"study_{n_swing}x{n_support}"`` and that with ``"_halved"``; adding the same sizes again is a
    no-op. Only the library sees them: the command line and the API offer their own fixed lists.
    """
    if not all(isinstance(n, int) and n >= 1 for n in (n_swing, n_support)):
        raise ValueError(f"intervals per swing and per multiple support must be positive integers, "
                         f"got {n_swing!r} and {n_support!r}")
    name = f"study_{n_swing}x{n_support}"
    halved = name + "_halved"
    MESH_SIZES[name], MESH_SIZES[halved] = (n_swing, n_support), (2 * n_swing, 2 * n_support)
    _HALVED[halved] = name
    return name, halved


def coarser_mesh(mesh: str) -> str | None:
    """The mesh that ``mesh`` halves (``"fine"`` -> ``"default"``), or None for a mesh built from its sizes."""
    return _HALVED.get(mesh)


# Where a locked knee solved from the reference starts when it is not the mesh it halves: the clinician mesh's
# from dense_support_fine's (2026-12-22, SCI subject, half cycle, 1e-8). Through dense_swing it ended at objective
# 1.2609 and failed the check between nodes (crutch force 0.077 BW); through dense_support_fine at 1.2272 and
# passed (0.041 BW), as the warm chain of docs/mesh.md had (1.2277). A sweep takes the route through dense_swing as a
# fallback when that first solve is no answer (restarts.needs_route_start); of the starts, the lowest optimum that
# passes the check is kept.
_LOCKED_START = {"dense_swing_fine": "dense_support_fine"}


def locked_start_mesh(mesh: str) -> str | None:
    """The mesh whose locked knee a locked knee on ``mesh`` starts from (the mesh it halves unless
    ``_LOCKED_START`` says otherwise), or None: from the reference itself."""
    return _LOCKED_START.get(mesh, coarser_mesh(mesh))


def finer_mesh(mesh: str) -> str | None:
    """The mesh that halves every interval of ``mesh`` (``"default"`` -> ``"fine"``), or None."""
    return next((fine for fine, coarse in _HALVED.items() if coarse == mesh), None)


def _swing_split(n: int, knee_cycle_s: float, rest_max_s: float) -> tuple[int, int]:
    """Intervals of a leg swing's knee cycle and of its rest, in proportion to their longest durations.

    The rest of the swing after the knee cycle may stretch to ``rest_max_s``; a single interval
    there (0.4 s on the default mesh) lets the optimiser move the leg unchecked between two nodes.
    """
    n_rest = min(n - 1, max(1, round(n * rest_max_s / (knee_cycle_s + rest_max_s))))
    return n - n_rest, n_rest


def _is_crutch_swing(seg: MeshSegment) -> bool:
    """Whether a crutch is off the ground in this segment."""
    return not all(seg.stance[c] for c in CONTACTS if c.startswith("crutch"))


def _cut(seg: MeshSegment, which: Sequence[int]) -> MeshSegment:
    """The segment with intervals ``which`` (indices, negative from the end) cut in two."""
    own = seg.fractions()
    cut = {i % seg.n for i in which}
    widths = [w for i, f in enumerate(own) for w in ((f / 2, f / 2) if i in cut else (f,))]
    return replace(seg, n=len(widths), widths=tuple(widths))


def strike_graded(mesh: Mesh) -> Mesh:
    """``mesh`` with each crutch strike's intervals cut in two: a crutch swing's last interval, and the first
    two of the multiple support after it, where a striking crutch's contact force rises fastest."""
    segs = list(mesh.segments)
    out = []
    for i, seg in enumerate(segs):
        before = segs[i - 1]
        if _is_crutch_swing(seg):
            seg = _cut(seg, (-1,))
        elif all(seg.stance.values()) and _is_crutch_swing(before):
            seg = _cut(seg, (0, 1))
        out.append(seg)
    return Mesh(tuple(out))


def build_mesh(pattern: CrutchPattern, cycle_s: float, knee: KneeSetting,
               mesh: str = "default", duration_tolerance: float = 0.3) -> Mesh:
    """Segments for one cycle: intervals per swing and per multiple support from ``MESH_SIZES``.

    A leg swing is split into the knee cycle (fixed duration t_c when the knee moves) and the rest
    of the swing (free), so theta(t) falls on fixed nodes. The fine mesh is the default one with
    every interval halved; a mesh in ``STRIKE_GRADED`` is then cut at the crutch strikes.
    """
    if mesh not in MESH_SIZES:
        raise ValueError(f"unknown mesh {mesh!r}; choose one of {sorted(MESH_SIZES)}")
    if mesh in STRIKE_GRADED:
        return strike_graded(_uniform_mesh(pattern, cycle_s, knee, mesh, duration_tolerance))
    return _uniform_mesh(pattern, cycle_s, knee, mesh, duration_tolerance)


def _uniform_mesh(pattern: CrutchPattern, cycle_s: float, knee: KneeSetting, mesh: str,
                  duration_tolerance: float) -> Mesh:
    """The named mesh with equal intervals within each segment."""
    if mesh in _HALVED:
        coarser = build_mesh(pattern, cycle_s, knee, _HALVED[mesh], duration_tolerance)
        return Mesh(tuple(replace(seg, n=2 * seg.n, widths=None if seg.widths is None else
                                  tuple(w / 2 for w in seg.widths for _ in range(2))) for seg in coarser.segments))
    n_swing, n_support, n_leg = mesh_sizes(mesh)
    segments = []
    lo, hi = 1.0 - duration_tolerance, 1.0 + duration_tolerance
    for i, ph in enumerate(pattern.phases):
        stance = {c: pattern.stance(ph, c) for c in CONTACTS}
        d_ref = ph.fraction * cycle_s
        n = (n_swing if ph.knee is None else n_leg) if ph.swing else n_support
        if ph.knee is None:
            segments.append(MeshSegment(i, ph.name, n, stance, None, d_ref, (lo * d_ref, hi * d_ref)))
            continue
        leg_knee = knee_for_side(knee, ph.knee)
        if leg_knee is not None:
            t_c = leg_knee.t_c
            rest_hi = max(hi * d_ref - t_c, 0.15)
            rest_guess = max(d_ref - t_c, 0.05)
            n_knee, n_rest = _swing_split(n, t_c, rest_hi)
            segments.append(MeshSegment(i, ph.name + " (knee cycle)", n_knee, stance, ph.knee, t_c, (t_c, t_c)))
            segments.append(MeshSegment(i, ph.name + " (knee locked)", n_rest, stance, None, rest_guess,
                                        (0.02, rest_hi)))
        else:  # locked leg: both parts free, split as the default trajectory's so both share one solver
            n_knee, n_rest = _swing_split(n, DEFAULT_KNEE_CYCLE_S, max(hi * d_ref - DEFAULT_KNEE_CYCLE_S, 0.15))
            f = n_knee / n
            segments.append(MeshSegment(i, ph.name + " (knee cycle)", n_knee, stance, ph.knee, f * d_ref,
                                        (lo * f * d_ref, hi * f * d_ref)))
            segments.append(MeshSegment(i, ph.name + " (knee locked)", n_rest, stance, None, (1 - f) * d_ref,
                                        (0.02, hi * (1 - f) * d_ref)))
    return Mesh(tuple(segments))


def prescribed_knees(mesh: Mesh, knee: KneeSetting) -> dict[str, np.ndarray]:
    """Knee q, qd, qdd at every node, (3, N+1) per knee coordinate: theta(t) in its knee cycle, else 0."""
    N = mesh.n_intervals
    out = {k: np.zeros((3, N + 1)) for k in KNEES}
    k0 = 0
    for seg in mesh.segments:
        leg_knee = knee_for_side(knee, seg.knee_side) if seg.knee_side is not None else None
        if leg_knee is not None:
            t = seg.node_offsets(leg_knee.t_c)
            vals = np.vstack([leg_knee.theta(t), leg_knee.theta_dot(t), leg_knee.theta_ddot(t)])
            vals[:, -1] = 0.0  # end of the knee cycle: locked again
            out[f"knee_angle_{seg.knee_side}"][:, k0:k0 + seg.n + 1] = vals
        k0 += seg.n
    return out


def prescribed_knee_midpoints(mesh: Mesh, knee: KneeSetting) -> dict[str, np.ndarray]:
    """Knee q, qd, qdd halfway through every interval, (3, N) per knee coordinate."""
    out = {k: np.zeros((3, mesh.n_intervals)) for k in KNEES}
    k0 = 0
    for seg in mesh.segments:
        leg_knee = knee_for_side(knee, seg.knee_side) if seg.knee_side is not None else None
        if leg_knee is not None:
            t = ((np.arange(seg.n) + 0.5) * leg_knee.t_c / seg.n if seg.widths is None
                 else (seg.node_fractions()[:-1] + 0.5 * seg.fractions()) * leg_knee.t_c)
            vals = np.vstack([leg_knee.theta(t), leg_knee.theta_dot(t), leg_knee.theta_ddot(t)])
            out[f"knee_angle_{seg.knee_side}"][:, k0:k0 + seg.n] = vals
        k0 += seg.n
    return out


def swing_runs(on: Sequence[bool], n: int) -> list[tuple[int, int]]:
    """Each run of intervals 0..n-1 off the ground (``on[k]``: interval k's stance) as (first, end): intervals
    first..end-1, nodes first..end. A run is not joined across the end of the span."""
    runs, k = [], 0
    while k < n:
        if on[k]:
            k += 1
            continue
        j = k
        while j < n and not on[j]:
            j += 1
        runs.append((k, j))
        k = j
    return runs


def _stance_runs(on: np.ndarray) -> list[list[int]]:
    """Runs of consecutive stance nodes of a periodic schedule (node N is node 0), each in time order."""
    n = len(on)
    if on.all():
        return [list(range(n))]
    start = int(np.argmin(on))  # a swing node: runs are found walking forward from it
    runs, cur = [], []
    for k in range(1, n + 1):
        j = (start + k) % n
        if on[j]:
            cur.append(j)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    return runs
