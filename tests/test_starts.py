"""A warm start is read on the mesh it was solved on: node for node when that is the problem's own layout, and not
at all when its recorded layout is not the one its problem would lay out."""

from __future__ import annotations

import numpy as np
import pytest

from kafo_tuner import Device, KneeTrajectory
from kafo_tuner.gait.observed import STUDY_SCI_GAIT
from kafo_tuner.ocp.problem import GRF_SLICES, Guess
from kafo_tuner.ocp.reference import resample
from kafo_tuner.ocp.settings import SolveSettings
from kafo_tuner.study.predict import _Inputs, _problem
from kafo_tuner.study.prediction import Prediction
from kafo_tuner.study.starts import _initial_guess

KNEE = KneeTrajectory(k_a=30)


@pytest.fixture(scope="module")
def problem(sci_subject):
    """The study's SCI subject's k_a 30 deg problem on the default mesh, as a prediction states it."""
    inputs = _Inputs(sci_subject, Device(), "four_point_alternating", None, None, None, STUDY_SCI_GAIT, None,
                     lambda s: None)
    return _problem(inputs, KNEE, SolveSettings(mesh="default", symmetric=False))


def _solved_on(g: Guess, mesh_name: str, sizes: list[int]) -> Prediction:
    """A prediction holding the trajectory ``g`` as if solved on ``mesh_name`` with these segment sizes."""
    grf = {c: g.grf[:, s][:, :3] for c, s in GRF_SLICES.items()}
    moments = {c: g.grf[:, s][:, 3:] for c, s in GRF_SLICES.items() if c.startswith("foot")}
    return Prediction(converged=True, status="Solve_Succeeded", iterations=0, solve_time_s=0.0,
                      time=np.zeros(len(g.q)), q=g.q, qd=g.qd, qdd=g.qdd, tau=g.tau, grf=grf, grf_moments=moments,
                      grf_points={}, stance={}, check={}, measures=None, knee=KNEE.model_dump(),
                      knee_peak_torque_nm=0.0, knee_torque_limit_nm=34.0, crutch_peak_load_bw=0.0,
                      hip_torque_limits_nm={}, subject={}, device={}, pattern="four_point_alternating",
                      mesh=mesh_name, durations=np.asarray(g.durations), stride_m=g.stride_m,
                      extra={"jerk": g.jerk, "taud": g.taud, "segment_intervals": sizes})


def _on_problem_mesh(problem) -> Guess:
    """The reference moved onto the problem's own mesh, with its durations inside the problem's bounds."""
    mesh = problem.spec.mesh
    locked = problem.mesh_for(None, "default")
    g = resample(problem.ref_on_mesh, locked, mesh)
    g.durations = np.array([seg.duration_guess for seg in mesh.segments])
    return g


def test_a_start_solved_on_the_problems_own_mesh_is_taken_node_for_node(problem):
    g = _on_problem_mesh(problem)
    sizes = [seg.n for seg in problem.spec.mesh.segments]
    start = _initial_guess(_solved_on(g, "default", sizes), problem.ref_on_mesh, problem.mesh_for,
                           problem.spec.mesh)
    np.testing.assert_array_equal(start.q, g.q)
    np.testing.assert_array_equal(start.tau, g.tau)
    np.testing.assert_array_equal(start.grf, g.grf)


def test_a_start_recorded_on_another_layout_is_not_read_as_this_one(problem):
    g = _on_problem_mesh(problem)
    sizes = [seg.n for seg in problem.spec.mesh.segments]
    leg = next(i for i, seg in enumerate(problem.spec.mesh.segments) if seg.knee_side is not None)
    sizes[leg], sizes[leg + 1] = sizes[leg] + 1, sizes[leg + 1] - 1  # the same total, the swing split elsewhere
    start = _initial_guess(_solved_on(g, "default", sizes), problem.ref_on_mesh, problem.mesh_for,
                           problem.spec.mesh)
    np.testing.assert_array_equal(start.q, problem.ref_on_mesh.q)
