"""Mesh study: do the clinical measures change when the collocation interval is halved?

Solves the locked-knee and k_a = 30 deg predictions on the default mesh and on the fine mesh
(every interval halved) and prints each measure and its relative change. Each fine-mesh solve
starts from the same setting's default-mesh solution interpolated onto the fine mesh
(continuation), so that both meshes are compared in the same local optimum (the objective is
flat: starting elsewhere can end in another optimum with other clearance and hip ROM). Results
go through the results cache (KAFO_CACHE_DIR).
Run: python benchmarks/mesh_study.py
"""

from __future__ import annotations

from kafo_tuner import KneeTrajectory, Subject
from kafo_tuner.results_store import cached_predict


def _flat(m) -> dict[str, float]:
    return {"clearance R (m)": m.foot_clearance_m.right, "clearance L (m)": m.foot_clearance_m.left,
            "stride (m)": m.stride_length_m, "cadence (steps/min)": m.cadence_steps_per_min,
            "hip ROM R (deg)": m.hip_flexion_rom_deg.right, "hip ROM L (deg)": m.hip_flexion_rom_deg.left}


def main() -> None:
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    base_default = None
    worst = 0.0
    for label, knee in (("locked knee", None), ("k_a = 30 deg", KneeTrajectory(k_a=30))):
        default = cached_predict(subject, knee=knee, mesh="default", warm_start=base_default)
        fine = cached_predict(subject, knee=knee, mesh="fine", warm_start=default)
        if knee is None:
            base_default = default
        print(f"\n{label}: default mesh ({default.q.shape[0] - 1} intervals) usable={default.usable} "
              f"({default.iterations} it); fine mesh ({fine.q.shape[0] - 1} intervals) usable={fine.usable} "
              f"({fine.iterations} it, {fine.solve_time_s:.0f} s)")
        print(f"  {'measure':<22}{'default':>10}{'fine':>10}{'change':>10}")
        a, b = _flat(default.measures), _flat(fine.measures)
        for k in a:
            rel = 100 * (a[k] - b[k]) / abs(b[k]) if b[k] else float("nan")
            worst = max(worst, abs(rel))
            print(f"  {k:<22}{a[k]:>10.4f}{b[k]:>10.4f}{rel:>9.2f} %")
    print(f"\nlargest change of a measure between the default and the fine mesh: {worst:.2f} %")


if __name__ == "__main__":
    main()
