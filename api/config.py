"""Service configuration from environment variables (documented in the README)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from kafo_tuner.study.results_store import default_cache_dir


def _data_home() -> Path:
    return Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share") / "kafo-tuner"


def default_database_url() -> str:
    """SQLite file under the user's data directory."""
    return f"sqlite:///{_data_home() / 'jobs.db'}"


def _int_env(name: str, default: int, minimum: int = 0) -> int:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r}: expected an integer") from None
    if value < minimum:
        raise ValueError(f"{name}={value}: must be at least {minimum}")
    return value


def _float_env(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r}: expected a number of seconds") from None
    if not value > 0:
        raise ValueError(f"{name}={value}: must be positive")
    return value


def _optional_float_env(name: str) -> float | None:
    raw = os.environ.get(name)
    return None if raw is None or raw.strip() == "" else _float_env(name, 1.0)


def _hosts_env(name: str) -> tuple[str, ...]:
    raw = os.environ.get(name) or ""
    return tuple(h.strip() for h in raw.split(",") if h.strip())


# an uploaded recorded trial (POST /v1/recordings) is a text file, not JSON, and may exceed max_body_bytes
RECORDING_PATH = "/v1/recordings"
MAX_RECORDING_BYTES = 8 * 1024 * 1024  # a 100 Hz IK .mot of one crutch cycle is some 200 KB
RECORDING_TYPES = ("text/plain", "application/octet-stream")

@dataclass(frozen=True)
class Settings:
    """Where jobs are kept, where predictions run, where results are cached; who may use the service."""

    database_url: str = field(default_factory=default_database_url)
    dask_scheduler: str | None = None
    cache_dir: Path = field(default_factory=default_cache_dir)
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    concurrent_jobs: int = 1
    lease_s: float = 30.0
    poll_s: float = 1.0
    tokens: dict[str, str] = field(default_factory=dict)  # client name -> SHA-256 hex of its token; {} = open
    allowed_hosts: tuple[str, ...] = ("*",)  # Host header values served (TrustedHostMiddleware)
    max_active_jobs: int = 4  # queued + running jobs per client
    max_body_bytes: int = 64 * 1024  # request bodies beyond this get 413
    retention_days: float | None = None  # finished jobs older than this are deleted with their results

    @classmethod
    def from_env(cls) -> "Settings":
        """Read KAFO_DATABASE_URL, KAFO_DASK_SCHEDULER, KAFO_CACHE_DIR, KAFO_WORKERS, KAFO_CONCURRENT_JOBS,
        KAFO_JOB_LEASE_S, KAFO_API_TOKEN / KAFO_API_TOKEN_FILE, KAFO_ALLOWED_HOSTS, KAFO_MAX_ACTIVE_JOBS,
        KAFO_MAX_BODY_BYTES, KAFO_RETENTION_DAYS (ValueError on a bad value)."""
        from .access import tokens_from_env

        hosts = _hosts_env("KAFO_ALLOWED_HOSTS")
        return cls(
            database_url=os.environ.get("KAFO_DATABASE_URL") or default_database_url(),
            dask_scheduler=os.environ.get("KAFO_DASK_SCHEDULER") or None,
            cache_dir=default_cache_dir(),
            workers=_int_env("KAFO_WORKERS", os.cpu_count() or 1, minimum=0),
            concurrent_jobs=_int_env("KAFO_CONCURRENT_JOBS", 1, minimum=1),
            lease_s=_float_env("KAFO_JOB_LEASE_S", 30.0),
            tokens=tokens_from_env(),
            allowed_hosts=hosts or ("localhost", "127.0.0.1", "[::1]"),
            max_active_jobs=_int_env("KAFO_MAX_ACTIVE_JOBS", 4, minimum=1),
            max_body_bytes=_int_env("KAFO_MAX_BODY_BYTES", 64 * 1024, minimum=1024),
            retention_days=_optional_float_env("KAFO_RETENTION_DAYS"),
        )

    @property
    def runs_jobs(self) -> bool:
        """False for an API-only instance (KAFO_WORKERS=0 and no Dask scheduler)."""
        return self.workers > 0 or bool(self.dask_scheduler)

    @property
    def open_access(self) -> bool:
        """True when no token is configured: every client is the one client ``default``."""
        return not self.tokens
