"""Where the project's files are, and the deployment's environment, read here only: the data under ``models/``,
the cache of computed results, references and compiled derivatives, the site's HSL library and the compiler
flags for the compiled derivatives. How to solve is not here: it is ``settings.SolveSettings``."""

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


HSL_LIBRARY_ENV = "KAFO_HSLLIB"
NODE_CFLAGS_ENV = "KAFO_NODE_CFLAGS"


def hsl_library() -> str:
    """The site's licensed HSL library for IPOPT's HSL solvers: ``$KAFO_HSLLIB``, else ``libhsl.so`` on the
    loader's path."""
    return os.environ.get(HSL_LIBRARY_ENV, "").strip() or "libhsl.so"


def node_cflags() -> tuple[str, ...]:
    """Compiler flags for the compiled node derivatives, ``$KAFO_NODE_CFLAGS`` split (empty: the default's)."""
    return tuple(os.environ.get(NODE_CFLAGS_ENV, "").split())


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
