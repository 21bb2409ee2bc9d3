"""Plotly figures of a sweep and of one prediction, and the self-contained dashboard HTML.

Summary figures take a ``SweepResult``; per-prediction figures take a ``Prediction`` (and the
subject's model for the stick figure). ``figure_json`` turns any of them into the JSON that
``Plotly.newPlot`` takes; the web page and the CLI's ``dashboard.html`` both render that.
Over 400 lines as one figure function per plot, each short; splitting them would only scatter the styling.
"""

from __future__ import annotations

import html
import json
import math
from typing import Any, Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from .sweep import BASELINE_LABEL, SettingResult, SweepResult

RIGHT, LEFT, BASE = "#1f77b4", "#d62728", "#555555"
# trunk and pelvis angles are not sides: colours of their own, so the right/left legend does not name them
TRUNK_COLOURS = {"lumbar_extension": ("#9467bd", "#8c564b"), "pelvis_tilt": ("#17becf", "#bcbd22")}
TEMPLATE = "plotly_white"
_CM = 100.0


def figure_json(fig: go.Figure) -> dict[str, Any]:
    """JSON-safe ``{"data", "layout", "frames"}`` of a figure."""
    return json.loads(fig.to_json())


# ============================================================================ sweep summary

def _x_axis(result: SweepResult) -> tuple[list[Any], str, bool]:
    """x values of the settings, axis title, numeric or categorical."""
    if len(result.swept) == 1:
        p = result.swept[0]
        base = p.removeprefix("left_")
        unit = {"k_a": " (deg)", "t_c": " (s)"}.get(base, "")
        titles = {"k_a": "maximum knee flexion k_a", "k_s": "peak displacement k_s", "k_w": "peak width k_w",
                  "t_c": "flexion-extension time t_c"}
        side = "left knee: " if p.startswith("left_") else ""
        return [s.parameters[p] for s in result.settings], side + titles[base] + unit, True
    return [s.label for s in result.settings], "knee setting", False


def _value(s: SettingResult, getter: Any) -> float | None:
    if s.measures is None or s.status not in ("solved", "not_converged"):
        return None
    return float(getter(s.measures))


_MEASURES = (
    ("Foot clearance (cm)", lambda m: m.foot_clearance_m.right * _CM, lambda m: m.foot_clearance_m.left * _CM),
    ("Stride length (m)", lambda m: m.stride_length_m, None),
    ("Cadence (steps/min)", lambda m: m.cadence_steps_per_min, None),
    ("Hip flexion ROM (deg)", lambda m: m.hip_flexion_rom_deg.right, lambda m: m.hip_flexion_rom_deg.left),
)
# per measure of _MEASURES: the ClinicalMeasures.flat names (right, left) and the unit factor of the plot
_FLAT = (("foot_clearance_m.right", "foot_clearance_m.left", _CM), ("stride_length_m", None, 1.0),
         ("cadence_steps_per_min", None, 1.0), ("hip_flexion_rom_deg.right", "hip_flexion_rom_deg.left", 1.0))


def _error_bars(settings: Sequence[SettingResult], ys: Sequence[float | None], flat: str | None,
                unit: float) -> dict[str, Any] | None:
    """Asymmetric error bars from each setting's interval (``SettingResult.intervals``), or None."""
    if flat is None:
        return None
    plus, minus = [], []
    for s, y in zip(settings, ys):
        band = (s.intervals or {}).get(flat)
        ok = band is not None and y is not None
        plus.append(band[1] * unit - y if ok else 0.0)
        minus.append(y - band[0] * unit if ok else 0.0)
    return {"type": "data", "symmetric": False, "array": plus, "arrayminus": minus, "thickness": 1.2}


