"""Pool workers die with the service: a SIGKILLed parent leaves no worker behind (no solve), and a service
SIGKILLed mid-solve leaves no worker, loses no job, and the restarted service finishes it (one coarse solve)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx
import pytest

from api.testing import prepare_cache, start_server
from kafo_tuner import Device, KneeTrajectory, SolveSettings, Subject
from kafo_tuner.study.results_store import ResultStore, request_key
from kafo_tuner.study.sweep import DEFAULT_PATTERN

try:
    from kafo_tuner import predict  # noqa: F401

    ENGINE = True
except ImportError:  # pragma: no cover
    ENGINE = False

SCI = {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}
GONE_WITHIN_S = 10.0
SOLVE_TIMEOUT_S = 3000.0  # a first solve of the subject may have to make its reference cycle (busy machine)


def children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = dict(line.split(":\t", 1) for line in (entry / "status").read_text().splitlines() if ":\t" in line)
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid) and not fields.get("State", "").startswith("Z"):
            out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:\t", 1)[1][0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def wait_gone(pids: list[int], timeout_s: float = GONE_WITHIN_S) -> list[int]:
    """The pids still alive after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.2)
    return [p for p in pids if alive(p)]


pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc (Linux)")


def test_a_pool_worker_dies_within_seconds_of_its_parent(tmp_path):
    """The parent holds a worker busy for 10 minutes, then is SIGKILLed; the worker must go within seconds."""
    script = textwrap.dedent("""
        import sys, time
        from api.worker_death import BoundPoolRunner
        runner = BoundPoolRunner(1)
        future = runner._pool.submit(time.sleep, 600)
        while not runner._pool._processes:
            time.sleep(0.05)
        print(*runner._pool._processes, flush=True)
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert workers and all(alive(p) for p in workers)
        time.sleep(1.0)  # the worker is inside its task
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        assert wait_gone(workers) == [], "worker outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.mark.slow  # one real coarse solve, killed and solved again by the restarted service
@pytest.mark.skipif(not ENGINE, reason="prediction engine not available")
def test_sigkill_mid_solve_leaves_no_worker_and_the_restarted_service_finishes_the_job(tmp_path, kafo_cache):
    subject, device = Subject(**SCI), Device()
    base_key = request_key(subject, device, None, DEFAULT_PATTERN, SolveSettings(mesh="coarse"))
    cache = prepare_cache(tmp_path / "cache")  # the setting below is solved here, not read from the shared cache
    if base_key in ResultStore(kafo_cache):  # the locked knee, if another module solved it: one solve, not two
        dst = ResultStore(cache).path(base_key)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ResultStore(kafo_cache).path(base_key), dst)
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_CACHE_DIR": str(cache),
           "KAFO_WORKERS": "1", "KAFO_JOB_LEASE_S": "4"}
    body = {"subject": SCI, "grid": {"k_a": [35]}, "settings": {"mesh": "coarse"}}
    server = start_server(env, log=tmp_path / "serve-1.log")
    try:
        r = httpx.post(f"{server.url}/v1/sweeps", json=body, timeout=10)
        assert r.status_code == 202
        path = r.json()["url"]
        deadline = time.monotonic() + SOLVE_TIMEOUT_S
        while True:
            job = httpx.get(server.url + path, timeout=10).json()
            if job["status"] == "running" and job["progress"]["current"] == "k_a=35 deg":
                break
            assert job["status"] in ("queued", "running") and time.monotonic() < deadline, job
            time.sleep(0.5)
        time.sleep(3.0)  # inside the solve
        workers = children(server.proc.pid)
        assert workers, "no worker process under the service"
        os.kill(server.proc.pid, signal.SIGKILL)  # the service only, as a crash would: not its process group
        server.proc.wait(10)
        assert wait_gone(workers) == [], "a worker outlived the service"
    finally:
        server.stop()
    assert ResultStore(cache).get(request_key(subject, device, KneeTrajectory(k_a=35), DEFAULT_PATTERN,
                                              SolveSettings(mesh="coarse"))) is None  # the setting was not finished before the crash
    server = start_server(env, log=tmp_path / "serve-2.log")
    try:
        deadline = time.monotonic() + SOLVE_TIMEOUT_S
        while True:
            job = httpx.get(server.url + path, timeout=10).json()
            if job["status"] in ("done", "failed", "cancelled"):
                break
            assert time.monotonic() < deadline, job
            time.sleep(1.0)
    finally:
        server.stop()
    assert job["status"] == "done", job
    assert job["attempts"] == 2 and job["progress"]["done"] == job["progress"]["total"] == 2
    assert job["result"]["settings"][0]["status"] in ("solved", "not_converged")
