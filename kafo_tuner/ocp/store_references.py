"""Recompute the stored reference cycles of the default subjects, each shaped to its default observed walk
(``observed.default_observed``): ``python -m kafo_tuner.ocp.store_references [NAME ...]``."""

from __future__ import annotations

import sys
import time

from ..data import models_dir
from ..model.crutch_model import build_model
from ..gait.observed import default_observed
from ..gait.patterns import load_pattern
from .reference import make_reference
from ..model.subject import Subject

DEFAULT_SUBJECTS = {
    "sci_male_72kg_172cm": Subject(mass_kg=72.0, height_m=1.72, sex="male"),
    "healthy_female_54kg_162cm": Subject(mass_kg=54.0, height_m=1.62, sex="female"),
}


def main(argv: list[str] | None = None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(DEFAULT_SUBJECTS)
    pattern = load_pattern("four_point_alternating")
    for name in names:
        t0 = time.perf_counter()
        model = build_model(DEFAULT_SUBJECTS[name])
        ref = make_reference(model, pattern, observed=default_observed(model.subject))
        path = models_dir() / "references" / f"{ref.key}.npz"
        ref.save(path)
        print(f"{name}: wrote {path} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
