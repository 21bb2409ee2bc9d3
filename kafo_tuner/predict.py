"""``predict``: one crutch-orthosis gait prediction for a subject, device and knee setting.

Workflow (DESIGN.md section 4): reference locked-knee cycle -> hip torque bounds (peak reference
torque / hip capacity) -> this problem, warm-started from the reference or a previous prediction
-> IPOPT -> independent check with Pinocchio -> clinical measures.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Mapping

import numpy as np
import pinocchio as pin

from .knee import (KneeSetting, PerLegKnee, describe_setting, is_locked_setting, knee_for_side,
                   knee_setting_from_dict)
from .measures import measures_between_nodes
from .model import CrutchModel, build_model
from .ocp import (Bounds, DEFAULT_COST, GRF_SLICES, HIPS, KNEES, MESH_SIZES, CrutchOCP, Guess, NodeFunctions, ProblemSpec,
                  build_mesh, coarser_mesh, default_bounds, hermite_midpoints, rates_from_states)
from .patterns import CONTACTS, load_pattern
from .check import (CHECK_LIMITS, _knee_targets, _point_errors, between_node_errors,  # noqa: F401
                    independent_check, infeasibility_evidence, torques_over_bounds)
from .prediction import Prediction
from .reference import ReferenceCycle, get_reference, resample
from .refine import halved_bound_multipliers, halved_constraint_multipliers
from .solve import DEFAULT_TOLERANCE, INFEASIBLE_STATUSES, ProgressFn, solve_ocp, tolerance_options
from .subject import Device, Subject
from .active_bounds import active_bounds, bound_limited
from .formulation import DEFAULT_FORMULATION, Formulation
from .observed import ObservedGait, default_observed
from .template import GaitTargets, gait_targets

# the independent check (CHECK_LIMITS, independent_check, ...) lives in check.py

# IPOPT start for a constant-rate solution refined onto another mesh. Measured (SCI subject, default to
# fine mesh): locked knee 101-302 iterations where the standard start wandered past 250 to 5x the objective
REFINE_START = {"ipopt.mu_init": 1e-3, "ipopt.bound_push": 1e-6, "ipopt.bound_frac": 1e-6}

# A solve refined from a coarser mesh (same setting) whose objective ends this far above the coarser one has
# left that optimum for a worse one. Measured (SCI subject, trapezoidal): where the refinement stayed, the
# objective changed by at most 2 %; where it left (locked knee, fine -> very_fine), +67 %, clearance +68 %.
OBJECTIVE_RISE_LIMIT = 0.10  # then solved once more with the coarser solution's multipliers (refine.py)


_NODE_CACHE: dict[str, NodeFunctions] = {}


def _nodes_for(model: CrutchModel) -> NodeFunctions:
    """Per-model node functions, built once per subject/device in this process."""
    key = model.subject.model_dump_json() + model.device.model_dump_json()
    if key not in _NODE_CACHE:
        _NODE_CACHE[key] = NodeFunctions(model)
    return _NODE_CACHE[key]


# A hip direction the reference barely used (a rotation torque that never changed sign) keeps at least this
# fraction of the other direction's bound: the patient has hip muscles both ways, the reference walk just did
# not call on one of them
HIP_DIRECTION_FLOOR = 0.5


def hip_limits(reference: ReferenceCycle, hip_capacity: float, symmetric: bool = True) -> dict[str, list[float]]:
    """Hip torque bounds per hip coordinate and direction, [lower, upper] N m: the reference's peak in each
    direction divided by the capacity fraction. ``symmetric``: left and right alike (the larger of the two),
    as for a patient whose observed walk is not markedly asymmetric."""
    peaks = {h: [abs(v) for v in reference.hip_peak_torques_nm[h]] for h in HIPS}
    if symmetric:
        for h in HIPS:
            if h.endswith("_r"):
                other = h[:-1] + "l"
                both = [max(a, b) for a, b in zip(peaks[h], peaks[other])]
                peaks[h] = peaks[other] = both
    out = {}
    for h, (neg, pos) in peaks.items():
        floor = HIP_DIRECTION_FLOOR * max(neg, pos)
        out[h] = [-max(neg, floor) / hip_capacity, max(pos, floor) / hip_capacity]
    return out


TRACKING_TERMS = ("track_all", "track_upper_limbs", "track_torques")


def reference_term_scales(locked: CrutchOCP, reference: Guess) -> dict[str, float]:
    """Each effort and regularisation term's cycle mean on the reference, so that each is 1 there; a tracking
    term is 0 on the reference it tracks and keeps its own fixed normaliser (``CrutchOCP._term``): scaled by its
    value there it would weigh a hundred million times more than the rest."""
    values = locked.term_values(locked.pack(reference))
    return {t: (1.0 if t in TRACKING_TERMS else v) for t, v in values.items()}


def phase_tolerance(timing_tolerance: float) -> float:
    """Each phase's duration bound about its share of the observed cycle: the cycle's own freedom and as much
    again for the relative phase durations (at most 60 %)."""
    return min(2.0 * timing_tolerance, 0.6)


def timing_bounds(bounds: Bounds, targets: GaitTargets, tolerance: float) -> Bounds:
    """Stride and mean speed free within the observed walk's values +- ``tolerance``."""
    return replace(bounds, speed_tolerance=tolerance,
                   stride_bounds_m=((1 - tolerance) * targets.stride_m, (1 + tolerance) * targets.stride_m))


