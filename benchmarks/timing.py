"""Timing helper shared by the benchmark scripts (run from this directory's scripts, which it is beside)."""

from __future__ import annotations

import time
from typing import Callable, Sequence


def seconds_per_call(fn: Callable, args: Sequence, repeats: int) -> float:
    """Mean seconds per call of ``fn(*args)`` over ``repeats`` calls, after one call to warm up."""
    fn(*args)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn(*args)
    return (time.perf_counter() - t0) / repeats
