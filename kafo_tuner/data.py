"""Locating and reading the project's data files under ``models/``."""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

_REPO_MODELS = Path(__file__).resolve().parent.parent / "models"


def models_dir() -> Path:
    """Root of the data directory: ``$KAFO_MODELS_DIR`` if set, else the repository's ``models/``."""
    override = os.environ.get("KAFO_MODELS_DIR")
    return Path(override) if override else _REPO_MODELS


@lru_cache(maxsize=None)
def _load_json_cached(path: str) -> Any:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def load_json(relative: str) -> Any:
    """Parsed JSON of ``models/<relative>`` (cached; callers must not mutate the result)."""
    path = models_dir() / relative
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {path}")
    return _load_json_cached(str(path))