def cycle_bounds(targets: GaitTargets, tolerance: float) -> tuple[float, float]:
    """Cycle duration free within the observed walk's +- ``tolerance``, s."""
    return (1 - tolerance) * targets.cycle_s, (1 + tolerance) * targets.cycle_s


def observed_is_asymmetric(observed: ObservedGait | None, threshold: float = 0.25) -> bool:
    """Right and left hip ROM differ by more than ``threshold`` of their mean in the observed walk."""
    rom = None if observed is None else observed.hip_flexion_rom_deg
    return rom is not None and abs(rom.right - rom.left) > threshold * 0.5 * (rom.right + rom.left)


def predict(subject: Subject, device: Device | None = None, knee: KneeSetting = None,
            pattern: str = "four_point_alternating", warm_start: Prediction | None = None, mesh: str = "default",
            progress: ProgressFn | None = None, cost: Mapping[str, float] | None = None,
            reference: ReferenceCycle | None = None, log: Callable[[str], None] = lambda s: None,
            ipopt_options: dict | None = None, collocation: str = "trapezoidal",
            symmetric: bool = False, via_mesh: str | None = None, observed: ObservedGait | None = None,
            formulation: Formulation | None = None) -> Prediction:
    """Predict one gait cycle; ``knee=None`` is the locked knee. Never raises for a solver failure.

    ``observed`` is what is known of the patient's own locked-knee walk: the reference cycle is shaped to it and
    the timing bounds are centred on it (default: ``observed.default_observed``, the study's measured walk for
    the study's SCI subject, else the pattern's typical gait). ``formulation`` chooses the cost and the timing
    freedom (default: the study's, ``formulation.Formulation``); ``cost`` overrides its weights.

    ``knee`` is one ``KneeTrajectory`` for both legs or a ``PerLegKnee`` (a trajectory per leg).

    The result carries ``converged``, ``status`` and the independent ``check`` (check.py); ``infeasible_reason``
    is set only where IPOPT proves local infeasibility (``check.infeasibility_evidence``); any other stop
    (iterations, time, restoration) leaves it None: not converged. ``collocation`` is
    ``"trapezoidal"``, ``"hermite_simpson"`` (each interval's midpoint a collocation point too) or
    ``"constant_rates"`` (jerk and torque rate held over each interval, the states integrated exactly,
    contact also held halfway through each interval; solved from a trapezoidal solution first unless
    ``warm_start`` is a constant-rate one). Without ``warm_start``, a mesh that halves another (``"fine"``,
    ``"very_fine"``) continues from a solution on the coarser one: the locked knee from the coarser
    mesh's locked knee, a knee setting from this mesh's locked knee; an ``ipopt_options`` tolerance tighter
    than the default (``solve.tolerance_options``) is first solved to the default. Earlier solves are listed in
    ``extra["stages"]`` (with their measures) and counted in ``iterations`` and ``solve_time_s``.
    ``symmetric=True`` solves the first half cycle only; the second is its mirror image (``mirror.py``),
    so one knee setting serves both legs and the problem has half the size.
    ``via_mesh`` solves the prediction on that mesh first (from ``warm_start``, or as ``predict`` would
    without one) and starts from its solution: an optimum of the finer mesh brought back to this one.
    """
    device = device or Device()
    staged = None  # the earlier solve this prediction continues from; its work counts as this prediction's
    if via_mesh is not None and via_mesh != mesh:
        # the dense_support locked knee from the reference ends in an optimum with no counterpart on the halved
        # mesh (clearance -24 %); brought back from the halved mesh's solution it ends lower (objective 0.010785
        # against 0.011062) in one that halving moves by 1.2 % (docs/mesh.md)
        log(f"predict: first on the {via_mesh} mesh, then back on the {mesh} mesh from that solution")
        warm_start = predict(subject, device, knee, pattern, warm_start, via_mesh, progress, cost, reference, log,
                             ipopt_options, collocation, symmetric, observed=observed, formulation=formulation)
        staged = warm_start
    coarser = coarser_mesh(mesh)
    if warm_start is None and coarser is not None:
        # the reference is laid out on the default mesh; a finer mesh started from it took 1,242 iterations
        # (locked knee, fine mesh), while the default-mesh solution refined took 73. A knee setting starts from
        # the locked knee of its own mesh, as in a sweep: refining a flexed-knee solution itself wandered.
        start_mesh = coarser if is_locked_setting(knee) else mesh
        log(f"predict: {mesh} mesh, first the locked knee on the {start_mesh} mesh to start from")
        warm_start = predict(subject, device, None, pattern, None, start_mesh, progress, cost, reference, log,
                             ipopt_options, collocation, symmetric, observed=observed, formulation=formulation)
        staged = warm_start
    if warm_start is None and not symmetric and collocation == "trapezoidal" and not isinstance(knee, PerLegKnee):
        # from the reference the full cycle wandered (coarse locked knee: objective 1.4 -> 273 after 380
        # iterations, 6 min); its own half-cycle solution, mirrored, is a whole cycle to start from (docs/performance.md)
        log("predict: full cycle, stage 1: the symmetric half cycle to start from")
        half = predict(subject, device, knee, pattern, None, mesh, progress, cost, reference, log,
                       ipopt_options, collocation, True, observed=observed, formulation=formulation)
        staged = half  # its work is this prediction's either way
        if half.converged:
            warm_start = half
        else:
            log(f"predict: the half cycle did not converge ({half.status}); the full cycle starts from the reference")
    loose_options = _without_tolerance(ipopt_options)
    if warm_start is None and loose_options != (ipopt_options or {}):
        # a tighter tolerance than the default, from the reference: straight to 1e-8 took 751 iterations (locked
        # knee, dense_support, symmetric); to the default 1e-4 first and on from there, 209 + 80
        log("predict: tight tolerance, stage 1: the default tolerance from the reference")
        warm_start = predict(subject, device, knee, pattern, None, mesh, progress, cost, reference, log,
                             loose_options, collocation, symmetric, observed=observed, formulation=formulation)
        staged = warm_start
    if collocation == "constant_rates" and (warm_start is None or warm_start.extra.get("collocation") != collocation):
        # the midpoint contact constraints from a start of nodes only made IPOPT diverge (locked knee from the
        # reference, default mesh); from a trapezoidal solution of the same problem it converges
        log("predict: constant rates, stage 1: a trapezoidal solution to start from")
        warm_start = predict(subject, device, knee, pattern, warm_start, mesh, progress, cost, reference, log,
                             ipopt_options, "trapezoidal", symmetric, observed=observed, formulation=formulation)
        staged = warm_start  # the trapezoidal solve already counts any stage before it
    pat = load_pattern(pattern)
    model = build_model(subject, device)
    nodes = _nodes_for(model)
    observed = observed if observed is not None else default_observed(subject)
    form = formulation or DEFAULT_FORMULATION
    ref = reference or get_reference(model, pat, log=log, nodes=nodes, observed=observed)
    targets = gait_targets(model, pat, observed)
    ref_mesh = build_mesh(pat, targets.cycle_s, None, ref.mesh)
    phase_tol = phase_tolerance(form.timing_tolerance)
    problem_mesh = build_mesh(pat, targets.cycle_s, knee, mesh, phase_tol)
    limits = hip_limits(ref, subject.hip_capacity, symmetric=not observed_is_asymmetric(observed))
    bounds = timing_bounds(default_bounds(model, device.knee_motor_peak_torque_nm, limits), targets,
                           form.timing_tolerance)
    spec = ProblemSpec(problem_mesh, knee, bounds, targets.speed_m_s, targets.stride_m,
                       cost=dict(cost or form.cost), q_track=None, tau_track=None, collocation=collocation,
                       symmetric=symmetric, cost_mode=form.cost_mode,
                       cycle_bounds_s=cycle_bounds(targets, form.timing_tolerance))
    locked_mesh = build_mesh(pat, targets.cycle_s, None, mesh, phase_tol)
    ref_on_mesh = resample(ref.guess, ref_mesh, locked_mesh)
    if collocation == "constant_rates":  # the reference was solved with trapezoidal rates
        ref_on_mesh = rates_from_states(ref_on_mesh, locked_mesh.node_times(ref_on_mesh.durations))
    if set(TRACKING_TERMS) & set(spec.cost):
        spec.q_track, spec.tau_track = ref_on_mesh.q, ref_on_mesh.tau
    ocp = CrutchOCP(model, spec, nodes)

    # term scales from the reference (locked knee, same mesh), so every setting has the same objective
    locked_spec = replace(spec, mesh=locked_mesh, knee=None, symmetric=False)
    # (a whole-cycle problem even for a half-cycle one: a symmetric objective is then the same cycle mean)
    locked = ocp if is_locked_setting(knee) and not symmetric else CrutchOCP(model, locked_spec, nodes)
    ocp.set_term_scales(reference_term_scales(locked, ref_on_mesh))

    start = _initial_guess(warm_start, ref_on_mesh, pat, problem_mesh, targets.cycle_s, collocation)
    x0 = ocp.pack(start)
    log(f"predict: {ocp.x.shape[0]} variables, {ocp.g.shape[0]} constraints, "
        f"knee {describe_setting(knee)}")
    lam_g0, lam_x0 = _warm_multipliers(warm_start, ocp, mesh, collocation)
    if lam_g0 is not None:
        log("predict: warm start with the neighbouring solution's multipliers")
    elif warm_start is not None and warm_start.mesh != mesh:
        log("predict: continuation from a solution on another mesh")
        if collocation == warm_start.extra.get("collocation") == "constant_rates":
            # the start is the same trajectory (exact resampling): a small barrier keeps IPOPT near it.
            # Trapezoidal starts are interpolated, and there IPOPT's standard start did better.
            ipopt_options = {**REFINE_START, **(ipopt_options or {})}
    out = solve_ocp(ocp, x0, progress=progress, options=ipopt_options, lam_g0=lam_g0, lam_x0=lam_x0, log=log)
    refined_from = warm_start if _is_refinement(warm_start, knee, mesh, collocation, symmetric) else None
    retry = None
    if refined_from is not None and out.converged and _objective_rise(refined_from, out.objective) > OBJECTIVE_RISE_LIMIT:
        retry = _retry_with_coarse_multipliers(refined_from, out, model, spec, pat, targets.cycle_s, ocp, nodes, x0,
                                               progress, ipopt_options, log)
    first = out
    if retry is not None and retry.converged and retry.objective < out.objective:
        out = retry
    sol = ocp.whole_cycle(ocp.unpack(out.x))
    result = _assemble(model, ocp, sol, out, subject, device, knee, pattern, mesh, limits,
                       None if observed is None else observed.model_dump(mode="json", exclude={"recording"}))
    if retry is not None:  # both solves are this prediction's work
        other = retry if out is first else first
        result.iterations += other.iterations
        result.solve_time_s += other.solve_time_s
    if refined_from is not None:
        result.extra["refinement"] = refinement_record(refined_from, first, retry, out)
        if result.extra["refinement"]["left_coarser_optimum"]:
            log(f"predict: warning: the {mesh}-mesh solution is a worse optimum than the {refined_from.mesh} mesh's "
                f"(objective {100 * result.extra['refinement']['objective_rise']:+.0f} %)")
    if staged is not None:  # the work of every stage is the prediction's
        result.extra["stages"] = stage_records(staged)
        result.iterations += staged.iterations
        result.solve_time_s += staged.solve_time_s
    return result


