"""A peer side by side: one tracking problem solved by OpenSim Moco 4.6 and by kafo-tuner's transcription.

The problem both can state: track the stored locked-knee reference's 31 coordinates over its whole cycle with
one generalized force per coordinate (joint torques, and on the six pelvis coordinates the residuals), the
reference's ground reactions applied as external loads at the points where the reference had them (feet:
force and moment about the foot's mid point; crutches: force at the tip's contact point), trapezoidal
collocation on the same uniform mesh, implicit multibody dynamics, the same bounds, the same start (the
reference's mean pose, walking forward at its speed) and the same tolerance. Minimised:

    integral of  sum_c ((q_c - q_ref,c) / sigma_c)^2  +  effort * sum_c u_c^2   dt,   tau_c = u_c * scale_c

with sigma 2 deg (0.01 m for the pelvis translations) and ``scale_c`` 1.5 x the reference's peak |tau_c|
(0.05 body weight, or body weight x height, for the pelvis residuals, so that they cost more than the joints).

- Moco: ``MocoStudy`` with ``MocoCasADiSolver`` on the project's exported ``.osim`` with ``CoordinateActuator``s,
  ``ModOpAddExternalLoads``, ``MocoStateTrackingGoal`` and ``MocoControlGoal``; its default derivatives (finite
  differences through Simbody, limited-memory Hessian, threads on every core). It runs in a child process
  (OpenSim bundles another libcasadi).
- kafo-tuner: its symbolic inverse dynamics (``SymbolicModel.inverse_dynamics``, the functions its optimal
  control problem is built on), exact derivatives from CasADi, IPOPT with the project's options
  (``solve.IPOPT_DEFAULTS``: MUMPS with METIS, one BLAS thread).

Both solutions are compared on the same nodes: RMS tracking error of the rotations (deg) and translations (mm),
the peak pelvis residuals, and the largest difference between the two solutions' coordinates.

    python benchmarks/moco_peer.py                      # 28 intervals (the reference's), tolerance 1e-4
    python benchmarks/moco_peer.py --intervals 56 --tol 1e-6

Run it alone on the machine: the figures are wall times.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIGMA_ROTATION_RAD = math.radians(2.0)
SIGMA_TRANSLATION_M = 0.01
EFFORT_WEIGHT = 0.1
CONTROL_BOUND = 10.0           # |u| <= 10: tau within 10 x its scale
SPEED_BOUND = 50.0             # rad/s or m/s, Moco's default speed bounds
ACCELERATION_BOUND = 1000.0    # Moco's default implicit acceleration bounds
RESIDUAL_SCALE_BW = 0.05       # pelvis residual scale: 0.05 body weight (x height for the moments)
PELVIS = ("pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz")
TRANSLATIONS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")


# ============================================================================ the problem, from kafo-tuner's side

def problem_data(intervals: int) -> dict:
    """The SCI subject's stored locked-knee reference on a uniform mesh: coordinates, loads, bounds, scales."""
    from kafo_tuner import Subject
    from kafo_tuner.gait.interpolation import hermite
    from kafo_tuner.gait.observed import default_observed
    from kafo_tuner.gait.patterns import load_pattern
    from kafo_tuner.model.crutch_model import build_model
    from kafo_tuner.model.osim import coordinate_range
    from kafo_tuner.ocp.mesh import build_mesh
    from kafo_tuner.ocp.problem import GRF_SLICES
    from kafo_tuner.ocp.reference import get_reference

    subject = Subject(mass_kg=72.0, height_m=1.72, sex="male")
    model = build_model(subject)
    pattern = load_pattern("four_point_alternating")
    ref = get_reference(model, pattern, log=lambda s: None, observed=default_observed(subject))
    g = ref.guess
    t_ref = build_mesh(pattern, ref.cycle_s, None, ref.mesh).node_times(g.durations)
    t = np.linspace(0.0, ref.cycle_s, intervals + 1)
    q = hermite(t_ref, g.q, g.qd, t)
    grf = np.array([np.interp(t, t_ref, g.grf[:, j]) for j in range(g.grf.shape[1])]).T

    # the points the reference's reactions act at, fixed in the ground from the reference's motion
    names = ["foot_mid_r", "foot_mid_l", model.crutch_tip_name("r"), model.crutch_tip_name("l")]
    radius = model.device.crutch_tip_radius_m
    at = model.points_positions(names, q)
    points = {n: at[:, j, :] for j, n in enumerate(names)}
    loads = {}
    for side in ("r", "l"):
        f = grf[:, GRF_SLICES[f"foot_{side}"]]
        loads[f"foot_{side}"] = {"force": f[:, :3], "torque": f[:, 3:], "point": points[f"foot_mid_{side}"]}
        tip = points[model.crutch_tip_name(side)] - np.array([0.0, radius, 0.0])
        loads[f"crutch_{side}"] = {"force": grf[:, GRF_SLICES[f"crutch_{side}"]], "torque": np.zeros((len(t), 3)),
                                   "point": tip}
    bw = model.body_weight_n
    coords = list(model.coordinates)
    peak = np.abs(g.tau).max(axis=0)  # tau: the 25 joint torques (the pelvis carries no actuator in the OCP)
    scale = np.empty(len(coords))
    for k, c in enumerate(coords):
        if c in PELVIS:
            scale[k] = RESIDUAL_SCALE_BW * bw * (1.0 if c in TRANSLATIONS else subject.height_m)
        else:
            scale[k] = max(1.5 * peak[k - 6], 1.0)
    sigma = np.array([SIGMA_TRANSLATION_M if c in TRANSLATIONS else SIGMA_ROTATION_RAD for c in coords])
    q_range = np.array([coordinate_range(c, c not in TRANSLATIONS) for c in coords])
    # the same start for both: the reference's mean pose, the pelvis moving forward at the reference's speed
    q0 = np.tile(q.mean(axis=0), (len(t), 1))
    tx = coords.index("pelvis_tx")
    q0[:, tx] = np.linspace(q[0, tx], q[-1, tx], len(t))
    qd0 = np.zeros_like(q0)
    qd0[:, tx] = (q[-1, tx] - q[0, tx]) / ref.cycle_s
    return {"model": model, "coordinates": coords, "t": t, "q_ref": q, "loads": loads, "scale": scale,
            "sigma": sigma, "q_range": q_range, "q0": q0, "qd0": qd0, "reference": ref.key}


