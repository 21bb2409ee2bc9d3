"""The study's SCI subject on the clinician path, beside the study (seed 004): the validation table.

Runs the locked knee and the k_a 20-50 deg sweep for the study's SCI subject (male, 72 kg, 1.72 m) with its
measured locked-knee walk as the observed gait, every setting from several starts, and prints:

- the locked-knee measures beside the experiment and the study's prediction;
- the sweep beside the study's, with each measure's interval and the bounds that decide any measure;
- which of the study's trends hold, and the recommendation.

    python benchmarks/validation.py                      # the clinician path (see --help)
    python benchmarks/validation.py --mesh dense_support  # a quicker look on the mesh the clinician path halves

Results are cached as a sweep's are (``--cache-dir``, default a fresh temporary directory: solved from scratch).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from kafo_tuner import SolveSettings, Subject
from kafo_tuner.gait.observed import STUDY_SCI_GAIT, ObservedGait
from kafo_tuner.ocp.formulation import Formulation
from kafo_tuner.ocp.problem import DEFAULT_COST
from kafo_tuner.study.results_store import ResultStore
from kafo_tuner.study.sweep import make_runner, sweep

# seed 004, Results: the SCI subject's locked-knee experiment and the study's predictions
EXPERIMENT = {"stride": 0.51, "cadence": 30.23, "clear_r": 3.60, "clear_l": 1.50, "rom_r": 58.0, "rom_l": 54.0}
STUDY_LOCKED = {"stride": 0.51, "cadence": 27.26, "clear_r": 4.82, "clear_l": 4.72, "rom_r": 26.0, "rom_l": 17.0}
STUDY_SWEEP = {"stride": "max 0.54 at 40", "cadence": "max 33.37 at 50", "clear": "max 5.56 / 6.16 at 30",
               "rom": "max 40.09 / 26.31 at 40"}
COLUMNS = (("stride", "stride_length_m", 1.0, "{:.3f}"), ("cadence", "cadence_steps_per_min", 1.0, "{:.1f}"),
           ("clear_r", "foot_clearance_m.right", 100.0, "{:.2f}"), ("clear_l", "foot_clearance_m.left", 100.0, "{:.2f}"),
           ("rom_r", "hip_flexion_rom_deg.right", 1.0, "{:.1f}"), ("rom_l", "hip_flexion_rom_deg.left", 1.0, "{:.1f}"))


def _row(label: str, flat: dict | None, intervals: dict | None = None) -> str:
    if flat is None:
        return f"| {label} | " + " | ".join("-" for _ in COLUMNS) + " |"
    cells = []
    for _, name, unit, fmt in COLUMNS:
        cell = fmt.format(flat[name] * unit)
        if intervals and name in intervals:
            lo, hi = (v * unit for v in intervals[name])
            cell += f" [{fmt.format(lo)}, {fmt.format(hi)}]"
        cells.append(cell)
    return f"| {label} | " + " | ".join(cells) + " |"


def _span(flat: dict, intervals: dict | None, names: tuple[str, ...], combine) -> tuple[float, float, float]:
    """A derived measure (the lower clearance, the summed hip ROM) as (value, low, high) from its parts' values and
    intervals (a part without an interval: its value at both ends)."""
    vals = [flat[n] for n in names]
    lows = [(intervals or {}).get(n, (flat[n], flat[n]))[0] for n in names]
    highs = [(intervals or {}).get(n, (flat[n], flat[n]))[1] for n in names]
    return combine(vals), combine(lows), combine(highs)


def _clear(flat, iv):
    return _span(flat, iv, ("foot_clearance_m.right", "foot_clearance_m.left"), min)


def _rom(flat, iv):
    return _span(flat, iv, ("hip_flexion_rom_deg.right", "hip_flexion_rom_deg.left"), sum)


def _cad(flat, iv):
    return _span(flat, iv, ("cadence_steps_per_min",), sum)


def _stride(flat, iv):
    return _span(flat, iv, ("stride_length_m",), sum)


def _above(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[bool, bool]:
    """Whether a's value is above b's, and whether their intervals say so either way (they do not overlap)."""
    return a[0] > b[0], a[1] > b[2] or a[2] < b[1]


def _best_in(spans: dict[float, tuple[float, float, float]], allowed) -> tuple[bool, bool]:
    """Whether the largest value sits at an allowed k_a, and whether the intervals say so either way: the best's
    interval above every setting's on the other side (the best allowed against the best not allowed)."""
    best = max(spans, key=lambda k: spans[k][0])
    inside = [k for k in spans if allowed(k)]
    outside = [k for k in spans if not allowed(k)]
    if not inside or not outside:
        return bool(inside), True
    a = max(inside, key=lambda k: spans[k][0])
    b = max(outside, key=lambda k: spans[k][0])
    return allowed(best), _above(spans[a], spans[b])[1]


