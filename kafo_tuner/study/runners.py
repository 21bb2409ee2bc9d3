"""Where a sweep's predictions run: in this process, in worker processes or on a Dask cluster, one JSON-safe
request each (``solve_request``, which never raises)."""

from __future__ import annotations

import concurrent.futures as cf
import os
import socket
import time
import traceback
from typing import Any, Callable, Mapping, Protocol

from ..ocp.formulation import Formulation
from ..gait.knee import knee_setting_from_dict
from ..gait.observed import ObservedGait
from ..ocp.progress import StopSolve
from ..ocp.settings import SolveSettings
from ..model.subject import Device, Subject

class _Aborted(StopSolve):
    """Raised from the solver's progress callback when the abort marker file exists: IPOPT stops there."""


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return f"dask:{get_worker().address}"
    except (ImportError, ValueError):
        return f"process:{socket.gethostname()}:{os.getpid()}"


def solve_request(payload: Mapping[str, Any],
                  on_iteration: Callable[[int, dict], None] | None = None) -> dict[str, Any]:
    """Solve one prediction from a JSON-safe request; returns its dict or the error (never raises)."""
    marker = payload.get("abort_marker")
    started = time.perf_counter()

    def progress(iteration: int, info: dict) -> None:
        if marker and os.path.exists(marker):
            raise _Aborted()
        if on_iteration is not None:
            on_iteration(iteration, info)

    try:
        from .. import Prediction, predict  # type: ignore[attr-defined]

        subject = Subject.model_validate(payload["subject"])
        device = Device.model_validate(payload["device"])
        knee = knee_setting_from_dict(payload.get("knee"))
        warm = Prediction.from_dict(payload["warm_start"]) if payload.get("warm_start") else None
        settings = SolveSettings.model_validate(payload.get("settings") or {})
        observed = ObservedGait.model_validate(payload["observed"]) if payload.get("observed") else None
        form = Formulation.model_validate(payload["formulation"]) if payload.get("formulation") else None
        pred = predict(subject, device=device, knee=knee, pattern=payload["pattern"], settings=settings,
                       warm_start=warm, progress=progress, observed=observed, formulation=form)
        return {"prediction": pred.to_dict(), "wall_s": time.perf_counter() - started, "worker": _worker_name()}
    except Exception as exc:  # reported per setting, the sweep goes on
        if isinstance(exc, _Aborted) or (marker and os.path.exists(marker)):
            return {"aborted": True, "worker": _worker_name()}
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8),
                "wall_s": time.perf_counter() - started, "worker": _worker_name()}


# ============================================================================ where predictions run

class Runner(Protocol):
    """Somewhere to run ``solve_request`` calls: ``capacity`` at a time."""

    capacity: int

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> Any: ...

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]: ...


class InlineRunner:
    """Solves in the calling process, one at a time (solver iterations are reported)."""

    capacity = 1

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> cf.Future:
        """Run now; return a finished future."""
        fut: cf.Future = cf.Future()
        fut.set_result(solve_request(payload, on_iteration))
        return fut

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """All given futures are already done."""
        return list(futures)

    def close(self) -> None:
        """Nothing to release."""


class PoolRunner:
    """Worker processes on this machine (spawned, so each has its own solver state)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.capacity = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(max_workers=self.capacity, mp_context=mp.get_context("spawn"))

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> cf.Future:
        """Queue one prediction."""
        try:
            return self._pool.submit(solve_request, payload)
        except cf.BrokenExecutor:
            self._pool = self._new_pool()
            return self._pool.submit(solve_request, payload)

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """Futures finished (waits for at least one unless ``timeout`` passes)."""
        done, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def _terminate(self) -> None:
        for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
            proc.terminate()

    def abort(self) -> None:
        """Terminate every running solve of this pool and start fresh workers."""
        old = self._pool
        self._terminate()
        old.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()

    def close(self, kill: bool = False) -> None:
        """Stop the workers (``kill``: terminate running solves too)."""
        if kill:
            self._terminate()
        self._pool.shutdown(wait=not kill, cancel_futures=True)


class DaskRunner:
    """A Dask distributed cluster: one prediction per task."""

    def __init__(self, address: str, timeout_s: float = 20.0) -> None:
        from distributed import Client

        self.address = address
        self.client = Client(address, timeout=timeout_s, set_as_default=False)
        self.capacity = max(1, sum(self.client.nthreads().values()))

    def submit(self, payload: dict[str, Any], on_iteration: Callable[[int, dict], None] | None = None) -> Any:
        """Send one prediction to the cluster."""
        self.capacity = max(1, sum(self.client.nthreads().values()))
        return self.client.submit(solve_request, payload, pure=False)

    def wait_any(self, futures: list[Any], timeout: float | None = None) -> list[Any]:
        """Futures finished (at least one unless ``timeout`` passes); polls, predictions take minutes."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            done = [f for f in futures if f.done()]
            if done or (deadline is not None and time.monotonic() >= deadline):
                return done
            time.sleep(0.1)

    def close(self, kill: bool = False) -> None:
        """Disconnect from the scheduler (the cluster keeps running)."""
        self.client.close()


def make_runner(workers: int | None = None, scheduler: str | None = None) -> Any:
    """Dask if a scheduler address is given, else ``workers`` processes (1 or None: this process)."""
    if scheduler:
        return DaskRunner(scheduler)
    if workers is None or workers == 1:
        return InlineRunner()
    return PoolRunner(workers)
