"""Uploaded recorded trials (OpenSim IK ``.mot``), kept beside the results cache (``<cache>/recordings``).

A trial is read once, on upload, into an ``ObservedGait`` and stored under a digest of it; a sweep request
names it by that id (``SweepRequest.recording``), so the request stays a small JSON body however long the
recording is. The id is a digest of the content: it names the same trial for whoever uploads it.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from pathlib import Path

from kafo_tuner.gait.observed import ObservedGait

from .figure_store import read_gzip, write_gzip

ID_PATTERN = r"^[0-9a-f]{32}$"


class RecordingStore:
    """Recorded trials as gzip JSON files named by their digest."""

    def __init__(self, cache_dir: str | os.PathLike[str]) -> None:
        self.root = Path(cache_dir).expanduser() / "recordings"

    def _path(self, recording_id: str) -> Path:
        if not re.match(ID_PATTERN, recording_id):
            raise ValueError(f"not a recording id: {recording_id[:40]!r}")
        return self.root / f"{recording_id}.json.gz"

    def put(self, gait: ObservedGait) -> str:
        """Store ``gait`` (idempotent); its id."""
        data = gait.model_dump_json().encode("utf-8")
        recording_id = hashlib.sha256(data).hexdigest()[:32]
        path = self._path(recording_id)
        if path.exists():
            path.touch()  # uploaded again: kept for another retention period
        else:
            write_gzip(path, data)
        return recording_id

    def get(self, recording_id: str) -> ObservedGait | None:
        """The stored trial, or None if there is none of that id."""
        data = read_gzip(self._path(recording_id))
        return None if data is None else ObservedGait.model_validate_json(data)

    def discard_older_than(self, days: float) -> int:
        """Remove the trials last uploaded more than ``days`` ago (a queued job holds its own copy); how many."""
        cutoff, n = time.time() - days * 86400.0, 0
        for path in self.root.glob("*.json.gz") if self.root.is_dir() else ():
            try:
                if path.stat().st_mtime < cutoff:
                    path.unlink()
                    n += 1
            except OSError:
                continue
        return n