def measures_figure(result: SweepResult) -> go.Figure:
    """The four clinical measures (right and left) against the swept parameter, locked knee dashed."""
    xs, xtitle, numeric = _x_axis(result)
    fig = make_subplots(rows=2, cols=2, subplot_titles=[m[0] for m in _MEASURES],
                        horizontal_spacing=0.12, vertical_spacing=0.16)
    symbols = ["circle" if not s.warnings else "x" for s in result.settings]
    rec = result.recommendation.label
    for k, (title, right, left) in enumerate(_MEASURES):
        row, col = divmod(k, 2)
        flat_r, flat_l, unit = _FLAT[k]
        for getter, side, color, flat in ((right, "right" if left else "both", RIGHT, flat_r),
                                          (left, "left", LEFT, flat_l)):
            if getter is None:
                continue
            ys = [_value(s, getter) for s in result.settings]
            limited = [flat in s.bound_limited for s in result.settings]
            name = {"right": "right", "left": "left", "both": "both sides"}[side]
            fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines+markers", name=name, legendgroup=name,
                                     showlegend=k == 0 or (k == 1 and side == "both"),
                                     line={"color": color if side != "both" else "#2ca02c"},
                                     marker={"symbol": [("square-open" if lim else sym)
                                                        for sym, lim in zip(symbols, limited)], "size": 9},
                                     error_y=_error_bars(result.settings, ys, flat, unit),
                                     hovertemplate=f"{title}: %{{y:.3g}}<br>%{{x}}<extra>{name}</extra>"),
                          row=row + 1, col=col + 1)
            if result.baseline.measures is not None:
                base = getter(result.baseline.measures)
                fig.add_hline(y=base, line={"dash": "dash", "color": color if side != "both" else BASE, "width": 1.5},
                              annotation_text=f"locked {name if side != 'both' else ''} {base:.3g}".replace("  ", " "),
                              annotation_position="top left" if side != "left" else "bottom left",
                              annotation_font_size=10, row=row + 1, col=col + 1)
        if rec and rec != BASELINE_LABEL:
            chosen = next((s for s in result.settings if s.label == rec), None)
            if chosen is not None and numeric:
                fig.add_vline(x=xs[result.settings.index(chosen)], line={"color": "#2ca02c", "width": 8},
                              opacity=0.15, row=row + 1, col=col + 1)
        fig.update_xaxes(title_text=xtitle, type="linear" if numeric else "category", row=row + 1, col=col + 1)
    fig.update_layout(template=TEMPLATE, height=620, title="Clinical measures (dashed: locked knee; "
                      "bars: interval over the starts; x: settings with warnings; open squares: decided by a bound; green band: "
                      "recommended)", legend={"orientation": "h"},
                      margin={"t": 90})
    return fig


_CHANGE_ITEMS = (("foot clearance R", "foot_clearance_m", "right"), ("foot clearance L", "foot_clearance_m", "left"),
                 ("stride length", "stride_length_m", None), ("cadence", "cadence_steps_per_min", None),
                 ("hip flexion ROM R", "hip_flexion_rom_deg", "right"),
                 ("hip flexion ROM L", "hip_flexion_rom_deg", "left"))


def change_figure(result: SweepResult) -> go.Figure:
    """Percentage change of every measure against the locked knee, one bar group per measure."""
    fig = go.Figure()
    names = [c[0] for c in _CHANGE_ITEMS]
    for s in result.settings:
        if not s.change:
            continue
        ys = []
        for _, key, side in _CHANGE_ITEMS:
            entry = s.change.get(key, {})
            entry = entry.get(side, {}) if side else entry
            ys.append(entry.get("percent"))
        fig.add_trace(go.Bar(x=names, y=ys, name=s.label,
                             hovertemplate="%{x}: %{y:+.1f} %<extra>" + s.label + "</extra>"))
    fig.add_hline(y=0, line={"color": BASE, "width": 1})
    fig.update_layout(template=TEMPLATE, barmode="group", height=420, yaxis_title="change against locked knee (%)",
                      title="Change against locked-knee walking", legend={"orientation": "h"})
    return fig


