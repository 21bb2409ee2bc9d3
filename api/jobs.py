"""Persistent sweep jobs in a SQL database (SQLAlchemy; SQLite by default, any URL works).

A job moves queued -> running -> done | failed | cancelled. A running job holds a lease that its
service instance renews; when an instance dies, the lease runs out and any instance (the
restarted one included) claims the job again, so no job is lost. Claims are a conditional UPDATE,
safe with several instances on one database. A job interrupted ``MAX_ATTEMPTS`` times fails.
Each job belongs to the API client that submitted it (``client``: a token's name); the API side
of the store only shows, cancels and deletes a client's own jobs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Iterator

from sqlalchemy import (Boolean, DateTime, Integer, String, Text, create_engine, delete, event, func, inspect,
                        or_, select, text, update)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

STATUSES = ("queued", "running", "done", "failed", "cancelled")
FINAL = ("done", "failed", "cancelled")
MAX_ATTEMPTS = 3


def utcnow() -> datetime:
    """Naive UTC now (stored naive; SQLite keeps no zone)."""
    return datetime.now(timezone.utc).replace(tzinfo=None)


class Base(DeclarativeBase):
    """Declarative base of the job tables."""


class JobRow(Base):
    """One sweep job."""

    __tablename__ = "kafo_jobs"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    status: Mapped[str] = mapped_column(String(16), index=True)
    request_json: Mapped[str] = mapped_column(Text)
    result_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    progress_done: Mapped[int] = mapped_column(Integer, default=0)
    progress_total: Mapped[int] = mapped_column(Integer, default=0)
    current: Mapped[str | None] = mapped_column(String(200), nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    owner: Mapped[str | None] = mapped_column(String(64), nullable=True)  # the service instance running it
    client: Mapped[str] = mapped_column(String(64), index=True, default="default")  # who submitted it
    lease_until: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, index=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    updated_at: Mapped[datetime] = mapped_column(DateTime)


@dataclass(frozen=True)
class Job:
    """A snapshot of a job row, detached from the database session."""

    id: str
    status: str
    client: str
    request: dict[str, Any]
    result: dict[str, Any] | None
    error: str | None
    done: int
    total: int
    current: str | None
    cancel_requested: bool
    attempts: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    updated_at: datetime

    @classmethod
    def of(cls, row: JobRow, with_payload: bool = True) -> "Job":
        """Snapshot of a row (``with_payload=False`` skips parsing request and result)."""
        return cls(id=row.id, status=row.status, client=row.client or "default",
                   request=json.loads(row.request_json) if with_payload else {},
                   result=json.loads(row.result_json) if with_payload and row.result_json else None,
                   error=row.error, done=row.progress_done, total=row.progress_total, current=row.current,
                   cancel_requested=bool(row.cancel_requested), attempts=row.attempts,
                   created_at=row.created_at, started_at=row.started_at, finished_at=row.finished_at,
                   updated_at=row.updated_at)


def make_engine(url: str) -> Engine:
    """Engine for ``url``; SQLite files get their folder created, WAL journaling and a busy timeout."""
    if url.startswith("sqlite"):
        path = url.split(":///", 1)[1] if ":///" in url else ""
        if path and path != ":memory:":
            db = Path(path).expanduser()
            db.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            if not db.exists():  # created readable by its owner only (SQLite gives -wal/-shm the same mode)
                os.close(os.open(db, os.O_CREAT | os.O_WRONLY, 0o600))
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30},
                               pool_size=20, max_overflow=20)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True)


def prediction_ids(result: dict[str, Any] | None) -> set[str]:
    """Prediction ids a stored sweep result refers to (baseline and settings)."""
    out: set[str] = set()
    for s in [(result or {}).get("baseline") or {}, *((result or {}).get("settings") or [])]:
        if isinstance(s, dict) and s.get("prediction_id"):
            out.add(str(s["prediction_id"]))
    return out


class QuotaExceeded(Exception):
    """A client already has as many queued and running jobs as it may."""

    def __init__(self, active: int, limit: int) -> None:
        super().__init__(f"{active} jobs queued or running; at most {limit} per client")
        self.active, self.limit = active, limit


def _add_missing_columns(engine: Engine) -> None:
    """Columns added since a database was created (``client``): ALTER TABLE, old jobs go to ``default``."""
    columns = {c["name"] for c in inspect(engine).get_columns(JobRow.__tablename__)}
    if "client" not in columns:
        with engine.begin() as conn:
            conn.execute(text(f"ALTER TABLE {JobRow.__tablename__} ADD COLUMN client VARCHAR(64) "
                              "NOT NULL DEFAULT 'default'"))


class JobStore:
    """Create, list, claim, update, cancel and delete jobs."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = make_engine(url)
        Base.metadata.create_all(self.engine)
        _add_missing_columns(self.engine)
        self._session = sessionmaker(self.engine, expire_on_commit=False)

    def session(self) -> Session:
        """A new ORM session."""
        return self._session()

    def ping(self) -> bool:
        """True if the database answers."""
        try:
            with self.engine.connect() as conn:
                conn.execute(select(1))
            return True
        except Exception:
            return False

    # ------------------------------------------------------------------ API side
    def create(self, request: dict[str, Any], total: int, client: str = "default",
               max_active: int | None = None) -> Job:
        """Queue a new job of ``client`` for ``request`` (JSON-safe dict) with ``total`` predictions.

        QuotaExceeded if ``client`` already has ``max_active`` jobs queued or running (the row is
        inserted first and counted in the same transaction, so concurrent submissions cannot pass)."""
        now = utcnow()
        row = JobRow(id=str(uuid.uuid4()), status="queued", client=client, request_json=json.dumps(request),
                     progress_done=0, progress_total=total, cancel_requested=False, attempts=0, created_at=now,
                     updated_at=now)
        with self.session() as s, s.begin():
            s.add(row)
            s.flush()
            if max_active is not None:
                active = int(s.scalar(select(func.count()).select_from(JobRow).where(
                    JobRow.client == client, JobRow.status.in_(("queued", "running")))) or 0)
                if active > max_active:
                    s.rollback()
                    raise QuotaExceeded(active - 1, max_active)
        return Job.of(row)

    def get(self, job_id: str, with_payload: bool = True, client: str | None = None) -> Job | None:
        """The job (only if it is ``client``'s, when given), or None."""
        with self.session() as s:
            row = s.get(JobRow, job_id)
            if row is None or (client is not None and row.client != client):
                return None
            return Job.of(row, with_payload)

    def list(self, status: str | None = None, limit: int = 50, offset: int = 0,
             client: str | None = None, with_request: bool = False) -> tuple[list[Job], int]:
        """Jobs newest first (``client``'s only, when given; without result) and the total count."""
        with self.session() as s:
            q = select(JobRow)
            c = select(func.count()).select_from(JobRow)
            if client is not None:
                q, c = q.where(JobRow.client == client), c.where(JobRow.client == client)
            if status:
                q, c = q.where(JobRow.status == status), c.where(JobRow.status == status)
            rows = s.scalars(q.order_by(JobRow.created_at.desc()).limit(limit).offset(offset)).all()
            jobs = [Job.of(r, with_payload=False) for r in rows]
            if with_request:
                jobs = [dataclasses.replace(j, request=json.loads(r.request_json)) for j, r in zip(jobs, rows)]
            return jobs, int(s.scalar(c) or 0)

    def counts(self, client: str | None = None) -> dict[str, int]:
        """Number of jobs per status (``client``'s only, when given)."""
        q = select(JobRow.status, func.count())
        if client is not None:
            q = q.where(JobRow.client == client)
        with self.session() as s:
            rows = s.execute(q.group_by(JobRow.status)).all()
        out = {st: 0 for st in STATUSES}
        out.update({st: int(n) for st, n in rows})
        return out

    def request_cancel(self, job_id: str) -> Job | None:
        """Cancel a queued job now; ask a running one to stop. Finished jobs are left as they are."""
        now = utcnow()
        with self.session() as s, s.begin():
            s.execute(update(JobRow).where(JobRow.id == job_id, JobRow.status == "queued")
                      .values(status="cancelled", cancel_requested=True, finished_at=now, updated_at=now,
                              error="cancelled before it started"))
            s.execute(update(JobRow).where(JobRow.id == job_id, JobRow.status == "running")
                      .values(cancel_requested=True, updated_at=now))
        return self.get(job_id)

    def delete(self, job_id: str) -> Job | None:
        """Remove a job that is not running (returns it, with its result, for cleaning up); None if absent."""
        with self.session() as s, s.begin():
            row = s.get(JobRow, job_id)
            if row is None:
                return None
            job = Job.of(row)
            if row.status == "running":
                return job  # the caller answers 409: cancel it first
            s.execute(delete(JobRow).where(JobRow.id == job_id, JobRow.status != "running"))
        return job

    def finished_before(self, cutoff: datetime) -> list[str]:
        """Ids of jobs that finished before ``cutoff`` (naive UTC)."""
        with self.session() as s:
            return list(s.scalars(select(JobRow.id).where(JobRow.status.in_(FINAL), JobRow.finished_at < cutoff)))

    def prediction_ids_in_use(self, exclude: str | None = None) -> set[str]:
        """Every prediction id named in the stored results of jobs other than ``exclude``."""
        ids: set[str] = set()
        with self.session() as s:
            q = select(JobRow.result_json).where(JobRow.result_json.is_not(None))
            if exclude is not None:
                q = q.where(JobRow.id != exclude)
            for raw in s.scalars(q):
                ids.update(prediction_ids(json.loads(raw)))
        return ids

    # ------------------------------------------------------------------ worker side
    def claim(self, owner: str, lease_s: float) -> Job | None:
        """Take the oldest queued job or a running one whose lease ran out; None if there is none."""
        for _ in range(5):
            now = utcnow()
            claimable = or_(JobRow.status == "queued",
                            (JobRow.status == "running") & (JobRow.lease_until < now))
            with self.session() as s, s.begin():
                job_id = s.scalar(select(JobRow.id).where(claimable).order_by(JobRow.created_at).limit(1))
                if job_id is None:
                    return None
                res = s.execute(update(JobRow).where(JobRow.id == job_id, claimable).values(
                    status="running", owner=owner, lease_until=now + timedelta(seconds=lease_s),
                    attempts=JobRow.attempts + 1, started_at=func.coalesce(JobRow.started_at, now), updated_at=now))
            if res.rowcount == 1:
                job = self.get(job_id)
                if job is not None and job.attempts > MAX_ATTEMPTS:
                    self.finish(job_id, owner, "failed",
                                error=f"interrupted {MAX_ATTEMPTS} times while running; not retried again")
                    continue
                return job
        return None

    def _owned(self, job_id: str, owner: str) -> Any:
        return (JobRow.id == job_id) & (JobRow.owner == owner) & (JobRow.status == "running")

    def heartbeat(self, job_ids: list[str], owner: str, lease_s: float) -> None:
        """Extend the leases of this owner's running jobs."""
        if not job_ids:
            return
        now = utcnow()
        with self.session() as s, s.begin():
            s.execute(update(JobRow).where(JobRow.id.in_(job_ids), JobRow.owner == owner,
                                           JobRow.status == "running")
                      .values(lease_until=now + timedelta(seconds=lease_s)))

    def set_progress(self, job_id: str, owner: str, done: int, total: int, current: str | None) -> bool:
        """Record progress; False if this owner no longer holds the job."""
        with self.session() as s, s.begin():
            res = s.execute(update(JobRow).where(self._owned(job_id, owner)).values(
                progress_done=done, progress_total=total, current=(current or "")[:200] or None,
                updated_at=utcnow()))
        return res.rowcount == 1

    def is_cancel_requested(self, job_id: str) -> bool:
        """True once a cancel was asked for."""
        with self.session() as s:
            return bool(s.scalar(select(JobRow.cancel_requested).where(JobRow.id == job_id)))

    def finish(self, job_id: str, owner: str, status: str, result: dict[str, Any] | None = None,
               error: str | None = None) -> bool:
        """Mark a held job done, failed or cancelled."""
        if status not in FINAL:
            raise ValueError(f"not a final status: {status}")
        now = utcnow()
        values: dict[str, Any] = {"status": status, "error": error, "finished_at": now, "updated_at": now,
                                  "lease_until": None, "current": None}
        if result is not None:
            values["result_json"] = json.dumps(result)
        with self.session() as s, s.begin():
            res = s.execute(update(JobRow).where(self._owned(job_id, owner)).values(**values))
        return res.rowcount == 1

    def release(self, job_id: str, owner: str) -> bool:
        """Put a held job back in the queue (orderly shutdown), without counting the attempt."""
        with self.session() as s, s.begin():
            res = s.execute(update(JobRow).where(self._owned(job_id, owner)).values(
                status="queued", owner=None, lease_until=None, attempts=JobRow.attempts - 1, current=None,
                updated_at=utcnow()))
        return res.rowcount == 1

    def iter_ids(self) -> Iterator[str]:
        """All job ids (oldest first)."""
        with self.session() as s:
            yield from s.scalars(select(JobRow.id).order_by(JobRow.created_at)).all()
