// kafo-tuner web page: the sweep form, job progress and the dashboard (Plotly served locally).
"use strict";

const $ = (id) => document.getElementById(id);
const state = { job: null, timer: null, validateTimer: null, result: null, auth: "open", recording: null };
const TOKEN_KEY = "kafo-tuner-token";

// ------------------------------------------------------------------ access: the bearer token, kept for the session
function askToken(message) {
  // resolves once the user has entered a token in the dialog
  return new Promise((resolve) => {
    const dlg = $("token-dialog");
    $("token-message").textContent = message || "";
    $("token-input").value = "";
    const done = (ev) => {
      ev.preventDefault();
      const t = $("token-input").value.trim();
      if (!t) return;
      sessionStorage.setItem(TOKEN_KEY, t);
      $("token-form").removeEventListener("submit", done);
      dlg.close();
      resolve(t);
    };
    $("token-form").addEventListener("submit", done);
    if (!dlg.open) dlg.showModal();
    $("token-input").focus();
  });
}

async function api(path, opts = {}) {
  // fetch with the session's token; a 401 asks for the token (again) and retries
  for (let attempt = 0; attempt < 3; attempt++) {
    const headers = { ...(opts.headers || {}) };
    const token = sessionStorage.getItem(TOKEN_KEY);
    if (token) headers.Authorization = `Bearer ${token}`;
    const r = await fetch(path, { ...opts, headers });
    if (r.status !== 401 || path === "/v1/health") return r;
    sessionStorage.removeItem(TOKEN_KEY);
    await askToken(token ? "That token was not accepted. Enter the token you were given for this service."
                         : "This service needs the access token you were given. It is kept until you close this tab.");
  }
  return fetch(path, opts);
}

async function download(url, filename) {
  // file links cannot carry the token: fetch the file, then hand it to the browser
  const r = await api(url);
  if (!r.ok) { $("job-error").textContent = `The download failed (${r.status}).`; return; }
  const a = document.createElement("a");
  a.href = URL.createObjectURL(await r.blob()); a.download = filename;
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}
const PCT = (v) => (v === null || v === undefined ? "–" : `${v >= 0 ? "+" : ""}${v.toFixed(1)} %`);

// ------------------------------------------------------------------ form -> request
function numbers(text) {
  const parts = String(text).split(/[,;\s]+/).filter((s) => s.length);
  return parts.map((s) => Number(s.replace(",", ".")));
}

function kaValues(errors) {
  const a = Number($("ka_from").value), b = Number($("ka_to").value), step = Number($("ka_step").value);
  if (![a, b, step].every(Number.isFinite) || $("ka_from").value === "" || $("ka_to").value === "") {
    errors.k_a = "Enter the first and last maximum knee flexion and the step, in degrees."; return [];
  }
  if (a < 0 || b > 90 || a > b) { errors.k_a = "Maximum knee flexion runs from 0 to 90°, first value not above the last."; return []; }
  if (!(step > 0)) { errors.k_a = "The step must be more than 0°."; return []; }
  const out = [];
  for (let v = a; v <= b + 1e-9 && out.length < 200; v += step) out.push(Math.round(v * 1000) / 1000);
  return out;
}