def motor_figure(result: SweepResult) -> go.Figure:
    """Peak knee motor torque per setting against the motor's limit."""
    xs = [s.label for s in result.settings]
    ys = [s.knee_peak_torque_nm for s in result.settings]
    limit = next((s.knee_torque_limit_nm for s in [result.baseline, *result.settings] if s.knee_torque_limit_nm),
                 result.device.knee_motor_peak_torque_nm)
    colors = ["#d62728" if (y or 0) >= result.thresholds.motor_limit_fraction * limit else "#7f7f7f" for y in ys]
    fig = go.Figure(go.Bar(x=xs, y=ys, marker_color=colors, name="peak knee torque",
                           hovertemplate="%{x}: %{y:.1f} N m<extra></extra>"))
    fig.add_hline(y=limit, line={"dash": "dash", "color": "#d62728"}, annotation_text=f"motor limit {limit:.0f} N m")
    fig.update_layout(template=TEMPLATE, height=360, yaxis_title="peak knee torque (N m)",
                      title="Knee motor peak torque", xaxis={"type": "category"})
    return fig


def summary_figures(result: SweepResult) -> dict[str, go.Figure]:
    """All figures of the sweep overview."""
    return {"measures": measures_figure(result), "change": change_figure(result), "motor": motor_figure(result)}


# ============================================================================ one prediction

def _cycle_pct(pred: Any) -> np.ndarray:
    t = np.asarray(pred.time, dtype=float)
    return 100.0 * (t - t[0]) / (t[-1] - t[0])


_ANGLES = (("hip flexion", "hip_flexion"), ("hip adduction", "hip_adduction"), ("hip rotation", "hip_rotation"),
           ("knee flexion", "knee_angle"), ("shoulder flexion", "arm_flex"), ("elbow flexion", "elbow_flex"),
           ("lumbar extension", None), ("pelvis tilt / list", None))


def joint_angles_figure(pred: Any, title: str = "") -> go.Figure:
    """Leg, arm and trunk angles over the cycle, degrees (right blue, left red)."""
    x = _cycle_pct(pred)
    names = list(pred.coordinates)
    q = np.asarray(pred.q, dtype=float)
    fig = make_subplots(rows=4, cols=2, subplot_titles=[a[0] for a in _ANGLES], vertical_spacing=0.08)
    for k, (label, stem) in enumerate(_ANGLES):
        row, col = divmod(k, 2)
        if stem is None:
            cols = ["lumbar_extension", "lumbar_bending"] if "lumbar" in label else ["pelvis_tilt", "pelvis_list"]
            series = [(c.replace("_", " "), c, c_) for c, c_ in zip(cols, TRUNK_COLOURS[cols[0]])]
        else:
            series = [("right", f"{stem}_r", RIGHT), ("left", f"{stem}_l", LEFT)]
        for name, coord, color in series:
            if coord not in names:
                continue
            y = np.degrees(q[:, names.index(coord)])
            fig.add_trace(go.Scatter(x=x, y=y, mode="lines", name=name, line={"color": color},
                                     legendgroup=name, showlegend=k == 0 or stem is None,
                                     hovertemplate=f"{coord}: %{{y:.1f}} deg<extra></extra>"), row=row + 1, col=col + 1)
        fig.update_yaxes(title_text="deg", row=row + 1, col=col + 1)
    fig.update_xaxes(title_text="% cycle", row=4)
    fig.update_layout(template=TEMPLATE, height=900, title=f"Joint angles {title}".strip(), legend={"orientation": "h"})
    return fig


