"""Content-addressed store of predictions: the same request is never solved twice.

A prediction is determined by the subject, the device, the knee setting, the crutch pattern, the
mesh and the version of the model and of the formulation. ``request_key`` hashes all of them
(SHA-256 of canonical JSON); the version part includes a digest of the source files and data
files the result depends on, so any change to the model or the problem invalidates old entries.
The warm start is not part of the key: a converged prediction is treated as the answer to its
request whatever initial guess found it.

Entries are gzip-compressed JSON files ``<cache>/results/<key[:2]>/<key>.json.gz`` written
atomically, so several worker processes may share one directory. The cache directory is
``$KAFO_CACHE_DIR`` if set, else ``~/.cache/kafo-tuner`` (the reference cycles live beside, in
``references/``).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

from pydantic import BaseModel

from ..data import cache_root
from ..ocp.settings import SolveSettings

KEY_SCHEMA = "kafo-prediction-key/1"
_PACKAGE_DIR = Path(__file__).resolve().parents[1]  # kafo_tuner/
# Modules that shape only presentation or orchestration (and the command line, cli/, and the packages'
# docstrings, __init__.py); editing them keeps stored results valid.
_NOT_RESULT_DETERMINING = {f"study/{name}.py" for name in (
    "sweep", "sweep_grid", "sweep_results", "sweep_table", "runners", "restarts", "judging", "results_store",
    "dashboard", "report", "decision")}

default_cache_dir = cache_root  # the results cache's root (data.py reads the environment)


def _digest_files(paths: list[Path], root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(paths):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _result_determining(relative: str) -> bool:
    """Whether the module at this path (relative to kafo_tuner/) shapes a stored prediction."""
    return not (relative in _NOT_RESULT_DETERMINING or relative.startswith("cli/") or relative.endswith("__init__.py")
                or "__pycache__" in relative)


@lru_cache(maxsize=1)
def engine_version() -> dict[str, str]:
    """Versions that determine a prediction: package, formulation, digests of code and data."""
    from .. import __version__
    from ..data import models_dir

    try:
        from ..ocp.problem import FORMULATION_VERSION as formulation
    except ImportError:  # the optimal control problem is not installed: nothing to solve anyway
        formulation = "none"
    sources = [p for p in _PACKAGE_DIR.rglob("*.py") if _result_determining(p.relative_to(_PACKAGE_DIR).as_posix())]
    data_root = models_dir()
    data = [p for p in data_root.rglob("*") if p.is_file()] if data_root.is_dir() else []
    return {"package": str(__version__), "formulation": str(formulation),
            "code": _digest_files(sources, _PACKAGE_DIR),
            "data": _digest_files(data, data_root) if data else "none"}


def _plain(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    return value


def request_key(subject: Any, device: Any, knee: Any, pattern: str, settings: SolveSettings | None = None,
                version: Mapping[str, str] | None = None, restarts: bool = False, start: str | None = None,
                observed: Any = None, formulation: Any = None) -> str:
    """SHA-256 (hex) of everything that determines a prediction; ``knee=None`` is the locked knee.

    Of the ``settings``, the mesh and every field that differs from its default enter (``SolveSettings.key_fields``),
    so a default-solved result keeps its key. ``restarts`` marks the best of several starts (``sweep``), ``start``
    one restart's solve (the setting it started from)."""
    payload = {"schema": KEY_SCHEMA, "subject": _plain(subject), "device": _plain(device),
               "knee": _plain(knee), "pattern": pattern,
               "version": dict(version if version is not None else engine_version())}
    payload.update((settings or SolveSettings()).key_fields())
    if restarts:
        payload["restarts"] = True
    if start is not None:
        payload["start"] = start
    if observed is not None:  # the observed walk shapes the reference and centres the timing bounds
        payload["observed"] = _plain(observed)
    if formulation is not None:
        payload["formulation"] = _plain(formulation)
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


class ResultStore:
    """Stored predictions (JSON-safe dicts from ``Prediction.to_dict``) by key, in ``<cache>/results``."""

    def __init__(self, cache_dir: str | os.PathLike[str] | None = None) -> None:
        base = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
        self.root = base / "results"

    def path(self, key: str) -> Path:
        """File that holds (or would hold) the entry ``key``."""
        if len(key) < 8 or not all(c in "0123456789abcdef" for c in key):
            raise ValueError(f"not a result key: {key!r}")
        return self.root / key[:2] / f"{key}.json.gz"

    def __contains__(self, key: str) -> bool:
        return self.path(key).is_file()

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored entry ``{"key", "request", "prediction"}`` or None if absent or unreadable."""
        path = self.path(key)
        try:
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                entry = json.load(fh)
        except (FileNotFoundError, OSError, EOFError, json.JSONDecodeError):
            return None
        return entry if entry.get("key") == key else None

    def get_prediction_dict(self, key: str) -> dict[str, Any] | None:
        """Only the prediction dict of an entry, or None."""
        entry = self.get(key)
        return None if entry is None else entry.get("prediction")

    def load_prediction(self, key: str) -> Any | None:
        """The stored ``Prediction`` object, or None."""
        data = self.get_prediction_dict(key)
        if data is None:
            return None
        from .. import Prediction  # type: ignore[attr-defined]

        return Prediction.from_dict(data)

    def put(self, key: str, prediction: Mapping[str, Any], request: Mapping[str, Any] | None = None) -> Path:
        """Store a prediction dict under ``key`` atomically; returns the file."""
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        entry = {"key": key, "request": dict(request or {}), "prediction": dict(prediction)}
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:12]}-", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=5) as gz:
                gz.write(json.dumps(entry, separators=(",", ":")).encode("utf-8"))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


def cached_predict(subject: Any, device: Any = None, knee: Any = None, pattern: str = "four_point_alternating", *,
                   settings: SolveSettings | None = None, warm_start: Any = None, store: ResultStore | None = None,
                   progress: Any = None) -> Any:
    """``predict`` through the store: read back if this request was solved before, else solve and keep it."""
    from .. import predict  # type: ignore[attr-defined]
    from ..model.subject import Device

    device = device if device is not None else Device()
    settings = settings or SolveSettings()
    store = store or ResultStore()
    key = request_key(subject, device, knee, pattern, settings)
    found = store.load_prediction(key)
    if found is not None:
        return found
    pred = predict(subject, device=device, knee=knee, pattern=pattern, settings=settings, warm_start=warm_start,
                   progress=progress)
    store.put(key, pred.to_dict(), {"subject": _plain(subject), "device": _plain(device), "knee": _plain(knee),
                                    "pattern": pattern, "settings": settings.model_dump(mode="json")})
    return pred