def world_wrenches(data: dict) -> np.ndarray:
    """(N+1, 6, 4) world wrenches about the origin, in ``model.wrench_bodies`` order (foot_r, foot_l, crutch_r,
    crutch_l): the same loads OpenSim applies at the given ground points."""
    out = []
    for body in data["model"].wrench_bodies:
        load = data["loads"][body]
        f, m, p = load["force"], load["torque"], load["point"]
        out.append(np.concatenate([f, m + np.cross(p, f)], axis=1))
    return np.stack(out, axis=2)


def solve_kafo(data: dict, tol: float, max_iterations: int) -> dict:
    """The tracking problem in kafo-tuner's transcription, solved by IPOPT with the project's options."""
    import casadi as ca

    from kafo_tuner.model.dynamics import symbolic_model
    from kafo_tuner.ocp.solve import IPOPT_DEFAULTS, single_threaded_blas

    single_threaded_blas()
    t, q_ref, scale, sigma = data["t"], data["q_ref"], data["scale"], data["sigma"]
    n, nq = len(t), q_ref.shape[1]
    h = float(t[1] - t[0])
    W = world_wrenches(data)
    Q, QD, QDD, U = (ca.MX.sym(s, nq, n) for s in ("q", "qd", "qdd", "u"))
    Wp = ca.DM(W.transpose(1, 2, 0).reshape(6, -1, order="F"))  # 6 x (4 n): node k's four columns together
    ident = symbolic_model(data["model"]).inverse_dynamics.map(n)
    tau = ident(Q, QD, QDD, ca.reshape(Wp, 6, 4 * n))
    dynamics = tau - ca.repmat(ca.DM(scale), 1, n) * U
    q_next = Q[:, 1:] - Q[:, :-1] - h / 2 * (QD[:, 1:] + QD[:, :-1])
    qd_next = QD[:, 1:] - QD[:, :-1] - h / 2 * (QDD[:, 1:] + QDD[:, :-1])
    w = np.full(n, h)
    w[[0, -1]] = h / 2  # trapezoidal quadrature, as Moco's trapezoidal transcription integrates
    err = (Q - ca.DM(q_ref.T)) / ca.repmat(ca.DM(sigma), 1, n)
    integrand = ca.sum1(err ** 2) + EFFORT_WEIGHT * ca.sum1(U ** 2)
    f = ca.dot(ca.DM(w), integrand.T)
    x = ca.vertcat(*(ca.vec(v) for v in (Q, QD, QDD, U)))
    g = ca.vertcat(ca.vec(dynamics), ca.vec(q_next), ca.vec(qd_next))
    other = np.concatenate([np.full(nq * n, SPEED_BOUND), np.full(nq * n, ACCELERATION_BOUND),
                            np.full(nq * n, CONTROL_BOUND)])
    lo = np.concatenate([np.tile(data["q_range"][:, 0], n), -other])
    hi = np.concatenate([np.tile(data["q_range"][:, 1], n), other])
    x0 = np.concatenate([data["q0"].ravel(), data["qd0"].ravel(), np.zeros(2 * nq * n)])
    opts = dict(IPOPT_DEFAULTS, **{"ipopt.tol": tol, "ipopt.constr_viol_tol": tol, "ipopt.max_iter": max_iterations,
                                   "expand": True})
    built = time.perf_counter()
    solver = ca.nlpsol("moco_peer", "ipopt", {"x": x, "f": f, "g": g}, opts)
    build_s = time.perf_counter() - built
    started = time.perf_counter()
    sol = solver(x0=x0, lbx=lo, ubx=hi, lbg=0.0, ubg=0.0)
    wall = time.perf_counter() - started
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()
    q, qd, qdd, u = (xs[k * nq * n:(k + 1) * nq * n].reshape(n, nq) for k in range(4))  # vec(): node by node
    return {"solver": "kafo-tuner (CasADi exact derivatives, IPOPT + MUMPS)", "status": stats["return_status"],
            "converged": bool(stats["success"]), "iterations": int(stats["iter_count"]), "wall_s": wall,
            "build_s": build_s, "objective": float(sol["f"]), "q": q, "qd": qd, "qdd": qdd, "tau": u * scale}


