"""Solver progress reporting: the callback type and the exception that stops a running solve.

Kept apart from ``solve.py`` so light modules (the sweep planner, the service) can use them
without importing CasADi.
"""

from __future__ import annotations

from typing import Callable

ProgressFn = Callable[[int, dict], None]
"""Called once per IPOPT iteration with the iteration number and ``{"objective": f}``."""


class StopSolve(Exception):
    """Raise from a progress function to stop the running solve at this iteration.

    ``solve_ocp`` re-raises it once IPOPT has stopped, so the caller (a cancelled sweep) knows
    the result is not an answer.
    """
