"""What each mesh needs between its nodes: the independent check's between-node figures against their bounds.

Solves the default SCI subject's locked knee (and with ``--ka`` that setting from it) on each mesh named, or reads
saved predictions (``Prediction.write_json``), and prints ``check_prediction``'s between-node figures relative to
body weight (forces) and body weight x height (moments, torques), the bound of each (check.BETWEEN_NODE_LIMITS)
whether the check passes and how long the check took (seconds, the second of two runs). "converged" is the clinician preset (dense_swing_fine, symmetric, tolerance 1e-8).
Run: python benchmarks/between_nodes.py [--meshes coarse default converged] [--ka 30] [--save DIR] [--json FILE ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from kafo_tuner import KneeTrajectory, Prediction, SolveSettings, Subject, check_prediction, predict
from kafo_tuner.study.check import BETWEEN_NODE_LIMITS


def _solve(mesh: str, knee, warm):
    """One prediction on a named mesh; ``converged`` is the clinician path's configuration."""
    subject = Subject(mass_kg=72.0, height_m=1.72, sex="male")
    settings = SolveSettings(preset="clinician") if mesh == "converged" else SolveSettings(mesh=mesh)
    return predict(subject, knee=knee, warm_start=warm, settings=settings)


def _row(label: str, pred: Prediction) -> str:
    check_prediction(pred)  # the first builds the model
    started = time.perf_counter()
    check = check_prediction(pred)
    took = time.perf_counter() - started
    between = check["between_nodes"]
    cells = "  ".join(f"{between[k]:>9.4f}" for k in BETWEEN_NODE_LIMITS)
    return f"{label:<28}{pred.q.shape[0] - 1:>6}  {cells}  {'passed' if check['passed'] else 'FAILED':<7}{took:>6.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="*", default=["coarse", "default", "converged"])
    ap.add_argument("--ka", type=float, default=None, help="also this k_a (deg), warm-started from the locked knee")
    ap.add_argument("--save", type=Path, default=None, help="write each solved prediction here as JSON")
    ap.add_argument("--json", nargs="*", type=Path, default=[], help="saved predictions to check instead of solving")
    args = ap.parse_args()
    print(f"{'prediction':<28}{'N':>6}  " + "  ".join(f"{k:>9.9}" for k in BETWEEN_NODE_LIMITS) + "  check    s")
    print(f"{'bound':<28}{'':>6}  " + "  ".join(f"{v:>9.4f}" for v in BETWEEN_NODE_LIMITS.values()))
    for path in args.json:
        print(_row(path.stem, Prediction.from_dict(json.loads(path.read_text()))))
    for mesh in args.meshes if not args.json else []:
        locked = _solve(mesh, None, None)
        runs = [("locked", locked)]
        if args.ka is not None:
            runs.append((f"k_a={args.ka:g}", _solve(mesh, KneeTrajectory(k_a=args.ka), locked)))
        for label, pred in runs:
            print(_row(f"{mesh} {label}" + ("" if pred.converged else " (not converged)"), pred), flush=True)
            if args.save is not None:
                args.save.mkdir(parents=True, exist_ok=True)
                pred.write_json(args.save / f"{mesh}_{label}.json")


if __name__ == "__main__":
    main()
