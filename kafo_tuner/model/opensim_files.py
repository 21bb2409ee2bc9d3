"""OpenSim storage files (``.mot`` / ``.sto``): header, column labels, tab-separated rows."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def write_storage(path: str | Path, name: str, time: np.ndarray, labels: Sequence[str], data: np.ndarray,
                  in_degrees: bool) -> Path:
    """Write an OpenSim 4 storage file with a ``time`` column; returns the path."""
    path = Path(path)
    data = np.asarray(data, float)
    if data.shape != (len(time), len(labels)):
        raise ValueError(f"data shape {data.shape} does not match {len(time)} times x {len(labels)} labels")
    header = [name, "version=1", f"nRows={len(time)}", f"nColumns={len(labels) + 1}",
              f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(["time", *labels])]
    rows = ["\t".join(f"{v:.8g}" for v in (t, *row)) for t, row in zip(time, data)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header + rows) + "\n")
    return path


def parse_storage(text: str) -> tuple[list[str], np.ndarray, bool]:
    """A storage file's text as labels (time first), data and inDegrees (an uploaded file has no path)."""
    lines = text.splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    in_degrees = any(ln.strip().lower() == "indegrees=yes" for ln in lines[:end])
    labels = lines[end + 1].split("\t")
    data = np.array([[float(v) for v in ln.split("\t")] for ln in lines[end + 2:] if ln.strip()])
    return labels, data, in_degrees


def read_storage(path: str | Path) -> tuple[list[str], np.ndarray, bool]:
    """Read a storage file written by ``write_storage`` or OpenSim: labels (time first), data, inDegrees."""
    return parse_storage(Path(path).read_text())
