"""``kafo-tuner sweep``: a headless sweep of knee settings, written as JSON, CSV and an HTML dashboard."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import TextIO

from .gait import add_gait_args, formulation_from_args, observed_from_args
from .main import EXIT_FAILED, _add_subject_args, add_settings_args, settings_from_args, subject_and_device, writable_dir
from ..study.sweep import MESHES, spread_text


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` sub-command."""
    p = subparsers.add_parser(
        "sweep", help="predict the locked knee and every knee setting of a grid; write results and a dashboard",
        description="Predict locked-knee walking, then walking for every combination of the given knee-trajectory "
                    "values (parameters not given keep their defaults). Writes sweep.json, sweep.csv and "
                    "dashboard.html (self-contained) to --out.")
    _add_subject_args(p)
    k = p.add_argument_group("knee settings (lists of values; the grid is their product)")
    k.add_argument("--ka", type=float, nargs="+", default=None, metavar="DEG",
                   help="maximum knee flexion k_a, degrees (default 20 30 40 50)")
    k.add_argument("--ks", type=float, nargs="+", default=None, metavar="K_S", help="peak displacement k_s")
    k.add_argument("--kw", type=float, nargs="+", default=None, metavar="K_W", help="peak width k_w")
    k.add_argument("--tc", type=float, nargs="+", default=None, metavar="SEC", help="flexion-extension time t_c, s")
    left = p.add_argument_group("left leg (only to give the left knee its own trajectory; the lists above are then "
                                "the right leg's)")
    for flag, meta, text in (("ka", "DEG", "k_a, degrees"), ("ks", "K_S", "k_s"), ("kw", "K_W", "k_w"),
                             ("tc", "SEC", "t_c, s")):
        left.add_argument(f"--left-{flag}", type=float, nargs="+", default=None, metavar=meta,
                          help=f"left knee's {text}")
    p.add_argument("--pattern", default="four_point_alternating", help="crutch pattern (default four_point_alternating)")
    add_settings_args(p, MESHES, sweep=True)
    p.add_argument("--out", required=True, help="output directory (created)")
    add_gait_args(p)
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1: this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on this Dask scheduler, one task each")
    p.add_argument("--cache-dir", default=None, help="results cache (default KAFO_CACHE_DIR or ~/.cache/kafo-tuner)")
    p.add_argument("--min-clearance", type=float, default=2.0, metavar="CM",
                   help="warn below this foot clearance, cm (default 2)")
    p.add_argument("--no-files", action="store_true", help="do not write each prediction's .mot/.sto")
    p.set_defaults(func=cmd_sweep)


class ProgressBar:
    """A one-line text progress bar on a terminal, plain lines otherwise."""

    def __init__(self, stream: TextIO | None = None, width: int = 30) -> None:
        self.stream, self.width = stream if stream is not None else sys.stderr, width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.started = time.monotonic()

    def __call__(self, event) -> None:
        """Redraw for a ``SweepEvent``."""
        frac = event.done / max(1, event.total)
        bar = "#" * round(frac * self.width) + "-" * (self.width - round(frac * self.width))
        elapsed = time.monotonic() - self.started
        if event.kind == "finished":
            s = event.setting
            note = f"{s.label}: {s.status}" + (f", {len(s.warnings)} warning(s)" if s.warnings else "")
            note += " (cached)" if s.from_cache else ""
            note += f" ({s.error})" if s.error and s.status in ("not_converged", "infeasible") else ""
        elif event.kind == "started":
            note = f"solving {event.label}"
        else:
            note = f"solving {event.label}, iteration {event.iteration}"
        line = f"[{bar}] {event.done}/{event.total} predictions {elapsed:5.0f} s  {note}"
        if self.tty:
            self.stream.write("\r" + line[:118].ljust(118))
            if event.kind == "finished" and event.done == event.total:
                self.stream.write("\n")
        elif event.kind != "iteration":
            self.stream.write(line + "\n")
        self.stream.flush()


