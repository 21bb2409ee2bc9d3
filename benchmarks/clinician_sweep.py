"""The clinician's sweep, timed from an empty results cache, and whether a preview ranks the settings alike.

For each subject asked for, sweeps k_a (default 20-50 deg) on the given preset (default the clinician path,
every setting from several starts with ``--restarts``) and prints wall time, solves, IPOPT iterations, seconds per
iteration, each prediction's stages and the recommendation. With ``--compare PRESET`` it sweeps the same grid on
that preset as well and prints both rankings of the settings, on scores computed for every converged setting
(eligible or not, so a check that fails everywhere still leaves an order to compare).

    python benchmarks/clinician_sweep.py                                  # SCI subject, clinician path
    python benchmarks/clinician_sweep.py --subject healthy:0.6 new --restarts --workers 2
    python benchmarks/clinician_sweep.py --compare preview --workers 2    # does the preview rank alike?
    python benchmarks/clinician_sweep.py --derivatives compiled --skip-unregularised --workers 2   # the fast path
    python benchmarks/clinician_sweep.py --preset preview --restarts --workers 1 2 --dask   # 1 against 2, pool and Dask

Subjects: ``sci`` (the study's SCI subject, stored reference), ``healthy[:HIP_CAPACITY]`` (the study's healthy
subject, stored reference, another hip capacity), ``new`` (80 kg, 1.80 m, male: no stored reference, so its
reference stage and its compiled derivatives are part of the time, in a fresh ``$KAFO_CACHE_DIR`` each run).
Several ``--workers`` counts are run one after the other, each from an empty cache; ``--dask`` runs each count
on a Dask ``LocalCluster`` too (that many single-threaded worker processes, one prediction per task), as a lab's
cluster would run it. Run it alone on the machine: the figures are wall times.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from kafo_tuner import SolveSettings, Subject
from kafo_tuner.study.decision import COMPONENTS, score_components
from kafo_tuner.study.results_store import ResultStore
from kafo_tuner.study.sweep import make_runner, sweep

SUBJECTS = {"sci": Subject(mass_kg=72.0, height_m=1.72, sex="male"),
            "healthy": Subject(mass_kg=54.0, height_m=1.62, sex="female"),
            "new": Subject(mass_kg=80.0, height_m=1.80, sex="male")}


def subject_of(text: str) -> tuple[str, Subject]:
    """``name[:hip_capacity]`` as a subject."""
    name, _, capacity = text.partition(":")
    if name not in SUBJECTS:
        raise argparse.ArgumentTypeError(f"unknown subject {name!r}; choose {', '.join(SUBJECTS)}")
    subject = SUBJECTS[name]
    return text, subject.model_copy(update={"hip_capacity": float(capacity)}) if capacity else subject


def local_cluster(workers: int):
    """A Dask cluster on this machine: ``workers`` processes of one thread each (a prediction per task)."""
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)


def run(subject: Subject, grid: list[float], settings: SolveSettings, workers: int, cache: Path,
        scheduler: str | None = None):
    """One sweep from an empty cache (on the Dask ``scheduler`` if given); the result and its wall time."""
    runner = make_runner(workers, scheduler)
    t0 = time.perf_counter()

    def progress(event) -> None:
        if event.kind == "finished":
            s = event.setting
            print(f"  [{time.perf_counter() - t0:6.0f} s] {event.label}: {s.status}, {s.iterations} it",
                  file=sys.stderr, flush=True)

    try:
        result = sweep(subject, grid={"k_a": grid}, settings=settings, runner=runner, store=ResultStore(cache),
                       progress=progress)
    finally:
        runner.close()
    return result, time.perf_counter() - t0


def open_scores(result) -> dict[str, float]:
    """Mean % change against the locked knee over the three scored quantities, for every setting with measures."""
    base = result.baseline.measures
    if base is None:
        return {}
    return {s.label: sum(score_components(s.measures, base).values()) / len(COMPONENTS)
            for s in result.settings if s.measures is not None and s.converged}


def _start_text(r) -> str:
    """One start of a setting: where from, status, objective, iterations and time, and whether it was kept or
    failed the check."""
    parts = [f"{r.start}: {r.status}"]
    if r.objective is not None:
        parts.append(f"{r.objective:.5g}")
    parts.append(f"{r.iterations or 0} it, {r.solve_time_s or 0:.0f} s")
    if r.kept:
        parts.append("kept")
    elif r.converged and r.usable is False:
        parts.append("fails the check")
    return ", ".join(parts)


def _check_text(s) -> str:
    """Whether the kept solve passed the dynamic-consistency check (its warning's message when not)."""
    failed = [w.message for w in s.warnings if w.code == "check_failed"]
    return "; ".join(failed) if failed else ("passes" if s.converged else "-")


def report(name: str, result, wall: float) -> None:
    """Wall time, solves, iterations and where they went, and the recommendation."""
    rows = [result.baseline, *result.settings]
    # a setting solved from several starts lists every start (the kept one too); otherwise it is its own one solve
    solves = sum(len(s.starts) or 1 for s in rows)
    iterations = sum(sum(r.iterations or 0 for r in s.starts) if s.starts else s.iterations or 0 for s in rows)
    solve_s = sum(sum(r.solve_time_s or 0 for r in s.starts) if s.starts else s.solve_time_s or 0 for s in rows)
    print(f"\n## {name}: {result.solve_settings.describe()} ({time.strftime('%Y-%m-%d')})")
    print(f"wall {wall:.0f} s; {solves} solves (a staged prediction counts once), {iterations} IPOPT iterations, "
          f"{solve_s:.0f} s in IPOPT, {solve_s / max(iterations, 1):.2f} s per iteration")
    print("| setting | status | iterations | solve s | starts (status, objective, iterations, time) |\n"
          "|---|---|---|---|---|")
    for s in rows:
        starts = "; ".join(_start_text(r) for r in s.starts) or "-"
        print(f"| {s.label} | {s.status} | {s.iterations} | {s.solve_time_s or 0:.0f} | {starts} |")
    print("\n| setting | stride m | cadence /min | clearance R / L cm | hip ROM R / L deg | score % | bound-limited "
          "| check |\n|---|---|---|---|---|---|---|---|")
    scores = open_scores(result)
    for s in rows:
        if s.measures is None:
            continue
        m, iv = s.measures.flat(), s.intervals or {}

        def cell(name: str, unit: float, fmt: str) -> str:
            lo_hi = iv.get(name)
            text = fmt.format(m[name] * unit)
            return text + (f" [{fmt.format(lo_hi[0] * unit)}, {fmt.format(lo_hi[1] * unit)}]" if lo_hi else "")

        print(f"| {s.label} | {cell('stride_length_m', 1, '{:.3f}')} | {cell('cadence_steps_per_min', 1, '{:.1f}')} | "
              f"{cell('foot_clearance_m.right', 100, '{:.2f}')} / {cell('foot_clearance_m.left', 100, '{:.2f}')} | "
              f"{cell('hip_flexion_rom_deg.right', 1, '{:.1f}')} / {cell('hip_flexion_rom_deg.left', 1, '{:.1f}')} | "
              f"{'-' if s.label not in scores else f'{scores[s.label]:+.1f}'} | {', '.join(s.bound_limited) or 'none'} "
              f"| {_check_text(s)} |")
    rec = result.recommendation
    print(f"recommendation: {rec.label} — {rec.reason}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", type=subject_of, nargs="+", default=[subject_of("sci")], metavar="NAME[:CAPACITY]")
    ap.add_argument("--ka", type=float, nargs="+", default=[20, 30, 40, 50])
    ap.add_argument("--preset", default="clinician", choices=("preview", "clinician", "study"))
    ap.add_argument("--restarts", action="store_true", help="several starts per setting (the study preset has them)")
    ap.add_argument("--compare", default=None, choices=("preview", "clinician", "study"),
                    help="also sweep on this preset and compare the rankings")
    ap.add_argument("--workers", type=int, nargs="+", default=[1], help="worker processes; several: one sweep each")
    ap.add_argument("--dask", action="store_true", help="also run each count on a Dask LocalCluster of that size")
    ap.add_argument("--derivatives", default=None, choices=("expanded", "compiled", "auto"),
                    help="the preset's unless given (SolveSettings.derivatives)")
    ap.add_argument("--skip-unregularised", action="store_true", help="SolveSettings.skip_unregularised")
    ap.add_argument("--cache-dir", type=Path, default=None,
                    help="read (and add to) this results cache instead of an empty one: reprints a run's tables; "
                         "the wall time then counts only what was not stored")
    a = ap.parse_args(argv)
    changes = {"restarts": True} if a.restarts else {}
    if a.derivatives:
        changes["derivatives"] = a.derivatives
    if a.skip_unregularised:
        changes["skip_unregularised"] = True
    settings = SolveSettings(preset=a.preset, **changes)
    for name, subject in a.subject:
        if name == "new" and a.cache_dir is None:
            # its reference and compiled derivatives are cached on first use ($KAFO_CACHE_DIR): a fresh directory, so
            # that every run counts them, as a clinic's first sweep of a new patient does (workers inherit it)
            os.environ["KAFO_CACHE_DIR"] = tempfile.mkdtemp(prefix="kafo-clinician-new-")
        for workers in a.workers:
            # empty unless given: every solve (and reference) counted
            cache = a.cache_dir or Path(tempfile.mkdtemp(prefix="kafo-clinician-"))
            result, wall = run(subject, a.ka, settings, workers, cache)
            report(f"{name}, {workers} worker(s)", result, wall)
            if a.dask:
                with local_cluster(workers) as cluster:
                    on_dask, dask_wall = run(subject, a.ka, settings, workers,
                                             Path(tempfile.mkdtemp(prefix="kafo-clinician-")), cluster.scheduler_address)
                report(f"{name}, Dask LocalCluster of {workers}", on_dask, dask_wall)
                print(f"same recommendation on Dask: {on_dask.recommendation.label == result.recommendation.label}")
        if a.compare:  # beside the last count's sweep, sharing its cache (its reference)
            other, other_wall = run(subject, a.ka, SolveSettings(preset=a.compare), a.workers[-1], cache)
            report(f"{name}, {a.compare}", other, other_wall)
            mine, theirs = open_scores(result), open_scores(other)
            order = sorted(mine, key=mine.get, reverse=True)
            their_order = sorted(theirs, key=theirs.get, reverse=True)
            print(f"\nranking, {a.preset}: {' > '.join(f'{k} ({mine[k]:+.1f} %)' for k in order)}")
            print(f"ranking, {a.compare}: {' > '.join(f'{k} ({theirs[k]:+.1f} %)' for k in their_order)}")
            print(f"same order: {order == their_order}; same best: {order[:1] == their_order[:1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
