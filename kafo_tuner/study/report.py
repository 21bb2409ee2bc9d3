"""A self-contained HTML page of one prediction: joint angles, ground reactions, knee torque, measures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ..gait.knee import describe_setting, knee_setting_from_dict
from .prediction import ROTATIONAL, Prediction

LEG_AND_TRUNK = ("hip_flexion_r", "hip_flexion_l", "hip_adduction_r", "hip_adduction_l", "knee_angle_r",
                 "knee_angle_l", "pelvis_tilt", "pelvis_list", "lumbar_extension")


def prediction_figure(pred: Prediction) -> go.Figure:
    """Four panels: joint angles (deg), vertical ground reactions (%BW), knee torque vs limit, pelvis height."""
    t = pred.time
    fig = make_subplots(rows=2, cols=2, subplot_titles=(
        "Joint angles (deg)", "Vertical ground reactions (N)", "Knee motor torque (N m)", "Hip torques (N m)"))
    for name in LEG_AND_TRUNK:
        i = pred.coordinates.index(name)
        y = np.degrees(pred.q[:, i]) if name in ROTATIONAL else pred.q[:, i]
        fig.add_trace(go.Scatter(x=t, y=y, name=name, mode="lines"), row=1, col=1)
    for c, f in pred.grf.items():
        fig.add_trace(go.Scatter(x=t, y=f[:, 1], name=f"{c} Fy", mode="lines"), row=1, col=2)
    for k in ("knee_angle_r", "knee_angle_l"):
        fig.add_trace(go.Scatter(x=t, y=pred.tau[:, pred.torque_names.index(k)], name=f"{k} torque"), row=2, col=1)
    for sign in (1, -1):
        fig.add_trace(go.Scatter(x=[t[0], t[-1]], y=[sign * pred.knee_torque_limit_nm] * 2, name="motor limit",
                                 mode="lines", line={"dash": "dash", "color": "red"}, showlegend=sign > 0), row=2, col=1)
    for h in ("hip_flexion_r", "hip_flexion_l"):
        fig.add_trace(go.Scatter(x=t, y=pred.tau[:, pred.torque_names.index(h)], name=f"{h} torque"), row=2, col=2)
    for ax in ("xaxis3", "xaxis4"):
        fig.layout[ax].title = "time (s)"
    fig.update_layout(height=800, title=_title(pred))
    return fig


def _title(pred: Prediction) -> str:
    knee = describe_setting(knee_setting_from_dict(pred.knee))
    state = "converged, check passed" if pred.usable else f"NOT USABLE ({pred.status}, check passed={pred.check.get('passed')})"
    m = pred.measures
    meas = "" if m is None else (f" | clearance R/L {100 * m.foot_clearance_m.right:.1f}/{100 * m.foot_clearance_m.left:.1f} cm,"
                                 f" stride {m.stride_length_m:.2f} m, cadence {m.cadence_steps_per_min:.1f} steps/min,"
                                 f" hip ROM R/L {m.hip_flexion_rom_deg.right:.0f}/{m.hip_flexion_rom_deg.left:.0f} deg")
    return f"{knee}: {state}{meas}"


def write_report(pred: Prediction, path: str | Path) -> Path:
    """Write the figure as a standalone HTML file (plotly.js inlined: works offline)."""
    path = Path(path)
    prediction_figure(pred).write_html(str(path), include_plotlyjs=True, full_html=True)
    return path
