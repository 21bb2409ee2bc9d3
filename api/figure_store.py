"""Dashboard figures computed once and kept beside the results cache (``<cache>/figures``).

A figure set is keyed by what it is drawn from (a prediction id and its label, or a job id) and
by a digest of ``kafo_tuner/study/dashboard.py``, so a new drawing code draws again. Concurrent requests
for one key wait for the first to finish instead of each computing it.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import tempfile
import threading
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

Figures = dict[str, dict[str, Any]]


@lru_cache(maxsize=1)
def _drawing_version() -> str:
    from kafo_tuner.study import dashboard

    return hashlib.sha256(Path(dashboard.__file__).read_bytes()).hexdigest()[:12]


def write_gzip(path: Path, data: bytes) -> None:
    """``data`` gzipped to ``path`` through a temporary file: a reader sees the whole file or none."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".gz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=5) as gz:
            gz.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_gzip(path: Path) -> bytes | None:
    """The content of a gzipped file, or None if it is absent or unreadable."""
    try:
        with gzip.open(path, "rb") as fh:
            return fh.read()
    except (OSError, EOFError):
        return None


class FigureStore:
    """Figure sets as gzip JSON files, computed at most once per key."""

    def __init__(self, cache_dir: str | os.PathLike[str]) -> None:
        self.root = Path(cache_dir).expanduser() / "figures"
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()

    @staticmethod
    def prediction_key(prediction_id: str, label: str) -> str:
        """Key of one prediction's figures (the label is in their titles)."""
        return f"p/{prediction_id[:2]}/{prediction_id}-{hashlib.sha256(label.encode()).hexdigest()[:8]}"

    @staticmethod
    def job_key(job: Any) -> str:
        """Key of a finished sweep's overview figures (a ``jobs.Job``)."""
        stamp = f"{job.id}/{job.status}/{job.finished_at}"
        return f"j/{job.id}-{hashlib.sha256(stamp.encode()).hexdigest()[:8]}"

    def _path(self, key: str) -> Path:
        return self.root / f"{key}-{_drawing_version()}.json.gz"

    def get_or_make_json(self, key: str, make: Callable[[], Figures]) -> bytes:
        """The stored figures of ``key`` as JSON bytes, made (once, whoever asks meanwhile) if absent."""
        path = self._path(key)
        found = read_gzip(path)
        if found is not None:
            return found
        with self._guard:
            lock = self._locks.setdefault(key, threading.Lock())
        with lock:
            found = read_gzip(path)
            if found is None:
                found = json.dumps(make(), separators=(",", ":"), allow_nan=False).encode("utf-8")
                write_gzip(path, found)
        with self._guard:
            self._locks.pop(key, None)
        return found

    def get_or_make(self, key: str, make: Callable[[], Figures]) -> Figures:
        """The stored figures of ``key``, made if absent (``get_or_make_json`` parsed)."""
        return json.loads(self.get_or_make_json(key, make))

    def response_body(self, key: str, make: Callable[[], Figures]) -> bytes:
        """``{"figures": ...}`` for ``key``, without parsing the stored JSON."""
        return b'{"figures":' + self.get_or_make_json(key, make) + b"}"

    def discard_job(self, job_id: str) -> None:
        """Remove a sweep's overview figures."""
        folder = self.root / "j"
        for old in folder.glob(f"{job_id}-*.json.gz") if folder.is_dir() else ():
            old.unlink(missing_ok=True)

    def discard_prediction(self, prediction_id: str) -> None:
        """Remove a prediction's figures (every label and drawing version)."""
        folder = self.root / "p" / prediction_id[:2]
        for old in folder.glob(f"{prediction_id}-*.json.gz") if folder.is_dir() else ():
            old.unlink(missing_ok=True)