def _without_tolerance(options: Mapping | None) -> dict:
    """IPOPT options with any tolerance tighter than the default taken out (the default's stage)."""
    options = dict(options or {})
    tol = options.get("ipopt.tol")
    if tol is None or float(tol) >= DEFAULT_TOLERANCE:
        return options
    return {k: v for k, v in options.items() if k not in tolerance_options(float(tol))}


def _retry_with_coarse_multipliers(coarse: Prediction, out, model: CrutchModel, spec: ProblemSpec, pat,
                                   cycle_s: float, ocp: CrutchOCP, nodes: NodeFunctions, x0: np.ndarray,
                                   progress: ProgressFn | None, options: dict | None, log: Callable[[str], None]):
    """A refined solve left the coarser optimum: solve once more from the same start with the coarser
    solution's multipliers (None when it has none that map). They held the locked knee (fine -> very_fine)
    at +3.7 % where IPOPT's own start ended at +70 % and a small barrier at +540 %; they are not the first
    choice, since default -> fine they moved the measures by 7 % where IPOPT's own start moved them by 2.1 %."""
    lam_g, lam_x = _halved_multipliers(coarse, model, spec, pat, cycle_s, ocp, nodes)
    if lam_g is None:
        return None
    log(f"predict: objective {out.objective:.4g} is {100 * _objective_rise(coarse, out.objective):.0f} % above the "
        f"{coarse.mesh} mesh's; solving again from the same start with its multipliers carried over")
    return solve_ocp(ocp, x0, progress=progress, options=options, lam_g0=lam_g, lam_x0=lam_x)