# ============================================================================ the same problem, in OpenSim Moco

def moco_job(data: dict, folder: Path, tol: float, max_iterations: int) -> Path:
    """Files the OpenSim process reads: the model, the loads, the reference and the start."""
    from kafo_tuner.model.osim import write_osim

    write_osim(data["model"], folder / "model.osim", markers=False, geometry=False)
    loads = {body: {k: v.tolist() for k, v in load.items()} for body, load in data["loads"].items()}
    job = {"model": str(folder / "model.osim"), "folder": str(folder), "coordinates": data["coordinates"],
           "t": data["t"].tolist(), "q_ref": data["q_ref"].tolist(), "scale": data["scale"].tolist(),
           "sigma": data["sigma"].tolist(), "q_range": data["q_range"].tolist(), "q0": data["q0"].tolist(),
           "qd0": data["qd0"].tolist(), "loads": loads, "tol": tol, "max_iterations": max_iterations,
           "effort": EFFORT_WEIGHT, "control_bound": CONTROL_BOUND, "speed_bound": SPEED_BOUND,
           "acceleration_bound": ACCELERATION_BOUND, "print_level": 5}
    path = folder / "job.json"
    path.write_text(json.dumps(job))
    return path


def solve_moco(job_path: Path) -> dict:
    """Run the Moco side in its own process (OpenSim bundles another libcasadi) and read back its solution."""
    out = Path(job_path).with_name("moco_result.json")
    # its log (Moco's summary, IPOPT's iterations) goes to this process' stderr: progress while it runs
    # in the job's folder: Moco writes its stop file ("delete_this_to_stop_optimization_*.txt") where it runs
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--moco-child", str(Path(job_path).resolve())],
                          stdout=sys.stderr, cwd=Path(job_path).resolve().parent)
    if proc.returncode != 0 or not out.is_file():
        raise RuntimeError(f"the OpenSim process failed (exit code {proc.returncode}); its log is above")
    result = json.loads(out.read_text())
    for key in ("q", "qd", "qdd", "tau"):
        result[key] = np.asarray(result[key])
    return result


