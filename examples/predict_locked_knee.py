"""Predict the study's SCI subject walking with locked knees on the coarse (preview) mesh.

Run: python examples/predict_locked_knee.py   (about a minute on 2 cores)
"""

from kafo_tuner import SolveSettings, Subject, predict

patient = Subject(mass_kg=72.0, height_m=1.72, sex="male")
prediction = predict(patient, settings=SolveSettings(mesh="coarse"))

print(f"converged: {prediction.converged} ({prediction.status}); passed the check: {prediction.usable}")
if prediction.check.get("failed"):
    print("check failed on:", ", ".join(prediction.check["failed"]), "(the coarse mesh is a preview)")
m = prediction.measures
if m is not None:
    print(f"stride {m.stride_length_m:.3f} m, cadence {m.cadence_steps_per_min:.1f} steps/min")
    print(f"foot clearance R/L {100 * m.foot_clearance_m.right:.2f} / {100 * m.foot_clearance_m.left:.2f} cm, "
          f"hip flexion ROM R/L {m.hip_flexion_rom_deg.right:.1f} / {m.hip_flexion_rom_deg.left:.1f} deg")