function buildRequest() {
  const errors = {};
  const val = (id) => $(id).value.trim();
  const num = (id) => Number(val(id));
  const subject = { mass_kg: num("mass_kg"), height_m: num("height_m"), sex: val("sex"),
                    hip_capacity: num("hip_capacity") / 100 };
  if (!(val("mass_kg") !== "" && subject.mass_kg > 25 && subject.mass_kg <= 200)) errors.mass_kg = "Body mass must be more than 25 kg and at most 200 kg.";
  if (!(val("height_m") !== "" && subject.height_m >= 1.2 && subject.height_m <= 2.2)) errors.height_m = "Height must be between 1.20 m and 2.20 m (in metres, e.g. 1.72).";
  if (!(val("hip_capacity") !== "" && subject.hip_capacity > 0 && subject.hip_capacity <= 1)) errors.hip_capacity = "Hip effort must be more than 0 % and at most 100 %.";
  const device = { knee_motor_peak_torque_nm: num("motor_limit") };
  if (!(val("motor_limit") !== "" && device.knee_motor_peak_torque_nm > 0 && device.knee_motor_peak_torque_nm <= 300)) errors.motor_limit = "Motor peak torque must be more than 0 and at most 300 N m.";
  if (val("crutch_length") !== "") {
    device.crutch_length_m = num("crutch_length");
    if (!(device.crutch_length_m > 0.4 && device.crutch_length_m <= 1.4)) errors.crutch_length = "Crutch length must be more than 0.40 m and at most 1.40 m, or empty.";
  }
  const grid = { k_a: kaValues(errors) };
  for (const p of ["k_s", "k_w", "t_c"]) {
    const vs = numbers(val(p));
    if (!vs.length || !vs.every(Number.isFinite)) errors[p] = "Enter one number, or several separated by commas.";
    else grid[p] = vs;
  }
  if (grid.t_c && grid.t_c.some((v) => !(v > 0 && v <= 3))) errors.t_c = "Flexion–extension time must be more than 0 s and at most 3 s.";
  const n = Object.values(grid).reduce((acc, v) => acc * (v.length || 0), 1);
  if (!errors.k_a && n > (state.maxSettings || 48)) errors.grid = `That is ${n} settings; at most ${state.maxSettings || 48} can be tried at once.`;
  const mesh = val("mesh");
  // thorough: the mesh study's configuration (dense-support mesh, half cycle mirrored, IPOPT tolerance 1e-8), each
  // prediction the best of several starts; dense_support_fine: that mesh halved; clinician: the mesh-converged one
  // (more intervals in the leg swings and after strikes), several starts each, compiled derivatives: the API's
  // clinician preset
  const ACCURATE = { dense_support: { symmetric: true, tolerance: 1e-8, restarts: true },
                     dense_support_fine: { symmetric: true, tolerance: 1e-8, restarts: true },
                     dense_swing_fine: { symmetric: true, tolerance: 1e-8, restarts: true, derivatives: "compiled" } };
  const accurate = ACCURATE[mesh] || {};
  const observed = observedWalk(errors);
  return { body: { subject, device, grid, pattern: val("pattern"), settings: { mesh, ...accurate },
                   ...(observed ? { observed } : {}), ...(state.recording ? { recording: state.recording.id } : {}) },
           errors, n };
}

function observedWalk(errors) {
  // what the clinic measured of today's locked-knee walk; null when nothing was entered
  const val = (id) => $(id).value.trim();
  const obs = {};
  const one = (id, key, lo, hi, scale, msg) => {
    if (val(id) === "") return;
    const v = Number(val(id)) * scale;
    if (!(Number.isFinite(v) && v >= lo && v <= hi)) errors[id] = msg; else obs[key] = v;
  };
  one("obs_cadence", "cadence_steps_per_min", 10, 90, 1, "Cadence must be between 10 and 90 steps/min, or empty.");
  one("obs_stride", "stride_length_m", 0.15, 1.5, 1, "Stride must be between 0.15 and 1.5 m, or empty.");
  one("obs_speed", "walking_speed_m_s", 0.021, 1.5, 1, "Speed must be above 0.02 and at most 1.5 m/s, or empty.");
  const pair = (r, l, key, lo, hi, scale, err, msg) => {
    if (val(r) === "" && val(l) === "") return;
    const vs = [Number(val(r)) * scale, Number(val(l)) * scale];
    if (val(r) === "" || val(l) === "" || !vs.every((v) => Number.isFinite(v) && v >= lo && v <= hi)) errors[err] = msg;
    else obs[key] = { right: vs[0], left: vs[1] };
  };
  pair("obs_rom_r", "obs_rom_l", "hip_flexion_rom_deg", 5, 90, 1, "obs_rom", "Give both sides, 5 to 90 deg each.");
  pair("obs_clear_r", "obs_clear_l", "foot_clearance_m", 0, 0.2, 0.01, "obs_clear", "Give both sides, 0 to 20 cm each.");
  return Object.keys(obs).length ? obs : null;
}