def _moco_child(job_path: str) -> int:
    """In the OpenSim process: state the problem in Moco, solve it, write the solution as JSON."""
    import opensim as osim

    job = json.loads(Path(job_path).read_text())
    folder = Path(job["folder"])
    coords, t = job["coordinates"], np.asarray(job["t"])
    model = osim.Model(job["model"])
    for c, s in zip(coords, job["scale"]):
        act = osim.CoordinateActuator(c)
        act.setName(f"tau_{c}")
        act.setOptimalForce(s)
        act.setMinControl(-job["control_bound"])
        act.setMaxControl(job["control_bound"])
        model.addForce(act)
    model.finalizeConnections()

    # the reactions as ExternalForces at ground points, from one data file
    labels, columns = [], []
    external = osim.ExternalLoads()
    for body, load in job["loads"].items():
        for kind in ("force", "point", "torque"):
            labels += [f"{body}_{kind}_{a}" for a in "xyz"]
            columns.append(np.asarray(load[kind]))
        ef = osim.ExternalForce()
        ef.setName(body)
        ef.set_applied_to_body(body)
        ef.set_force_expressed_in_body("ground")
        ef.set_point_expressed_in_body("ground")
        ef.set_force_identifier(f"{body}_force_")
        ef.set_point_identifier(f"{body}_point_")
        ef.set_torque_identifier(f"{body}_torque_")
        external.cloneAndAppend(ef)
    table = osim.TimeSeriesTable(t.tolist())
    values = np.hstack(columns)
    for j, label in enumerate(labels):
        table.appendColumn(label, osim.Vector(values[:, j].tolist()))
    osim.STOFileAdapter.write(table, str(folder / "loads.sto"))
    external.setDataFileName(str(folder / "loads.sto"))
    external.printToXML(str(folder / "loads.xml"))

    processor = osim.ModelProcessor(model)
    processor.append(osim.ModOpAddExternalLoads(str(folder / "loads.xml")))
    study = osim.MocoStudy()
    problem = study.updProblem()
    problem.setModelProcessor(processor)
    problem.setTimeBounds(float(t[0]), float(t[-1]))
    processed = processor.process()
    processed.initSystem()
    paths = {}
    for k, c in enumerate(coords):
        coord = processed.getCoordinateSet().get(c)
        path = coord.getAbsolutePathString()
        paths[c] = path
        lo, hi = job["q_range"][k]
        problem.setStateInfo(f"{path}/value", osim.MocoBounds(lo, hi))
        problem.setStateInfo(f"{path}/speed", osim.MocoBounds(-job["speed_bound"], job["speed_bound"]))

    ref = osim.TimeSeriesTable(t.tolist())
    ref.addTableMetaDataString("inDegrees", "no")  # radians and metres, as the model's coordinates
    q_ref = np.asarray(job["q_ref"])
    for k, c in enumerate(coords):
        ref.appendColumn(f"{paths[c]}/value", osim.Vector(q_ref[:, k].tolist()))
    track = osim.MocoStateTrackingGoal("tracking", 1.0)
    track.setReference(osim.TableProcessor(ref))
    for k, c in enumerate(coords):
        track.setWeightForState(f"{paths[c]}/value", 1.0 / job["sigma"][k] ** 2)
    problem.addGoal(track)
    problem.addGoal(osim.MocoControlGoal("effort", job["effort"]))

    solver = study.initCasADiSolver()
    solver.set_num_mesh_intervals(len(t) - 1)
    solver.set_transcription_scheme("trapezoidal")
    solver.set_multibody_dynamics_mode("implicit")
    solver.set_implicit_multibody_acceleration_bounds(
        osim.MocoBounds(-job["acceleration_bound"], job["acceleration_bound"]))
    solver.set_optim_convergence_tolerance(job["tol"])
    solver.set_optim_constraint_tolerance(job["tol"])
    solver.set_optim_max_iterations(job["max_iterations"])
    solver.set_optim_ipopt_print_level(job["print_level"])
    guess = solver.createGuess("bounds")
    if guess.getNumTimes() != len(t):
        raise RuntimeError(f"Moco's guess has {guess.getNumTimes()} times, expected {len(t)}")
    q0, qd0 = np.asarray(job["q0"]), np.asarray(job["qd0"])
    for k, c in enumerate(coords):
        guess.setState(f"{paths[c]}/value", osim.Vector(q0[:, k].tolist()))
        guess.setState(f"{paths[c]}/speed", osim.Vector(qd0[:, k].tolist()))
    for name in guess.getControlNames():
        guess.setControl(name, osim.Vector(len(t), 0.0))
    solver.setGuess(guess)

    started = time.perf_counter()
    solution = study.solve()
    wall = time.perf_counter() - started
    converged = bool(solution.success())
    status = solution.getStatus()
    if not converged:
        solution.unseal()
    times = np.asarray(solution.getTimeMat()).ravel()

    def on_nodes(values) -> np.ndarray:
        return np.interp(t, times, np.asarray(values).ravel())

    q = np.column_stack([on_nodes(solution.getStateMat(f"{paths[c]}/value")) for c in coords])
    qd = np.column_stack([on_nodes(solution.getStateMat(f"{paths[c]}/speed")) for c in coords])
    derivatives = list(solution.getDerivativeNames())
    qdd = np.column_stack([on_nodes(solution.getDerivativeMat(next(d for d in derivatives if d.startswith(paths[c] + "/"))))
                           for c in coords])
    tau = np.column_stack([np.interp(t, times, np.asarray(solution.getControlMat(f"/forceset/tau_{c}")).ravel()) * s
                           for c, s in zip(coords, job["scale"])])
    result = {"solver": f"OpenSim Moco {osim.GetVersion()} (MocoCasADiSolver: finite differences, "
                        f"{solver.get_optim_hessian_approximation()} Hessian, threads on every core)",
              "status": status, "converged": converged, "iterations": int(solution.getNumIterations()),
              "wall_s": wall, "solver_duration_s": float(solution.getSolverDuration()),
              "objective": float(solution.getObjective()), "q": q.tolist(), "qd": qd.tolist(), "qdd": qdd.tolist(),
              "tau": tau.tolist()}
    (folder / "moco_result.json").write_text(json.dumps(result))
    return 0


