"""Sweep the knee's maximum flexion k_a and read the recommendation, with what the model cannot tell apart.

Run: python examples/sweep_knee_flexion.py   (a few minutes on 2 cores; results are cached, a rerun is instant)
"""

from kafo_tuner import SolveSettings, Subject, sweep

result = sweep(Subject(mass_kg=72.0, height_m=1.72, sex="male"), grid={"k_a": [30, 40]},
               settings=SolveSettings(mesh="coarse"))

for s in [result.baseline, *result.settings]:
    if s.measures is None:
        print(f"{s.label:>10}: {s.status} {s.error or ''}")
        continue
    m = s.measures
    flagged = f"  bound-limited: {', '.join(s.bound_limited)}" if s.bound_limited else ""
    print(f"{s.label:>10}: stride {m.stride_length_m:.3f} m, cadence {m.cadence_steps_per_min:.1f}/min, "
          f"clearance {100 * min(m.foot_clearance_m.right, m.foot_clearance_m.left):.2f} cm, "
          f"hip ROM {m.hip_flexion_rom_deg.right:.1f}/{m.hip_flexion_rom_deg.left:.1f} deg{flagged}")

rec = result.recommendation
print(f"\nrecommendation: {rec.label or 'none'} - {rec.reason}")
if rec.indistinguishable:
    print("cannot be told apart:", ", ".join(rec.indistinguishable))
for label, why in rec.ineligible.items():
    print(f"not eligible, {label}: {why}")
