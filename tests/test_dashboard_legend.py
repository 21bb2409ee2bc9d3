"""Joint-angle figure: pelvis and trunk angles have colours and legend entries of their own, not the legs'
right/left colours (which the legend names 'right' and 'left')."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from kafo_tuner.study.dashboard import LEFT, RIGHT, joint_angles_figure

COORDS = ["pelvis_tilt", "pelvis_list", "lumbar_extension", "lumbar_bending", "hip_flexion_r", "hip_flexion_l",
          "knee_angle_r", "knee_angle_l"]


def test_pelvis_and_trunk_angles_have_their_own_colours_and_legend():
    pred = SimpleNamespace(time=np.linspace(0.0, 1.2, 11), coordinates=COORDS,
                           q=np.zeros((11, len(COORDS))))
    fig = joint_angles_figure(pred)
    by_name = {t.name: t for t in fig.data}
    for name in ("pelvis tilt", "pelvis list", "lumbar extension", "lumbar bending"):
        trace = by_name[name]
        assert trace.line.color not in (RIGHT, LEFT), name
        assert trace.showlegend, name
    colours = [by_name[n].line.color for n in ("pelvis tilt", "pelvis list", "lumbar extension", "lumbar bending")]
    assert len(set(colours)) == 4
    assert by_name["right"].line.color == RIGHT and by_name["left"].line.color == LEFT
