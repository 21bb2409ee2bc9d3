"""The SQLAlchemy job store: lifecycle, leases after a crash, one owner per claim, cancellation."""

from __future__ import annotations

import threading
import time

import pytest

from api.jobs import MAX_ATTEMPTS, JobStore


@pytest.fixture()
def store(tmp_path):
    s = JobStore(f"sqlite:///{tmp_path / 'sub' / 'jobs.db'}")
    yield s
    s.engine.dispose()


def test_lifecycle_queued_running_done(store):
    job = store.create({"grid": {"k_a": [30]}}, total=2)
    assert job.status == "queued" and job.total == 2 and job.done == 0
    claimed = store.claim("a", lease_s=30)
    assert claimed.id == job.id and claimed.status == "running" and claimed.attempts == 1
    assert store.claim("b", lease_s=30) is None  # the lease is held
    assert store.set_progress(job.id, "a", 1, 2, "k_a=30 deg")
    assert not store.set_progress(job.id, "b", 2, 2, None)  # not b's job
    got = store.get(job.id)
    assert (got.done, got.total, got.current) == (1, 2, "k_a=30 deg")
    assert store.finish(job.id, "a", "done", result={"ok": True})
    got = store.get(job.id)
    assert got.status == "done" and got.result == {"ok": True} and got.finished_at >= got.started_at
    assert store.counts()["done"] == 1


def test_expired_lease_is_claimed_again_and_counted(store):
    job = store.create({}, total=1)
    store.claim("crashed", lease_s=0.2)
    time.sleep(0.3)
    again = store.claim("restarted", lease_s=30)
    assert again.id == job.id and again.attempts == 2
    assert not store.finish(job.id, "crashed", "done")  # the dead owner cannot finish it
    assert store.finish(job.id, "restarted", "done")


def test_heartbeat_keeps_the_lease(store):
    job = store.create({}, total=1)
    store.claim("a", lease_s=0.5)
    for _ in range(4):
        time.sleep(0.2)
        store.heartbeat([job.id], "a", lease_s=0.5)
        assert store.claim("b", lease_s=0.5) is None


def test_job_interrupted_too_often_fails(store):
    job = store.create({}, total=1)
    for _ in range(MAX_ATTEMPTS):
        assert store.claim("x", lease_s=0.05) is not None
        time.sleep(0.1)
    assert store.claim("x", lease_s=0.05) is None
    failed = store.get(job.id)
    assert failed.status == "failed" and "interrupted" in failed.error


def test_release_requeues_without_counting(store):
    job = store.create({}, total=1)
    store.claim("a", lease_s=30)
    assert store.release(job.id, "a")
    got = store.get(job.id)
    assert got.status == "queued" and got.attempts == 0
    assert store.claim("b", lease_s=30).attempts == 1


def test_cancel_queued_at_once_running_on_request(store):
    queued = store.create({}, total=1)
    running = store.create({}, total=1)
    store.claim("a", lease_s=30)  # the oldest: 'queued' one
    first = store.get(queued.id)
    assert first.status == "running"
    later = store.request_cancel(running.id)
    assert later.status == "cancelled" and later.error == "cancelled before it started"
    asked = store.request_cancel(queued.id)
    assert asked.status == "running" and asked.cancel_requested and store.is_cancel_requested(queued.id)
    assert store.finish(queued.id, "a", "cancelled", error="cancelled on request")
    assert store.request_cancel(queued.id).status == "cancelled"


def test_concurrent_claims_give_each_job_one_owner(store):
    ids = {store.create({}, total=1).id for _ in range(6)}
    got: dict[str, list[str]] = {}
    lock = threading.Lock()

    def worker(name: str) -> None:
        while (job := store.claim(name, lease_s=30)) is not None:
            with lock:
                got.setdefault(job.id, []).append(name)

    threads = [threading.Thread(target=worker, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert set(got) == ids and all(len(owners) == 1 for owners in got.values())


def test_list_newest_first_with_filter(store):
    a = store.create({}, total=1)
    time.sleep(0.01)
    b = store.create({}, total=1)
    store.request_cancel(a.id)
    jobs, total = store.list()
    assert [j.id for j in jobs] == [b.id, a.id] and total == 2
    jobs, total = store.list(status="cancelled")
    assert [j.id for j in jobs] == [a.id] and total == 1
    assert store.get("missing") is None


def test_jobs_survive_a_new_store_on_the_same_database(tmp_path):
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    first = JobStore(url)
    job = first.create({"grid": {"k_a": [20]}}, total=2)
    first.engine.dispose()
    second = JobStore(url)
    assert second.get(job.id).request == {"grid": {"k_a": [20]}}
    second.engine.dispose()


def test_jobs_belong_to_their_client(store):
    a = store.create({"n": 1}, total=1, client="ward-3")
    b = store.create({"n": 2}, total=1, client="gait-lab")
    assert store.get(a.id, client="ward-3").client == "ward-3"
    assert store.get(a.id, client="gait-lab") is None
    jobs, total = store.list(client="gait-lab", with_request=True)
    assert [j.id for j in jobs] == [b.id] and total == 1 and jobs[0].request == {"n": 2}
    assert store.counts(client="ward-3")["queued"] == 1


def test_concurrent_submissions_cannot_pass_the_quota(store):
    """Twenty threads submit at once for one client with room for 5: exactly 5 are queued."""
    from api.jobs import QuotaExceeded

    accepted, refused = [], []
    barrier = threading.Barrier(20)

    def submit() -> None:
        barrier.wait()
        try:
            accepted.append(store.create({}, total=1, client="c", max_active=5).id)
        except QuotaExceeded:
            refused.append(1)

    threads = [threading.Thread(target=submit) for _ in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(accepted) == 5 and len(refused) == 15
    assert store.counts(client="c")["queued"] == 5


def test_an_old_database_gets_the_client_column(tmp_path):
    """A job table made before jobs had owners is upgraded in place; its jobs belong to 'default'."""
    import sqlite3

    db = tmp_path / "old.db"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE kafo_jobs (id VARCHAR(36) PRIMARY KEY, status VARCHAR(16), request_json TEXT, "
                "result_json TEXT, error TEXT, progress_done INTEGER, progress_total INTEGER, current VARCHAR(200), "
                "cancel_requested BOOLEAN, attempts INTEGER, owner VARCHAR(64), lease_until DATETIME, "
                "created_at DATETIME, started_at DATETIME, finished_at DATETIME, updated_at DATETIME)")
    con.execute("INSERT INTO kafo_jobs VALUES ('j1', 'done', '{}', NULL, NULL, 1, 1, NULL, 0, 1, NULL, NULL, "
                "'2026-01-01 00:00:00', NULL, '2026-01-01 00:01:00', '2026-01-01 00:01:00')")
    con.commit()
    con.close()
    store = JobStore(f"sqlite:///{db}")
    assert store.get("j1", client="default").status == "done"
    store.engine.dispose()