def _halved_multipliers(coarse: Prediction, model: CrutchModel, spec: ProblemSpec, pat, cycle_s: float,
                        ocp: CrutchOCP, nodes: NodeFunctions) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The coarse solution's multipliers on this problem, when its mesh halves the coarse one (else None)."""
    mult = coarse.extra.get("multipliers") or {}
    if not mult or coarse.mesh not in MESH_SIZES:
        return None, None
    coarse_spec = replace(spec, mesh=build_mesh(pat, cycle_s, knee_setting_from_dict(coarse.knee), coarse.mesh))
    coarse_ocp = CrutchOCP(model, coarse_spec, nodes)
    lam_g, lam_x = np.asarray(mult["lam_g"], float), np.asarray(mult["lam_x"], float)
    if lam_g.shape != (coarse_ocp.g.shape[0],) or lam_x.shape != (coarse_ocp.x.shape[0],):
        return None, None
    try:
        return halved_constraint_multipliers(coarse_ocp, ocp, lam_g), halved_bound_multipliers(coarse_ocp, ocp, lam_x)
    except ValueError:
        return None, None


def _is_refinement(warm_start: Prediction | None, knee: KneeSetting, mesh: str, collocation: str,
                   symmetric: bool = False) -> bool:
    """True when the start is a converged solution of this same problem on another mesh."""
    if warm_start is None or warm_start.mesh == mesh or not warm_start.converged:
        return False
    if bool(warm_start.extra.get("symmetric", False)) != symmetric:
        return False
    same_knee = warm_start.knee == (None if knee is None else knee.model_dump())
    return same_knee and warm_start.extra.get("collocation", "trapezoidal") == collocation \
        and warm_start.extra.get("objective") is not None


