"""Trajectories between collocation nodes: piecewise cubic Hermite through values and rates.

The collocation defines each state by its node values and its rate (q by q-dot, q-dot by q-ddot,
...), so the natural curve between nodes is the cubic Hermite interpolant (scipy's
``CubicHermiteSpline``). Measures read off it, and meshes interpolated onto one another with it,
do not depend on where the nodes happen to fall.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicHermiteSpline


def hermite(t_nodes: np.ndarray, values: np.ndarray, rates: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Values at ``t_query`` of the cubic Hermite curve through ``values`` with slopes ``rates`` (rows = nodes)."""
    return CubicHermiteSpline(np.asarray(t_nodes, float), np.asarray(values, float), np.asarray(rates, float),
                              axis=0)(np.asarray(t_query, float))


def subdivide(t_nodes: np.ndarray, per_interval: int) -> np.ndarray:
    """Node times with ``per_interval - 1`` evenly spaced times inserted in every interval (ends kept)."""
    t = np.asarray(t_nodes, float)
    frac = np.arange(per_interval) / per_interval
    return np.append((t[:-1, None] + frac[None, :] * np.diff(t)[:, None]).ravel(), t[-1])


def repeat_per_interval(flags: np.ndarray, per_interval: int) -> np.ndarray:
    """A per-node schedule (node k holds for interval k; the last node is the cycle end) on subdivided times."""
    f = np.asarray(flags)
    return np.append(np.repeat(f[:-1], per_interval), f[-1])
