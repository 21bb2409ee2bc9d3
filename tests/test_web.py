"""The web page in a real browser: Playwright driving Debian's Chromium against a served instance.

Fills the form as a physiotherapist would (with an inline error on the way), follows the progress
bar, and checks the dashboard: recommendation and rule, measures, warnings, one setting's figures
with the 3D stick figure. Against a service with a token: the token prompt, a cancelled sweep (no
recommendation), a reopened job filling the form, the recent list, drop-downs that fit their text,
and Swagger UI without a CDN. Screenshots go to test-artifacts/ (gitignored).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import httpx
import pytest

from api.testing import running_server
from ik_trial import opensim_ik
from kafo_tuner import SolveSettings
from kafo_tuner.gait.observed import ObservedGait

try:
    from kafo_tuner import predict  # noqa: F401

    ENGINE = True
except ImportError:  # pragma: no cover
    ENGINE = False

CHROMIUM = os.environ.get("KAFO_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
TIMEOUT_MS = 1_500_000

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
pytestmark = [pytest.mark.usefixtures("kafo_cache"), pytest.mark.skipif(not shutil.which(CHROMIUM) and not Path(CHROMIUM).exists(),
                                reason=f"no Chromium at {CHROMIUM} (apt-get install chromium)")]




@pytest.fixture(scope="module")
def server(tmp_path_factory, kafo_cache):
    tmp = tmp_path_factory.mktemp("web")
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp / 'jobs.db'}", "KAFO_CACHE_DIR": str(kafo_cache),
           "KAFO_WORKERS": "1"}
    with running_server(env, log=tmp / "serve.log") as srv:
        yield srv


@pytest.fixture(scope="module")
def page(server):
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1280, "height": 1000})
        pg.requests = []  # type: ignore[attr-defined]
        pg.on("request", lambda req: pg.requests.append(req.url))
        pg.errors = []  # type: ignore[attr-defined]
        pg.on("pageerror", lambda exc: pg.errors.append(str(exc)))
        yield pg
        browser.close()


def test_form_shows_inline_validation(server, page):
    page.goto(server.url + "/")
    assert page.input_value("#ka_from") == "20" and page.input_value("#ka_to") == "50"
    assert page.input_value("#ka_step") == "10" and page.input_value("#k_s") == "-0.3"
    page.fill("#height_m", "172")
    err = page.locator('p.error[data-for="height_m"]')
    err.wait_for(state="visible")
    assert "1.20 m and 2.20 m" in err.inner_text()
    page.fill("#height_m", "1.72")
    err.wait_for(state="hidden")
    page.click("#advanced summary")
    page.fill("#k_s", "3")  # accepted by the browser, refused by the server's monotonic-phase rule
    grid_err = page.locator('p.error[data-for="grid"]')
    grid_err.wait_for(state="visible")
    assert "not monotonic" in grid_err.inner_text()
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "web-form-validation.png"), full_page=True)
    page.fill("#k_s", "-0.3")
    grid_err.wait_for(state="hidden")
    meshes = httpx.get(server.url + "/v1/health").json()["meshes"]  # the form offers exactly what the API accepts
    assert page.eval_on_selector_all("#mesh option", "els => els.map(e => e.value)") == meshes
    # the thorough choice asks for the configuration of the mesh study, and the API takes it
    page.select_option("#mesh", "dense_support")
    body = page.evaluate("() => buildRequest().body")
    how = body["settings"]
    assert (how["mesh"], how["symmetric"], how["tolerance"], how["restarts"]) == ("dense_support", True, 1e-8, True)
    assert httpx.post(server.url + "/v1/sweeps/validate", json=body).json()["valid"] is True
    # the clinician choice: tight, several starts each, on the clinician mesh: the API's clinician preset
    page.select_option("#mesh", "dense_swing_fine")
    body = page.evaluate("() => buildRequest().body")
    how = body["settings"]
    assert SolveSettings(**how) == SolveSettings(preset="clinician").but(), how
    assert httpx.post(server.url + "/v1/sweeps/validate", json=body).json()["valid"] is True
    # a result solved from several starts lists, per setting, the starts and how far their measures lie apart
    page.evaluate("""() => {
      const m = {foot_clearance_m: {right: 0.022, left: 0.022}, stride_length_m: 0.55, cadence_steps_per_min: 21.5,
                 hip_flexion_rom_deg: {right: 14.8, left: 14.8}};
      const starts = [{start: "locked", usable: true, kept: false}, {start: "reference", usable: true, kept: true},
                      {start: "k_a=40 deg", usable: false, kept: false}];
      const spread = {"foot_clearance_m.right": 0.0015, "foot_clearance_m.left": 0.0004, "stride_length_m": 0,
                      "cadence_steps_per_min": 0, "hip_flexion_rom_deg.right": 2.6, "hip_flexion_rom_deg.left": 1.0};
      renderStarts({baseline: {label: "locked", starts: []},
                    settings: [{label: "k_a=30 deg", measures: m, starts, spread}]});
    }""")
    shown = page.text_content("#starts")
    assert "k_a=30 deg: best of 2 usable start(s) of 3, kept the one from reference" in shown
    assert "up to 0.15 cm apart" in shown and "up to 2.6°" in shown


def test_the_observed_walk_goes_into_the_request_and_the_api_takes_it(server, page):
    page.goto(server.url + "/")
    assert "observed" not in page.evaluate("() => buildRequest().body")  # nothing entered: a typical walk
    page.click("#observed-walk summary")
    page.fill("#obs_cadence", "30.2")
    page.fill("#obs_stride", "0.51")
    page.fill("#obs_rom_r", "58")
    page.fill("#obs_rom_l", "54")
    page.fill("#obs_clear_r", "3.6")
    page.fill("#obs_clear_l", "1.5")
    body = page.evaluate("() => buildRequest().body")
    assert body["observed"] == {"cadence_steps_per_min": 30.2, "stride_length_m": 0.51,
                                "hip_flexion_rom_deg": {"right": 58, "left": 54},
                                "foot_clearance_m": {"right": pytest.approx(0.036), "left": pytest.approx(0.015)}}
    assert httpx.post(server.url + "/v1/sweeps/validate", json=body).json()["valid"] is True
    page.fill("#obs_rom_l", "")  # one side only: refused in the form, before any request
    err = page.locator('p.error[data-for="obs_rom"]')
    err.wait_for(state="visible")
    assert "both sides" in err.inner_text()
    # the server's own check (speed against stride x cadence) reaches the form's observed section
    page.fill("#obs_rom_l", "54")
    page.fill("#obs_speed", "0.9")
    body = page.evaluate("() => buildRequest().body")
    r = httpx.post(server.url + "/v1/sweeps/validate", json=body)
    assert r.status_code == 422 and "disagrees" in r.text and '"observed"' in r.text


def test_a_recorded_trial_is_uploaded_from_the_form_and_named_in_the_request(server, page, sci_model, tmp_path):
    mot = opensim_ik(sci_model, tmp_path)["dir"] / "ik.mot"  # a file OpenSim itself wrote
    read = ObservedGait.from_mot(mot)
    page.goto(server.url + "/")
    page.click("#observed-walk summary")
    page.set_input_files("#obs_mot", str(mot))
    page.locator("#obs_mot_remove").wait_for(state="visible")
    info = page.text_content("#obs_mot_info")
    assert f"ik.mot: {len(read.recording.time)} samples" in info and f"{read.cadence_steps_per_min:.1f} steps/min" in info
    assert page.get_attribute("#obs_stride", "placeholder") == f"{read.stride_length_m:.2f}"
    page.fill("#obs_clear_r", "3.6")
    page.fill("#obs_clear_l", "1.5")
    body = page.evaluate("() => buildRequest().body")
    assert len(body["recording"]) == 32 and set(body["observed"]) == {"foot_clearance_m"}
    assert httpx.post(server.url + "/v1/sweeps/validate", json=body).json()["valid"] is True
    page.screenshot(path=str(ARTIFACTS / "web-recorded-trial.png"), full_page=True)
    # a file that is not one cycle: the service's reason under the field, and no recording in the request
    bad = tmp_path / "notes.mot"
    bad.write_text("My notes on today's walk.\n")
    page.set_input_files("#obs_mot", str(bad))
    err = page.locator('p.error[data-for="obs_mot"]')
    err.wait_for(state="visible")
    assert "notes.mot: not an OpenSim storage file" in err.inner_text()
    assert "recording" not in page.evaluate("() => buildRequest().body")
    page.set_input_files("#obs_mot", str(mot))
    page.locator("#obs_mot_remove").wait_for(state="visible")
    page.click("#obs_mot_remove")
    assert "recording" not in page.evaluate("() => buildRequest().body")
    assert page.get_attribute("#obs_stride", "placeholder") == ""
    assert not page.errors, page.errors


@pytest.mark.slow  # a real sweep: slow tier
@pytest.mark.skipif(not ENGINE, reason="prediction engine not available")
def test_sweep_from_the_form_to_the_dashboard(server, page):
    page.goto(server.url + "/")
    page.fill("#mass_kg", "72")
    page.fill("#height_m", "1.72")
    page.select_option("#sex", "male")
    page.fill("#hip_capacity", "80")
    page.fill("#motor_limit", "34")
    page.fill("#ka_from", "30")
    page.fill("#ka_to", "30")
    page.select_option("#mesh", "coarse")
    page.locator("#summary-line").filter(has_text="2 predictions").wait_for()
    page.evaluate("""() => { window.__progress = [];
        new MutationObserver(() => window.__progress.push([+document.getElementById('progress').value,
            +document.getElementById('progress').max])).observe(document.getElementById('progress'),
            {attributes: true}); }""")
    page.click("#submit")
    page.locator("#job").wait_for(state="visible")
    page.locator("#progress-text").filter(has_text="done: 2 of 2 predictions").wait_for(timeout=TIMEOUT_MS)
    seen = page.evaluate("window.__progress")
    assert seen and seen[-1] == [2, 2] and all(a[0] <= b[0] for a, b in zip(seen, seen[1:]))
    page.wait_for_selector('body[data-dashboard="ready"]', timeout=120_000)
    page.wait_for_selector('body[data-setting]', timeout=120_000)
    assert page.locator("#rec-title").inner_text().startswith(("Recommended", "No recommendation"))
    assert "eligible" in page.locator("#recommendation .rule").text_content()  # inside a closed <details>
    assert "not to decide" in page.locator("#preview-note").inner_text()  # the coarse mesh says it is a preview
    assert page.locator("#fig-measures .main-svg").count() > 0
    assert page.locator("#fig-change .main-svg").count() > 0
    assert page.locator("#settings-table tr").count() == 3
    assert page.locator("#warnings").inner_text() != ""
    for fig in ("stick_figure", "knee_torque", "joint_angles", "ground_reactions"):
        assert page.locator(f"#fig-{fig} .main-svg").count() > 0, fig
    assert page.locator("#fig-stick_figure .gl-container, #fig-stick_figure canvas").count() > 0
    assert "motor limit" in page.locator("#fig-knee_torque").inner_text()
    options = page.locator("#setting-pick option").all_inner_texts()
    assert options == ["locked knee", "k_a=30 deg"]
    page.select_option("#setting-pick", "baseline")
    page.wait_for_selector('body[data-setting="baseline"]')
    page.select_option("#setting-pick", "0")
    page.wait_for_selector('body[data-setting="0"]')
    page.click("#fig-stick_figure .updatemenu-button")  # play the animation
    page.wait_for_timeout(800)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "web-dashboard.png"), full_page=True)
    assert all(u.startswith(server.url) or u.startswith(("data:", "blob:")) for u in page.requests), \
        [u for u in page.requests if not u.startswith(server.url)]
    assert not page.errors, page.errors


# ----------------------------------------------------------------------------- a service with a token (no solve)

TOKEN = "web-token-0123456789abcdef"
SCI = {"mass_kg": 64.5, "height_m": 1.68, "sex": "female", "hip_capacity": 0.7}


@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    """A service with a token and no workers: jobs are made here and finished by the test (no solve)."""
    tmp = tmp_path_factory.mktemp("web-token")
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp / 'jobs.db'}", "KAFO_CACHE_DIR": str(tmp / "cache"),
           "KAFO_WORKERS": "0", "KAFO_API_TOKEN": TOKEN}
    with running_server(env, log=tmp / "serve.log") as srv:
        srv.database_url = env["KAFO_DATABASE_URL"]  # type: ignore[attr-defined]
        srv.cache = tmp / "cache"  # type: ignore[attr-defined]
        yield srv


def _cancelled_job(server) -> str:
    """A sweep cancelled after its locked knee, as the service stores it (the result of a stopped sweep)."""
    from api.jobs import JobStore
    from kafo_tuner import Device, SolveSettings, Subject
    from kafo_tuner.study.results_store import ResultStore
    from kafo_tuner.study.sweep import SweepGrid, sweep

    body = {"subject": SCI, "device": {"knee_motor_peak_torque_nm": 30.0},
            "grid": {"k_a": [25, 35, 45], "t_c": [0.6]}, "settings": {"mesh": "coarse"}}
    r = httpx.post(f"{server.url}/v1/sweeps", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    result = sweep(Subject(**SCI), Device(knee_motor_peak_torque_nm=30.0), SweepGrid(k_a=[25, 35, 45], t_c=[0.6]),
                   settings=SolveSettings(mesh="coarse"), store=ResultStore(server.cache),
                   should_stop=lambda: True).model_dump(mode="json")
    result["recommendation"]["label"] = "locked"  # what a cancelled sweep used to be shown as recommending
    store = JobStore(server.database_url)
    claimed = store.claim("web-test", 30)
    assert claimed is not None and claimed.id == job_id
    store.finish(job_id, "web-test", "cancelled", result=result, error="cancelled on request")
    store.engine.dispose()
    return job_id


def test_token_prompt_cancelled_sweep_and_reopened_job(token_server, page):
    page.requests.clear()
    job_id = _cancelled_job(token_server)
    assert httpx.get(f"{token_server.url}/v1/sweeps").status_code == 401
    page.goto(f"{token_server.url}/?job={job_id}")
    page.locator("#token-dialog").wait_for(state="visible")  # asked once
    page.fill("#token-input", TOKEN)
    page.click("#token-submit")
    page.locator("#token-dialog").wait_for(state="hidden")
    # the reopened job fills the form from its request
    page.wait_for_function("() => document.getElementById('mass_kg').value === '64.5'")
    assert page.input_value("#height_m") == "1.68" and page.input_value("#sex") == "female"
    assert page.input_value("#hip_capacity") == "70" and page.input_value("#motor_limit") == "30"
    assert (page.input_value("#ka_from"), page.input_value("#ka_to"), page.input_value("#ka_step")) == ("25", "45", "10")
    assert page.input_value("#t_c") == "0.6" and page.input_value("#mesh") == "coarse"
    # cancelled: it says so, and recommends nothing
    page.locator("#progress-text").filter(has_text="cancelled").wait_for()
    title = page.locator("#rec-title")
    title.wait_for()
    assert title.inner_text() == "Cancelled: no recommendation"
    assert "Recommended" not in page.locator("#recommendation").inner_text()
    assert page.locator("#settings-table tr.recommended").count() == 0  # no row marked as the recommendation
    box = page.evaluate("() => { const r = document.getElementById('progress-box').getBoundingClientRect();"
                        " return [r.top, r.bottom, window.innerHeight]; }")
    assert 0 <= box[0] and box[1] <= box[2], box  # the progress box was scrolled into view
    # recent predictions: the owner's jobs, with subject and settings
    recent = page.locator("#recent-list li").first
    recent.wait_for()
    text = recent.inner_text()
    assert "64.5 kg, 1.68 m, female" in text and "k_a 25°, 35°, 45°" in text and "t_c 0.6 s" in text
    assert "cancelled" in text
    # the token is kept for the session: a reload does not ask again
    page.reload()
    page.locator("#recent-list li a").first.wait_for()
    assert not page.locator("#token-dialog").is_visible()
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "web-cancelled-reopened.png"), full_page=True)
    assert not page.errors, page.errors


def test_drop_downs_fit_their_text_and_the_page_works_offline(token_server, page):
    page.requests.clear()
    page.goto(f"{token_server.url}/")
    for sel in ("#mesh", "#pattern", "#sex"):
        fits = page.evaluate("""(sel) => {
            const el = document.querySelector(sel), cs = getComputedStyle(el);
            const ctx = document.createElement('canvas').getContext('2d'); ctx.font = cs.font;
            const room = el.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight) - 16;
            return [...el.options].map(o => [o.text, ctx.measureText(o.text).width <= room]); }""", sel)
        assert all(ok for _, ok in fits), (sel, fits)
    assert page.input_value("#mesh") == "dense_swing_fine"  # the clinician path unless the user asks otherwise
    assert page.locator("#mesh-hint").inner_text().startswith("The clinician path")
    assert httpx.get(f"{token_server.url}/favicon.ico").status_code == 200
    page.goto(f"{token_server.url}/docs")
    page.locator(".swagger-ui .info").wait_for()
    assert all(u.startswith(token_server.url) or u.startswith(("data:", "blob:")) for u in page.requests), \
        [u for u in page.requests if not u.startswith(token_server.url)]