def _objective_rise(coarser: Prediction, objective: float) -> float:
    """Relative change of the objective from the coarser solution (each mesh scaled by its own reference)."""
    base = float(coarser.extra["objective"])
    return (objective - base) / abs(base) if base else 0.0


def refinement_record(coarser: Prediction, first, retry, kept) -> dict:
    """How a solve refined from a coarser mesh compares with it; ``left_coarser_optimum`` flags a worse optimum."""
    rise = _objective_rise(coarser, kept.objective)
    return {"from_mesh": coarser.mesh, "objective_from": float(coarser.extra["objective"]),
            "objective": float(kept.objective), "objective_rise": rise,
            "first_objective": float(first.objective), "retried": retry is not None,
            "retry_objective": None if retry is None else float(retry.objective),
            "retry_converged": None if retry is None else bool(retry.converged),
            "left_coarser_optimum": bool(kept.converged and rise > OBJECTIVE_RISE_LIMIT)}


def stage_records(stage: Prediction) -> list[dict]:
    """One record per solve of a staged prediction, in order: its own earlier stages, then itself alone.

    Each keeps its measures, so a fine-mesh prediction shows what its coarser stage predicted."""
    earlier = list(stage.extra.get("stages", []))
    return earlier + [{"mesh": stage.mesh, "knee": describe_setting(knee_setting_from_dict(stage.knee)),
                       "collocation": stage.extra.get("collocation", "trapezoidal"),
                       "symmetric": bool(stage.extra.get("symmetric", False)), "converged": stage.converged,
                       "iterations": stage.iterations - sum(s["iterations"] for s in earlier),
                       "solve_time_s": stage.solve_time_s - sum(s["solve_time_s"] for s in earlier),
                       "objective": stage.extra.get("objective"),
                       "measures": stage.measures.model_dump() if stage.measures is not None else None}]


