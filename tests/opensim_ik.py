"""OpenSim inverse kinematics of the exported ``.osim`` model on its own markers, run as a separate process.

OpenSim's Python package bundles its own libcasadi and cannot share a process with the ``casadi``
package, so the tests run this script with ``subprocess`` and exchange data by files:

    python tests/opensim_ik.py MODEL.osim STATES.npz OUT_DIR

``STATES.npz`` holds ``time`` (N), ``coordinates`` (names, one per column of ``q``), ``q`` (N x n,
radians and metres) and optionally ``hold`` (coordinate names, see below). The script

1. loads the model, sets each row's coordinates BY NAME (coordinates not in the file stay at their
   default values), realizes position and records every model marker's ground position;
2. writes them as ``OUT_DIR/markers.trc`` with ``opensim.TRCFileAdapter`` (metres, DataRate and
   CameraRate from the time step);
3. runs ``opensim.InverseKinematicsTool`` on that file over its whole time range: one
   ``IKMarkerTask`` of weight 1 per marker and, for every coordinate in ``hold``, an
   ``IKCoordinateTask`` of weight 1 at the coordinate's default value in the model; it writes
   ``OUT_DIR/ik.mot`` (the tool's own storage file, degrees) and ``OUT_DIR/ik_ik_marker_errors.sto``.

It prints one JSON line (rows, the IK's reported RMS and largest marker error, the rank and
smallest singular value over all rows of the marker Jacobian in the coordinates IK is free to move,
opensim_version, seconds) and exits non-zero on any error. It imports only numpy and opensim (never
kafo_tuner or casadi).

Markers of the exported model, and why some coordinates are held
-----------------------------------------------------------------
``write_osim`` puts one marker on each of the model's named points: the foot's contact points,
toe, mid foot and heel (11 per side, not collinear, on the shank body that carries the foot and
orthosis), and the crutch grip and tip (2 per side, on the hand body that carries the crutch). No
marker is on the pelvis, torso, upper arm or forearm. The two collinear points per hand cannot
separate the 17 upper-body coordinates (lumbar 3, each arm 7) from one another, and without the
hands the feet leave the pelvis orientation free (pelvis tilt trades against the hips and knees).
So the caller names the upper-body coordinates in ``hold``: IK holds them at their values in the
model (default 0; the input must have them there too), the arms are then rigid with the pelvis,
the four hand points fix the pelvis pose and each shank's 11 points its hip (3) and knee (1). The
script checks that: it refuses to run unless the marker Jacobian with respect to the coordinates
not held has full column rank at every row (finite differences, OpenSim's own kinematics).
"""

from __future__ import annotations

import argparse
import json
import sys
import time as clock
from pathlib import Path

import numpy as np


def _vec3(v) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


def _markers(model, state, markers, names) -> np.ndarray:
    model.realizePosition(state)
    return np.array([_vec3(markers.get(n).getLocationInGround(state)) for n in names])


def _set_row(model, state, coords, model_coords, names, row) -> None:
    for name in model_coords:  # coordinates not in the states stay at their defaults
        c = coords.get(name)
        c.setValue(state, c.getDefaultValue(), False)
    for name, value in zip(names, row):
        coords.get(name).setValue(state, float(value), False)


def marker_jacobian_rank(model, state, coords, markers, marker_names, free, step=1e-6) -> tuple[int, float]:
    """Rank of d(marker positions)/d(free coordinates) by central differences at ``state``, and its
    smallest singular value (m per rad or per m): a marker misfit of norm e moves the coordinates by at
    most e / that, to first order."""
    cols = []
    for name in free:
        c = coords.get(name)
        q0 = c.getValue(state)
        c.setValue(state, q0 + step, False)
        plus = _markers(model, state, markers, marker_names)
        c.setValue(state, q0 - step, False)
        minus = _markers(model, state, markers, marker_names)
        c.setValue(state, q0, False)
        cols.append(((plus - minus) / (2 * step)).ravel())
    s = np.linalg.svd(np.array(cols).T, compute_uv=False)
    return int(np.sum(s > 1e-8 * s[0])), float(s[-1])


def write_trc(osim, path: Path, time: np.ndarray, marker_names: list[str], positions: np.ndarray) -> None:
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels(marker_names)
    for t, frame in zip(time, positions):
        row = osim.RowVectorVec3(len(marker_names))
        for i, p in enumerate(frame):
            row[i] = osim.Vec3(*(float(x) for x in p))
        table.appendRow(float(t), row)
    rate = (len(time) - 1) / float(time[-1] - time[0])
    for key, value in (("DataRate", f"{rate:.10g}"), ("CameraRate", f"{rate:.10g}"), ("NumFrames", str(len(time))),
                       ("NumMarkers", str(len(marker_names))), ("Units", "m"), ("OrigDataRate", f"{rate:.10g}"),
                       ("OrigDataStartFrame", "1"), ("OrigNumFrames", str(len(time)))):
        table.addTableMetaDataString(key, value)
    osim.TRCFileAdapter().write(table, str(path))


