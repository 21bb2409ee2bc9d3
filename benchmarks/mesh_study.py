"""Mesh study: do the clinical measures change when the collocation interval is halved?

For the locked knee and k_a = 30 deg (default SCI subject) it solves:

1. the default mesh as a user would (locked knee from the reference, k_a = 30 deg warm-started
   from the locked knee);
2. the fine mesh (every interval halved) the same way: ``predict`` continues the fine locked knee
   from the default mesh's and solves k_a = 30 deg from the fine locked knee;
3. the default mesh again, starting from 2 (its nodes are every other node of 2);
4. the fine mesh again, starting from 1 (1 interpolated on its collocated curves).

1 against 2 is the change when the interval is halved (for the locked knee 2 and 4 are the same solve). 3 and 4 tell whether that change is the
discretisation or the optimiser's path: if each mesh had an optimum next to the other's, 3 would
stay at 2 and 4 at 1 (up to the discretisation); if they return to their own mesh's solution or
go elsewhere, the optima themselves move with the mesh. Results 1 and 2 go through the results
cache (KAFO_CACHE_DIR); 3 and 4 are solved every run.
Run: python benchmarks/mesh_study.py [--collocation hermite_simpson]
"""

from __future__ import annotations

import argparse

from kafo_tuner import KneeTrajectory, SolveSettings, Subject, predict
from kafo_tuner.study.results_store import cached_predict


def _flat(m) -> dict[str, float]:
    return {"clearance R (cm)": 100 * m.foot_clearance_m.right, "clearance L (cm)": 100 * m.foot_clearance_m.left,
            "stride (m)": m.stride_length_m, "cadence (steps/min)": m.cadence_steps_per_min,
            "hip ROM R (deg)": m.hip_flexion_rom_deg.right, "hip ROM L (deg)": m.hip_flexion_rom_deg.left}


def _progress(name: str):
    """Print every 50th IPOPT iteration, so a long fine-mesh solve shows that it moves."""
    def show(iteration: int, info: dict) -> None:
        if iteration % 50 == 0:
            print(f"    {name}: iteration {iteration}, objective {info['objective']:.5f}", flush=True)
    return show


def _change(a: float, b: float) -> float:
    return 100 * (a - b) / abs(b) if b else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--collocation", default="trapezoidal", choices=["trapezoidal", "hermite_simpson", "constant_rates"])
    args = ap.parse_args()
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    trapezoidal = args.collocation == "trapezoidal"

    def solve(knee, mesh, warm, name, cached):
        settings = SolveSettings(mesh=mesh, collocation=args.collocation)
        if cached and trapezoidal:  # the other collocations are solved every run
            return cached_predict(subject, knee=knee, settings=settings, warm_start=warm, progress=_progress(name))
        return predict(subject, knee=knee, settings=settings, warm_start=warm, progress=_progress(name))

    print(f"collocation: {args.collocation}")
    locked_first = locked_fine = None
    worst_mesh = worst_path = 0.0
    for label, knee in (("locked knee", None), ("k_a = 30 deg", KneeTrajectory(k_a=30))):
        first = solve(knee, "default", locked_first, "1", cached=True)
        fine = solve(knee, "fine", locked_fine, "2", cached=True)
        again = solve(knee, "default", fine, "3", cached=False)
        refined = solve(knee, "fine", first, "4", cached=False)
        if knee is None:
            locked_first, locked_fine = first, fine
        print(f"\n{label}")
        runs = (("1 default", first), ("2 fine", fine), ("3 default, from 2", again), ("4 fine, from 1", refined))
        for name, p in runs:
            print(f"  {name:<19} {p.q.shape[0] - 1:>3} intervals  usable={p.usable}  {p.iterations:>4} it  "
                  f"{p.solve_time_s:>6.0f} s  objective {p.extra['objective']:.5f}  "
                  f"between nodes: pelvis {p.check['between_nodes']['pelvis_residual']:.2f}, "
                  f"contact {p.check['between_nodes']['contact_mismatch_n']:.1f} N")
        print(f"  {'measure':<21}{'1':>9}{'2':>9}{'3':>9}{'4':>9}{'1 vs 2':>9}{'3 vs 2':>9}{'4 vs 1':>9}")
        a, b, c, d = (_flat(p.measures) for _, p in runs)
        for k in a:
            halved, from_fine, refine = _change(a[k], b[k]), _change(c[k], b[k]), _change(d[k], a[k])
            worst_mesh, worst_path = max(worst_mesh, abs(halved)), max(worst_path, abs(_change(a[k], c[k])))
            print(f"  {k:<21}{a[k]:>9.3f}{b[k]:>9.3f}{c[k]:>9.3f}{d[k]:>9.3f}"
                  f"{halved:>8.2f}%{from_fine:>8.2f}%{refine:>8.2f}%")
    print(f"\nlargest change of a measure when the interval is halved (1 vs 2): {worst_mesh:.2f} %")
    print(f"largest difference between two solves on the default mesh (1 vs 3): {worst_path:.2f} %")


if __name__ == "__main__":
    main()