def ground_reactions_figure(pred: Any, body_weight_n: float, title: str = "") -> go.Figure:
    """Vertical and forward ground reactions of feet and crutches, % body weight."""
    x = _cycle_pct(pred)
    fig = make_subplots(rows=2, cols=1, subplot_titles=["vertical (% body weight)", "forward (% body weight)"],
                        shared_xaxes=True, vertical_spacing=0.1)
    styles = {"foot_r": (RIGHT, "solid"), "foot_l": (LEFT, "solid"), "crutch_r": (RIGHT, "dot"),
              "crutch_l": (LEFT, "dot")}
    for name, force in pred.grf.items():
        f = 100.0 * np.asarray(force, dtype=float) / body_weight_n
        color, dash = styles.get(name, (BASE, "solid"))
        label = name.replace("_r", " right").replace("_l", " left")
        for row, axis in ((1, 1), (2, 0)):
            fig.add_trace(go.Scatter(x=x, y=f[:, axis], mode="lines", name=label, legendgroup=name, showlegend=row == 1,
                                     line={"color": color, "dash": dash},
                                     hovertemplate=f"{label}: %{{y:.1f}} %BW<extra></extra>"), row=row, col=1)
    fig.update_xaxes(title_text="% cycle", row=2)
    fig.update_layout(template=TEMPLATE, height=560, title=f"Ground reactions {title}".strip(),
                      legend={"orientation": "h"})
    return fig


def knee_torque_figure(pred: Any, title: str = "") -> go.Figure:
    """Knee motor torque over the cycle against its limit, N m."""
    x = _cycle_pct(pred)
    names = list(pred.torque_names)
    tau = np.asarray(pred.tau, dtype=float)
    limit = float(pred.knee_torque_limit_nm)
    fig = go.Figure()
    for side, color in (("r", RIGHT), ("l", LEFT)):
        coord = f"knee_angle_{side}"
        if coord in names:
            fig.add_trace(go.Scatter(x=x, y=tau[:, names.index(coord)], mode="lines", line={"color": color},
                                     name="right knee" if side == "r" else "left knee",
                                     hovertemplate="%{y:.1f} N m<extra></extra>"))
    for y in (limit, -limit):
        fig.add_hline(y=y, line={"dash": "dash", "color": "#d62728"})
    fig.add_annotation(x=0, y=limit, xanchor="left", yanchor="bottom", showarrow=False,
                       text=f"motor limit ±{limit:.0f} N m")
    fig.update_layout(template=TEMPLATE, height=380, xaxis_title="% cycle", yaxis_title="knee torque (N m)",
                      title=f"Knee motor torque {title}".strip(), legend={"orientation": "h"})
    return fig


# ---------------------------------------------------------------------------- stick figure

_JOINTS = ("pelvis_rotation", "lumbar_rotation", "hip_flexion_r", "hip_flexion_l", "knee_angle_r", "knee_angle_l",
           "arm_flex_r", "arm_flex_l", "elbow_flex_r", "elbow_flex_l", "wrist_flex_r", "wrist_flex_l")
_POINTS = ("heel_r", "toe_r", "heel_l", "toe_l", "grip_r", "grip_l", "crutch_tip_r", "crutch_tip_l")
_BODY_LINES = (("hip_flexion_r", "hip_flexion_l"), ("pelvis_rotation", "lumbar_rotation"), ("lumbar_rotation", "neck"),
               ("neck", "head"), ("arm_flex_r", "arm_flex_l"),
               *[(a + s, b + s) for s in ("_r", "_l") for a, b in (
                   ("hip_flexion", "knee_angle"), ("knee_angle", "heel"), ("heel", "toe"), ("toe", "knee_angle"),
                   ("arm_flex", "elbow_flex"), ("elbow_flex", "wrist_flex"), ("wrist_flex", "grip"))])
_CRUTCH_LINES = (("grip_r", "crutch_tip_r"), ("grip_l", "crutch_tip_l"))


