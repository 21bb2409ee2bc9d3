"""``predict``: one crutch-orthosis gait prediction for a subject, device and knee setting.

Workflow (DESIGN.md section 4): reference locked-knee cycle -> hip torque bounds (peak reference
torque / hip capacity) -> this problem, warm-started from the reference or a previous prediction
-> IPOPT -> independent check with Pinocchio -> clinical measures.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Mapping

import numpy as np
from ..gait.knee import KneeSetting, PerLegKnee, describe_setting, is_locked_setting, knee_setting_from_dict
from ..gait.measures import measures_between_nodes
from ..model.crutch_model import CrutchModel, build_model
from ..ocp.derivatives import compile_in_background
from ..ocp.problem import (Bounds, GRF_SLICES, HIPS, KNEES, CrutchOCP, Guess, NodeFunctions, ProblemSpec, build_mesh,
                  default_bounds, rates_from_states)
from ..ocp.mesh import Mesh, MeshFor, holds_crutch_stance, locked_start_mesh
from ..gait.patterns import CONTACTS, load_pattern
from .check import (CHECK_LIMITS, _knee_targets, _point_errors, between_node_errors,  # noqa: F401
                    independent_check, infeasibility_evidence, torques_over_bounds)
from .prediction import Prediction
from ..ocp.reference import ReferenceCycle, get_reference, resample
from .refine import (OBJECTIVE_RISE_LIMIT, _halved_multipliers, _is_refinement, _objective_rise,  # noqa: F401
                     refinement_record)
from .starts import _guess_of, _initial_guess, _warm_multipliers  # noqa: F401
from ..ocp.settings import DEFAULT_TOLERANCE, SolveSettings
from ..ocp.solve import INFEASIBLE_STATUSES, ProgressFn, solve_ocp
from ..model.subject import Device, Subject
from ..ocp.active_bounds import active_bounds, bound_limited
from ..ocp.formulation import DEFAULT_FORMULATION, Formulation
from ..gait.observed import ObservedGait, default_observed
from ..ocp.template import GaitTargets, gait_targets

# the independent check (CHECK_LIMITS, independent_check, ...) lives in check.py

# IPOPT start for a constant-rate solution refined onto another mesh. Measured (SCI subject, default to
# fine mesh): locked knee 101-302 iterations where the standard start wandered past 250 to 5x the objective
REFINE_START = {"ipopt.mu_init": 1e-3, "ipopt.bound_push": 1e-6, "ipopt.bound_frac": 1e-6}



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
            pattern: str = "four_point_alternating", *, settings: SolveSettings | None = None,
            warm_start: Prediction | None = None, progress: ProgressFn | None = None,
            cost: Mapping[str, float] | None = None, reference: ReferenceCycle | None = None,
            observed: ObservedGait | None = None, formulation: Formulation | None = None,
            log: Callable[[str], None] = lambda s: None) -> Prediction:
    """Predict one gait cycle; ``knee=None`` is the locked knee. Never raises for a solver failure.

    ``settings`` say how to solve (``settings.SolveSettings``: mesh, scheme, half or whole cycle, tolerance,
    derivatives, linear solver, iteration cap). ``observed`` is what is known of the patient's own locked-knee
    walk: the reference cycle is shaped to it and the timing bounds are centred on it (default:
    ``observed.default_observed``). ``formulation`` chooses the cost and the timing freedom (default: the
    study's); ``cost`` overrides its weights. ``knee`` is one ``KneeTrajectory`` for both legs or a
    ``PerLegKnee``.

    The steps: the start (``warm_start``, or the earlier stages ``_staged_start`` solves first) -> the problem
    on the reference (``_problem``) -> IPOPT -> a retry where a refinement left the coarser optimum -> the
    independent check and the measures (``_assemble``). The result carries ``converged``, ``status`` and the
    ``check`` (check.py); ``infeasible_reason`` is set only where IPOPT proves local infeasibility. Earlier
    stages are listed in ``extra["stages"]`` (with their measures) and counted in ``iterations`` and
    ``solve_time_s``.
    """
    settings = settings or SolveSettings()
    device = device or Device()
    inputs = _Inputs(subject, device, pattern, progress, cost, reference, observed, formulation, log)
    warm_start, staged = _staged_start(inputs, knee, settings, warm_start)
    p = _problem(inputs, knee, settings)
    start = _initial_guess(warm_start, p.ref_on_mesh, p.mesh_for, p.spec.mesh, settings.collocation)
    x0 = p.ocp.pack(start)
    log(f"predict: {p.ocp.x.shape[0]} variables, {p.ocp.g.shape[0]} constraints, knee {describe_setting(knee)}, "
        f"{settings.describe()}")
    lam_g0, lam_x0 = _warm_multipliers(warm_start, p.ocp, settings.mesh, settings.collocation)
    stage_options: dict = {}
    if lam_g0 is not None:
        log("predict: warm start with the neighbouring solution's multipliers")
    elif warm_start is not None and warm_start.mesh != settings.mesh:
        log("predict: continuation from a solution on another mesh")
        if settings.collocation == warm_start.extra.get("collocation") == "constant_rates":
            # the start is the same trajectory (exact resampling): a small barrier keeps IPOPT near it.
            # Trapezoidal starts are interpolated, and there IPOPT's standard start did better.
            stage_options = dict(REFINE_START)
    out = solve_ocp(p.ocp, x0, settings, progress=progress, options=stage_options, lam_g0=lam_g0, lam_x0=lam_x0,
                    log=log)
    fast = None
    if out.derivatives == "compiled" and not out.converged and out.status not in INFEASIBLE_STATUSES:
        # the compiled derivatives agree with CasADi's to round-off but take another path: where theirs stops
        # unconverged, CasADi's from the same start is the fallback (formulation 3: 1,500 iterations against 83)
        log(f"predict: stopped unconverged with compiled derivatives ({out.status}); again with CasADi's own")
        fast, out = out, solve_ocp(p.ocp, x0, settings.but(derivatives="expanded", skip_unregularised=False),
                                   progress=progress, options=stage_options, lam_g0=lam_g0, lam_x0=lam_x0, log=log)
    refined_from = warm_start if _is_refinement(warm_start, knee, settings) else None
    retry = None
    if refined_from is not None and out.converged and _objective_rise(refined_from, out.objective) > OBJECTIVE_RISE_LIMIT:
        retry = _retry_with_coarse_multipliers(refined_from, out, p, x0, settings, stage_options, progress, log)
    first = out
    if retry is not None and retry.converged and retry.objective < out.objective:
        out = retry
    sol = p.ocp.whole_cycle(p.ocp.unpack(out.x))
    result = _assemble(p.model, p.ocp, sol, out, subject, device, knee, pattern, settings.mesh, p.limits,
                       None if p.observed is None else p.observed.model_dump(mode="json", exclude={"recording"}))
    result.extra["settings"] = settings.model_dump(mode="json")
    if retry is not None:  # both solves are this prediction's work
        other = retry if out is first else first
        result.iterations += other.iterations
        result.solve_time_s += other.solve_time_s
    if fast is not None:
        result.extra["compiled_attempt"] = {"status": fast.status, "iterations": fast.iterations,
                                            "solve_time_s": fast.solve_time_s}
        result.iterations += fast.iterations
        result.solve_time_s += fast.solve_time_s
    if refined_from is not None:
        result.extra["refinement"] = refinement_record(refined_from, first, retry, out)
        if result.extra["refinement"]["left_coarser_optimum"]:
            log(f"predict: warning: the {settings.mesh}-mesh solution is a worse optimum than the "
                f"{refined_from.mesh} mesh's (objective {100 * result.extra['refinement']['objective_rise']:+.0f} %)")
    if staged is not None:  # the work of every stage is the prediction's
        result.extra["stages"] = stage_records(staged)
        result.iterations += staged.iterations
        result.solve_time_s += staged.solve_time_s
    return result


@dataclass(frozen=True)
class _Inputs:
    """What a prediction and every one of its stages share: the patient, the devices, the callbacks."""

    subject: Subject
    device: Device
    pattern: str
    progress: ProgressFn | None
    cost: Mapping[str, float] | None
    reference: ReferenceCycle | None
    observed: ObservedGait | None
    formulation: Formulation | None
    log: Callable[[str], None]

    def predict(self, knee: KneeSetting, settings: SolveSettings, warm_start: Prediction | None) -> Prediction:
        """One earlier stage, with the same patient and callbacks."""
        return predict(self.subject, self.device, knee, self.pattern, settings=settings, warm_start=warm_start,
                       progress=self.progress, cost=self.cost, reference=self.reference, observed=self.observed,
                       formulation=self.formulation, log=self.log)


def _staged_start(inputs: _Inputs, knee: KneeSetting, settings: SolveSettings,
                  warm_start: Prediction | None) -> tuple[Prediction | None, Prediction | None]:
    """The start of this prediction and the last earlier stage solved for it (None: none), by the staging policy:
    ``via_mesh`` first on that mesh; a mesh that halves another from the coarser one's solution; a whole cycle
    from its half cycle; a tolerance tighter than the default from the default's; constant rates from a
    trapezoidal solution. Each was measured against the plain start (comments here, docs/performance.md)."""
    log, staged = inputs.log, None
    mesh, via = settings.mesh, settings.via_mesh
    if via is not None and via != mesh:
        # the dense_support locked knee from the reference ends in an optimum with no counterpart on the halved
        # mesh (clearance -24 %); brought back from the halved mesh's solution it ends lower (objective 0.010785
        # against 0.011062) in one that halving moves by 1.2 % (docs/mesh.md)
        log(f"predict: first on the {via} mesh, then back on the {mesh} mesh from that solution")
        warm_start = staged = inputs.predict(knee, settings.but(mesh=via, via_mesh=None), warm_start)
    coarser = locked_start_mesh(mesh)
    if warm_start is None and coarser is not None:
        # the reference is laid out on the default mesh; a finer mesh started from it took 1,242 iterations
        # (locked knee, fine mesh), while the default-mesh solution refined took 73. A knee setting starts from
        # the locked knee of its own mesh, as in a sweep: refining a flexed-knee solution itself wandered.
        # The clinician mesh's locked knee comes from dense_support_fine's, not the mesh it halves (mesh.py).
        start_mesh = coarser if is_locked_setting(knee) else mesh
        log(f"predict: {mesh} mesh, first the locked knee on the {start_mesh} mesh to start from")
        warm_start = staged = inputs.predict(None, settings.but(mesh=start_mesh, via_mesh=None), None)
    if warm_start is None and not settings.symmetric and settings.collocation == "trapezoidal" \
            and not isinstance(knee, PerLegKnee):
        # from the reference the full cycle wandered (coarse locked knee: objective 1.4 -> 273 after 380
        # iterations, 6 min); its own half-cycle solution, mirrored, is a whole cycle to start from (docs/performance.md)
        log("predict: full cycle, stage 1: the symmetric half cycle to start from")
        half = staged = inputs.predict(knee, settings.but(symmetric=True, via_mesh=None), None)
        if half.converged:
            warm_start = half
        else:
            log(f"predict: the half cycle did not converge ({half.status}); the full cycle starts from the reference")
    if warm_start is None and settings.tolerance < DEFAULT_TOLERANCE:
        # a tighter tolerance than the default, from the reference: straight to 1e-8 took 751 iterations (locked
        # knee, dense_support, symmetric); to the default 1e-4 first and on from there, 209 + 80
        log("predict: tight tolerance, stage 1: the default tolerance from the reference")
        warm_start = staged = inputs.predict(knee, settings.but(tolerance=DEFAULT_TOLERANCE, via_mesh=None), None)
    if settings.collocation == "constant_rates" and (warm_start is None
                                                    or warm_start.extra.get("collocation") != "constant_rates"):
        # the midpoint contact constraints from a start of nodes only made IPOPT diverge (locked knee from the
        # reference, default mesh); from a trapezoidal solution of the same problem it converges. The trapezoidal
        # solve already counts any stage before it.
        log("predict: constant rates, stage 1: a trapezoidal solution to start from")
        warm_start = staged = inputs.predict(knee, settings.but(collocation="trapezoidal", via_mesh=None), warm_start)
    return warm_start, staged


@dataclass
class _Problem:
    """This prediction's problem and what was built to state it."""

    model: CrutchModel
    nodes: NodeFunctions
    observed: ObservedGait | None
    limits: dict[str, list[float]]
    spec: ProblemSpec
    ocp: CrutchOCP
    ref_on_mesh: Guess
    mesh_for: MeshFor  # this problem's mesh for another knee setting or mesh name (a start's, a coarser solve's)


def _problem(inputs: _Inputs, knee: KneeSetting, settings: SolveSettings) -> _Problem:
    """The reference (stored, or computed once), the hip bounds from it, the timing bounds about the observed walk,
    and the problem on this mesh with every cost term scaled to 1 on the reference."""
    subject, device = inputs.subject, inputs.device
    pat = load_pattern(inputs.pattern)
    model = build_model(subject, device)
    nodes = _nodes_for(model)
    observed = inputs.observed if inputs.observed is not None else default_observed(subject)
    form = inputs.formulation or DEFAULT_FORMULATION

    def compile_beside() -> None:  # the reference stage needs no compiled derivatives; the solves after it do
        if settings.derivatives == "compiled":
            compile_in_background(nodes, inputs.log)
    ref = inputs.reference or get_reference(model, pat, log=inputs.log, nodes=nodes, observed=observed,
                                            before_computing=compile_beside)
    targets = gait_targets(model, pat, observed)
    ref_mesh = build_mesh(pat, targets.cycle_s, None, ref.mesh)
    phase_tol = phase_tolerance(form.timing_tolerance)

    def mesh_for(k: KneeSetting, name: str) -> Mesh:
        return build_mesh(pat, targets.cycle_s, k, name, phase_tol)
    problem_mesh = mesh_for(knee, settings.mesh)
    limits = hip_limits(ref, subject.hip_capacity, symmetric=not observed_is_asymmetric(observed))
    bounds = timing_bounds(default_bounds(model, device.knee_motor_peak_torque_nm, limits), targets,
                           form.timing_tolerance)
    if not holds_crutch_stance(settings.mesh):
        bounds = replace(bounds, stance_tip_height_m=np.inf)
    spec = ProblemSpec(problem_mesh, knee, bounds, targets.speed_m_s, targets.stride_m,
                       cost=dict(inputs.cost or form.cost), q_track=None, tau_track=None,
                       collocation=settings.collocation, symmetric=settings.symmetric, cost_mode=form.cost_mode,
                       cycle_bounds_s=cycle_bounds(targets, form.timing_tolerance))
    locked_mesh = mesh_for(None, settings.mesh)
    ref_on_mesh = resample(ref.guess, ref_mesh, locked_mesh)
    if settings.collocation == "constant_rates":  # the reference was solved with trapezoidal rates
        ref_on_mesh = rates_from_states(ref_on_mesh, locked_mesh.node_times(ref_on_mesh.durations))
    if set(TRACKING_TERMS) & set(spec.cost):
        spec.q_track, spec.tau_track = ref_on_mesh.q, ref_on_mesh.tau
    ocp = CrutchOCP(model, spec, nodes)
    # term scales from the reference (locked knee, same mesh), so every setting has the same objective
    # (a whole-cycle problem even for a half-cycle one: a symmetric objective is then the same cycle mean)
    locked_spec = replace(spec, mesh=locked_mesh, knee=None, symmetric=False)
    locked = ocp if is_locked_setting(knee) and not settings.symmetric else CrutchOCP(model, locked_spec, nodes)
    ocp.set_term_scales(reference_term_scales(locked, ref_on_mesh))
    return _Problem(model, nodes, observed, limits, spec, ocp, ref_on_mesh, mesh_for)


def _retry_with_coarse_multipliers(coarse: Prediction, out, p: _Problem, x0: np.ndarray, settings: SolveSettings,
                                   stage_options: dict, progress: ProgressFn | None, log: Callable[[str], None]):
    """A refined solve left the coarser optimum: solve once more from the same start with the coarser
    solution's multipliers (None when it has none that map). They held the locked knee (fine -> very_fine)
    at +3.7 % where IPOPT's own start ended at +70 % and a small barrier at +540 %; they are not the first
    choice, since default -> fine they moved the measures by 7 % where IPOPT's own start moved them by 2.1 %."""
    lam_g, lam_x = _halved_multipliers(coarse, p.model, p.spec, p.mesh_for, p.ocp, p.nodes)
    if lam_g is None:
        return None
    log(f"predict: objective {out.objective:.4g} is {100 * _objective_rise(coarse, out.objective):.0f} % above the "
        f"{coarse.mesh} mesh's; solving again from the same start with its multipliers carried over")
    return solve_ocp(p.ocp, x0, settings, progress=progress, options=stage_options, lam_g0=lam_g, lam_x0=lam_x)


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
               "segment_intervals": [seg.n for seg in ocp.spec.mesh.segments],
               "midpoints": None if sol.mid is None else {k: v.tolist() for k, v in sol.mid.items()},
               # IPOPT multipliers of the scaled problem: a neighbouring setting warm-starts from them
               "multipliers": {"lam_g": out.lam_g.tolist(), "lam_x": out.lam_x.tolist()}})


_infeasibility_evidence = infeasibility_evidence  # check.py: evidence only where IPOPT proves it
_torques_over_bounds = torques_over_bounds
