"""Uploading a recorded locked-knee trial (``POST /v1/recordings``) and naming it in a sweep request.

The file uploaded is one OpenSim 4.6 wrote itself (its inverse kinematics, ``tests/ik_trial.py``): what the
service stores and queues must be what ``ObservedGait.from_mot`` reads from that file, with the clinic's
own fields laid over it. A file that is not one cycle, a body that is not a file, an unknown id and a trial
that disagrees with the clinic's fields are refused, each naming what is wrong.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from api.config import MAX_RECORDING_BYTES, Settings
from api.recording_store import RecordingStore
from ik_trial import opensim_ik
from kafo_tuner.gait.observed import ObservedGait

pytestmark = pytest.mark.usefixtures("kafo_cache")

SWEEP = {"subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [30]},
         "settings": {"preset": "preview"}}
TEXT = {"Content-Type": "text/plain"}


@pytest.fixture(scope="module")
def client(tmp_path_factory, kafo_cache):
    """An API-only instance (no workers): jobs stay queued, their stored requests can be read back."""
    tmp = tmp_path_factory.mktemp("recordings")
    settings = Settings(database_url=f"sqlite:///{tmp / 'jobs.db'}", cache_dir=tmp / "cache", workers=0)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="module")
def ik_mot(sci_model, tmp_path_factory) -> Path:
    return opensim_ik(sci_model, tmp_path_factory.mktemp("opensim_ik"))["dir"] / "ik.mot"


def _upload(client: TestClient, path: Path):
    return client.post("/v1/recordings", params={"name": path.name}, content=path.read_bytes(), headers=TEXT)


def test_an_opensim_ik_file_is_stored_and_queued_as_read(client, ik_mot):
    read = ObservedGait.from_mot(ik_mot)
    r = _upload(client, ik_mot)
    assert r.status_code == 201, r.text
    up = r.json()
    assert up["source"] == "ik.mot" and up["rows"] == len(read.recording.time)
    assert up["coordinates"] == sorted(read.recording.coordinates)
    assert up["observed"]["recording"] is None  # the answer is a summary, not the samples
    assert up["observed"]["cadence_steps_per_min"] == pytest.approx(read.cadence_steps_per_min)
    assert _upload(client, ik_mot).json()["id"] == up["id"]  # the same file names the same stored trial

    body = {**SWEEP, "recording": up["id"], "observed": {"foot_clearance_m": {"right": 0.036, "left": 0.015}}}
    assert client.post("/v1/sweeps/validate", json=body).json()["valid"] is True
    created = client.post("/v1/sweeps", json=body)
    assert created.status_code == 202, created.text
    queued = client.get(created.json()["url"]).json()["request"]
    client.post(created.json()["url"] + "/cancel")
    observed = ObservedGait.model_validate(queued["observed"])
    assert observed.recording == read.recording  # the worker gets the trial itself, not an id it must resolve
    assert observed.stride_length_m == read.stride_length_m and observed.hip_flexion_rom_deg == read.hip_flexion_rom_deg
    assert (observed.foot_clearance_m.right, observed.foot_clearance_m.left) == (0.036, 0.015)  # the clinic's own


def test_a_trial_the_clinic_contradicts_is_refused_naming_observed(client, ik_mot):
    up = _upload(client, ik_mot).json()
    speed = 3 * up["observed"]["stride_length_m"] * up["observed"]["cadence_steps_per_min"] / 120  # 3 x the trial's
    r = client.post("/v1/sweeps", json={**SWEEP, "recording": up["id"], "observed": {"walking_speed_m_s": speed}})
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "observed"] and "ik.mot" in err["msg"] and "disagrees" in err["msg"]


def test_an_unknown_recording_is_refused_naming_the_field(client):
    r = client.post("/v1/sweeps/validate", json={**SWEEP, "recording": "0" * 32})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "recording"]
    assert "upload the .mot again" in r.json()["detail"][0]["msg"]
    r = client.post("/v1/sweeps/validate", json={**SWEEP, "recording": "../../etc/passwd"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "recording"]


@pytest.mark.parametrize("content, words", [
    (b"time\tpelvis_tx\n0\t0\n", "no 'endheader' line"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not an OpenSim storage file"),
    ("Coordinates\nendheader\ntime\tpelvis_tx\thip_flexion_r\thip_flexion_l\n" + "".join(
        f"{t}\t{0.05 * t}\t10\t10\n" for t in range(12)), "not one gait cycle|hip flexion ROM"),
])
def test_a_file_that_is_not_a_cycle_is_422_saying_why(client, content, words):
    r = client.post("/v1/recordings", params={"name": "walk.mot"}, content=content, headers=TEXT)
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body"] and err["msg"].startswith("walk.mot: ")
    assert any(w in err["msg"] for w in words.split("|")), err["msg"]


def test_an_upload_must_be_the_file_itself_and_not_too_large(client, ik_mot):
    r = client.post("/v1/recordings", json={"file": ik_mot.read_text()})
    assert r.status_code == 415 and "text/plain" in r.json()["detail"]
    r = client.post("/v1/recordings", content=b"x" * (MAX_RECORDING_BYTES + 1), headers=TEXT)
    assert r.status_code == 413
    r = client.post("/v1/recordings", params={"name": "../x.mot"}, content=ik_mot.read_bytes(), headers=TEXT)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "name"]
    # a file larger than a JSON request may be (64 KB) is taken on this route, and only here
    big = ik_mot.read_text() + "\n" * (70 * 1024)
    assert client.post("/v1/recordings", content=big.encode(), headers=TEXT).status_code == 201
    assert client.post("/v1/sweeps", content=big.encode(), headers=TEXT).status_code in (413, 415)


def test_a_trial_past_the_retention_period_is_removed_and_then_refused(client, ik_mot):
    up = _upload(client, ik_mot).json()
    store = RecordingStore(client.app.state.settings.cache_dir)
    path = store.root / f"{up['id']}.json.gz"
    assert store.discard_older_than(days=30) == 0 and path.exists()
    old = time.time() - 31 * 86400
    os.utime(path, (old, old))
    assert store.discard_older_than(days=30) == 1 and not path.exists()
    r = client.post("/v1/sweeps/validate", json={**SWEEP, "recording": up["id"]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "recording"]