def stick_points(model: Any, q_rows: np.ndarray) -> dict[str, np.ndarray]:
    """World positions (N, 3) of joint centres, named points, neck and head top, m."""
    import pinocchio as pin

    q_rows = np.atleast_2d(np.asarray(q_rows, dtype=float))
    named = model.points_positions(list(_POINTS), q_rows)
    out = {name: named[:, k, :] for k, name in enumerate(_POINTS)}
    data = model.pin.createData()
    ids = {j: model.pin.getJointId(j) for j in _JOINTS}
    joints = {j: np.empty((len(q_rows), 3)) for j in (*_JOINTS, "neck", "head")}
    height = float(model.subject.height_m)
    for k, q in enumerate(q_rows):
        pin.forwardKinematics(model.pin, data, model.to_pin(q))
        for j, jid in ids.items():
            joints[j][k] = data.oMi[jid].translation
        torso = data.oMi[ids["lumbar_rotation"]]
        mid = 0.5 * (joints["arm_flex_r"][k] + joints["arm_flex_l"][k])
        local = torso.actInv(mid)
        joints["neck"][k] = torso.act(np.array([0.0, local[1] + 0.03 * height, 0.0]))
        joints["head"][k] = torso.act(np.array([0.0, local[1] + 0.15 * height, 0.0]))
    out.update(joints)
    return out


