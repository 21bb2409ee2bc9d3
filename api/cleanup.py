"""Removing jobs: on request (DELETE /v1/sweeps/{id}) and after the retention period."""

from __future__ import annotations

import logging
import threading
from datetime import timedelta

from kafo_tuner.study.results_store import ResultStore

from .figure_store import FigureStore
from .jobs import Job, JobStore, prediction_ids, utcnow
from .recording_store import RecordingStore

log = logging.getLogger("kafo_tuner.api.cleanup")


def remove_job(store: JobStore, results: ResultStore, figures: FigureStore, job_id: str) -> Job | None:
    """Delete a job that is not running, its figures, and the stored predictions no other job names.

    Returns the job as it was (a running one is returned untouched), or None if there is none."""
    job = store.delete(job_id)
    if job is None or job.status == "running":
        return job
    figures.discard_job(job.id)
    own = prediction_ids(job.result)
    if own:
        for pid in own - store.prediction_ids_in_use(exclude=job.id):
            try:
                results.path(pid).unlink(missing_ok=True)
            except (OSError, ValueError):
                log.warning("could not remove stored prediction %s", pid)
            figures.discard_prediction(pid)
    return job


def purge_expired(store: JobStore, results: ResultStore, figures: FigureStore, days: float) -> int:
    """Remove the jobs that finished more than ``days`` ago; returns how many."""
    n = 0
    for job_id in store.finished_before(utcnow() - timedelta(days=days)):
        if remove_job(store, results, figures, job_id) is not None:
            n += 1
    return n


class RetentionThread:
    """Purge expired jobs and uploaded trials at start and then every ``every_s`` seconds, until stopped."""

    def __init__(self, store: JobStore, results: ResultStore, figures: FigureStore, days: float,
                 every_s: float = 3600.0, recordings: RecordingStore | None = None) -> None:
        self._args = (store, results, figures, days)
        self._recordings = recordings
        self._every_s = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="kafo-retention", daemon=True)

    def _loop(self) -> None:
        while True:
            try:
                n = purge_expired(*self._args)
                if n:
                    log.info("removed %d job(s) past the retention period", n)
                if self._recordings is not None and (n := self._recordings.discard_older_than(self._args[3])):
                    log.info("removed %d uploaded trial(s) past the retention period", n)
            except Exception:
                log.exception("retention purge failed")
            if self._stop.wait(self._every_s):
                return

    def start(self) -> None:
        """Run the first purge now, in the background."""
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop."""
        self._stop.set()
        self._thread.join(5.0)
