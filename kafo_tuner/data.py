"""Where the project's files are: the data under ``models/`` (read here) and the cache of computed results,
references and compiled derivatives (the two deployment paths, each read from the environment here only)."""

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


def cache_root() -> Path:
    """Cache directory: ``$KAFO_CACHE_DIR``, else ``~/.cache/kafo-tuner``."""
    override = os.environ.get("KAFO_CACHE_DIR")
    return Path(override).expanduser() if override else Path.home() / ".cache" / "kafo-tuner"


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