// ------------------------------------------------------------------ a recorded trial: uploaded once, named by its id
function showRecording(rec) {
  // what was read from the trial, as the placeholders of the fields it fills
  state.recording = rec;
  const o = (rec && rec.observed) || {};
  const hint = (id, v) => { $(id).placeholder = v === undefined || v === null ? "" : String(v); };
  hint("obs_cadence", o.cadence_steps_per_min && o.cadence_steps_per_min.toFixed(1));
  hint("obs_stride", o.stride_length_m && o.stride_length_m.toFixed(2));
  const rom = o.hip_flexion_rom_deg;
  hint("obs_rom_r", rom && rom.right.toFixed(0)); hint("obs_rom_l", rom && rom.left.toFixed(0));
  $("obs_mot_remove").hidden = !rec;
  $("obs_mot_info").textContent = !rec ? "One locked-knee gait cycle from left crutch off. The prediction then " +
      "starts from this walk; what you enter below replaces what is measured from it."
    : `${rec.source}: ${rec.rows} samples over ${rec.duration_s.toFixed(2)} s, ${rec.coordinates.length} coordinates` +
      (o.cadence_steps_per_min ? `; cadence ${o.cadence_steps_per_min.toFixed(1)} steps/min, stride ` +
        `${o.stride_length_m.toFixed(2)} m, hip flexion range ${rom.right.toFixed(0)} / ${rom.left.toFixed(0)}°` : "") +
      ". The prediction starts from this walk; what you enter below replaces what is measured from it.";
}

async function uploadRecording() {
  const file = $("obs_mot").files[0];
  showRecording(null);
  if (!file) { scheduleValidate(); return; }
  const errors = {};
  try {
    const r = await api(`/v1/recordings?name=${encodeURIComponent(file.name)}`,
                        { method: "POST", headers: { "Content-Type": "text/plain" }, body: file });
    const data = await r.json();
    if (r.status === 201) showRecording(data);
    else if (r.status === 422) errors.obs_mot = (data.detail || []).map((e) => e.msg).join(" ");
    else errors.obs_mot = `${file.name}: ${data.detail || `the service answered ${r.status}`}.`;
  } catch (err) { errors.obs_mot = `The service does not answer (${err}).`; }
  if (errors.obs_mot) { $("obs_mot").value = ""; showErrors(errors); } else scheduleValidate();
}

function removeRecording() { $("obs_mot").value = ""; showRecording(null); scheduleValidate(); }

// ------------------------------------------------------------------ inline messages
const FIELD_OF = { "subject.mass_kg": "mass_kg", "subject.height_m": "height_m", "subject.sex": "sex",
  "subject.hip_capacity": "hip_capacity", "device.knee_motor_peak_torque_nm": "motor_limit",
  "device.crutch_length_m": "crutch_length", "grid.k_a": "k_a", "grid.k_s": "k_s", "grid.k_w": "k_w",
  "grid.t_c": "t_c", grid: "grid", pattern: "pattern", "settings.mesh": "mesh", settings: "mesh",
  "observed.cadence_steps_per_min": "obs_cadence", "observed.stride_length_m": "obs_stride",
  "observed.walking_speed_m_s": "obs_speed", "observed.hip_flexion_rom_deg": "obs_rom",
  "observed.foot_clearance_m": "obs_clear", observed: "observed", recording: "obs_mot" };

function showErrors(errors) {
  document.querySelectorAll("p.error[data-for]").forEach((p) => {
    const msg = errors[p.dataset.for] || "";
    p.textContent = msg;
    const input = $(p.dataset.for);
    if (input) input.setAttribute("aria-invalid", msg ? "true" : "false");
  });
  if (errors.k_s || errors.k_w || errors.t_c || (errors.grid && /k_s|k_w|t_c/.test(errors.grid))) $("advanced").open = true;
}

function serverErrors(detail) {
  const errors = {};
  if (!Array.isArray(detail)) { errors.form = String(detail || "The request was refused."); return errors; }
  for (const e of detail) {
    const loc = (e.loc || []).filter((x) => x !== "body" && typeof x === "string").join(".");
    const field = FIELD_OF[loc] || FIELD_OF[loc.split(".").slice(0, 2).join(".")] || "form";
    const msg = String(e.msg || "").replace(/^Value error, /, "");
    errors[field] = errors[field] ? `${errors[field]} ${msg}` : msg;
  }
  return errors;
}

