"""Mesh study: do the clinical measures change when the collocation interval is halved?

Solves the locked-knee and k_a = 30 deg predictions on the default mesh and on the fine mesh
(every interval halved) and prints each measure and its relative change.
Run: python benchmarks/mesh_study.py
"""

from __future__ import annotations

from kafo_tuner import KneeTrajectory, Subject, predict


def _flat(m) -> dict[str, float]:
    return {"clearance R (m)": m.foot_clearance_m.right, "clearance L (m)": m.foot_clearance_m.left,
            "stride (m)": m.stride_length_m, "cadence (steps/min)": m.cadence_steps_per_min,
            "hip ROM R (deg)": m.hip_flexion_rom_deg.right, "hip ROM L (deg)": m.hip_flexion_rom_deg.left}


def main() -> None:
    subject = Subject(mass_kg=72, height_m=1.72, sex="male")
    for label, knee in (("locked knee", None), ("k_a = 30 deg", KneeTrajectory(k_a=30))):
        coarse = predict(subject, knee=knee, mesh="default")
        fine = predict(subject, knee=knee, mesh="fine")
        print(f"\n{label}: default mesh usable={coarse.usable} ({coarse.iterations} it), "
              f"fine mesh usable={fine.usable} ({fine.iterations} it, {fine.solve_time_s:.0f} s)")
        a, b = _flat(coarse.measures), _flat(fine.measures)
        for k in a:
            rel = 100 * (a[k] - b[k]) / abs(b[k]) if b[k] else float("nan")
            print(f"  {k:<22}{a[k]:>10.4f}{b[k]:>10.4f}{rel:>9.2f} %")


if __name__ == "__main__":
    main()
