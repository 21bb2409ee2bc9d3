"""Refinement: how the clinical measures move when the mesh is halved again and again along one solution.

The first mesh is solved as a user would (locked knee from the stored reference; a knee setting
warm-started from that locked knee), unless ``--start`` gives a stored prediction (JSON) to begin
from. Every next mesh is then solved from the previous mesh's solution (continuation), so each step
shows what halving the interval does to a converged solution. Per step it prints iterations, solve
time, objective, the independent check's largest errors halfway between nodes, and the change of
every clinical measure against the step before. ``--tol`` tightens IPOPT's tolerances (the default
1e-4 leaves a few per cent on the hip ROM of a flexed-knee solution).

With ``--from-locked`` the locked knee is the one refined, and k_a is solved on every mesh from that
mesh's locked knee (what a sweep does on that mesh); it also prints the sweep's score on each mesh.

Run: python benchmarks/refinement.py --ka 30 --meshes default,fine,very_fine [--from-locked]
     [--collocation constant_rates] [--tol 1e-8] [--symmetric] [--start solution.json] [--save-dir DIR]
     (the mesh study of docs/mesh.md: --symmetric --tol 1e-8 --meshes
     dense_support,dense_support_fine, with --from-locked for the sweep protocol; the converged mesh's check:
     --symmetric --tol 1e-8 --from-locked --meshes dense_support_fine,dense_support_very_fine, about 45 minutes)
     ``--study-mesh 16x8`` instead of ``--meshes``: a mesh of 16 intervals per swing and 8 per multiple support
     and its halving (``ocp.add_study_mesh``), for meshes the library does not name (docs/mesh.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mesh_study import _change, _flat, _progress

from kafo_tuner import KneeTrajectory, SolveSettings, Subject, predict
from kafo_tuner.ocp.problem import MESH_SIZES, add_study_mesh
from kafo_tuner.study.prediction import Prediction
from kafo_tuner.ocp.settings import DEFAULT_TOLERANCE
from kafo_tuner.study.sweep import score_components


def _row(name: str, p: Prediction, wall_s: float) -> str:
    between = p.check["between_nodes"]
    return (f"  {name:<12}{p.q.shape[0] - 1:>4} intervals  usable={p.usable}  converged={p.converged}  "
            f"{p.iterations:>4} it  {p.solve_time_s:>6.0f} s solve  {wall_s:>6.0f} s wall  "
            f"objective {p.extra['objective']:.5f}  between nodes: pelvis {between['pelvis_residual']:.2f}, "
            f"torque {between['torque_mismatch_nm']:.2f} N m, contact {between['contact_mismatch_n']:.1f} N")


def _table(title: str, steps: list[tuple[str, Prediction]]) -> float:
    """Print each measure on every mesh and its change at every halving; return the largest at the last."""
    header = "".join(f"{m:>11}" for m, _ in steps) + "".join(f"{'-> ' + m:>14}" for m, _ in steps[1:])
    print(f"\n  {title:<21}{header}")
    flat = [_flat(p.measures) for _, p in steps]
    worst = 0.0
    for k in flat[0]:
        changes = [_change(b[k], a[k]) for a, b in zip(flat, flat[1:])]
        worst = max([worst] + [abs(c) for c in changes[-1:]])
        print(f"  {k:<21}" + "".join(f"{f[k]:>11.3f}" for f in flat) + "".join(f"{c:>13.2f}%" for c in changes))
    if len(steps) > 1:
        print(f"  largest change at the last halving ({steps[-2][0]} -> {steps[-1][0]}): {worst:.2f} %  "
              f"(criterion 2 %; every solve converged: {all(p.converged for _, p in steps)})")
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ka", type=float, default=30.0, help="maximum knee flexion, degrees (0 = locked knee)")
    ap.add_argument("--meshes", default="default,fine", help="comma-separated, each the previous one halved")
    ap.add_argument("--collocation", default="trapezoidal",
                    choices=["trapezoidal", "hermite_simpson", "constant_rates"])
    ap.add_argument("--tol", type=float, default=None, help="IPOPT tol for every solve (default: the library's 1e-4)")
    ap.add_argument("--start", type=Path, default=None,
                    help="stored prediction (JSON) on the first mesh to start from "
                         "(with --from-locked: the locked knee)")
    ap.add_argument("--from-locked", action="store_true",
                    help="refine the locked knee along the meshes and solve k_a on each mesh from that mesh's "
                         "locked knee, as a sweep would (default: refine the k_a solution itself)")
    ap.add_argument("--symmetric", action="store_true", help="solve half the cycle, the other half its mirror image (predict)")
    ap.add_argument("--save-dir", type=Path, default=None, help="write each step's prediction there as JSON")
    ap.add_argument("--study-mesh", metavar="SWINGxSUPPORT", default=None,
                    help="instead of --meshes: this many intervals per swing and per multiple support, then halved "
                         "(e.g. 16x8)")
    args = ap.parse_args()
    meshes = args.meshes.split(",")
    if args.study_mesh is not None:
        try:
            meshes = list(add_study_mesh(*(int(n) for n in args.study_mesh.lower().split("x", 1))))
        except (TypeError, ValueError) as err:
            ap.error(f"--study-mesh {args.study_mesh!r}: give two positive integers as SWINGxSUPPORT, e.g. 16x8 ({err})")
    unknown = [m for m in meshes if m not in MESH_SIZES]
    if unknown:
        ap.error(f"unknown mesh {unknown[0]!r}; choose from {', '.join(MESH_SIZES)}")
    start = Prediction.from_dict(json.loads(args.start.read_text())) if args.start is not None else None
    if start is not None and start.mesh != meshes[0]:
        ap.error(f"--start is on mesh {start.mesh!r}, not {meshes[0]!r}")
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    knee = KneeTrajectory(k_a=args.ka) if args.ka else None
    # every solve's settings but the mesh; --tol tightens optimality and feasibility (SolveSettings.ipopt)
    try:
        settings = SolveSettings(collocation=args.collocation, symmetric=args.symmetric,
                                 tolerance=DEFAULT_TOLERANCE if args.tol is None else args.tol)
    except ValueError as err:
        ap.error(str(err))

    def solve(mesh: str, warm: Prediction | None, setting, name: str) -> Prediction:
        t0 = time.perf_counter()
        p = predict(subject, knee=setting, settings=settings.but(mesh=mesh), warm_start=warm,
                    progress=_progress(name))
        print(_row(name, p, time.perf_counter() - t0), flush=True)
        return p

    def chain(setting, first: Prediction | None, label: str) -> list[tuple[str, Prediction]]:
        """``setting`` on the first mesh (from ``first`` if given, else solved), then refined mesh by mesh."""
        if first is None:
            first = solve(meshes[0], None, setting, f"{label} {meshes[0]}")
        else:
            print(_row(f"{label} {meshes[0]}*", first, 0.0) + "  (* read from --start)")
        steps = [(meshes[0], first)]
        for mesh in meshes[1:]:
            steps.append((mesh, solve(mesh, steps[-1][1], setting, f"{label} {mesh}")))
        return steps

    protocol = "k_a from each mesh's locked knee" if args.from_locked else "the solution refined"
    print(f"k_a = {args.ka:g} deg, collocation {args.collocation}, meshes {' -> '.join(meshes)}, "
          f"tol {settings.tolerance:g}, {protocol}" + (", symmetric" if args.symmetric else ""))
    locked_steps: list[tuple[str, Prediction]] = []
    if knee is None:
        steps = chain(None, start, "locked")
    elif args.from_locked:
        locked_steps = chain(None, start, "locked")
        steps = [(mesh, solve(mesh, lk, knee, f"k_a {mesh}")) for mesh, lk in locked_steps]
    else:
        first = start
        if first is None:
            first = solve(meshes[0], solve(meshes[0], None, None, "locked"), knee, f"k_a {meshes[0]}")
        steps = chain(knee, first, "k_a")
    if args.save_dir is not None:
        args.save_dir.mkdir(parents=True, exist_ok=True)
        for tag, run in (("ka0", locked_steps), (f"ka{args.ka:g}", steps)):
            for mesh, p in run:
                (args.save_dir / f"{tag}_{args.collocation}_{mesh}.json").write_text(json.dumps(p.to_dict()))
    if locked_steps:
        _table("locked knee", locked_steps)
        print("\n  sweep score of k_a against the locked knee on each mesh (sweep.score_components): " + ", ".join(
            f"{mesh} {sum(score_components(p.measures, lk.measures).values()) / 4:+.2f} %"
            for (mesh, p), (_, lk) in zip(steps, locked_steps)))
    _table(f"k_a = {args.ka:g} deg" if knee is not None else "locked knee", steps)


if __name__ == "__main__":
    main()