async function validate() {
  const { body, errors, n } = buildRequest();
  $("ka_preview").textContent = body.grid.k_a.length ? `tries ${body.grid.k_a.map((v) => v + "°").join(", ")}` : "";
  if (Object.keys(errors).length) { showErrors(errors); $("summary-line").textContent = ""; return false; }
  try {
    const r = await api("/v1/sweeps/validate", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    const data = await r.json();
    if (r.status === 422) { showErrors(serverErrors(data.detail)); $("summary-line").textContent = ""; return false; }
    showErrors({});
    $("summary-line").textContent = `${n} setting${n === 1 ? "" : "s"} + the locked knee = ${n + 1} predictions`;
    return r.ok;
  } catch (err) { showErrors({ form: `The service does not answer (${err}).` }); return false; }
}

function scheduleValidate() { clearTimeout(state.validateTimer); state.validateTimer = setTimeout(validate, 350); }

// ------------------------------------------------------------------ job
async function submit(ev) {
  ev.preventDefault();
  const { body, errors } = buildRequest();
  if (Object.keys(errors).length) { showErrors(errors); return; }
  $("submit").disabled = true;
  try {
    const r = await api("/v1/sweeps", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    const data = await r.json();
    if (r.status === 422) { showErrors(serverErrors(data.detail)); return; }
    if (!r.ok) { showErrors({ form: data.detail || `The service answered ${r.status}.` }); return; }
    showErrors({});
    follow(data.id);
  } catch (err) { showErrors({ form: `The service does not answer (${err}).` }); }
  finally { $("submit").disabled = false; }
}

function follow(id, fill = false) {
  state.job = id; state.result = null; state.fill = fill;
  history.replaceState(null, "", `/?job=${id}`);
  $("job").hidden = false; $("dashboard").hidden = true; $("job-error").textContent = "";
  $("cancel").hidden = false;
  $("progress-box").scrollIntoView({ behavior: "smooth", block: "center" });
  clearTimeout(state.timer);
  poll();
}

// ------------------------------------------------------------------ a job's request -> the form
function fillForm(req) {
  const set = (id, v) => { if (v !== undefined && v !== null) $(id).value = String(v); };
  const s = req.subject || {}, d = req.device || {}, g = req.grid || {};
  set("mass_kg", s.mass_kg); set("height_m", s.height_m); set("sex", s.sex);
  if (s.hip_capacity !== undefined) set("hip_capacity", Math.round(s.hip_capacity * 1000) / 10);
  set("motor_limit", d.knee_motor_peak_torque_nm);
  $("crutch_length").value = d.crutch_length_m === undefined || d.crutch_length_m === null ? "" : String(d.crutch_length_m);
  const ka = (g.k_a || []).slice().sort((a, b) => a - b);
  if (ka.length) {
    set("ka_from", ka[0]); set("ka_to", ka[ka.length - 1]);
    set("ka_step", ka.length > 1 ? Math.round((ka[1] - ka[0]) * 1000) / 1000 : 10);
  }
  for (const p of ["k_s", "k_w", "t_c"]) if (g[p]) set(p, g[p].join(", "));
  if (req.pattern && [...$("pattern").options].some((o) => o.value === req.pattern)) set("pattern", req.pattern);
  const how = req.settings || req;  // jobs of API 0.1 gave the mesh at the top level
  if (how.mesh && [...$("mesh").options].some((o) => o.value === how.mesh)) set("mesh", how.mesh);
  const o = req.observed || {};
  set("obs_cadence", o.cadence_steps_per_min); set("obs_stride", o.stride_length_m); set("obs_speed", o.walking_speed_m_s);
  if (o.hip_flexion_rom_deg) { set("obs_rom_r", o.hip_flexion_rom_deg.right); set("obs_rom_l", o.hip_flexion_rom_deg.left); }
  if (o.foot_clearance_m) {
    set("obs_clear_r", Math.round(o.foot_clearance_m.right * 1000) / 10); set("obs_clear_l", Math.round(o.foot_clearance_m.left * 1000) / 10);
  }
  const trial = o.recording;  // a reopened job holds its trial; the upload it named may be gone by now
  showRecording(req.recording && trial ? { id: req.recording, source: trial.source, rows: trial.time.length,
    duration_s: trial.time[trial.time.length - 1] - trial.time[0], coordinates: Object.keys(trial.coordinates),
    observed: o } : null);
  if (req.observed) $("observed-walk").open = true;
  showMeshHint();
  scheduleValidate();
}

function describe(req) {
  // one line: the subject and the settings of a request
  const s = req.subject || {}, g = req.grid || {};
  const parts = [`${s.mass_kg} kg, ${s.height_m} m, ${s.sex}`];
  const names = { k_a: (v) => `${v}°`, t_c: (v) => `${v} s` };
  for (const p of ["k_a", "k_s", "k_w", "t_c"]) {
    if (!g[p]) continue;
    const f = names[p] || ((v) => String(v));
    parts.push(`${p} ${g[p].length > 3 ? `${f(g[p][0])}–${f(g[p][g[p].length - 1])} (${g[p].length} values)` : g[p].map(f).join(", ")}`);
  }
  if (g.left) parts.push("own left-leg settings");
  parts.push(`${(req.settings || req).mesh || "default"} mesh`);
  return parts.join(" · ");
}

async function poll() {
  const id = state.job;
  let job;
  try {
    const r = await api(`/v1/sweeps/${id}`);
    if (r.status === 404) { $("job-error").textContent = "This prediction is not known to the service."; $("cancel").hidden = true; return; }
    job = await r.json();
  } catch (err) { state.timer = setTimeout(poll, 2000); return; }
  if (id !== state.job) return;
  if (state.fill) { state.fill = false; fillForm(job.request || {}); }
  const p = job.progress;
  $("progress").max = Math.max(1, p.total); $("progress").value = p.done;
  const words = { queued: "waiting to start", running: "predicting", done: "done", failed: "failed", cancelled: "cancelled" };
  $("progress-text").textContent = `${words[job.status] || job.status}: ${p.done} of ${p.total} predictions finished`
    + (p.current ? ` — now ${p.current === "locked" ? "the locked knee" : p.current}` : "");
  $("progress-box").dataset.status = job.status;
  if (job.status === "queued" || job.status === "running") { state.timer = setTimeout(poll, 1000); return; }
  $("cancel").hidden = true;
  if (job.status === "failed") $("job-error").textContent = `The prediction failed: ${job.error}`;
  if (job.status === "cancelled") $("job-error").textContent = "Cancelled." + (job.result ? " Results finished before that are shown." : "");
  if (job.result) await showDashboard(id, job.result, job);
  loadRecent();
}

async function cancel() {
  if (!state.job) return;
  await api(`/v1/sweeps/${state.job}/cancel`, { method: "POST" });
}

// ------------------------------------------------------------------ dashboard
function plot(id, fig) {
  const el = $(id);
  if (!el) return Promise.resolve();
  return Plotly.newPlot(el, fig.data, fig.layout, { responsive: true, displaylogo: false })
    .then(() => (fig.frames && fig.frames.length ? Plotly.addFrames(el, fig.frames) : null));
}

function esc(s) { const d = document.createElement("div"); d.textContent = String(s); return d.innerHTML; }

function fmt(v, digits, scale = 1) { return v === null || v === undefined ? "–" : (v * scale).toFixed(digits); }

function renderRecommendation(res, job) {
  const rec = res.recommendation;
  if (job && job.status === "cancelled") {
    const p = job.progress;
    $("recommendation").innerHTML = `<h2 id="rec-title">Cancelled: no recommendation</h2><p id="rec-reason">`
      + `${esc(`The sweep was cancelled after ${p.done} of ${p.total} predictions, so the settings were not all compared. `
      + "What finished before is shown below; submit the sweep again for a recommendation.")}</p>`;
    $("recommendation").dataset.status = "cancelled";
    return;
  }
  $("recommendation").dataset.status = "";
  const title = rec.label === null ? "No recommendation" : rec.label === "locked" ? "Recommended: keep the knee locked"
    : `Recommended setting: ${rec.label}`;
  const preview = res.preview ? `<p id="preview-note" class="preview"><b>Preview</b>: solved coarser or looser than `
    + "the clinician path; its measures have not passed the mesh study, and on the study's patient the quick preview "
    + "ranked the settings in the opposite order. Use it to look, not to decide.</p>" : "";
  $("recommendation").innerHTML = `${preview}<h2 id="rec-title">${esc(title)}</h2><p id="rec-reason">${esc(rec.reason)}</p>`
    + `<details><summary>How this was chosen</summary><p class="rule">${esc(rec.rule)}</p></details>`;
}

function renderWarnings(res) {
  const items = [];
  for (const s of [res.baseline, ...res.settings]) for (const w of s.warnings) items.push(`<li><b>${esc(s.label)}</b>: ${esc(w.message)}</li>`);
  $("warnings").innerHTML = items.length ? `<ul class="warnings">${items.join("")}</ul>` : "<p>No warnings.</p>";
}

function renderTable(res, cancelled = false) {
  const rows = [res.baseline, ...res.settings].map((s) => {
    const m = s.measures; const score = res.recommendation.scores[s.label];
    const cls = !cancelled && s.label === res.recommendation.label ? ' class="recommended"' : "";
    return `<tr${cls}><td>${esc(s.label)}</td><td>${esc(s.status)}</td>`
      + (m ? `<td>${fmt(m.foot_clearance_m.right, 1, 100)} / ${fmt(m.foot_clearance_m.left, 1, 100)}</td><td>${fmt(m.stride_length_m, 3)}</td>`
        + `<td>${fmt(m.cadence_steps_per_min, 1)}</td><td>${fmt(m.hip_flexion_rom_deg.right, 1)} / ${fmt(m.hip_flexion_rom_deg.left, 1)}</td>`
        : "<td>–</td><td>–</td><td>–</td><td>–</td>")
      + `<td>${fmt(s.knee_peak_torque_nm, 1)}</td><td>${score === undefined ? "" : PCT(score)}</td></tr>`;
  });
  $("settings-table").innerHTML = "<table><tr><th>setting</th><th>status</th><th>foot clearance R / L (cm)</th>"
    + "<th>stride (m)</th><th>cadence (steps/min)</th><th>hip flexion ROM R / L (°)</th><th>knee motor peak (N m)</th>"
    + `<th>score</th></tr>${rows.join("")}</table>`;
}

function renderStarts(res) {
  // with restarts: how many starts reached a usable optimum and how far apart their measures lie
  const most = (sp, name) => Math.max(...Object.keys(sp).filter((k) => k.split(".")[0] === name).map((k) => sp[k]));
  const items = [];
  for (const s of [res.baseline, ...res.settings]) {
    if (!s.starts || !s.starts.length) continue;
    const kept = (s.starts.find((r) => r.kept) || {}).start;
    let text = `best of ${s.starts.filter((r) => r.usable).length} usable start(s) of ${s.starts.length}, `
      + (kept === undefined ? "none usable" : `kept the one from ${kept}`);
    if (s.spread) {
      text += `; the starts' foot clearances lie up to ${fmt(most(s.spread, "foot_clearance_m"), 2, 100)} cm apart, `
        + `their hip flexion ROM up to ${fmt(most(s.spread, "hip_flexion_rom_deg"), 1)}°`;
    }
    items.push(`<li><b>${esc(s.label)}</b>: ${esc(text)}</li>`);
  }
  $("starts").innerHTML = items.length
    ? `<h3>Solved from several starts</h3><p>Differences this small are within what the model can tell apart.</p><ul>${items.join("")}</ul>`
    : "";
}

async function showDashboard(id, res, job) {
  state.result = res;
  $("dashboard").hidden = false;
  const cancelled = Boolean(job && job.status === "cancelled");
  renderRecommendation(res, job); renderWarnings(res); renderTable(res, cancelled); renderStarts(res);
  try {
    const r = await api(`/v1/sweeps/${id}/figures`);
    if (r.ok) {
      const figs = (await r.json()).figures;
      await Promise.all(Object.entries(figs).map(([k, f]) => plot(`fig-${k}`, f)));
    }
  } catch (err) { $("job-error").textContent = `Figures could not be loaded (${err}).`; }
  const pick = $("setting-pick");
  pick.innerHTML = "";
  for (const s of [res.baseline, ...res.settings]) {
    if (!s.prediction_id || ["invalid", "failed", "cancelled"].includes(s.status)) continue;
    const opt = document.createElement("option");
    opt.value = s.index === null ? "baseline" : String(s.index);
    opt.textContent = s.label === "locked" ? "locked knee" : s.label;
    if (!cancelled && s.label === res.recommendation.label) opt.selected = true;
    pick.appendChild(opt);
  }
  await showSetting();
  document.body.dataset.dashboard = "ready";
}

async function showSetting() {
  const label = $("setting-pick").value;
  if (!label || !state.job) return;
  const base = `/v1/sweeps/${state.job}/predictions/${label}`;
  const stem = label === "baseline" ? "locked" : `setting_${label}`;
  $("downloads").innerHTML = ["mot", "sto", "json"].map((f) => `<a href="${base}/files/${f}" data-file="${stem}.${f}">`
    + `${f === "json" ? "JSON" : "." + f}</a>`).join(" · ").replace(/^/, " download: ");
  try {
    const r = await api(`${base}/figures`);
    const data = await r.json();
    if (!r.ok) { $("job-error").textContent = data.detail; return; }
    await Promise.all(Object.entries(data.figures).map(([k, f]) => plot(`fig-${k}`, f)));
    document.body.dataset.setting = label;
  } catch (err) { $("job-error").textContent = `Figures could not be loaded (${err}).`; }
}

// ------------------------------------------------------------------ recent jobs, defaults
async function loadRecent() {
  try {
    const r = await api("/v1/sweeps?limit=8");
    if (!r.ok) return;
    const data = await r.json();
    $("recent-list").innerHTML = data.items.map((j) => `<li><a href="/?job=${j.id}" data-job="${j.id}">`
      + `${esc(describe(j.request || {}))}</a> <span class="hint-inline">— ${esc(j.status)} `
      + `(${j.progress.done}/${j.progress.total}), ${esc(new Date(j.created_at).toLocaleString())}</span></li>`).join("")
      || "<li>none yet</li>";
  } catch (err) { /* the list is a convenience */ }
}

const MESH_HINTS = {
  default: "A preview (about 7 minutes for four settings): to look, not to decide.",
  coarse: "A quick preview (about 2 minutes): on the study's patient it ranked the settings in the opposite order to the clinician path. To look, not to decide.",
  fine: "Every interval halved: closer to the exact answer; four settings take about 13 minutes.",
  dense_support: "Left and right alike, finer while both feet and crutches are down, solved tightly from several starts; four settings take about 20 minutes.",
  dense_support_fine: "Left and right alike, twice as fine as thorough, solved tightly from several starts; its motion fails the check between the nodes, so it is a preview.",
  dense_swing_fine: "The clinician path: left and right alike, with more intervals in the leg swings and after each strike, where a finer mesh changed no measure by more than 2 %; solved tightly from several starts; its predictions pass the check between the nodes; four settings take about 20 minutes on 2 cores."
};

function showMeshHint() { $("mesh-hint").textContent = MESH_HINTS[$("mesh").value] || ""; }

async function loadDefaults() {
  try {
    const h = await (await fetch("/v1/health")).json();
    state.auth = h.auth || "open";
    state.maxSettings = h.max_grid_settings;
    const sel = $("pattern"); sel.innerHTML = "";
    for (const p of h.patterns) {
      const o = document.createElement("option"); o.value = p; o.textContent = p.replaceAll("_", " ");
      if (p === "four_point_alternating") o.selected = true; sel.appendChild(o);
    }
    if (h.knee_defaults) for (const p of ["k_s", "k_w", "t_c"]) if (h.knee_defaults[p] !== undefined) $(p).value = h.knee_defaults[p];
  } catch (err) { /* keep the built-in defaults */ }
}

document.addEventListener("DOMContentLoaded", async () => {
  $("sweep-form").addEventListener("submit", submit);
  $("sweep-form").addEventListener("input", scheduleValidate);
  $("sweep-form").addEventListener("change", (ev) => { if (ev.target.id === "obs_mot") uploadRecording(); else scheduleValidate(); });
  $("obs_mot_remove").addEventListener("click", removeRecording);
  $("cancel").addEventListener("click", cancel);
  $("setting-pick").addEventListener("change", showSetting);
  $("mesh").addEventListener("change", showMeshHint);
  $("downloads").addEventListener("click", (ev) => {
    const a = ev.target.closest("a[data-file]"); if (!a) return; ev.preventDefault(); download(a.getAttribute("href"), a.dataset.file);
  });
  $("recent-list").addEventListener("click", (ev) => {
    const a = ev.target.closest("a[data-job]"); if (!a) return; ev.preventDefault(); follow(a.dataset.job, true);
  });
  await loadDefaults();
  showMeshHint();
  if (state.auth === "token" && !sessionStorage.getItem(TOKEN_KEY)) await askToken("This service needs the access token you were given. It is kept until you close this tab.");
  validate();
  loadRecent();
  const job = new URLSearchParams(location.search).get("job");
  if (job) follow(job, true);
});