def run(osim, model_path: str, states_path: str, out_dir: str) -> dict:
    start = clock.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = np.load(states_path, allow_pickle=False)
    names = [str(n) for n in data["coordinates"]]
    q = np.atleast_2d(np.asarray(data["q"], float))
    time = np.asarray(data["time"], float)
    hold = [str(n) for n in data["hold"]] if "hold" in data.files else []
    if q.shape != (len(time), len(names)):
        raise RuntimeError(f"q must be {len(time)} x {len(names)} (time x coordinates); got {q.shape}")
    if len(time) < 2 or not np.all(np.diff(time) > 0):
        raise RuntimeError("time must have at least two strictly increasing values")
    if not np.allclose(np.diff(time), time[1] - time[0], rtol=1e-9, atol=0.0):
        raise RuntimeError("the marker file needs a uniform time step (TRC DataRate)")

    model = osim.Model(model_path)
    state = model.initSystem()
    coords = model.getCoordinateSet()
    model_coords = [coords.get(i).getName() for i in range(coords.getSize())]
    missing = sorted(set(names + hold) - set(model_coords))
    if missing:
        raise RuntimeError(f"states name coordinates the model lacks: {missing}")
    markers = model.getMarkerSet()
    marker_names = [markers.get(i).getName() for i in range(markers.getSize())]
    if not marker_names:
        raise RuntimeError(f"{model_path} has no markers: nothing for inverse kinematics to track")

    positions = np.empty((len(time), len(marker_names), 3))
    free = [c for c in model_coords if c not in hold]
    rank, sigma_min = len(free), np.inf
    for k in range(len(time)):
        _set_row(model, state, coords, model_coords, names, q[k])
        positions[k] = _markers(model, state, markers, marker_names)
        rank_k, sigma_k = marker_jacobian_rank(model, state, coords, markers, marker_names, free)
        if rank_k < len(free):
            raise RuntimeError(f"at row {k} the {len(marker_names)} markers determine only {rank_k} of the {len(free)} "
                               f"coordinates not held ({free}); hold more of them")
        rank, sigma_min = min(rank, rank_k), min(sigma_min, sigma_k)
    trc = out / "markers.trc"
    write_trc(osim, trc, time, marker_names, positions)

    tool = osim.InverseKinematicsTool()
    tool.setName("ik")
    tool.set_model_file(str(Path(model_path).resolve()))
    tool.set_marker_file(str(trc.resolve()))
    tool.setStartTime(float(time[0]))
    tool.setEndTime(float(time[-1]))
    tool.set_output_motion_file(str((out / "ik.mot").resolve()))
    tool.setResultsDir(str(out.resolve()))
    tool.set_report_errors(True)
    tool.set_accuracy(1e-8)
    tasks = tool.getIKTaskSet()
    for name in marker_names:
        task = osim.IKMarkerTask()
        task.setName(name)
        task.setApply(True)
        task.setWeight(1.0)
        tasks.cloneAndAppend(task)
    for name in hold:
        task = osim.IKCoordinateTask()
        task.setName(name)
        task.setApply(True)
        task.setWeight(1.0)
        task.setValueType(osim.IKCoordinateTask.DefaultValue)
        tasks.cloneAndAppend(task)
    tool.printToXML(str(out / "ik_setup.xml"))
    if not tool.run():
        raise RuntimeError("InverseKinematicsTool.run() returned false")

    errors = osim.TimeSeriesTable(str(out / "ik_ik_marker_errors.sto"))
    rms = errors.getDependentColumn("marker_error_RMS").to_numpy()
    worst = errors.getDependentColumn("marker_error_max").to_numpy()
    return {"model": model_path, "rows": int(errors.getNumRows()), "markers": len(marker_names),
            "held": hold, "free": len(free), "jacobian_rank": rank, "jacobian_smallest_singular_value": sigma_min,
            "marker_error_rms_max_m": float(rms.max()), "marker_error_max_m": float(worst.max()),
            "opensim_version": osim.GetVersion(), "seconds": round(clock.perf_counter() - start, 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", metavar="MODEL.osim")
    parser.add_argument("states", metavar="STATES.npz")
    parser.add_argument("out_dir", metavar="OUT_DIR")
    args = parser.parse_args(argv)
    import opensim as osim  # only here: this process must never import casadi

    osim.Logger.setLevelString("warn")
    print(json.dumps(run(osim, args.model, args.states, args.out_dir)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