def cmd_sweep(args: argparse.Namespace) -> int:
    """Validate, sweep, write the files, print the recommendation."""
    from ..study.dashboard import dashboard_html
    from ..model.crutch_model import build_model
    from ..gait.patterns import load_pattern
    from ..study.results_store import ResultStore
    from ..study.sweep import SweepGrid, Thresholds, make_runner, require_valid, sweep, write_csv

    subject, device = subject_and_device(args)
    given = {"k_a": args.ka, "k_s": args.ks, "k_w": args.kw, "t_c": args.tc}
    request = {k: v for k, v in given.items() if v is not None} or {"k_a": [20, 30, 40, 50]}
    left = {"k_a": args.left_ka, "k_s": args.left_ks, "k_w": args.left_kw, "t_c": args.left_tc}
    if any(v is not None for v in left.values()):
        request["left"] = {k: v for k, v in left.items() if v is not None}
    grid = SweepGrid.model_validate(request)
    require_valid(grid)
    settings = settings_from_args(args)  # bad settings or a missing HSL library: exit 2 before any solve
    if settings.symmetric and grid.per_leg:
        raise ValueError("--symmetric takes one knee trajectory for both legs: drop the --left-* options")
    observed, formulation = observed_from_args(args), formulation_from_args(args)
    load_pattern(args.pattern)  # ValueError listing the known patterns
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be at least 1")
    thresholds = Thresholds(clearance_min_m=args.min_clearance / 100.0)
    cache_dir = writable_dir(args.cache_dir, "--cache-dir") if args.cache_dir else None
    out = writable_dir(args.out, "--out")
    if cache_dir is not None:
        os.environ["KAFO_CACHE_DIR"] = str(cache_dir)  # references and workers too
    store = ResultStore()
    runner = make_runner(args.workers, args.scheduler)
    print(f"kafo-tuner sweep: {grid.size} setting(s) + locked knee, {settings.describe()}, "
          + (f"Dask scheduler {args.scheduler}" if args.scheduler else f"{args.workers} worker(s)")
          + f"; cache {store.root}", file=sys.stderr)
    try:
        result = sweep(subject, device, grid, pattern=args.pattern, settings=settings, progress=ProgressBar(),
                       runner=runner, store=store, thresholds=thresholds, observed=observed, formulation=formulation)
    finally:
        if hasattr(runner, "close"):
            runner.close()
    (out / "sweep.json").write_text(json.dumps(result.model_dump(mode="json"), indent=1), encoding="utf-8")
    write_csv(result, out / "sweep.csv")
    predictions = {}
    for s in [result.baseline, *result.settings]:
        if s.prediction_id and s.status in ("solved", "not_converged", "infeasible"):
            pred = store.load_prediction(s.prediction_id)
            if pred is not None:
                predictions[s.label] = pred
    if not args.no_files and predictions:
        folder = out / "predictions"
        folder.mkdir(exist_ok=True)
        for s in [result.baseline, *result.settings]:
            if s.label in predictions:
                stem = "locked" if s.index is None else f"setting_{s.index}"
                predictions[s.label].write_mot(str(folder / f"{stem}.mot"))
                predictions[s.label].write_sto(str(folder / f"{stem}.sto"))
    (out / "dashboard.html").write_text(dashboard_html(result, predictions, build_model(subject, device)),
                                        encoding="utf-8")
    _print_summary(result)
    print(f"wrote {out / 'sweep.json'}, {out / 'sweep.csv'}, {out / 'dashboard.html'}")
    return 0 if predictions else EXIT_FAILED


def _print_summary(result) -> None:
    print(f"{'setting':<28}{'status':<15}{'clear R/L cm':>14}{'stride m':>10}{'cad /min':>10}"
          f"{'hipROM R/L':>13}{'knee Nm':>9}  warnings")
    for s in [result.baseline, *result.settings]:
        m = s.measures
        vals = (f"{100 * m.foot_clearance_m.right:6.1f}/{100 * m.foot_clearance_m.left:<5.1f}{m.stride_length_m:>10.3f}"
                f"{m.cadence_steps_per_min:>10.1f}{m.hip_flexion_rom_deg.right:>7.1f}/{m.hip_flexion_rom_deg.left:<5.1f}"
                if m else f"{'-':>14}{'-':>10}{'-':>10}{'-':>13}")
        peak = f"{s.knee_peak_torque_nm:9.1f}" if s.knee_peak_torque_nm is not None else f"{'-':>9}"
        print(f"{s.label:<28}{s.status:<15}{vals}{peak}  {'; '.join(w.message for w in s.warnings)}")
        if s.starts:
            print(f"{'':<4}{spread_text(s)}")
        if s.bound_limited:
            print(f"{'':<4}decided by a bound of the formulation, not the model: {', '.join(s.bound_limited)}")
    rec = result.recommendation
    if rec.indistinguishable:
        print(f"\nindistinguishable within the model's uncertainty: {', '.join(rec.indistinguishable)}")
    print(f"\nrecommendation: {rec.label or 'none'} — {rec.reason}\nrule: {rec.rule}")