def _to_plot(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenSim (x forward, y up, z right) to Plotly (x forward, y left, z up), a right-handed map."""
    return p[..., 0], -p[..., 2], p[..., 1]


def _segments(points: Mapping[str, np.ndarray], lines: Sequence[tuple[str, str]], k: int) -> tuple[list, list, list]:
    xs: list[float | None] = []
    ys: list[float | None] = []
    zs: list[float | None] = []
    for a, b in lines:
        for name in (a, b):
            x, y, z = _to_plot(points[name][k])
            xs.append(float(x))
            ys.append(float(y))
            zs.append(float(z))
        xs.append(None)
        ys.append(None)
        zs.append(None)
    return xs, ys, zs


def stick_figure(pred: Any, model: Any, title: str = "", max_frames: int = 80) -> go.Figure:
    """3D stick-figure animation of the predicted cycle (body, crutches, ground contacts)."""
    q = np.asarray(pred.q, dtype=float)
    t = np.asarray(pred.time, dtype=float)
    step = max(1, math.ceil(len(q) / max_frames))
    idx = list(range(0, len(q), step))
    pts = stick_points(model, q[idx])
    head = pts["head"]

    def traces(k: int) -> list[go.Scatter3d]:
        bx, by, bz = _segments(pts, _BODY_LINES, k)
        cx, cy, cz = _segments(pts, _CRUTCH_LINES, k)
        hx, hy, hz = _to_plot(head[k])
        return [go.Scatter3d(x=bx, y=by, z=bz, mode="lines+markers", name="body",
                             line={"color": "#1f3b73", "width": 6}, marker={"size": 3, "color": "#1f3b73"}),
                go.Scatter3d(x=cx, y=cy, z=cz, mode="lines", name="crutches", line={"color": "#ff7f0e", "width": 5}),
                go.Scatter3d(x=[float(hx)], y=[float(hy)], z=[float(hz)], mode="markers", name="head",
                             marker={"size": 12, "color": "#1f3b73"})]

    every = np.concatenate([p.reshape(-1, 3) for p in pts.values()])
    ex, ey, ez = _to_plot(every)
    pad = 0.15
    xr = [float(ex.min() - pad), float(ex.max() + pad)]
    yr = [float(ey.min() - pad), float(ey.max() + pad)]
    zr = [0.0, float(ez.max() + pad)]
    ground = go.Mesh3d(x=[xr[0], xr[1], xr[1], xr[0]], y=[yr[0], yr[0], yr[1], yr[1]], z=[0, 0, 0, 0],
                       i=[0, 0], j=[1, 2], k=[2, 3], color="#cfd8dc", opacity=0.5, name="ground", hoverinfo="skip")
    frame_ms = max(20, int(1000 * (t[-1] - t[0]) / max(1, len(idx))))
    frames = [go.Frame(data=traces(k), traces=[0, 1, 2], name=f"{100 * (t[i] - t[0]) / (t[-1] - t[0]):.0f}")
              for k, i in enumerate(idx)]
    fig = go.Figure(data=[*traces(0), ground], frames=frames)
    span = [xr[1] - xr[0], yr[1] - yr[0], zr[1] - zr[0]]
    top = max(span)
    fig.update_layout(
        template=TEMPLATE, height=680, title=f"Predicted cycle {title}".strip(), showlegend=False,
        margin={"l": 0, "r": 0, "t": 50, "b": 0},
        scene={"xaxis": {"range": xr, "title": "forward (m)"}, "yaxis": {"range": yr, "title": "left (m)"},
               "zaxis": {"range": zr, "title": "up (m)"}, "aspectmode": "manual",
               "aspectratio": {"x": 1.5 * span[0] / top, "y": 1.5 * span[1] / top, "z": 1.5 * span[2] / top},
               "camera": {"eye": {"x": 0.9, "y": 1.9, "z": 0.45}, "projection": {"type": "orthographic"}}},
        updatemenus=[{"type": "buttons", "showactive": False, "x": 0.05, "y": 0.05, "xanchor": "left",
                      "buttons": [{"label": "▶ play", "method": "animate",
                                   "args": [None, {"frame": {"duration": frame_ms, "redraw": True},
                                                   "transition": {"duration": 0}, "fromcurrent": True}]},
                                  {"label": "❚❚ pause", "method": "animate",
                                   "args": [[None], {"frame": {"duration": 0, "redraw": False},
                                                     "mode": "immediate"}]}]}],
        sliders=[{"currentvalue": {"prefix": "% cycle: "}, "pad": {"t": 10},
                  "steps": [{"label": f.name, "method": "animate",
                             "args": [[f.name], {"frame": {"duration": 0, "redraw": True}, "mode": "immediate"}]}
                            for f in frames]}])
    return fig


def prediction_figures(pred: Any, model: Any, label: str = "") -> dict[str, go.Figure]:
    """All figures of one prediction."""
    title = f"({label})" if label else ""
    return {"joint_angles": joint_angles_figure(pred, title),
            "ground_reactions": ground_reactions_figure(pred, model.body_weight_n, title),
            "knee_torque": knee_torque_figure(pred, title),
            "stick_figure": stick_figure(pred, model, title)}


# ============================================================================ self-contained HTML

def _esc(text: Any) -> str:
    return html.escape(str(text))


def _settings_table(result: SweepResult) -> str:
    rows = []
    rec_group = result.recommendation.indistinguishable
    for s in [result.baseline, *result.settings]:
        m = s.measures
        cells = [s.label, s.status]
        if m is not None:
            cells += [f"{m.foot_clearance_m.right * _CM:.1f} / {m.foot_clearance_m.left * _CM:.1f}",
                      f"{m.stride_length_m:.3f}", f"{m.cadence_steps_per_min:.1f}",
                      f"{m.hip_flexion_rom_deg.right:.1f} / {m.hip_flexion_rom_deg.left:.1f}"]
        else:
            cells += ["–"] * 4
        cells.append("–" if s.knee_peak_torque_nm is None else f"{s.knee_peak_torque_nm:.1f}")
        score = result.recommendation.scores.get(s.label)
        band = result.recommendation.score_intervals.get(s.label)
        cells.append("–" if score is None else f"{score:+.1f}" + ("" if band is None else
                                                                  f" [{band[0]:+.1f}, {band[1]:+.1f}]"))
        notes = [_esc(w.message) for w in s.warnings]
        if s.bound_limited:
            notes.append("decided by a bound (an artefact of the formulation): " + _esc(", ".join(s.bound_limited)))
        if rec_group and s.label in rec_group:
            notes.append("indistinguishable from the others marked so")
        cells.append("<br>".join(notes) or "none")
        mark = ' class="recommended"' if s.label == result.recommendation.label else ""
        rows.append(f"<tr{mark}>" + "".join(f"<td>{c if i == len(cells) - 1 else _esc(c)}</td>"
                                            for i, c in enumerate(cells)) + "</tr>")
    head = ("<tr><th>setting</th><th>status</th><th>foot clearance R / L (cm)</th><th>stride (m)</th>"
            "<th>cadence (steps/min)</th><th>hip flexion ROM R / L (deg)</th><th>knee peak (N m)</th>"
            "<th>score (%)</th><th>warnings</th></tr>")
    return f"<table>{head}{''.join(rows)}</table>"


_PREVIEW_BANNER = ('<p class="preview" style="background:#fff4e5;border-left:4px solid #e8710a;padding:.6em 1em">'
                   '<b>Preview</b>: solved coarser or looser than the clinician path; its measures have not passed the '
                   "mesh study, and on the study's patient the quick preview ranked the settings in the opposite order "
                   '(docs/validation.md). Use it to look, not to decide.</p>')


def dashboard_html(result: SweepResult, predictions: Mapping[str, Any], model: Any) -> str:
    """One HTML file with plotly.js inlined: overview, table, recommendation, per-setting figures."""
    from plotly.offline import get_plotlyjs

    summary = {k: figure_json(v) for k, v in summary_figures(result).items()}
    detail = {label: {k: figure_json(v) for k, v in prediction_figures(p, model, label).items()}
              for label, p in predictions.items()}
    rec = result.recommendation
    options = "".join(f'<option value="{_esc(lbl)}"{" selected" if lbl == rec.label else ""}>{_esc(lbl)}</option>'
                      for lbl in detail)
    subj = result.subject
    data_js = json.dumps({"summary": summary, "detail": detail}).replace("</", "<\\/")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>kafo-tuner sweep</title>
<style>body{{font-family:system-ui,sans-serif;margin:1.5em;max-width:1200px}}
table{{border-collapse:collapse;font-size:.9em}}td,th{{border:1px solid #ccc;padding:.3em .5em;vertical-align:top}}
tr.recommended{{background:#e6f4ea}}.box{{background:#f5f7fa;border-left:4px solid #2ca02c;padding:.6em 1em}}
.rule{{color:#444;font-size:.9em}}</style>
<script>{get_plotlyjs()}</script></head><body>
<h1>Knee-trajectory sweep</h1>
<p>{_esc(subj.sex)}, {subj.mass_kg:g} kg, {subj.height_m:g} m, hip capacity {subj.hip_capacity:g};
motor limit {result.device.knee_motor_peak_torque_nm:g} N m; pattern {_esc(result.pattern)}; mesh {_esc(result.mesh)};
{len(result.settings)} settings in {result.wall_time_s:.0f} s.</p>
{_PREVIEW_BANNER if result.preview else ""}<div class="box"><b>Recommended: {_esc(rec.label or 'none')}</b><br>{_esc(rec.reason)}
<p class="rule">Rule: {_esc(rec.rule)}</p></div>
<h2>Settings</h2>{_settings_table(result)}
<div id="measures"></div><div id="change"></div><div id="motor"></div>
<h2>One setting</h2><label>setting <select id="pick">{options}</select></label>
<div id="joint_angles"></div><div id="ground_reactions"></div><div id="knee_torque"></div><div id="stick_figure"></div>
<script>
const D = {data_js};
function show(id, f) {{ Plotly.newPlot(id, f.data, f.layout, {{responsive: true}}).then(
  () => f.frames ? Plotly.addFrames(id, f.frames) : null); }}
for (const k of Object.keys(D.summary)) show(k, D.summary[k]);
function pick() {{ const d = D.detail[document.getElementById('pick').value]; if (!d) return;
  for (const k of Object.keys(d)) show(k, d[k]); }}
document.getElementById('pick').addEventListener('change', pick); pick();
</script></body></html>
"""