def trends(base: dict, flexed: dict[float, dict], base_iv: dict | None = None,
           flexed_iv: dict[float, dict] | None = None) -> dict[str, tuple[bool, bool]]:
    """The study's published trends, on point values: for each, whether it holds and whether the measures'
    intervals tell it apart from its opposite (False: it holds or fails within the intervals)."""
    ka = sorted(flexed)
    iv = {k: (flexed_iv or {}).get(k) for k in ka}
    clear = {k: _clear(flexed[k], iv[k]) for k in ka}
    stride = {k: _stride(flexed[k], iv[k]) for k in ka}
    rom = {k: _rom(flexed[k], iv[k]) for k in ka}
    cad = {k: _cad(flexed[k], iv[k]) for k in ka}
    base_rom, base_cad = _rom(base, base_iv), _cad(base, base_iv)
    near_40 = lambda k: 30 <= k <= 50 and k != ka[0]  # noqa: E731

    def every(spans, ref):
        pairs = [_above(spans[k], ref) for k in ka]
        holds = all(h for h, _ in pairs)
        # a failure is told apart when some setting is told below; a success when every one is told above
        return holds, all(t for _, t in pairs) if holds else any(t and not h for h, t in pairs)

    return {
        "clearance best at moderate flexion (not at the grid's ends)":
            _best_in(clear, lambda k: k not in (ka[0], ka[-1])),
        "stride best near 40 deg (30-50)": _best_in(stride, near_40),
        "hip ROM best near 40 deg (30-50)": _best_in(rom, near_40),
        "cadence rising with flexion (last above first)": _above(cad[ka[-1]], cad[ka[0]]),
        "every flexed setting above the locked knee in hip ROM": every(rom, base_rom),
        "every flexed setting above the locked knee in cadence": every(cad, base_cad),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default="dense_swing_fine")
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--no-symmetric", action="store_true")
    ap.add_argument("--ka", type=float, nargs="+", default=[20, 30, 40, 50])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-restarts", action="store_true", help="one start per setting (no intervals from starts)")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--subject", nargs=3, default=None, metavar=("MASS", "HEIGHT", "SEX"),
                    help="another subject, with a typical observed gait (the qualitative check)")
    ap.add_argument("--json", default=None, help="write the sweep result here")
    ap.add_argument("--cost", action="append", default=[], metavar="TERM=WEIGHT",
                    help="a cost term's weight on top of the default formulation's (repeatable; 0 drops it)")
    a = ap.parse_args(argv)
    if a.subject:
        subject, observed = Subject(mass_kg=float(a.subject[0]), height_m=float(a.subject[1]), sex=a.subject[2]), None
    else:
        subject, observed = Subject(mass_kg=72.0, height_m=1.72, sex="male"), STUDY_SCI_GAIT
    try:
        settings = SolveSettings(preset="clinician", mesh=a.mesh, symmetric=not a.no_symmetric, tolerance=a.tol,
                                 restarts=not a.no_restarts)
        weights = {term: float(w) for term, _, w in (c.partition("=") for c in a.cost)}
        formulation = Formulation(cost={k: v for k, v in {**DEFAULT_COST, **weights}.items() if v > 0})
    except ValueError as err:
        ap.error(str(err))
    cache = a.cache_dir or tempfile.mkdtemp(prefix="kafo-validation-")
    runner = make_runner(a.workers)
    t0 = time.perf_counter()

    def progress(event) -> None:
        if event.kind == "finished":
            print(f"  [{time.perf_counter() - t0:6.0f} s] {event.label}: {event.setting.status}", file=sys.stderr,
                  flush=True)

    try:
        result = sweep(subject, grid={"k_a": a.ka}, settings=settings, runner=runner, store=ResultStore(Path(cache)),
                       progress=progress, observed=observed, formulation=formulation)
    finally:
        runner.close()
    wall = time.perf_counter() - t0
    if a.json:
        Path(a.json).write_text(json.dumps(result.model_dump(mode="json"), indent=1))
    print(f"\n# {subject.sex}, {subject.mass_kg:g} kg, {subject.height_m:g} m; observed: "
          f"{(observed or ObservedGait(source='typical gait')).source}; mesh {a.mesh}"
          f"{'' if a.no_symmetric else ', symmetric'}, tol {a.tol:g}; cost {formulation.cost}; wall {wall:.0f} s "
          f"({time.strftime('%Y-%m-%d')})\n")
    head = "| | stride m | cadence /min | clearance R cm | clearance L cm | hip ROM R deg | hip ROM L deg |"
    print(head + "\n|---|---|---|---|---|---|---|")
    print(_row("experiment, locked (study)", {n: EXPERIMENT[k] / u for k, n, u, _ in COLUMNS}))
    print(_row("study's prediction, locked", {n: STUDY_LOCKED[k] / u for k, n, u, _ in COLUMNS}))
    base = result.baseline
    print(_row("ours, locked", base.measures.flat() if base.measures else None, base.intervals))
    flexed, flexed_iv = {}, {}
    for s in result.settings:
        print(_row(f"ours, {s.label}", s.measures.flat() if s.measures else None, s.intervals))
        if s.measures is not None and s.parameters is not None:
            flexed[s.parameters["k_a"]], flexed_iv[s.parameters["k_a"]] = s.measures.flat(), s.intervals
    print(f"| study's sweep k_a 20-50 | {STUDY_SWEEP['stride']} | {STUDY_SWEEP['cadence']} | "
          f"{STUDY_SWEEP['clear']} | | {STUDY_SWEEP['rom']} | |")
    print("\nbound-limited measures (an active bound decides them):")
    for s in [base, *result.settings]:
        print(f"  {s.label}: {', '.join(s.bound_limited) or 'none'}; status {s.status}"
              f"{'' if s.converged else ' (not converged)'}")
    if base.measures is not None and flexed:
        held = trends(base.measures.flat(), flexed, base.intervals, flexed_iv)
        print(f"\nstudy trends holding: {sum(h for h, _ in held.values())} of {len(held)} on point values, "
              f"{sum(h and t for h, t in held.values())} told apart by the intervals")
        for name, (ok, told) in held.items():
            print(f"  [{'x' if ok else ' '}] {name}{'' if told else ' (within the intervals)'}")
    rec = result.recommendation
    print(f"\nrecommendation: {rec.label} — {rec.reason}")
    print(f"score intervals: {json.dumps(rec.score_intervals)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
