"""Start a prediction from what the clinic measured of the patient's locked-knee walk (or an OpenSim IK .mot).

The reference cycle is shaped to the walk and stride, cadence and speed may move +- 20 % from it.
Run: python examples/patients_own_walk.py [trial_ik.mot]   (about a minute on 2 cores)
"""

import sys

from kafo_tuner import ObservedGait, SolveSettings, Subject, predict

if len(sys.argv) > 1:  # one recorded cycle, starting at left crutch off, coordinates named as in the .osim
    walk = ObservedGait.from_mot(sys.argv[1])
else:  # what a clinic measures; any subset will do
    walk = ObservedGait(stride_length_m=0.51, cadence_steps_per_min=30.23, hip_flexion_rom_deg=(58, 54),
                        foot_clearance_m=(0.036, 0.015), source="clinic, 2026-12-21")
print("observed:", walk.model_dump(exclude_none=True, exclude={"recording"}))

prediction = predict(Subject(mass_kg=72.0, height_m=1.72, sex="male"), settings=SolveSettings(mesh="coarse"),
                     observed=walk)
m = prediction.measures
print(f"converged: {prediction.converged}; bounds deciding a measure: {prediction.bound_limited or 'none'}")
if m is not None:
    print(f"predicted: stride {m.stride_length_m:.3f} m, cadence {m.cadence_steps_per_min:.1f}/min, "
          f"hip ROM {m.hip_flexion_rom_deg.right:.1f}/{m.hip_flexion_rom_deg.left:.1f} deg")
