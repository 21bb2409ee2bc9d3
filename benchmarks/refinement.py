"""Refinement: how the clinical measures move when the mesh is halved again and again along one solution.

The first mesh is solved as a user would (locked knee from the stored reference; a knee setting
warm-started from that locked knee), unless ``--start`` gives a stored prediction (JSON) to begin
from. Every next mesh is then solved from the previous mesh's solution (continuation), so each step
shows what halving the interval does to a converged solution. Per step it prints iterations, solve
time, objective, the independent check's largest errors halfway between nodes, and the change of
every clinical measure against the step before. ``--tol`` tightens IPOPT's tolerances (the default
1e-4 leaves a few per cent on the hip ROM of a flexed-knee solution).

Run: python benchmarks/refinement.py --ka 30 --meshes default,fine,very_fine [--collocation constant_rates]
     [--tol 1e-8] [--start solution.json] [--save-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mesh_study import _change, _flat, _progress

from kafo_tuner import KneeTrajectory, Subject, predict
from kafo_tuner.ocp import MESH_SIZES
from kafo_tuner.prediction import Prediction


def _options(tol: float | None) -> dict | None:
    """IPOPT options for a tight solve: no early 'acceptable' exit, feasibility to 1e-6 at least."""
    if tol is None:
        return None
    return {"ipopt.tol": tol, "ipopt.constr_viol_tol": max(tol, 1e-6), "ipopt.acceptable_iter": 0,
            "ipopt.max_iter": 1500}


def _row(name: str, p: Prediction, wall_s: float) -> str:
    between = p.check["between_nodes"]
    return (f"  {name:<12}{p.q.shape[0] - 1:>4} intervals  usable={p.usable}  converged={p.converged}  "
            f"{p.iterations:>4} it  {p.solve_time_s:>6.0f} s solve  {wall_s:>6.0f} s wall  "
            f"objective {p.extra['objective']:.5f}  between nodes: pelvis {between['pelvis_residual']:.2f}, "
            f"torque {between['torque_mismatch_nm']:.2f} N m, contact {between['contact_mismatch_n']:.1f} N")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ka", type=float, default=30.0, help="maximum knee flexion, degrees (0 = locked knee)")
    ap.add_argument("--meshes", default="default,fine", help="comma-separated, each the previous one halved")
    ap.add_argument("--collocation", default="trapezoidal",
                    choices=["trapezoidal", "hermite_simpson", "constant_rates"])
    ap.add_argument("--tol", type=float, default=None, help="IPOPT tol for every solve (default: the library's 1e-4)")
    ap.add_argument("--start", type=Path, default=None, help="stored prediction (JSON) on the first mesh to start from")
    ap.add_argument("--save-dir", type=Path, default=None, help="write each step's prediction there as JSON")
    args = ap.parse_args()
    meshes = args.meshes.split(",")
    unknown = [m for m in meshes if m not in MESH_SIZES]
    if unknown:
        ap.error(f"unknown mesh {unknown[0]!r}; choose from {', '.join(MESH_SIZES)}")
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    knee = KneeTrajectory(k_a=args.ka) if args.ka else None
    opts = _options(args.tol)

    def solve(mesh: str, warm: Prediction | None, setting, name: str) -> tuple[Prediction, float]:
        t0 = time.perf_counter()
        p = predict(subject, knee=setting, mesh=mesh, warm_start=warm, progress=_progress(name),
                    collocation=args.collocation, ipopt_options=opts)
        return p, time.perf_counter() - t0

    print(f"k_a = {args.ka:g} deg, collocation {args.collocation}, meshes {' -> '.join(meshes)}, "
          f"tol {args.tol or 1e-4:g}")
    steps: list[tuple[str, Prediction]] = []
    if args.start is not None:
        first = Prediction.from_dict(json.loads(args.start.read_text()))
        if first.mesh != meshes[0]:
            ap.error(f"--start is on mesh {first.mesh!r}, not {meshes[0]!r}")
        steps.append((meshes[0], first))
        print(_row(meshes[0] + "*", first, 0.0) + "  (* read from --start)")
    else:
        warm = None
        if knee is not None:
            warm, wall = solve(meshes[0], None, None, "locked")
            print(_row("locked", warm, wall))
        first, wall = solve(meshes[0], warm, knee, meshes[0])
        steps.append((meshes[0], first))
        print(_row(meshes[0], first, wall))
    for mesh in meshes[1:]:
        p, wall = solve(mesh, steps[-1][1], knee, mesh)
        steps.append((mesh, p))
        print(_row(mesh, p, wall))
    if args.save_dir is not None:
        args.save_dir.mkdir(parents=True, exist_ok=True)
        for mesh, p in steps:
            (args.save_dir / f"ka{args.ka:g}_{args.collocation}_{mesh}.json").write_text(json.dumps(p.to_dict()))
    header = "".join(f"{m:>11}" for m, _ in steps) + "".join(f"{'-> ' + m:>14}" for m, _ in steps[1:])
    print(f"\n  {'measure':<21}{header}")
    flat = [_flat(p.measures) for _, p in steps]
    worst = 0.0
    for k in flat[0]:
        changes = [_change(b[k], a[k]) for a, b in zip(flat, flat[1:])]
        worst = max([worst] + [abs(c) for c in changes[-1:]])
        print(f"  {k:<21}" + "".join(f"{f[k]:>11.3f}" for f in flat) + "".join(f"{c:>13.2f}%" for c in changes))
    if len(steps) > 1:
        print(f"\nlargest change of a measure at the last halving ({steps[-2][0]} -> {steps[-1][0]}): {worst:.2f} %"
              f"  (criterion 2 %; every solve converged: {all(p.converged for _, p in steps)})")


if __name__ == "__main__":
    main()
