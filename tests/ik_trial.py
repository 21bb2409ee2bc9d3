"""One locked-knee cycle through OpenSim 4.6's inverse kinematics: the ``.mot`` file OpenSim itself writes.

A smooth synthetic cycle of the exported SCI model (``synthetic_cycle``) drives ``opensim_ik.py`` in its own
process (OpenSim bundles its own libcasadi), which records the model's markers along it, runs
``InverseKinematicsTool`` on them and leaves the tool's ``ik.mot`` (degrees). Used by the tests of
``ObservedGait.from_mot`` and of the upload on the API and the web page.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kafo_tuner.model.osim import coordinate_range, write_osim

IK_SCRIPT = Path(__file__).with_name("opensim_ik.py")
ROWS = 31
CYCLE_S = 120.0 / 30.23  # the study's SCI subject's cadence
STRIDE_M = 0.5
UPPER_BODY = ("lumbar", "arm_", "elbow", "pro_sup", "wrist")
TRANSLATIONS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")


def synthetic_cycle(coordinates: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(time, q): one smooth periodic locked-knee cycle, rad and m, columns in ``coordinates`` order;
    upper body at 0, every angle back at its start, pelvis_tx advancing ``STRIDE_M``."""
    t = np.linspace(0.0, CYCLE_S, ROWS)
    w = 2.0 * np.pi * t / CYCLE_S
    shape = {
        "pelvis_tilt": 0.05 + 0.04 * np.sin(w) + 0.01 * np.cos(2 * w),
        "pelvis_list": 0.03 * np.sin(w + 0.5),
        "pelvis_rotation": 0.06 * np.sin(w + 1.0),
        "pelvis_tx": STRIDE_M * t / CYCLE_S + 0.02 * np.sin(w),
        "pelvis_ty": 0.9 + 0.02 * np.cos(2 * w),
        "pelvis_tz": 0.01 * np.sin(w),
        "hip_flexion_r": 0.25 + 0.5 * np.sin(w) + 0.05 * np.sin(2 * w),
        "hip_flexion_l": 0.25 - 0.47 * np.sin(w) + 0.04 * np.cos(2 * w),
    }
    for side, phase in (("r", 0.3), ("l", 2.0)):
        shape[f"hip_adduction_{side}"] = 0.05 * np.sin(w + phase)
        shape[f"hip_rotation_{side}"] = 0.04 * np.sin(w + phase + 1.0)
        shape[f"knee_angle_{side}"] = 0.06 + 0.03 * np.sin(w + phase)  # the locked orthosis' small play
    q = np.zeros((ROWS, len(coordinates)))
    for j, name in enumerate(coordinates):
        if name in shape:
            q[:, j] = shape[name]
        else:
            assert name.startswith(UPPER_BODY), name
    return t, q



def opensim_ik(sci_model, tmp: Path) -> dict:
    """The exported model and cycle, and OpenSim's inverse kinematics of them (``tmp/ik.mot``); skips the
    calling test if opensim cannot be imported in a subprocess."""
    probe = subprocess.run([sys.executable, "-c", "import opensim"], capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        pytest.skip(f"opensim cannot be imported in a subprocess: {probe.stderr.strip()[-300:]}")
    names = tuple(sci_model.coordinates)
    time, q = synthetic_cycle(names)
    for j, name in enumerate(names):  # the cycle is a plausible one: inside every joint range
        lo, hi = coordinate_range(name, name not in TRANSLATIONS)
        assert lo <= q[:, j].min() and q[:, j].max() <= hi, name
    hold = [n for n in names if n.startswith(UPPER_BODY)]
    model_path, states_path = tmp / "sci.osim", tmp / "states.npz"
    write_osim(sci_model, str(model_path))
    np.savez(states_path, time=time, coordinates=np.array(names), q=q, hold=np.array(hold))
    done = subprocess.run([sys.executable, str(IK_SCRIPT), str(model_path), str(states_path), str(tmp)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"opensim_ik.py failed:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    report = json.loads(done.stdout.strip().splitlines()[-1])
    return {"dir": tmp, "names": names, "time": time, "q": q, "hold": hold, "report": report}
