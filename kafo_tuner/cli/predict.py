"""``kafo-tuner predict``: one prediction with solver progress; writes .mot, .sto, JSON and an HTML page."""

from __future__ import annotations

import argparse
import json
import sys

from .gait import add_gait_args, formulation_from_args, observed_from_args
from .main import EXIT_FAILED, _add_subject_args, add_settings_args, settings_from_args, subject_and_device, writable_dir
from ..ocp.mesh import MESH_SIZES
from ..study.prediction import Prediction


def register(sub) -> None:
    p = sub.add_parser("predict", help="predict the gait for one knee setting (locked knee without --ka)")
    _add_subject_args(p)
    k = p.add_argument_group("knee trajectory (omit --ka for a locked knee)")
    k.add_argument("--ka", type=float, default=None, help="maximum knee flexion, degrees")
    k.add_argument("--ks", type=float, default=None, help="peak displacement (default: device default)")
    k.add_argument("--kw", type=float, default=None, help="peak width (default: device default)")
    k.add_argument("--tc", type=float, default=None, help="flexion-extension duration, s")
    p.add_argument("--pattern", default="four_point_alternating", help="crutch pattern name")
    add_settings_args(p, MESH_SIZES)
    p.add_argument("--out", default="results", help="output directory")
    add_gait_args(p)
    p.set_defaults(func=cmd_predict)


def knee_from_args(args: argparse.Namespace):
    """KneeTrajectory from --ka/--ks/--kw/--tc (None when --ka is not given)."""
    from ..gait.knee import KneeTrajectory

    if args.ka is None:
        if any(v is not None for v in (args.ks, args.kw, args.tc)):
            raise ValueError("--ks/--kw/--tc need --ka (omit all four for a locked knee)")
        return None
    fields = {"k_a": args.ka, "k_s": args.ks, "k_w": args.kw, "t_c": args.tc}
    return KneeTrajectory(**{k: v for k, v in fields.items() if v is not None})


def cmd_predict(args: argparse.Namespace) -> int:
    from ..gait.patterns import load_pattern
    from ..study.predict import predict
    from ..study.report import write_report

    subject, device = subject_and_device(args)
    knee = knee_from_args(args)
    load_pattern(args.pattern)  # unknown pattern -> ValueError -> exit 2
    settings = settings_from_args(args)  # bad settings or a missing HSL library -> ValueError -> exit 2
    observed, formulation = observed_from_args(args), formulation_from_args(args)
    out = writable_dir(args.out, "--out")

    def progress(it: int, info: dict) -> None:
        if it % 10 == 0:
            print(f"  iteration {it:4d}  objective {info['objective']:.4g}", file=sys.stderr, flush=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    log(f"predicting {'locked knee' if knee is None else f'k_a={knee.k_a:g} deg'} ({settings.describe()}) ...")
    pred = predict(subject, device, knee, pattern=args.pattern, settings=settings, progress=progress, log=log,
                   observed=observed, formulation=formulation)
    stem = "locked" if knee is None else f"ka{knee.k_a:g}"
    pred.write_mot(out / f"{stem}_kinematics.mot")
    pred.write_sto(out / f"{stem}_ground_reactions.sto")
    pred.write_json(out / f"{stem}.json")
    (out / f"{stem}_summary.json").write_text(json.dumps(pred.summary(), indent=2))
    write_report(pred, out / f"{stem}.html")
    summary = pred.summary()
    print(json.dumps({k: summary[k] for k in ("usable", "status", "iterations", "solve_time_s", "measures",
                                             "knee_peak_torque_nm", "infeasible_reason")}, indent=2))
    print(f"wrote {out}/{stem}_kinematics.mot, {stem}_ground_reactions.sto, {stem}.json, {stem}.html", file=sys.stderr)
    if not pred.usable:
        print(f"prediction is not usable: {_not_usable_reason(pred)}; check={pred.check}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def _not_usable_reason(pred: Prediction) -> str:
    """One line on why a prediction is not usable: infeasible, not converged, or failed the independent check."""
    if pred.infeasible_reason:
        return pred.infeasible_reason
    if not pred.converged:
        return f"the solver did not converge (IPOPT: {pred.status}, {pred.iterations} iterations)"
    return "the independent check failed"