def _warm_multipliers(warm_start: Prediction | None, ocp: CrutchOCP, mesh_name: str,
                      collocation: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The previous solution's IPOPT multipliers when it was solved on the same problem layout."""
    if warm_start is None or warm_start.mesh != mesh_name or not warm_start.converged:
        return None, None
    if bool(warm_start.extra.get("symmetric", False)) != ocp.spec.symmetric:
        return None, None
    if warm_start.extra.get("collocation", "trapezoidal") != collocation:
        return None, None
    mult = warm_start.extra.get("multipliers") or {}
    lam_g, lam_x = np.asarray(mult.get("lam_g", []), float), np.asarray(mult.get("lam_x", []), float)
    if lam_g.shape != (ocp.g.shape[0],) or lam_x.shape != (ocp.x.shape[0],):
        return None, None
    return lam_g, lam_x


def _guess_of(pred: Prediction) -> Guess:
    """A prediction's nodes (and Hermite-Simpson midpoints, if it has them) as a ``Guess`` (physical units)."""
    mid = pred.extra.get("midpoints")
    return Guess(pred.q, pred.qd, pred.qdd, pred.tau,
                 np.column_stack([np.hstack([pred.grf[c], pred.grf_moments[c]]) if c.startswith("foot") else pred.grf[c]
                                  for c in CONTACTS]),
                 np.asarray(pred.extra.get("jerk", np.zeros_like(pred.q))),
                 np.asarray(pred.extra.get("taud", np.zeros_like(pred.tau))),
                 np.asarray(pred.durations), pred.stride_m,
                 {k: np.asarray(v, float) for k, v in mid.items()} if mid else None)


def _initial_guess(warm_start: Prediction | None, ref_on_mesh: Guess, pat, problem_mesh,
                   cycle_s: float, collocation: str = "trapezoidal") -> Guess:
    """The reference on this mesh, or a previous prediction's nodes, interpolated segment by segment
    when its mesh is laid out otherwise (another mesh, or a swing split differently by another t_c).
    For ``constant_rates`` a start from another scheme gets its rates from its node differences."""
    source = None
    if warm_start is not None and warm_start.mesh in MESH_SIZES:
        source = build_mesh(pat, cycle_s, knee_setting_from_dict(warm_start.knee), warm_start.mesh)
        if len(source.segments) != len(problem_mesh.segments) or source.n_intervals + 1 != warm_start.q.shape[0]:
            source = None
    if source is None:
        g = Guess(**{k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in vars(ref_on_mesh).items()})
    elif [s.n for s in source.segments] == [s.n for s in problem_mesh.segments]:
        g = _guess_of(warm_start)
    else:
        g = resample(_guess_of(warm_start), source, problem_mesh,
                     constant_rates=collocation == warm_start.extra.get("collocation") == "constant_rates")
    if collocation == "constant_rates" and source is not None and warm_start.extra.get("collocation") != collocation:
        g = rates_from_states(g, problem_mesh.node_times(g.durations))
    # durations: keep the guess, but the knee-cycle segments take t_c exactly
    d = np.asarray(g.durations, float).copy()
    for i, seg in enumerate(problem_mesh.segments):
        lo, hi = seg.duration_bounds
        d[i] = min(max(d[i], lo), hi)
    g.durations = d
    return g


def _assemble(model: CrutchModel, ocp: CrutchOCP, sol: Guess, out, subject: Subject, device: Device,
              knee: KneeSetting, pattern: str, mesh_name: str, limits: Mapping[str, list[float]],
              observed_record: dict | None = None) -> Prediction:
    mesh = ocp.spec.mesh
    time = mesh.node_times(sol.durations)
    stance = {c: mesh.node_stance(c) for c in CONTACTS}
    grf, moments, points = {}, {}, {}
    for c in CONTACTS:
        sl = GRF_SLICES[c]
        grf[c] = sol.grf[:, sl.start:sl.start + 3]
        side = c[-1]
        if c.startswith("foot"):
            moments[c] = sol.grf[:, sl.start + 3:sl.start + 6]
            points[c] = model.points_positions([model.foot_mid_name(side)], sol.q)[:, 0]
        else:
            tip = model.points_positions([model.crutch_tip_name(side)], sol.q)[:, 0]
            points[c] = tip - np.array([0.0, model.device.crutch_tip_radius_m, 0.0])
            moments[c] = np.zeros_like(tip)
    check = independent_check(model, ocp, sol, time, stance)
    knee_idx = [model.coordinates[6:].index(k) for k in KNEES]
    knee_peak = float(np.max(np.abs(sol.tau[:, knee_idx])))
    crutch_peak = float(max(np.max(grf[c][:, 1]) for c in ("crutch_r", "crutch_l")) / model.body_weight_n)
    measures = None
    try:
        measures = measures_between_nodes(model, time, sol.q, sol.qd, stance)
    except ValueError as err:  # a degenerate cycle: keep the result, say why no measures
        check["measures_error"] = str(err)
    infeasible = None if out.converged else _infeasibility_evidence(out.status, check, device, limits, knee,
                                                                   out.max_violation)
    active = active_bounds(ocp, out.x, out.g) if out.g is not None else []
    contributions = ocp.term_contributions(out.x)
    total = sum(contributions.values())
    cost_terms = {t: {"contribution": v, "share": v / total if total else None} for t, v in contributions.items()}
    return Prediction(
        converged=out.converged, status=out.status, iterations=out.iterations, solve_time_s=out.solve_time_s,
        time=time, q=sol.q, qd=sol.qd, qdd=sol.qdd, tau=sol.tau, grf=grf, grf_moments=moments, grf_points=points,
        stance=stance, check=check, measures=measures, knee=None if knee is None else knee.model_dump(),
        knee_peak_torque_nm=knee_peak, knee_torque_limit_nm=device.knee_motor_peak_torque_nm,
        crutch_peak_load_bw=crutch_peak, hip_torque_limits_nm=dict(limits), subject=subject.model_dump(),
        device=device.model_dump(), pattern=pattern, mesh=mesh_name, durations=np.asarray(sol.durations),
        stride_m=sol.stride_m, infeasible_reason=infeasible, active_bounds=active, bound_limited=bound_limited(active),
        extra={"cost_terms": cost_terms, "cost_mode": ocp.spec.cost_mode, "observed": observed_record,
               "jerk": sol.jerk.tolist(), "taud": sol.taud.tolist(), "objective": out.objective,
               "max_constraint_violation": out.max_violation, "term_scales": ocp.term_scales,
               "collocation": ocp.spec.collocation, "symmetric": ocp.spec.symmetric,
               "midpoints": None if sol.mid is None else {k: v.tolist() for k, v in sol.mid.items()},
               # IPOPT multipliers of the scaled problem: a neighbouring setting warm-starts from them
               "multipliers": {"lam_g": out.lam_g.tolist(), "lam_x": out.lam_x.tolist()}})


_infeasibility_evidence = infeasibility_evidence  # check.py: evidence only where IPOPT proves it
_torques_over_bounds = torques_over_bounds
