"""OpenSim oracle for the exported ``.osim`` model, run as a separate process.

OpenSim's Python package bundles its own libcasadi and cannot share a process with the
``casadi`` package, so the tests run this script with ``subprocess`` and exchange data by files:

    python tests/opensim_oracle.py --job MODEL.osim STATES.npz OUT.npz [--job ...]

``STATES.npz`` holds ``coordinates`` (names, one per column) and ``q``, ``qd``, ``qdd`` (one
state per row, columns in that order). For every job the script loads the model, runs
``initSystem``, sets each state coordinate by NAME and writes to ``OUT.npz``:

- ``model_coordinates``: the model's coordinate names in its CoordinateSet order;
- ``tau`` (N x n, the input's column order): ``InverseDynamicsSolver.solve(state, udot)`` with
  no external loads (gravity included), each mobility force mapped back to its coordinate;
- ``body_names``; ``body_origin`` (N x nb x 3), ``body_rotation`` (N x nb x 3 x 3) and
  ``body_com`` (N x nb x 3): world pose of each body frame and world position of its mass centre;
- ``marker_names``, ``marker_position`` (N x nm x 3);
- ``total_mass`` and ``com`` (N x 3): whole-model mass and mass centre;
- ``opensim_version``; ``log``: the warnings and errors OpenSim logged while loading the model.

It prints one JSON line per job (model, coordinates, mass) and exits non-zero on any error.
The script imports only numpy and opensim (never kafo_tuner or casadi).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _vec3(v) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


def _mat33(m) -> np.ndarray:
    return np.array([[m.get(i, j) for j in range(3)] for i in range(3)])


def _mobility_index(osim, model, state) -> dict[str, int]:
    """Coordinate name -> index in the state's u (mobility) vector, found by probing."""
    coords = model.getCoordinateSet()
    names = [coords.get(i).getName() for i in range(coords.getSize())]
    nu = state.getNU()
    index: dict[str, int] = {}
    for name in names:
        for other in names:
            coords.get(other).setSpeedValue(state, 0.0)
        coords.get(name).setSpeedValue(state, 1.0)
        u = state.getU()
        hits = [i for i in range(nu) if u.get(i) != 0.0]
        if len(hits) != 1 or u.get(hits[0]) != 1.0:
            raise RuntimeError(f"coordinate {name!r} does not map to exactly one mobility (u hits {hits})")
        index[name] = hits[0]
    coords.get(names[-1]).setSpeedValue(state, 0.0)
    if sorted(index.values()) != list(range(nu)):
        raise RuntimeError(f"coordinates do not cover the {nu} mobilities: {index}")
    return index


def run_job(osim, sink, model_path: str, states_path: str, out_path: str) -> dict:
    sink.clear()
    model = osim.Model(model_path)
    state = model.initSystem()
    log = sink.getString()  # warnings and errors OpenSim reported while reading the file
    coords = model.getCoordinateSet()
    model_coords = [coords.get(i).getName() for i in range(coords.getSize())]

    data = np.load(states_path, allow_pickle=False)
    names = [str(n) for n in data["coordinates"]]
    q, qd, qdd = (np.atleast_2d(np.asarray(data[k], dtype=float)) for k in ("q", "qd", "qdd"))
    missing = sorted(set(names) - set(model_coords))
    if missing:
        raise RuntimeError(f"states name coordinates the model lacks: {missing}")
    if q.shape != qd.shape or q.shape != qdd.shape or q.shape[1] != len(names):
        raise RuntimeError(f"q, qd, qdd must all be N x {len(names)}; got {q.shape}, {qd.shape}, {qdd.shape}")

    mob = _mobility_index(osim, model, state)
    nu = state.getNU()
    solver = osim.InverseDynamicsSolver(model)
    bodies = model.getBodySet()
    body_names = [bodies.get(i).getName() for i in range(bodies.getSize())]
    markers = model.getMarkerSet()
    marker_names = [markers.get(i).getName() for i in range(markers.getSize())]

    n = q.shape[0]
    tau = np.empty((n, len(names)))
    origin = np.empty((n, len(body_names), 3))
    rotation = np.empty((n, len(body_names), 3, 3))
    body_com = np.empty((n, len(body_names), 3))
    marker_pos = np.empty((n, len(marker_names), 3))
    com = np.empty((n, 3))
    total_mass = float(model.getTotalMass(state))
    for k in range(n):
        for name in model_coords:  # coordinates not in the states stay at their defaults (0)
            coords.get(name).setValue(state, 0.0, False)
            coords.get(name).setSpeedValue(state, 0.0)
        for j, name in enumerate(names):
            c = coords.get(name)
            c.setValue(state, float(q[k, j]), False)
            c.setSpeedValue(state, float(qd[k, j]))
        model.realizeVelocity(state)
        udot = osim.Vector(nu, 0.0)
        for j, name in enumerate(names):
            udot.set(mob[name], float(qdd[k, j]))
        gen = solver.solve(state, udot)
        for j, name in enumerate(names):
            tau[k, j] = gen.get(mob[name])
        for b, name in enumerate(body_names):
            body = bodies.get(name)
            X = body.getTransformInGround(state)
            origin[k, b] = _vec3(X.p())
            rotation[k, b] = _mat33(X.R().asMat33())
            body_com[k, b] = _vec3(body.findStationLocationInGround(state, body.getMassCenter()))
        for i, name in enumerate(marker_names):
            marker_pos[k, i] = _vec3(markers.get(name).getLocationInGround(state))
        com[k] = _vec3(model.calcMassCenterPosition(state))

    np.savez(out_path, model_coordinates=np.array(model_coords), coordinates=np.array(names), tau=tau,
             body_names=np.array(body_names), body_origin=origin, body_rotation=rotation, body_com=body_com,
             marker_names=np.array(marker_names), marker_position=marker_pos,
             total_mass=np.array(total_mass), com=com, opensim_version=np.array(osim.GetVersion()),
             log=np.array(log))
    return {"model": model_path, "name": model.getName(), "coordinates": model_coords,
            "bodies": body_names, "total_mass": total_mass, "states": n, "log": log}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--job", nargs=3, action="append", required=True, metavar=("MODEL", "STATES", "OUT"),
                        help="an .osim model, an .npz of states and the .npz to write")
    args = parser.parse_args(argv)
    import opensim as osim  # only here: this process must never import casadi

    sink = osim.StringLogSink()
    osim.Logger.addSink(sink)
    osim.Logger.setLevelString("warn")
    for model_path, states_path, out_path in args.job:
        print(json.dumps(run_job(osim, sink, model_path, states_path, out_path)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
