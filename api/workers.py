"""Running queued jobs: claim from the job store, sweep on worker processes or a Dask cluster.

One ``JobManager`` per service instance. Its job threads claim jobs (queued ones, and running
ones whose lease expired because their instance died), run ``kafo_tuner.study.sweep`` with a shared
runner — ``PoolRunner`` (KAFO_WORKERS processes) or ``DaskRunner`` (KAFO_DASK_SCHEDULER) — and
write progress and results back. A heartbeat thread renews the leases of the jobs in hand. On an
orderly shutdown the jobs in hand are put back in the queue; after a crash their leases expire
and the worker processes die with the service (``worker_death``).
Every finished prediction is in the results cache, so a resumed job does not solve it again.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from kafo_tuner.study.results_store import ResultStore
from kafo_tuner.study.sweep import DaskRunner, SweepEvent, sweep

from .config import Settings
from .jobs import Job, JobStore
from .schemas import SweepRequest
from .worker_death import BoundPoolRunner

log = logging.getLogger("kafo_tuner.api.workers")


class JobManager:
    """Background threads that run this instance's share of the queued jobs."""

    def __init__(self, store: JobStore, settings: Settings) -> None:
        self.store = store
        self.settings = settings
        self.owner = f"{uuid.uuid4().hex[:12]}"
        self.results = ResultStore(settings.cache_dir)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._runner: Any = None
        self._runner_error: str | None = None
        self._in_hand: dict[str, Path] = {}  # job id -> abort marker
        self._abort_dir = Path(tempfile.mkdtemp(prefix="kafo-abort-"))

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the job threads and the heartbeat."""
        for i in range(self.settings.concurrent_jobs):
            t = threading.Thread(target=self._job_loop, name=f"kafo-job-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        hb = threading.Thread(target=self._heartbeat_loop, name="kafo-heartbeat", daemon=True)
        hb.start()
        self._threads.append(hb)

    def stop(self, timeout_s: float = 20.0) -> None:
        """Stop: abort solves in progress, put the jobs in hand back in the queue, close the runner."""
        self._stop.set()
        self._wake.set()
        with self._lock:
            for marker in self._in_hand.values():
                marker.touch()
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            t.join(max(0.1, deadline - time.monotonic()))
        with self._lock:
            for job_id in list(self._in_hand):
                self.store.release(job_id, self.owner)
            runner, self._runner = self._runner, None
        if runner is not None:
            try:
                runner.close(kill=True)
            except Exception:  # pragma: no cover - best effort at shutdown
                log.exception("closing the runner")
        shutil.rmtree(self._abort_dir, ignore_errors=True)

    def notify(self) -> None:
        """A job was queued: look now instead of at the next poll."""
        self._wake.set()

    @property
    def runner_error(self) -> str | None:
        """Why the runner could not be created (e.g. Dask scheduler unreachable), if so."""
        return self._runner_error

    # ------------------------------------------------------------------ runner
    def _get_runner(self) -> Any:
        with self._lock:
            if self._runner is None:
                try:
                    if self.settings.dask_scheduler:
                        self._runner = DaskRunner(self.settings.dask_scheduler)
                    else:
                        self._runner = BoundPoolRunner(max(1, self.settings.workers))
                    self._runner_error = None
                except Exception as exc:
                    self._runner_error = f"{type(exc).__name__}: {exc}"
                    log.error("cannot start the prediction runner: %s", self._runner_error)
            return self._runner

    # ------------------------------------------------------------------ loops
    def _heartbeat_loop(self) -> None:
        period = max(0.2, self.settings.lease_s / 3.0)
        while not self._stop.wait(period):
            with self._lock:
                ids = list(self._in_hand)
            try:
                self.store.heartbeat(ids, self.owner, self.settings.lease_s)
            except Exception:
                log.exception("lease heartbeat failed")

    def _job_loop(self) -> None:
        while not self._stop.is_set():
            if self._get_runner() is None:
                self._stop.wait(5.0)
                continue
            try:
                job = self.store.claim(self.owner, self.settings.lease_s)
            except Exception:
                log.exception("claiming a job failed")
                job = None
            if job is None:
                self._wake.wait(self.settings.poll_s)
                self._wake.clear()
                continue
            self._run(job)

    def _run(self, job: Job) -> None:
        marker = self._abort_dir / job.id
        marker.unlink(missing_ok=True)
        with self._lock:
            self._in_hand[job.id] = marker
        try:
            self._run_sweep(job, marker)
        except Exception as exc:
            log.exception("job %s failed", job.id)
            self.store.finish(job.id, self.owner, "failed", error=f"{type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self._in_hand.pop(job.id, None)
            marker.unlink(missing_ok=True)

    def _run_sweep(self, job: Job, marker: Path) -> None:
        request = SweepRequest.model_validate(job.request)
        last_check = [0.0, False]

        def cancelled() -> bool:
            now = time.monotonic()
            if now - last_check[0] >= 1.0:
                last_check[0] = now
                last_check[1] = self.store.is_cancel_requested(job.id)
            return last_check[1]

        def should_stop() -> bool:
            return self._stop.is_set() or cancelled()

        def progress(event: SweepEvent) -> None:
            if event.kind == "iteration":
                return
            current = None if event.kind == "finished" else event.label
            self.store.set_progress(job.id, self.owner, event.done, event.total, current)

        result = sweep(request.subject, request.device, request.grid, pattern=request.pattern,
                       settings=request.settings, progress=progress, runner=self._runner, store=self.results,
                       thresholds=request.thresholds, should_stop=should_stop, abort_marker=marker,
                       observed=request.observed, formulation=request.formulation,
                       hard_stop=self.settings.concurrent_jobs == 1 and not self.settings.dask_scheduler)
        if result.cancelled and self._stop.is_set() and not self.store.is_cancel_requested(job.id):
            self.store.release(job.id, self.owner)  # shutting down: resume later, from the cache
            return
        data = result.model_dump(mode="json")
        if result.cancelled:
            self.store.finish(job.id, self.owner, "cancelled", result=data, error="cancelled on request")
        else:
            self.store.finish(job.id, self.owner, "done", result=data)
