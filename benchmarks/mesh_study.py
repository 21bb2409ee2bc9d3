"""Mesh study: do the clinical measures change when the collocation interval is halved?

For the locked knee and k_a = 30 deg (default SCI subject) it solves:

1. the default mesh as a user would (locked knee from the reference, k_a = 30 deg warm-started
   from the locked knee);
2. the fine mesh (every interval halved) the same way;
3. the default mesh again, starting from 2 (its nodes are every other node of 2).

1 against 2 is the change when the interval is halved. 3 tells whether that change is the
discretisation or the optimiser's path: if the default mesh had an optimum next to 2's, 3 would
stay there (3 = 2 up to the discretisation); if 3 returns to 1 instead, the optima themselves move
with the mesh. Results go through the results cache (KAFO_CACHE_DIR), except 3, which is the same
request as 1.
Run: python benchmarks/mesh_study.py
"""

from __future__ import annotations

from kafo_tuner import KneeTrajectory, Subject, predict
from kafo_tuner.results_store import cached_predict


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
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    locked_first = locked_fine = None
    worst_mesh = worst_path = 0.0
    for label, knee in (("locked knee", None), ("k_a = 30 deg", KneeTrajectory(k_a=30))):
        first = cached_predict(subject, knee=knee, mesh="default", warm_start=locked_first, progress=_progress("1"))
        fine = cached_predict(subject, knee=knee, mesh="fine", warm_start=locked_fine, progress=_progress("2"))
        again = predict(subject, knee=knee, mesh="default", warm_start=fine,  # not cached: same request as 1
                        progress=_progress("3"))
        if knee is None:
            locked_first, locked_fine = first, fine
        print(f"\n{label}")
        for name, p in (("1 default", first), ("2 fine", fine), ("3 default, from 2", again)):
            print(f"  {name:<19} {p.q.shape[0] - 1:>3} intervals  usable={p.usable}  {p.iterations:>4} it  "
                  f"{p.solve_time_s:>6.0f} s  objective {p.extra['objective']:.5f}")
        print(f"  {'measure':<21}{'1':>9}{'2':>9}{'3':>9}{'1 vs 2':>9}{'3 vs 2':>9}{'1 vs 3':>9}")
        a, b, c = _flat(first.measures), _flat(fine.measures), _flat(again.measures)
        for k in a:
            halved, from_fine, path = _change(a[k], b[k]), _change(c[k], b[k]), _change(a[k], c[k])
            worst_mesh, worst_path = max(worst_mesh, abs(halved)), max(worst_path, abs(path))
            print(f"  {k:<21}{a[k]:>9.3f}{b[k]:>9.3f}{c[k]:>9.3f}{halved:>8.2f}%{from_fine:>8.2f}%{path:>8.2f}%")
    print(f"\nlargest change of a measure when the interval is halved (1 vs 2): {worst_mesh:.2f} %")
    print(f"largest difference between two solves on the default mesh (1 vs 3): {worst_path:.2f} %")


if __name__ == "__main__":
    main()
