"""The service on a network: tokens and owners, Host and origin checks, quotas, size and content-type limits,
inputs that once gave 500, deleting jobs, file modes, and the server refusing to start open beyond loopback.

Jobs run against API-only instances (no workers): nothing here solves.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from api.access import load_token_file, match_token, token_hash
from api.app import create_app
from api.config import Settings
from api.jobs import JobStore
from api.testing import free_port, running_server
from kafo_tuner import Device, SolveSettings, Subject
from kafo_tuner.study.results_store import ResultStore
from kafo_tuner.study.sweep import SweepGrid, sweep

SCI = {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}
BODY = {"subject": SCI, "grid": {"k_a": [30]}, "settings": {"mesh": "coarse"}}
ALICE, BOB = "alice-token-0123456789", "bob-token-0123456789ab"
A, B = {"Authorization": f"Bearer {ALICE}"}, {"Authorization": f"Bearer {BOB}"}


def _settings(tmp: Path, **kw) -> Settings:
    return Settings(database_url=f"sqlite:///{tmp / 'jobs.db'}", cache_dir=tmp / "cache", workers=0,
                    tokens={"alice": token_hash(ALICE), "bob": token_hash(BOB)}, allowed_hosts=("testserver",),
                    **kw)


@pytest.fixture()
def client(tmp_path):
    with TestClient(create_app(_settings(tmp_path, max_active_jobs=3))) as c:
        yield c


# ----------------------------------------------------------------------------- tokens and owners

def test_every_route_but_health_needs_a_valid_token(client):
    assert client.get("/v1/health").json()["auth"] == "token"
    job = client.post("/v1/sweeps", json=BODY, headers=A).json()["id"]
    for method, path in (("get", "/v1/sweeps"), ("post", "/v1/sweeps"), ("post", "/v1/sweeps/validate"),
                         ("get", f"/v1/sweeps/{job}"), ("post", f"/v1/sweeps/{job}/cancel"),
                         ("delete", f"/v1/sweeps/{job}"), ("get", f"/v1/sweeps/{job}/figures"),
                         ("get", f"/v1/sweeps/{job}/predictions/0/figures")):
        kw = {"json": BODY} if path.endswith(("sweeps", "validate")) and method == "post" else {}
        for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"}, {"Authorization": "Basic YTpi"}):
            r = client.request(method, path, headers=headers, **kw)
            assert r.status_code == 401, (method, path, headers, r.text)
            assert r.headers["www-authenticate"].startswith("Bearer") and len(r.content) < 200
    assert client.get(f"/v1/sweeps/{job}", headers=A).json()["status"] == "queued"  # nothing was cancelled


def test_a_client_sees_and_cancels_only_its_own_jobs(client):
    mine = client.post("/v1/sweeps", json=BODY, headers=A).json()["id"]
    theirs = client.post("/v1/sweeps", json={**BODY, "subject": {**SCI, "mass_kg": 60.0}}, headers=B).json()["id"]
    listed = client.get("/v1/sweeps", headers=A).json()
    assert [j["id"] for j in listed["items"]] == [mine] and listed["total"] == 1
    assert listed["items"][0]["request"]["subject"]["mass_kg"] == 72.0  # the list shows each job's subject
    for method, path in (("get", f"/v1/sweeps/{theirs}"), ("post", f"/v1/sweeps/{theirs}/cancel"),
                         ("delete", f"/v1/sweeps/{theirs}")):
        assert client.request(method, path, headers=A).status_code == 404
    assert client.get(f"/v1/sweeps/{theirs}", headers=B).json()["status"] == "queued"


def test_token_file_of_names_and_hashes(tmp_path):
    f = tmp_path / "tokens"
    f.write_text(f"# clinic tokens\nward-3:{token_hash(ALICE)}\ngait-lab:{token_hash(BOB).upper()}\n")
    tokens = load_token_file(f)
    assert set(tokens) == {"ward-3", "gait-lab"}
    assert match_token(tokens, ALICE) == "ward-3" and match_token(tokens, BOB) == "gait-lab"
    assert match_token(tokens, "not-a-token-at-all") is None
    single = tmp_path / "secret"
    single.write_text(ALICE + "\n")  # a mounted secret: one raw token
    assert load_token_file(single) == {"default": token_hash(ALICE)}
    bad = tmp_path / "bad"
    bad.write_text(f"ward-3:{token_hash(ALICE)}\nnonsense line\n")
    with pytest.raises(ValueError, match="line 2"):
        load_token_file(bad)
    short = tmp_path / "short"
    short.write_text("abc")
    with pytest.raises(ValueError, match="at least 16"):
        load_token_file(short)


# ----------------------------------------------------------------------------- cross-site, Host, methods

def test_a_cross_site_form_cannot_cancel(tmp_path):
    """Even an open loopback instance refuses a form post from another origin (403) or as a form (415)."""
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'jobs.db'}", cache_dir=tmp_path, workers=0,
                        allowed_hosts=("testserver",))
    with TestClient(create_app(settings)) as c:
        job = c.post("/v1/sweeps", json=BODY).json()["id"]
        form = {"Content-Type": "application/x-www-form-urlencoded"}
        r = c.post(f"/v1/sweeps/{job}/cancel", headers={**form, "Origin": "https://evil.example"}, content=b"x=1")
        assert r.status_code == 403
        assert c.post(f"/v1/sweeps/{job}/cancel", headers=form, content=b"x=1").status_code == 415
        assert c.post(f"/v1/sweeps/{job}/cancel", headers={"Sec-Fetch-Site": "cross-site"}).status_code == 403
        assert c.delete(f"/v1/sweeps/{job}", headers={"Origin": "https://evil.example"}).status_code == 403
        assert c.get(f"/v1/sweeps/{job}").json()["status"] == "queued"
        same = c.post(f"/v1/sweeps/{job}/cancel", headers={"Origin": "http://testserver"})
        assert same.status_code == 202 and same.json()["status"] == "cancelled"


def test_host_header_is_checked(client):
    assert client.get("/v1/health", headers={"Host": "attacker.example"}).status_code == 400
    assert client.get("/", headers={"Host": "attacker.example"}).status_code == 400
    assert client.get("/v1/health").status_code == 200


def test_options_and_405_list_every_method(client):
    r = client.options("/v1/sweeps")
    assert r.status_code == 204 and r.headers["allow"] == "GET, HEAD, OPTIONS, POST"
    assert client.options("/v1/sweeps/abc").headers["allow"] == "DELETE, GET, HEAD, OPTIONS"
    assert client.options("/v1/sweeps/validate").headers["allow"] == "OPTIONS, POST"
    r = client.put("/v1/sweeps", headers=A, json=BODY)
    assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD, OPTIONS, POST"


# ----------------------------------------------------------------------------- quotas and limits

def test_queued_jobs_per_client_are_capped_with_retry_after(client):
    ids = [client.post("/v1/sweeps", json=BODY, headers=A).json()["id"] for _ in range(3)]
    r = client.post("/v1/sweeps", json=BODY, headers=A)
    assert r.status_code == 429 and int(r.headers["retry-after"]) > 0 and "at most 3" in r.json()["detail"]
    assert client.post("/v1/sweeps", json=BODY, headers=B).status_code == 202  # another client is not held up
    client.post(f"/v1/sweeps/{ids[0]}/cancel", headers=A)
    assert client.post("/v1/sweeps", json=BODY, headers=A).status_code == 202


def test_max_iterations_is_capped(client):
    r = client.post("/v1/sweeps/validate", json={**BODY, "settings": {"max_iterations": 100000}}, headers=A)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "settings", "max_iterations"]
    assert client.post("/v1/sweeps/validate", json={**BODY, "settings": {"max_iterations": 5000}},
                       headers=A).status_code == 200


def test_a_10_mb_body_gets_413_with_a_short_answer(client):
    for route in ("/v1/sweeps", "/v1/sweeps/validate"):
        r = client.post(route, content=b"{" + b"x" * (10 * 1024 * 1024), headers={**A, "Content-Type": "application/json"})
        assert r.status_code == 413 and len(r.content) < 200


def test_a_large_invalid_body_is_not_echoed(client):
    body = {**BODY, "subject": {**SCI, "sex": "x" * 30000}}
    r = client.post("/v1/sweeps/validate", json=body, headers=A)
    assert r.status_code == 422 and len(r.content) < 1000
    (e,) = r.json()["detail"]
    assert e["loc"] == ["body", "subject", "sex"] and len(e["input"]) <= 80


def test_a_wrong_content_type_is_415(client):
    for headers, content in (({"Content-Type": "text/plain"}, json.dumps(BODY)),
                             ({"Content-Type": "application/x-www-form-urlencoded"}, "a=1"), ({}, json.dumps(BODY))):
        r = client.post("/v1/sweeps", content=content, headers={**A, **headers})
        assert r.status_code == 415, (headers, r.text)
    ok = client.post("/v1/sweeps/validate", content=json.dumps(BODY),
                     headers={**A, "Content-Type": "application/json; charset=utf-8"})
    assert ok.status_code == 200


# ----------------------------------------------------------------------------- inputs that gave 500

@pytest.mark.parametrize("token, loc", [("NaN", ["body", "subject", "mass_kg"]),
                                        ("Infinity", ["body", "subject", "mass_kg"]),
                                        ("-Infinity", ["body", "subject", "mass_kg"]),
                                        ("1e999", ["body", "subject", "mass_kg"])])
def test_non_finite_numbers_are_422_naming_the_field(client, token, loc):
    raw = '{"subject": {"mass_kg": %s, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [30]}}' % token
    for route in ("/v1/sweeps", "/v1/sweeps/validate"):
        r = client.post(route, content=raw, headers={**A, "Content-Type": "application/json"})
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == loc and "finite" in r.json()["detail"][0]["msg"]
    assert client.get("/v1/health").status_code == 200  # the connection and the service are fine afterwards


@pytest.mark.parametrize("patch, loc", [({"subject": {**SCI, "mass_kg": "72"}}, ["body", "subject", "mass_kg"]),
                                        ({"thresholds": {"clearance_min_m": False}},
                                         ["body", "thresholds", "clearance_min_m"]),
                                        ({"grid": {"k_a": [True]}}, ["body", "grid", "k_a", 0]),
                                        ({"settings": {"symmetric": 1}}, ["body", "settings", "symmetric"]),
                                        ({"settings": {"max_iterations": 100.0}},
                                         ["body", "settings", "max_iterations"])])
def test_numbers_and_booleans_are_strict(client, patch, loc):
    r = client.post("/v1/sweeps/validate", json={**BODY, **patch}, headers=A)
    assert r.status_code == 422 and any(e["loc"] == loc for e in r.json()["detail"]), r.text


def test_non_utf8_body_is_422(client):
    r = client.post("/v1/sweeps", content=b'{"subject": "\xff\xfe"}', headers={**A, "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"]


def test_paging_is_bounded(client):
    for params in ({"offset": "1091064109748778400193819181056"}, {"offset": -1}, {"limit": 0}, {"limit": 10**6}):
        r = client.get("/v1/sweeps", params=params, headers=A)
        assert r.status_code == 422, (params, r.text)
    assert client.get("/v1/sweeps", params={"offset": 10**9}, headers=A).json()["items"] == []


def test_every_returned_status_is_documented(client):
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/v1/sweeps"]["post"]["responses"]
    assert {"202", "400", "401", "403", "413", "415", "422", "429"} <= set(post)
    assert "Retry-After" in post["429"]["headers"]
    assert {"204", "401", "403", "404", "409"} <= set(spec["paths"]["/v1/sweeps/{job_id}"]["delete"]["responses"])
    assert "401" not in spec["paths"]["/v1/health"]["get"]["responses"]
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"


# ----------------------------------------------------------------------------- deleting, retention, files

def _cancelled_result(cache: Path) -> dict:
    """A real sweep result of a sweep stopped before anything was solved (no solve)."""
    r = sweep(Subject(**SCI), Device(), SweepGrid(k_a=[30]), settings=SolveSettings(mesh="coarse"), store=ResultStore(cache),
              should_stop=lambda: True)
    return r.model_dump(mode="json")


def test_delete_removes_the_job_its_figures_and_unshared_predictions(tmp_path):
    settings = _settings(tmp_path)
    with TestClient(create_app(settings)) as c:
        store: JobStore = c.app.state.store
        results = ResultStore(settings.cache_dir)
        result = _cancelled_result(settings.cache_dir)
        result["baseline"]["prediction_id"] = "ab" * 32  # pretend each job has a stored prediction
        shared = dict(result, settings=[dict(result["settings"][0], prediction_id="cd" * 32)])
        ids = []
        for res in (result, shared):
            job = c.post("/v1/sweeps", json=BODY, headers=A).json()["id"]
            claimed = store.claim("test-instance", 30)
            assert claimed is not None and claimed.id == job
            store.finish(job, "test-instance", "cancelled", result=res, error="cancelled on request")
            ids.append(job)
        for pid in ("ab" * 32, "cd" * 32):
            results.put(pid, {"x": 1})
        assert c.get(f"/v1/sweeps/{ids[1]}/figures", headers=A).status_code == 200  # drawn and stored
        assert list((settings.cache_dir / "figures").rglob(f"{ids[1]}-*.json.gz"))
        assert c.delete(f"/v1/sweeps/{ids[1]}", headers=A).status_code == 204
        assert c.get(f"/v1/sweeps/{ids[1]}", headers=A).status_code == 404
        assert not list((settings.cache_dir / "figures").rglob(f"{ids[1]}-*.json.gz"))
        assert ("ab" * 32) in results and ("cd" * 32) not in results  # the other job still names "ab..."
        assert c.delete(f"/v1/sweeps/{ids[1]}", headers=A).status_code == 404
        running = c.post("/v1/sweeps", json=BODY, headers=A).json()["id"]
        store.claim("test-instance", 30)
        assert c.delete(f"/v1/sweeps/{running}", headers=A).status_code == 409
        queued = c.post("/v1/sweeps", json=BODY, headers=A).json()["id"]
        assert c.delete(f"/v1/sweeps/{queued}", headers=A).status_code == 204


def test_retention_removes_old_finished_jobs(tmp_path):
    from datetime import timedelta

    from sqlalchemy import update

    from api.cleanup import purge_expired
    from api.figure_store import FigureStore
    from api.jobs import JobRow, utcnow

    store = JobStore(f"sqlite:///{tmp_path / 'jobs.db'}")
    old, new, queued = (store.create({"n": i}, 1) for i in range(3))
    for job in (old, new):
        store.request_cancel(job.id)
    with store.session() as s, s.begin():
        s.execute(update(JobRow).where(JobRow.id == old.id).values(finished_at=utcnow() - timedelta(days=40)))
    n = purge_expired(store, ResultStore(tmp_path), FigureStore(tmp_path), days=30)
    assert n == 1 and store.get(old.id) is None and store.get(new.id) is not None and store.get(queued.id) is not None


def test_database_and_results_are_readable_by_their_owner_only(tmp_path):
    store = JobStore(f"sqlite:///{tmp_path / 'db' / 'jobs.db'}")
    store.create({"n": 1}, 1)
    for path in (tmp_path / "db" / "jobs.db",):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, oct(path.stat().st_mode)
    assert stat.S_IMODE((tmp_path / "db").stat().st_mode) == 0o700


def test_served_files_are_private_to_the_service_user(tmp_path):
    """`kafo-tuner serve` runs with umask 077: database, WAL and figures created 0600."""
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_CACHE_DIR": str(tmp_path / "cache"),
           "KAFO_WORKERS": "0"}
    with running_server(env, log=tmp_path / "serve.log") as server:
        assert httpx.post(f"{server.url}/v1/sweeps", json=BODY).status_code == 202
        files = [p for p in tmp_path.glob("jobs.db*")]
        assert files and all(stat.S_IMODE(p.stat().st_mode) & 0o077 == 0 for p in files), \
            [(p.name, oct(p.stat().st_mode)) for p in files]
        assert stat.S_IMODE((tmp_path / "cache").stat().st_mode) & 0o077 == 0


# ----------------------------------------------------------------------------- starting the server

def _serve(args: list[str], env: dict[str, str], timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kafo_tuner.cli.main", "serve", *args], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=timeout)


def test_beyond_loopback_without_a_token_the_server_does_not_start(tmp_path):
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_WORKERS": "0", "KAFO_API_TOKEN": "",
           "KAFO_API_TOKEN_FILE": ""}
    r = _serve(["--host", "0.0.0.0", "--port", str(free_port())], env)
    assert r.returncode == 2 and "needs a token" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_beyond_loopback_with_a_token_a_request_without_it_gets_401(tmp_path):
    port = free_port()
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_CACHE_DIR": str(tmp_path / "cache"),
           "KAFO_WORKERS": "0", "KAFO_API_TOKEN": ALICE}
    proc = subprocess.Popen([sys.executable, "-m", "kafo_tuner.cli.main", "serve", "--host", "0.0.0.0", "--port", str(port),
                             "--log-level", "warning"], env={**os.environ, **env}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        url = f"http://127.0.0.1:{port}"
        for _ in range(200):
            try:
                if httpx.get(f"{url}/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None:
                raise AssertionError(proc.stdout.read())
            import time

            time.sleep(0.2)
        assert httpx.get(f"{url}/v1/sweeps").status_code == 401
        assert httpx.post(f"{url}/v1/sweeps", json=BODY).status_code == 401
        assert httpx.get(f"{url}/v1/sweeps", headers=A).status_code == 200
        assert httpx.get(f"{url}/v1/health", headers={"Host": "evil.example"}).status_code == 400
    finally:
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    assert "token required" in out


@pytest.mark.parametrize("args, words", [
    (["--database-url", "notaurl://x"], "no database driver"),
    (["--database-url", "not a url"], "not a database URL"),
    (["--database-url", "sqlite:////etc/passwd/jobs.db"], "is a file, not a directory"),
    (["--cache-dir", "/etc/passwd"], "exists and is not a directory"),
    (["--token-file", "/nonexistent/tokens"], "cannot be read"),
    (["--port", "70000"], "--port 70000"),
])
def test_serve_refuses_bad_paths_and_urls_in_one_line(tmp_path, args, words):
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_WORKERS": "0"}
    r = _serve(args, env)
    assert r.returncode == 2 and words in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_token_command_prints_a_token_and_its_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "kafo_tuner.cli.main", "token", "ward-3"], capture_output=True, text=True)
    assert r.returncode == 0
    token = r.stdout.splitlines()[0].rsplit(" ", 1)[1]
    line = r.stdout.strip().splitlines()[-1]
    (tmp_path / "tokens").write_text(line + "\n")
    assert match_token(load_token_file(tmp_path / "tokens"), token) == "ward-3"


def test_figures_are_drawn_once_for_concurrent_requests(tmp_path):
    import threading
    import time as _time

    from api.figure_store import FigureStore

    figures, calls, got = FigureStore(tmp_path), [], []

    def make() -> dict:
        calls.append(1)
        _time.sleep(0.3)
        return {"joint_angles": {"data": [], "layout": {"title": "x"}}}

    key = FigureStore.prediction_key("ab" * 32, "k_a=30 deg")
    threads = [threading.Thread(target=lambda: got.append(figures.get_or_make(key, make))) for _ in range(10)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(got) == 10 and all(g == got[0] for g in got)
    assert FigureStore(tmp_path).get_or_make(key, make) == got[0] and len(calls) == 1  # read back from the store
