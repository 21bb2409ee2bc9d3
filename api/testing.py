"""Helpers for tests and benchmarks: run ``kafo-tuner serve`` in a subprocess on 127.0.0.1."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import httpx


def free_port() -> int:
    """An unused TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def prepare_cache(path: Path) -> Path:
    """A results cache directory that shares the user's computed reference cycles (they are slow)."""
    path.mkdir(parents=True, exist_ok=True)
    user_refs = Path.home() / ".cache" / "kafo-tuner" / "references"
    link = path / "references"
    if not link.exists():
        user_refs.mkdir(parents=True, exist_ok=True)
        try:
            link.symlink_to(user_refs, target_is_directory=True)
        except OSError:
            link.mkdir(exist_ok=True)
    return path


class Server:
    """A running ``kafo-tuner serve`` process (its own process group)."""

    def __init__(self, proc: subprocess.Popen, url: str, log: Path) -> None:
        self.proc, self.url, self.log = proc, url, log

    def kill(self) -> None:
        """SIGKILL the server and its worker processes, as a crash would."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGTERM (orderly shutdown), SIGKILL if it does not end in time."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        try:  # worker processes left behind in the group
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def start_server(env: Mapping[str, str], port: int | None = None, log: Path | None = None,
                 timeout_s: float = 90.0, extra_args: tuple[str, ...] = ()) -> Server:
    """Start the service with ``env`` added to this environment; return once /v1/health answers."""
    port = port or free_port()
    log = log or Path(os.environ.get("TMPDIR", "/tmp")) / f"kafo-serve-{port}.log"
    full_env = {**os.environ, **env, "PYTHONUNBUFFERED": "1"}
    fh = open(log, "ab")
    proc = subprocess.Popen([sys.executable, "-m", "kafo_tuner.cli.main", "serve", "--host", "127.0.0.1",
                             "--port", str(port), "--log-level", "warning", *extra_args],
                            env=full_env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    fh.close()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}; log {log}:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{url}/v1/health", timeout=2.0).status_code == 200:
                return Server(proc, url, log)
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    Server(proc, url, log).kill()
    raise RuntimeError(f"server did not answer within {timeout_s} s; log {log}")


@contextmanager
def running_server(env: Mapping[str, str], **kwargs) -> Iterator[Server]:
    """``start_server`` as a context manager that always stops it."""
    server = start_server(env, **kwargs)
    try:
        yield server
    finally:
        server.stop()
