"""The REST API: bad input answered 422/404 (never 500), a crash mid-job that loses nothing (the job
resumed by a new instance on a ``distributed.LocalCluster``: the Dask path), a real small sweep,
cancelling a running job.

Real predictions use the coarse mesh for the default SCI subject (locked knee and k_a = 30 deg),
each solved once per session through the shared results cache (the crash test solves them first).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from api.config import Settings
from api.testing import prepare_cache, start_server
from kafo_tuner import PRESETS, Device, KneeTrajectory, SolveSettings, Subject
from kafo_tuner.study.results_store import ResultStore, engine_version, request_key
from kafo_tuner.study.sweep import DEFAULT_PATTERN, MAX_SETTINGS, MESHES, planned_predictions

try:
    from kafo_tuner import predict  # noqa: F401

    ENGINE = True
except ImportError:  # pragma: no cover
    ENGINE = False
needs_engine = pytest.mark.skipif(not ENGINE, reason="prediction engine not available")

SCI = {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}
SMALL = {"subject": SCI, "grid": {"k_a": [30]}, "settings": {"mesh": "coarse"}}
SOLVE_TIMEOUT_S = 1500.0  # the first prediction of a subject may have to make its reference cycle

pytestmark = pytest.mark.usefixtures("kafo_cache")  # shared results cache (tests/conftest.py)




def _client(tmp_path: Path, cache: Path, **kw) -> TestClient:
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'jobs.db'}", cache_dir=cache, lease_s=5.0,
                        poll_s=0.2, **kw)
    return TestClient(create_app(settings))


@pytest.fixture(scope="module")
def api_only(tmp_path_factory, kafo_cache):
    """An API-only instance (no workers): jobs stay queued."""
    with _client(tmp_path_factory.mktemp("api-only"), kafo_cache, workers=0) as c:
        yield c


def _wait(get, until, timeout_s: float, every_s: float = 0.5) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        job = get()
        if until(job):
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out; last state {job.get('status')} {job.get('progress')}")
        time.sleep(every_s)


# ----------------------------------------------------------------------------- bad input, schema

def _sci(**kw) -> dict:
    return {**SCI, **kw}


BAD = [
    ({"subject": _sci(mass_kg=7), "grid": {"k_a": [30]}}, ["subject", "mass_kg"], "greater than 25"),
    ({"subject": _sci(height_m=17.2), "grid": {"k_a": [30]}}, ["subject", "height_m"], "less than or equal to 2.2"),
    ({"subject": _sci(sex="x"), "grid": {"k_a": [30]}}, ["subject", "sex"], "'male' or 'female'"),
    ({"subject": _sci(hip_capacity=1.5), "grid": {"k_a": [30]}}, ["subject", "hip_capacity"], "less than or equal to 1"),
    ({"subject": SCI, "device": {"knee_motor_peak_torque_nm": -3}, "grid": {"k_a": [30]}},
     ["device", "knee_motor_peak_torque_nm"], "greater than 0"),
    ({"subject": SCI, "grid": {"k_a": [30], "k_s": [3.0]}}, ["grid"], "not monotonic"),
    ({"subject": SCI, "grid": {"k_a": [30], "k_s": [1.0], "k_w": [-0.99]}}, ["grid"], "not monotonic"),
    ({"subject": SCI, "grid": {"k_a": [95]}}, ["grid", "k_a"], "[0, 90]"),
    ({"subject": SCI, "grid": {"t_c": [0]}}, ["grid", "t_c"], "0 < t_c"),
    ({"subject": SCI, "grid": {"k_a": [30], "left": {"k_a": [95]}}}, ["grid", "left", "k_a"], "[0, 90]"),
    ({"subject": SCI, "grid": {"k_a": [30], "left": {"k_a": [30], "k_s": [3.0]}}}, ["grid"], "left leg"),
    ({"subject": SCI, "grid": {}}, ["grid"], "grid is empty"),
    ({"subject": SCI, "grid": {"k_a": []}}, ["grid", "k_a"], "list is empty"),
    ({"subject": SCI, "grid": {"k_a": list(range(0, 70, 10)), "t_c": [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]}},
     ["grid"], f"at most {MAX_SETTINGS}"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "pattern": "moonwalk"}, ["pattern"], "unknown crutch pattern"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"mesh": "ultra"}}, ["settings", "mesh"],
     "'dense_support_fine' or 'dense_swing_fine'"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"mesh": "dense_support_very_fine"}}, ["settings", "mesh"],
     "'dense_support_fine' or 'dense_swing_fine'"),  # the library's 40/32: an hour a setting, not offered
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"tolerance": 0}}, ["settings", "tolerance"], "greater than 0"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"tolerance": 0.5}}, ["settings", "tolerance"],
     "less than or equal to 0.01"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"restarts": "twice"}}, ["settings", "restarts"],
     "valid boolean"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"max_iterations": 0}}, ["settings", "max_iterations"],
     "greater than or equal to 1"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"max_iterations": 2.5}}, ["settings", "max_iterations"],
     "valid integer"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"preset": "fastest"}}, ["settings", "preset"],
     "'preview', 'clinician' or 'study'"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"ipopt_options": {"ipopt.output_file": "/tmp/x"}}},
     ["settings", "ipopt_options"], "not offered by the API"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"linear_solver": "ma57"}}, ["settings", "linear_solver"],
     "needs the HSL library"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"collocation": "hermite_simpson"}},
     ["settings", "collocation"], "'trapezoidal'"),
    ({"subject": SCI, "grid": {"k_a": [30], "left": {"k_a": [20]}}, "settings": {"symmetric": True}}, ["settings"],
     "one knee trajectory for both legs"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "mesh": "coarse", "settings": {}}, [], "inside settings"),
    ({"grid": {"k_a": [30]}}, ["subject"], "Field required"),
    ({"subject": SCI, "grid": {"k_a": [30]}, "colour": "red"}, ["colour"], "Extra inputs"),
]


@pytest.mark.parametrize("body, loc, words", BAD, ids=[".".join(b[1]) + ":" + b[2][:12] for b in BAD])
def test_bad_input_is_422_naming_field_and_rule(api_only, body, loc, words):
    for route in ("/v1/sweeps", "/v1/sweeps/validate"):
        r = api_only.post(route, json=body)
        assert r.status_code == 422, r.text
        errors = r.json()["detail"]
        assert any(e["loc"][1:] == loc and words in e["msg"] for e in errors), errors


def test_a_request_of_api_0_1_is_read_with_its_settings_moved_in():
    """Jobs queued before the settings object gave mesh, tolerance, ... at the top level; the worker re-reads them."""
    from api.schemas import SweepRequest

    old = SweepRequest.model_validate({"subject": SCI, "grid": {"k_a": [30]}, "mesh": "dense_support",
                                       "symmetric": True, "tolerance": 1e-8, "restarts": True})
    new = SweepRequest.model_validate({"subject": SCI, "grid": {"k_a": [30]}, "settings": {
        "mesh": "dense_support", "symmetric": True, "tolerance": 1e-8, "restarts": True}})
    assert old.settings == new.settings and old.total_predictions == new.total_predictions


def test_a_request_without_settings_is_solved_on_the_clinician_path():
    from api.schemas import SweepRequest

    plain = SweepRequest.model_validate({"subject": SCI, "grid": {"k_a": [30]}})
    assert plain.settings.preset == "clinician" and not plain.settings.is_preview
    given = SweepRequest.model_validate({"subject": SCI, "grid": {"k_a": [30]}, "settings": {"mesh": "coarse"}})
    assert given.settings.preset is None and given.settings.is_preview  # fields alone: the library's defaults


def test_malformed_json_is_422(api_only):
    r = api_only.post("/v1/sweeps", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 422


def test_unknown_job_is_404(api_only):
    for method, path in (("get", "/v1/sweeps/nope"), ("post", "/v1/sweeps/nope/cancel"),
                         ("get", "/v1/sweeps/nope/figures"), ("get", "/v1/sweeps/nope/predictions/0/figures"),
                         ("get", "/v1/sweeps/nope/predictions/baseline/files/mot")):
        r = getattr(api_only, method)(path)
        assert r.status_code == 404, (path, r.text)
        assert "nope" in r.json()["detail"]


def test_a_restart_sweep_is_counted_with_its_further_starts_from_submission(api_only):
    """Baseline and 2 settings; restarts: the locked knee from a setting and via dense_support_fine, each setting
    once more (the first from its neighbour, the second from the locked knee): 3 + 2 + 2."""
    body = {"subject": SCI, "grid": {"k_a": [20, 30]}, "settings": {"mesh": "dense_support", "restarts": True}}
    created = api_only.post("/v1/sweeps", json=body).json()
    assert created["progress"]["total"] == 7
    api_only.post(f"{created['url']}/cancel")


def test_submit_list_and_cancel_a_queued_job(api_only):
    r = api_only.post("/v1/sweeps", json={"subject": SCI, "grid": {"k_a": [20, 30]}})
    assert r.status_code == 202
    created = r.json()
    # without settings: the clinician preset, several starts, counted as the sweep plans them (the locked knee once
    # more from a setting, each setting once more from its neighbour or the locked knee)
    total = planned_predictions(2, restarts=True, mesh=PRESETS["clinician"]["mesh"])
    assert created["status"] == "queued" and created["progress"] == {"done": 0, "total": total, "current": None}
    assert r.headers["location"] == created["url"] == f"/v1/sweeps/{created['id']}"
    status = api_only.get(created["url"]).json()
    assert status["request"]["grid"]["k_a"] == [20, 30] and status["result"] is None
    assert api_only.get(f"{created['url']}/figures").status_code == 409
    assert api_only.get(f"{created['url']}/predictions/baseline/files/json").status_code == 409
    listed = api_only.get("/v1/sweeps", params={"status": "queued"}).json()
    assert created["id"] in [j["id"] for j in listed["items"]]
    assert api_only.get("/v1/sweeps", params={"status": "nonsense"}).status_code == 422
    cancelled = api_only.post(f"{created['url']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["status"] == "cancelled"


def test_validate_reports_per_leg_settings(api_only):
    r = api_only.post("/v1/sweeps/validate", json={"subject": SCI, "grid": {"k_a": [30, 40], "left": {"k_a": [20]}}})
    assert r.status_code == 200, r.text
    assert r.json()["settings"] == 2


def test_validate_reports_settings(api_only):
    r = api_only.post("/v1/sweeps/validate", json={"subject": SCI, "grid": {"k_a": [20, 30], "t_c": [0.6, 0.7]}})
    assert r.status_code == 200
    assert r.json() == {"valid": True, "settings": 4, "predictions": 5,
                        "labels": ["k_a=20 deg, t_c=0.6 s", "k_a=20 deg, t_c=0.7 s", "k_a=30 deg, t_c=0.6 s",
                                   "k_a=30 deg, t_c=0.7 s"]}


def test_health_and_openapi(api_only):
    h = api_only.get("/v1/health").json()
    assert h["database"] == "ok" and h["runs_jobs"] is False and h["max_grid_settings"] == MAX_SETTINGS
    assert DEFAULT_PATTERN in h["patterns"] and h["engine_available"] is ENGINE
    spec = api_only.get("/openapi.json").json()
    paths = spec["paths"]
    for p in ("/v1/sweeps", "/v1/sweeps/{job_id}", "/v1/sweeps/{job_id}/cancel", "/v1/sweeps/{job_id}/figures",
              "/v1/sweeps/{job_id}/predictions/{label}/figures",
              "/v1/sweeps/{job_id}/predictions/{label}/files/{fmt}", "/v1/health"):
        assert p in paths, p
    post = paths["/v1/sweeps"]["post"]
    assert "202" in post["responses"] and "422" in post["responses"]
    assert post["requestBody"]["content"]["application/json"]["examples"]
    schemas = spec["components"]["schemas"]
    assert schemas["SweepRequest"]["examples"] and schemas["Subject"]["examples"]
    assert "pattern" in schemas["SweepRequest"]["properties"]
    how = schemas["SettingsInput"]["properties"]
    assert how["mesh"]["enum"] == list(MESHES) == h["meshes"]  # one list everywhere
    assert how["preset"]["anyOf"][0]["enum"] == list(PRESETS) and "ipopt_options" not in how  # no raw options
    assert api_only.get("/").status_code == 200 and api_only.get("/static/plotly.min.js").status_code == 200
    assert h["auth"] == "open" and api_only.get("/favicon.ico").status_code == 200
    docs = api_only.get("/docs").text  # Swagger UI from the installed package, not a CDN
    assert "/static/swagger-ui/swagger-ui-bundle.js" in docs and "cdn" not in docs.lower()
    assert api_only.get("/static/swagger-ui/swagger-ui-bundle.js").status_code == 200


# ----------------------------------------------------------------------------- real predictions

def _engine_now() -> dict[str, str]:
    """The engine version as the source and data files stand now (``engine_version`` keeps a process's first
    answer; each service process digests the files afresh when its first sweep starts)."""
    return engine_version.__wrapped__()


def _keys(version: dict[str, str] | None = None) -> tuple[str, str]:
    s, d = Subject(**SCI), Device()
    return (request_key(s, d, None, DEFAULT_PATTERN, SolveSettings(mesh="coarse"), version),
            request_key(s, d, KneeTrajectory(k_a=30), DEFAULT_PATTERN, SolveSettings(mesh="coarse"), version))


def _skip_if_engine_changed(version: dict[str, str], when: str) -> None:
    """Result keys include a digest of kafo_tuner's result-determining sources and of models/: an edit to them
    while this test runs (a shared working tree) gives the next service process other keys, so it rightly solves
    again what was solved before. That is not a lost result; the test cannot check resumption then."""
    now = _engine_now()
    if now != version:
        changed = ", ".join(k for k in version if version[k] != now.get(k))
        pytest.skip(f"kafo_tuner's engine version ({changed}) changed {when}: the files were edited while the "
                    "test ran, so the service's result keys changed with them; run it again on a quiet tree")


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_crash_mid_job_then_resume_on_a_dask_cluster_loses_nothing(tmp_path, kafo_cache):
    """Crash the service after the baseline; a new instance, configured for a Dask cluster, resumes the job."""
    distributed = pytest.importorskip("distributed")
    version = _engine_now()  # the files as they stand now, not as this process first read them
    base_key, setting_key = _keys(version)
    cache = kafo_cache
    if setting_key in ResultStore(cache):  # warm cache (test run alone or reordered): keep a solve in flight
        cache = prepare_cache(tmp_path / "cache")
        src = ResultStore(kafo_cache).path(base_key)
        if src.is_file():
            dst = ResultStore(cache).path(base_key)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_CACHE_DIR": str(cache),
           "KAFO_WORKERS": "1", "KAFO_JOB_LEASE_S": "4"}
    server = start_server(env, log=tmp_path / "serve-1.log")
    try:
        r = httpx.post(f"{server.url}/v1/sweeps", json=SMALL, timeout=10)
        assert r.status_code == 202
        path = r.json()["url"]
        before = _wait(lambda: httpx.get(server.url + path, timeout=10).json(),
                       lambda j: j["status"] != "queued" and j["progress"]["done"] >= 1 or j["status"] in
                       ("done", "failed"), SOLVE_TIMEOUT_S)
        assert before["status"] == "running", before  # the setting is being solved when we crash
    finally:
        server.kill()  # SIGKILL to the service and its worker process
    _skip_if_engine_changed(version, "before the crash")
    assert ResultStore(cache).get(base_key) is not None  # the finished baseline is kept
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as cluster:
        server = start_server({**env, "KAFO_WORKERS": "0", "KAFO_DASK_SCHEDULER": cluster.scheduler_address},
                              log=tmp_path / "serve-2.log")
        try:
            assert httpx.get(f"{server.url}/v1/health").json()["scheduler"] == cluster.scheduler_address
            after = _wait(lambda: httpx.get(server.url + path, timeout=10).json(),
                          lambda j: j["status"] in ("done", "failed", "cancelled"), SOLVE_TIMEOUT_S)
        finally:
            server.stop()
    _skip_if_engine_changed(version, "between the crash and the resumed job")
    assert after["status"] == "done", after
    assert after["attempts"] == 2 and after["progress"]["done"] == after["progress"]["total"] == 2
    result = after["result"]
    assert result["baseline"]["status"] == "solved"
    assert result["baseline"]["from_cache"] is True  # solved before the crash, not again
    setting = result["settings"][0]
    assert setting["status"] == "solved" and not setting["from_cache"] and setting["warm_start_from"] == "locked"
    assert setting["solved_on"].startswith("dask:tcp://127.0.0.1")  # one prediction per task on the cluster
    assert setting_key in ResultStore(cache)
    if cache != kafo_cache:
        shutil.copy(ResultStore(cache).path(setting_key), ResultStore(kafo_cache).path(setting_key))


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_small_sweep_through_the_api(tmp_path, kafo_cache):
    with _client(tmp_path, kafo_cache, workers=1) as c:
        created = c.post("/v1/sweeps", json=SMALL).json()
        job = _wait(lambda: c.get(created["url"]).json(), lambda j: j["status"] in ("done", "failed"),
                    SOLVE_TIMEOUT_S, 0.2)
        assert job["status"] == "done", job
        res = job["result"]
        assert res["baseline"]["status"] == "solved" and res["settings"][0]["status"] == "solved"
        m = res["settings"][0]["measures"]
        assert set(m) == {"foot_clearance_m", "stride_length_m", "cadence_steps_per_min", "hip_flexion_rom_deg"}
        assert res["settings"][0]["change"]["cadence_steps_per_min"]["absolute"] == pytest.approx(
            m["cadence_steps_per_min"] - res["baseline"]["measures"]["cadence_steps_per_min"])
        assert res["recommendation"]["rule"] and res["recommendation"]["reason"]
        assert job["progress"] == {"done": 2, "total": 2, "current": None}

        figs = c.get(f"{created['url']}/figures").json()["figures"]
        assert set(figs) == {"measures", "change", "motor"}
        assert len(figs["measures"]["data"]) >= 6  # right, left, both-sides traces
        detail = c.get(f"{created['url']}/predictions/0/figures").json()["figures"]
        assert set(detail) == {"joint_angles", "ground_reactions", "knee_torque", "stick_figure"}
        assert len(detail["stick_figure"]["frames"]) > 5
        assert c.get(f"{created['url']}/predictions/7/figures").status_code == 404
        assert c.get(f"{created['url']}/predictions/x/figures").status_code == 404

        for fmt, words in (("mot", "pelvis_tilt"), ("sto", "foot_r_force_vx")):
            r = c.get(f"{created['url']}/predictions/baseline/files/{fmt}")
            assert r.status_code == 200 and words in r.text
            assert r.headers["content-disposition"] == f'attachment; filename="locked.{fmt}"'
        data = c.get(f"{created['url']}/predictions/0/files/json").json()
        assert data["knee"]["k_a"] == 30 and len(data["q"][0]) == 31
        assert c.get(f"{created['url']}/predictions/0/files/csv").status_code == 422


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_cancel_a_running_job(tmp_path, kafo_cache):
    with _client(tmp_path, kafo_cache, workers=1) as c:
        created = c.post("/v1/sweeps", json={**SMALL, "grid": {"k_a": [45]}}).json()
        _wait(lambda: c.get(created["url"]).json(),
              lambda j: j["status"] == "running" and j["progress"]["current"] == "k_a=45 deg", SOLVE_TIMEOUT_S, 0.2)
        time.sleep(2.0)
        t0 = time.monotonic()
        assert c.post(f"{created['url']}/cancel").json()["cancel_requested"] is True
        job = _wait(lambda: c.get(created["url"]).json(), lambda j: j["status"] != "running", 60, 0.2)
        assert time.monotonic() - t0 < 30
        assert job["status"] == "cancelled" and job["error"] == "cancelled on request"
        assert job["result"]["settings"][0]["status"] == "cancelled"
        assert job["result"]["baseline"]["status"] == "solved"
