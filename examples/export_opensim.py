"""Export the scaled model to OpenSim (.osim) with a predicted cycle (.mot kinematics, .sto ground reactions).

Run: python examples/export_opensim.py [out_dir]   (the prediction is read from the results cache when solved before)
Open out_dir/model.osim in the OpenSim GUI and load model.mot onto it.
"""

import subprocess
import sys
from pathlib import Path

from kafo_tuner import SolveSettings, Subject, build_model
from kafo_tuner.model.osim import write_osim
from kafo_tuner.study.results_store import cached_predict

out = Path(sys.argv[1] if len(sys.argv) > 1 else "opensim_export")
out.mkdir(parents=True, exist_ok=True)
patient = Subject(mass_kg=72.0, height_m=1.72, sex="male")
write_osim(build_model(patient), out / "model.osim")
prediction = cached_predict(patient, settings=SolveSettings(mesh="coarse"))
prediction.write_mot(out / "model.mot")
prediction.write_sto(out / "ground_reactions.sto")
print("wrote", ", ".join(sorted(p.name for p in out.iterdir())))

# OpenSim (optional here; the tests' oracle) bundles its own CasADi, so it reads the model in its own process
CHECK = ("import sys, opensim; m = opensim.Model(sys.argv[1]); "
         "print(f'OpenSim {opensim.__version__} reads it: {m.getCoordinateSet().getSize()} coordinates')")
subprocess.run([sys.executable, "-c", CHECK, str(out / "model.osim")], check=False)