# ============================================================================ comparing

def tracking_error(data: dict, q: np.ndarray) -> tuple[float, float]:
    """RMS error over nodes and coordinates: rotations in deg, pelvis translations in mm."""
    coords = data["coordinates"]
    trans = [coords.index(c) for c in TRANSLATIONS]
    rot = [k for k in range(len(coords)) if k not in trans]
    e = q - data["q_ref"]
    return (math.degrees(float(np.sqrt(np.mean(e[:, rot] ** 2)))), 1000 * float(np.sqrt(np.mean(e[:, trans] ** 2))))


def dynamics_error(data: dict, r: dict) -> float:
    """Largest |ID(q, qd, qdd, loads) - tau| over the nodes, by kafo-tuner's inverse dynamics, N or N m: whether
    a solution satisfies the dynamics as this model states them (for Moco's: whether both stated the same)."""
    from kafo_tuner.model.dynamics import symbolic_model

    ident = symbolic_model(data["model"]).inverse_dynamics
    W = world_wrenches(data)
    return max(float(np.abs(np.asarray(ident(r["q"][k], r["qd"][k], r["qdd"][k], W[k])).ravel() - r["tau"][k]).max())
               for k in range(len(data["t"])))


def shared_objective(data: dict, q: np.ndarray, tau: np.ndarray) -> float:
    """The objective both state, recomputed here from a solution's nodes (trapezoidal quadrature)."""
    t = data["t"]
    integrand = (((q - data["q_ref"]) / data["sigma"]) ** 2).sum(axis=1) + EFFORT_WEIGHT * ((tau / data["scale"]) ** 2).sum(axis=1)
    return float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(t)))


def report(data: dict, results: list[dict]) -> None:
    """Both solvers' figures side by side, and how far apart their solutions are."""
    coords = data["coordinates"]
    pelvis = [coords.index(c) for c in PELVIS]
    bw = data["model"].body_weight_n
    print(f"\n## Moco peer ({time.strftime('%Y-%m-%d')}): the SCI subject's locked-knee reference {data['reference']}, "
          f"{len(data['t']) - 1} intervals, {data['t'][-1]:.2f} s cycle")
    print("| solver | status | iterations | wall s | s per iteration | objective (its own; recomputed here) | "
          "RMS error deg / mm | peak pelvis residual N / N m | dynamics error N, N m |\n|---|---|---|---|---|---|---|---|---|")
    for r in results:
        rot, trans = tracking_error(data, r["q"])
        res = np.abs(r["tau"][:, pelvis]).max(axis=0)
        print(f"| {r['solver']} | {r['status']} | {r['iterations']} | {r['wall_s']:.1f} | "
              f"{r['wall_s'] / max(r['iterations'], 1):.3f} | {r['objective']:.6g}; "
              f"{shared_objective(data, r['q'], r['tau']):.6g} | {rot:.3f} / {trans:.2f} | "
              f"{res[3:].max():.1f} ({res[3:].max() / bw:.3f} BW) / {res[:3].max():.1f} | {dynamics_error(data, r):.2g} |")
    if len(results) == 2:
        a, b = results
        dq = np.abs(a["q"] - b["q"])
        trans = [coords.index(c) for c in TRANSLATIONS]
        rot = [k for k in range(len(coords)) if k not in trans]
        print(f"largest difference between the solutions: {math.degrees(dq[:, rot].max()):.3f} deg, "
              f"{1000 * dq[:, trans].max():.2f} mm; objectives differ by "
              f"{100 * abs(a['objective'] - b['objective']) / max(abs(b['objective']), 1e-12):.2f} %")
        print(f"wall-time ratio Moco / kafo-tuner: {b['wall_s'] / a['wall_s']:.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--intervals", type=int, default=28, help="uniform mesh intervals over the cycle (default 28, "
                                                              "the coarse reference's)")
    ap.add_argument("--tol", type=float, default=1e-4, help="IPOPT's tolerance and constraint tolerance, both")
    ap.add_argument("--max-iterations", type=int, default=3000)
    ap.add_argument("--only", choices=("kafo", "moco"), default=None, help="solve one side only")
    ap.add_argument("--moco-child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.moco_child:
        return _moco_child(a.moco_child)
    if a.intervals < 5 or a.tol <= 0:
        # OpenSim splines the external loads through GCVSpline, which needs 6 or more nodes (with fewer it logs
        # an error per column and its solver waits for ever)
        ap.error("--intervals must be at least 5 and --tol positive")
    data = problem_data(a.intervals)
    results = []
    if a.only != "moco":
        print("solving with kafo-tuner's transcription ...", file=sys.stderr, flush=True)
        results.append(solve_kafo(data, a.tol, a.max_iterations))
    if a.only != "kafo":
        print("solving with OpenSim Moco (its own process) ...", file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory(prefix="kafo-moco-peer-") as folder:
            results.append(solve_moco(moco_job(data, Path(folder), a.tol, a.max_iterations)))
    report(data, results)
    return 0 if all(r["converged"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
