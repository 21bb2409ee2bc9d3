"""The sweep engine: grids, content-hash cache, recommendation rule, and a real coarse sweep.

The real sweep solves the locked knee and k_a = 30 deg on the coarse mesh once per session (the
results cache under the session's temporary directory is shared with the API, CLI and browser
tests, which ask for the same predictions).
"""

from __future__ import annotations

import time
from typing import Any

import pytest
from pydantic import ValidationError

from kafo_tuner import Device, Subject
from kafo_tuner.gait.measures import Bilateral, ClinicalMeasures
from kafo_tuner.study.results_store import ResultStore, engine_version, request_key
from kafo_tuner.ocp.settings import DEFAULT_TOLERANCE, SolveSettings
from kafo_tuner.study.sweep import (DEFAULT_PATTERN, KNEE_DEFAULTS, MAX_SETTINGS, RULE, InlineRunner, SettingResult, StartRecord,
                              SweepGrid, SweepWarning, Thresholds, _LOCKED_PARAMS, _Solved, _State, _after_second_start,
                              _start_record, csv_rows, expand_grid, keep_best, kept_locked_start, measure_spread,
                              needs_route_start, needs_second_start, planned_predictions, other_locked_route, recommend, require_valid, restart_starts, route_start, second_start,
                              spread_text, sweep)
from kafo_tuner.study.restarts import SAME_OPTIMUM_REL
from kafo_tuner.study.runners import PoolRunner
from kafo_tuner.ocp.mesh import locked_start_mesh

try:
    from kafo_tuner import predict  # noqa: F401

    ENGINE = True
except ImportError:  # pragma: no cover - only before the prediction engine exists
    ENGINE = False
needs_engine = pytest.mark.skipif(not ENGINE, reason="prediction engine not available")

pytestmark = pytest.mark.usefixtures("kafo_cache")  # shared results cache (tests/conftest.py)




# ----------------------------------------------------------------------------- grids

def test_grid_expands_to_product_with_defaults_and_labels():
    plans = expand_grid({"k_a": [20, 30], "t_c": [0.6, 0.7]})
    assert [p.parameters["k_a"] for p in plans] == [20, 20, 30, 30]
    assert [p.parameters["t_c"] for p in plans] == [0.6, 0.7, 0.6, 0.7]
    assert all(p.parameters["k_s"] == KNEE_DEFAULTS["k_s"] and p.parameters["k_w"] == KNEE_DEFAULTS["k_w"]
               for p in plans)
    assert plans[1].label == "k_a=20 deg, t_c=0.7 s"
    assert all(p.knee is not None and p.error is None for p in plans)


def test_clearance_below_the_threshold_never_prints_as_the_threshold():
    from kafo_tuner.study.judging import _cm

    assert _cm(0.015, 0.02) == "1.5" and _cm(0.0196, 0.02) == "1.96"
    assert float(_cm(0.019996, 0.02)) < 2.0


def test_per_leg_grid_combines_every_right_setting_with_every_left_setting():
    from kafo_tuner import PerLegKnee

    grid = SweepGrid.model_validate({"k_a": [30, 40], "left": {"k_a": [20, 30]}})
    plans = expand_grid(grid)
    assert grid.size == 4 and grid.swept == ["k_a", "left_k_a"]
    assert [(p.parameters["k_a"], p.parameters["left_k_a"]) for p in plans] == [(30, 20), (30, 30), (40, 20), (40, 30)]
    assert plans[1].label == "right k_a=30 deg / left k_a=30 deg"
    assert all(isinstance(p.knee, PerLegKnee) for p in plans)
    assert plans[2].knee.right.k_a == 40 and plans[2].knee.left.k_a == 20
    # an invalid left trajectory names the leg and the rule
    bad = expand_grid({"k_a": [30], "left": {"k_a": [30], "k_s": [3.0]}})[0]
    assert bad.knee is None and bad.error.startswith("left leg:") and "not monotonic" in bad.error
    # the left leg's settings count towards the size limit
    with pytest.raises(ValidationError, match=f"at most {MAX_SETTINGS}"):
        SweepGrid.model_validate({"k_a": list(range(0, 70, 10)), "left": {"k_a": list(range(0, 80, 10))}})
    with pytest.raises(ValidationError, match="left grid is empty"):
        SweepGrid.model_validate({"k_a": [30], "left": {}})


@pytest.mark.parametrize("grid, words", [
    ({}, "grid is empty"),
    ({"k_a": []}, "list is empty"),
    ({"k_a": [20, 20]}, "distinct"),
    ({"k_a": list(range(7)), "t_c": [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]}, f"at most {MAX_SETTINGS}"),
    ({"k_x": [1]}, "Extra inputs"),
])
def test_bad_grids_are_refused_with_the_rule(grid, words):
    with pytest.raises(ValidationError, match=words):
        SweepGrid.model_validate(grid)


def test_invalid_settings_are_reported_not_raised():
    plans = expand_grid({"k_a": [30, 120], "k_s": [-0.3, 3.0]})
    errors = {p.label: p.error for p in plans}
    assert errors["k_a=30 deg, k_s=-0.3"] is None
    assert "not monotonic" in errors["k_a=30 deg, k_s=3"]
    assert "[0, 90]" in errors["k_a=120 deg, k_s=-0.3"]
    with pytest.raises(ValueError, match="3 of 4 settings are not valid"):
        require_valid({"k_a": [30, 120], "k_s": [-0.3, 3.0]})


def test_next_setting_is_the_one_nearest_to_a_solved_one():
    plans = expand_grid({"k_a": [50, 20, 40, 30]})
    state = _State(todo=list(plans))
    from kafo_tuner.study.sweep import _LOCKED_PARAMS, _Solved

    state.solved.append(_Solved("locked", _LOCKED_PARAMS, {}, True))
    order = []
    while state.todo:
        nxt = state.pop_next()
        order.append(nxt.parameters["k_a"])
        assert state.nearest(nxt.parameters).label == state.solved[-1].label
        state.solved.append(_Solved(nxt.label, nxt.parameters, {}, True))
    assert order == [20, 30, 40, 50]


# ----------------------------------------------------------------------------- cache keys

def test_request_key_depends_on_everything_that_determines_a_prediction(monkeypatch):
    import hashlib
    import json

    from kafo_tuner import KneeTrajectory
    from kafo_tuner.study.results_store import KEY_SCHEMA, _plain

    s, d, k = Subject(mass_kg=72, height_m=1.72, sex="male"), Device(), KneeTrajectory(k_a=30)
    coarse = SolveSettings(mesh="coarse")
    base = request_key(s, d, k, "four_point_alternating", coarse)
    assert base == request_key(Subject(mass_kg=72.0, height_m=1.72, sex="male"), Device(), KneeTrajectory(30),
                               "four_point_alternating", SolveSettings(mesh="coarse"))
    variants = [request_key(Subject(mass_kg=73, height_m=1.72, sex="male"), d, k, "four_point_alternating", coarse),
                request_key(s, Device(knee_motor_peak_torque_nm=30), k, "four_point_alternating", coarse),
                request_key(s, d, KneeTrajectory(k_a=30, t_c=0.6), "four_point_alternating", coarse),
                request_key(s, d, None, "four_point_alternating", coarse),
                request_key(s, d, k, "two_point", coarse),
                request_key(s, d, k, "four_point_alternating", SolveSettings(mesh="default")),
                request_key(s, d, k, "four_point_alternating", coarse, {**engine_version(), "formulation": "x"}),
                request_key(s, d, k, "four_point_alternating", coarse.but(symmetric=True)),
                request_key(s, d, k, "four_point_alternating", coarse.but(tolerance=1e-8)),
                request_key(s, d, k, "four_point_alternating", coarse.but(max_iterations=100))]
    assert len({base, *variants}) == len(variants) + 1
    # a full-cycle request at the default tolerance keeps the key it had before those options existed: the
    # request's own fields and the mesh, nothing of the settings left at their defaults
    assert base == request_key(s, d, k, "four_point_alternating",
                               coarse.but(symmetric=False, tolerance=DEFAULT_TOLERANCE, max_iterations=None))
    before = {"schema": KEY_SCHEMA, "subject": _plain(s), "device": _plain(d), "knee": _plain(k),
              "pattern": "four_point_alternating", "mesh": "coarse", "version": engine_version()}
    assert base == hashlib.sha256(json.dumps(before, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    assert request_key(s, d, k, "four_point_alternating") == request_key(s, d, k, "four_point_alternating",
                                                                         SolveSettings(mesh="default"))
    assert {"package", "formulation", "code", "data"} <= set(engine_version())
    # the default linear solver, named: the same key
    assert request_key(s, d, k, "four_point_alternating", coarse.but(linear_solver="MUMPS")) == base
    # another linear solver: another path, its own key
    ma57 = request_key(s, d, k, "four_point_alternating", coarse.but(linear_solver="ma57"))
    assert ma57 not in {base, *variants}
    # the linear solver is the settings' alone: the environment variable that once chose it changes nothing
    monkeypatch.setenv("KAFO_LINEAR_SOLVER", "ma57")
    assert request_key(s, d, k, "four_point_alternating", coarse) == base


def test_settings_refuse_a_tolerance_ipopt_cannot_take():
    with pytest.raises(ValidationError, match="tolerance\n.*greater than 0"):
        sweep(Subject(mass_kg=72, height_m=1.72, sex="male"), grid={"k_a": [30]},
              settings=SolveSettings(tolerance=0.0))


def test_the_tolerance_setting_reaches_ipopt(sci_subject, kafo_cache):
    """A tighter tolerance must reach IPOPT: the coarse locked knee solved to 1e-4 and again, from that
    solution, to 1e-8 ends with a far smaller constraint violation."""
    from kafo_tuner import predict
    from kafo_tuner.study.results_store import cached_predict

    coarse = SolveSettings(mesh="coarse")
    loose = cached_predict(sci_subject, settings=coarse, store=ResultStore(kafo_cache))  # test_predict's too
    tight = predict(sci_subject, settings=coarse.but(tolerance=1e-8), warm_start=loose)
    assert loose.converged and tight.converged
    assert tight.extra["max_constraint_violation"] <= 1e-7 < loose.extra["max_constraint_violation"]


@pytest.mark.parametrize("cap", [0, -3, 2.5, True])
def test_settings_refuse_an_iteration_cap_that_is_not_a_positive_whole_number(cap):
    with pytest.raises(ValidationError, match="max_iterations"):
        sweep(Subject(mass_kg=72, height_m=1.72, sex="male"), grid={"k_a": [30]},
              settings=SolveSettings(max_iterations=cap))


def test_symmetric_sweep_refuses_a_trajectory_per_leg():
    with pytest.raises(ValueError, match="one knee trajectory for both legs"):
        sweep(Subject(mass_kg=72, height_m=1.72, sex="male"), grid={"k_a": [30], "left": {"k_a": [20]}},
              settings=SolveSettings(symmetric=True))


@pytest.mark.parametrize("settings, words", [
    (SolveSettings(collocation="hermite_simpson"), "trapezoidal collocation, not 'hermite_simpson'"),
    (SolveSettings(mesh="very_fine"), "not 'very_fine'"),
])
def test_a_sweep_refuses_what_it_does_not_solve_before_any_solve(settings, words):
    seen = []
    with pytest.raises(ValueError, match=words):
        sweep(Subject(mass_kg=72, height_m=1.72, sex="male"), grid={"k_a": [30]}, settings=settings,
              progress=seen.append)
    assert seen == []


def test_result_store_round_trip_is_atomic(tmp_path):
    store = ResultStore(tmp_path)
    key = "ab" * 32
    assert store.get(key) is None and key not in store
    path = store.put(key, {"converged": True, "q": [[0.0, 1.0]]}, {"mesh": "coarse"})
    assert path.parent.parent == tmp_path / "results" and key in store
    assert store.get_prediction_dict(key) == {"converged": True, "q": [[0.0, 1.0]]}
    assert not list(path.parent.glob("*.tmp"))
    path.write_bytes(b"not gzip")
    assert store.get(key) is None  # a damaged entry is a miss, not a crash
    with pytest.raises(ValueError):
        store.path("../../etc")


# ----------------------------------------------------------------------------- recommendation rule

def _measures(clear: float, stride: float, cadence: float, hip: float) -> ClinicalMeasures:
    return ClinicalMeasures(foot_clearance_m=Bilateral(right=clear, left=clear), stride_length_m=stride,
                            cadence_steps_per_min=cadence, hip_flexion_rom_deg=Bilateral(right=hip, left=hip))


def _setting(label: str, index: int | None, m: ClinicalMeasures, **kw) -> SettingResult:
    return SettingResult(index=index, label=label, parameters=None if index is None else {"k_a": 10.0 * index},
                         status=kw.pop("status", "solved"), converged=True, measures=m, **kw)


def test_recommendation_picks_best_eligible_score_and_shows_rule():
    base = _setting("locked", None, _measures(0.048, 0.51, 27.3, 20.0))
    good = _setting("k_a=30 deg", 3, _measures(0.056, 0.50, 29.0, 30.0))
    better_but_motor = _setting("k_a=40 deg", 4, _measures(0.060, 0.54, 31.0, 40.0), warnings=[
        SweepWarning(code="motor_at_limit", message="knee motor at its limit")])
    low = _setting("k_a=50 deg", 5, _measures(0.015, 0.55, 33.0, 45.0), warnings=[
        SweepWarning(code="low_clearance", message="right foot clearance 1.5 cm is below 2.0 cm")])
    rec = recommend(base, [good, better_but_motor, low], Thresholds())
    assert rec.label == "k_a=30 deg" and rec.index == 3 and rec.indistinguishable == []
    assert rec.scores["k_a=40 deg"] is None and "motor" in rec.ineligible["k_a=40 deg"]
    assert "clearance" in rec.ineligible["k_a=50 deg"]
    speed = (0.50 * 29.0 - 0.51 * 27.3) / (0.51 * 27.3)  # stride and cadence counted once, as walking speed
    expected = 100 * ((0.056 - 0.048) / 0.048 + speed + 0.5) / 3
    assert rec.scores["k_a=30 deg"] == pytest.approx(expected)
    lo, hi = rec.score_intervals["k_a=30 deg"]
    assert lo < expected < hi
    assert rec.rule == RULE.format(motor_pct=98, clearance_cm=2.0) and "walking speed" in rec.rule


def test_a_cycle_change_at_constant_speed_scores_nothing():
    base = _setting("locked", None, _measures(0.048, 0.51, 27.3, 20.0))
    slower_steps = _setting("k_a=20 deg", 2, _measures(0.048, 0.51 * 1.3, 27.3 / 1.3, 20.0))
    rec = recommend(base, [slower_steps], Thresholds())
    assert rec.scores["k_a=20 deg"] == pytest.approx(0.0, abs=1e-9)
    assert rec.label == "locked"


def test_settings_whose_intervals_overlap_are_reported_indistinguishable():
    base = _setting("locked", None, _measures(0.030, 0.51, 27.3, 20.0))
    near = [_setting(f"k_a={10 * i} deg", i, _measures(0.040 + 0.0002 * i, 0.51, 27.3, 30.0)) for i in (3, 4, 5)]
    rec = recommend(base, near, Thresholds())
    assert rec.indistinguishable == ["k_a=30 deg", "k_a=40 deg", "k_a=50 deg"]
    assert rec.label == "k_a=30 deg", "the smallest flexion of the group"
    assert "equivalent within the model's uncertainty" in rec.reason
    # an interval from the starts that separates one setting lets the rule pick it alone
    wide_apart = [_setting("k_a=30 deg", 3, _measures(0.040, 0.51, 27.3, 30.0)),
                  _setting("k_a=40 deg", 4, _measures(0.060, 0.51, 27.3, 40.0))]
    rec = recommend(base, wide_apart, Thresholds())
    assert rec.label == "k_a=40 deg" and rec.indistinguishable == []


def test_a_bound_limited_measure_leaves_the_score():
    base = _setting("locked", None, _measures(0.048, 0.51, 27.3, 20.0))
    faster = _setting("k_a=30 deg", 3, _measures(0.048, 0.60, 30.0, 20.0), bound_limited=["stride_length_m"])
    rec = recommend(base, [faster], Thresholds())
    assert rec.scores["k_a=30 deg"] == pytest.approx(0.0)
    assert "walking speed" in rec.reason


def test_recommendation_keeps_knee_locked_without_improvement_or_baseline():
    base = _setting("locked", None, _measures(0.048, 0.51, 27.3, 20.0))
    worse = _setting("k_a=20 deg", 2, _measures(0.040, 0.45, 26.0, 18.0))
    assert recommend(base, [worse], Thresholds()).label == "locked"
    broken = SettingResult(index=None, label="locked", parameters=None, status="failed", error="boom")
    rec = recommend(broken, [worse], Thresholds())
    assert rec.label is None and "baseline" in rec.reason


# ----------------------------------------------------------------------------- a real sweep

COARSE = SolveSettings(mesh="coarse")  # the preview: minutes for a sweep
RESTARTS = COARSE.but(restarts=True)


@pytest.fixture(scope="module")
def sci():
    return Subject(mass_kg=72.0, height_m=1.72, sex="male")


@pytest.fixture(scope="module")
def small_sweep(sci, kafo_cache):
    if not ENGINE:
        pytest.skip("prediction engine not available")
    events = []
    result = sweep(sci, Device(), {"k_a": [30], "k_s": [-0.3, 3.0]}, settings=COARSE, store=ResultStore(kafo_cache),
                   progress=lambda e: events.append(e) if e.kind != "iteration" else None)
    return result, events


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_sweep_solves_baseline_then_setting_and_reports_invalid(small_sweep):
    result, events = small_sweep
    assert result.baseline.status == "solved", result.baseline
    valid, invalid = result.settings
    assert valid.status == "solved" and valid.converged, valid
    assert valid.from_cache or valid.warm_start_from == "locked"
    assert invalid.status == "invalid" and "not monotonic" in invalid.error
    assert invalid.warnings[0].code == "invalid_setting"
    finished = [e for e in events if e.kind == "finished"]
    assert [e.done for e in finished] == [1, 2] and finished[-1].total == 2
    assert finished[0].label == "locked"


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_sweep_reports_measures_changes_motor_and_recommendation(small_sweep, kafo_cache):
    result, _ = small_sweep
    base, s = result.baseline, result.settings[0]
    assert 0.0 < s.measures.stride_length_m < 1.5 and 10 < s.measures.cadence_steps_per_min < 80
    change = s.change["stride_length_m"]["absolute"]
    assert change == pytest.approx(s.measures.stride_length_m - base.measures.stride_length_m)
    assert s.knee_peak_torque_nm <= s.knee_torque_limit_nm + 1e-6 and s.knee_torque_limit_nm == 34.0
    rec = result.recommendation
    assert rec.rule and rec.reason
    # the one setting is recommended only when the rule scores it above the locked knee; a setting whose prediction fails the
    # independent check (on the coarse preview, between nodes) carries that warning and is never recommended
    stored = ResultStore(kafo_cache).load_prediction(s.prediction_id)
    assert any(w.code == "check_failed" for w in s.warnings) == (not stored.check["passed"])
    if not stored.usable:
        assert rec.label != s.label and s.label in rec.ineligible
    else:
        assert rec.label != s.label or rec.scores[s.label] > 0, rec  # recommended only with a score above the locked knee
    rows = csv_rows(result)
    assert [r["label"] for r in rows] == ["locked", s.label, result.settings[1].label]


@pytest.mark.slow  # real solves through the service: slow tier
@needs_engine
def test_same_request_never_solves_twice(small_sweep, sci, kafo_cache):
    first, _ = small_sweep
    t0 = time.perf_counter()
    again = sweep(sci, Device(), {"k_a": [30]}, settings=COARSE, store=ResultStore(kafo_cache))
    assert time.perf_counter() - t0 < 10.0
    assert again.baseline.from_cache and again.settings[0].from_cache
    assert again.settings[0].prediction_id == first.settings[0].prediction_id
    assert again.settings[0].measures == first.settings[0].measures


# ----------------------------------------------------------------------------- restarts (best of several starts)

def _solved(label: str, k_a: float | None, converged: bool = True) -> _Solved:
    params = dict(_LOCKED_PARAMS) if k_a is None else {**KNEE_DEFAULTS, "k_a": k_a}
    return _Solved(label, params, {"label": label}, converged)


def test_restarts_approach_every_setting_from_the_reference_and_the_other_side():
    solved = [_solved("locked", None), _solved("k_a=20 deg", 20), _solved("k_a=30 deg", 30),
              _solved("k_a=40 deg", 40), _solved("k_a=50 deg", 50, converged=False)]
    params = {s.label: s.params for s in solved}
    # k_a 30 came from k_a 20: again from the locked knee and from k_a 40 (its nearest other converged neighbour)
    starts = restart_starts("k_a=30 deg", params["k_a=30 deg"], "k_a=20 deg", solved)
    assert [s.label for s in starts] == ["locked", "k_a=40 deg"] and starts[1].prediction == {"label": "k_a=40 deg"}
    # k_a 20 came from the locked knee: k_a 30; k_a 50's own failed solve is never a start
    assert [s.label for s in restart_starts("k_a=20 deg", params["k_a=20 deg"], "locked", solved)] == ["k_a=30 deg"]
    assert [s.label for s in restart_starts("k_a=50 deg", params["k_a=50 deg"], "k_a=40 deg", solved)] == \
        ["locked", "k_a=30 deg"]
    # the locked knee, from the reference at first: again from the nearest knee setting
    assert [s.label for s in restart_starts("locked", _LOCKED_PARAMS, "reference", solved)] == ["k_a=20 deg"]
    # given the mesh that halves the sweep's: also its own solution solved there first and brought back
    fine = restart_starts("locked", _LOCKED_PARAMS, "reference", solved, "dense_support_fine")
    assert fine[1] == ("the dense_support_fine mesh", {"label": "locked"}, "dense_support_fine")
    assert [s.via_mesh for s in fine] == [None, "dense_support_fine"]
    failed = [_solved("locked", None, converged=False)] + solved[1:]  # as predict would, from nothing
    assert restart_starts("locked", _LOCKED_PARAMS, "reference", failed, "fine")[1].prediction is None
    # only the locked knee goes by the finer mesh (one solve per sweep, and every change is against it)
    assert all(s.via_mesh is None for s in restart_starts("k_a=30 deg", params["k_a=30 deg"], "k_a=20 deg",
                                                            solved, "dense_support_fine"))
    # the clinician mesh's locked knee came from dense_support_fine's: the route through the mesh it halves is a
    # fallback (needs_route_start), never one of the planned starts
    assert other_locked_route("dense_swing_fine") == "dense_swing" and other_locked_route("dense_support_fine") is None
    assert locked_start_mesh("dense_swing_fine") == "dense_support_fine"
    assert route_start("dense_swing") == ("the reference through the dense_swing mesh", None, "dense_swing")
    assert all(s.via_mesh is None for s in restart_starts("locked", _LOCKED_PARAMS, "reference", solved))
    # a grid of one setting, first solved from the locked knee: the reference is the only other start there is
    alone = [_solved("locked", None), _solved("k_a=30 deg", 30)]
    assert [s.label for s in restart_starts("k_a=30 deg", params["k_a=30 deg"], "locked", alone)] == ["reference"]
    assert [s.label for s in restart_starts("k_a=30 deg", params["k_a=30 deg"], "reference", alone)] == ["locked"]


@pytest.mark.parametrize("n_settings", [0, 1, 2, 4])
@pytest.mark.parametrize("mesh", ["coarse", "dense_support", "dense_swing_fine"])
def test_the_planned_total_counts_every_start_restart_starts_gives_when_all_converge(n_settings, mesh):
    """Progress is counted against this total from the first prediction, so it does not jump at the restarts."""
    solved = [_solved("locked", None)] + [_solved(f"k_a={20 + 10 * i} deg", 20 + 10 * i) for i in range(n_settings)]
    finer = {"coarse": None, "dense_support": "dense_support_fine", "dense_swing_fine": None}[mesh]
    first_start = {s.label: "reference" if i == 0 else solved[i - 1].label for i, s in enumerate(solved)}  # as a sweep chains them
    restarts = sum(len(restart_starts(s.label, s.params, first_start[s.label], solved, finer))
                   for s in solved)
    assert planned_predictions(n_settings, restarts=True, mesh=mesh) == 1 + n_settings + restarts
    assert planned_predictions(n_settings, restarts=False, mesh=mesh) == 1 + n_settings


def test_the_locked_knees_route_start_is_taken_when_its_first_solve_gives_nothing_to_compare_against():
    """The fallback route: when the first solve is not usable or a bound decides one of its measures."""
    good = {"converged": True, "usable": True, "bound_limited": [], "infeasible_reason": None}
    assert not needs_route_start(good)
    assert needs_route_start(None)
    assert needs_route_start({**good, "usable": False})  # fails the check
    assert needs_route_start({**good, "converged": False})
    assert needs_route_start({**good, "infeasible_reason": "locally infeasible"})
    assert needs_route_start({**good, "bound_limited": ["stride_length_m"]})


def _record(start: str, objective: float | None, usable: bool, clear_m: float, hip_deg: float) -> StartRecord:
    return StartRecord(start=start, status="solved" if usable else "not_converged", converged=usable, usable=usable,
                       objective=objective, measures=_measures(clear_m, 0.5, 22.0, hip_deg))


def test_the_kept_start_is_the_lowest_usable_objective_and_the_spread_spans_the_usable_starts():
    records = [_record("locked", 0.0495, True, 0.0225, 14.8), _record("reference", 0.0490, True, 0.0240, 17.4),
               _record("k_a=40 deg", 0.0100, False, 0.0500, 40.0)]  # lowest, but not converged: never kept
    assert keep_best(records) == 1
    spread = measure_spread(records)
    assert spread["foot_clearance_m.right"] == pytest.approx(0.0015)
    assert spread["hip_flexion_rom_deg.left"] == pytest.approx(2.6)
    assert spread["stride_length_m"] == 0.0
    assert measure_spread(records[:1] + records[2:]) is None  # one usable start: no spread to speak of
    assert keep_best([_record("locked", None, False, 0.02, 10.0), _record("reference", 0.01, False, 0.02, 10.0)]) == 0
    # converged everywhere but no start passes the check: the lowest converged objective, not the first start
    failing = [r.model_copy(update={"usable": False, "converged": True, "status": "solved"}) for r in records[:2]]
    assert keep_best(failing) == 1 and keep_best(failing[::-1]) == 0
    records[1].kept = True
    text = spread_text(SettingResult(index=3, label="k_a=30 deg", parameters={"k_a": 30.0}, status="solved",
                                     starts=records, spread=spread))
    assert "best of 2 usable start(s) of 3" in text and "from reference" in text
    assert "clearance 0.15 cm" in text and "hip ROM 2.60 deg" in text


def _another_optimum(first: StartRecord, kept: StartRecord) -> bool:
    """Whether the locked knee kept another optimum than its first solve (the settings then start from it too)."""
    return kept is not first and abs(first.objective - kept.objective) > SAME_OPTIMUM_REL * abs(first.objective)


def test_the_settings_start_again_from_the_locked_knee_that_is_kept_when_it_is_not_the_first():
    """A setting compared against the locked knee is solved from the optimum the locked knee keeps."""
    first = {"converged": True, "usable": False, "status": "Solve_Succeeded", "iterations": 9, "solve_time_s": 1.0,
             "measures": None, "extra": {"objective": 1.4279}}
    lower = {**first, "extra": {"objective": 1.4107}}
    route = "the reference through the dense_swing mesh"
    further = [_start_record(route, lower), _start_record("k_a=20 deg", first)]
    dicts = {("locked", route): lower, ("locked", "k_a=20 deg"): first}
    start = kept_locked_start("reference", first, further, dicts)
    assert start.label == f"locked ({route})" and start.prediction is lower
    # the first solve kept (lowest of the converged, none usable): the settings' own locked start stands
    assert kept_locked_start("reference", lower, [_start_record(route, first)], {("locked", route): first}) is None
    # a usable optimum is kept before a lower one that fails the check
    passing = {**first, "usable": True}
    assert kept_locked_start("reference", passing, [_start_record(route, lower)], {("locked", route): lower}) is None
    assert kept_locked_start("reference", first, [], {}) is None  # the locked knee not solved again in this pass
    # the same optimum reached from another start (objectives apart by round-off) is no new start for the settings
    again = {**first, "extra": {"objective": 1.4279 * (1 - 1e-10)}}
    assert kept_locked_start("reference", first, [_start_record(route, again)], {("locked", route): again}) is None


@pytest.mark.slow  # real solves: slow tier
@needs_engine
def test_restarts_keep_the_lowest_objective_and_measure_against_the_kept_locked_knee(small_sweep, sci, kafo_cache):
    first, _ = small_sweep  # the same locked knee and k_a 30 (coarse mesh), solved once from one start each
    store = ResultStore(kafo_cache)
    events = []
    best = sweep(sci, Device(), {"k_a": [30]}, settings=RESTARTS, store=store, progress=events.append)
    base, s = best.baseline, best.settings[0]
    assert [r.start for r in base.starts] == ["reference", s.label]
    # the setting starts again from the locked knee's kept optimum where that is not the one it was first solved from
    kept_base = next(r for r in base.starts if r.kept)
    again_from_locked = [f"locked ({kept_base.start})"] if _another_optimum(base.starts[0], kept_base) else []
    assert [r.start for r in s.starts] == ["locked", "reference"] + again_from_locked
    # both passes are counted against one total: two first solves and two restarts, and that further start once
    # the locked knee's own starts have shown it is needed
    total = planned_predictions(1, restarts=True, mesh="coarse")
    assert total == 4 and {e.total for e in events} <= {total, total + len(again_from_locked)}
    assert [e.done for e in events if e.kind == "finished"] == list(range(1, total + len(again_from_locked) + 1))
    for result, single in ((base, first.baseline), (s, first.settings[0])):
        assert sum(r.kept for r in result.starts) == 1
        usable = [r for r in result.starts if r.usable]
        kept = next(r for r in result.starts if r.kept)
        if usable:
            assert kept.usable and kept.objective == min(r.objective for r in usable)
        else:  # the coarse preview fails the check between nodes: no start is usable, the lowest converged is kept
            assert all(r.converged for r in result.starts)
            assert kept.objective == min(r.objective for r in result.starts)
        # the first start is the single-start sweep's own solve: restarting never ends higher than it
        assert result.starts[0].objective == pytest.approx(
            store.load_prediction(single.prediction_id).extra["objective"], rel=1e-12)
        assert kept.measures == result.measures and result.status == "solved"
        if len(usable) > 1:
            assert result.spread["stride_length_m"] == pytest.approx(
                max(r.measures.stride_length_m for r in usable) - min(r.measures.stride_length_m for r in usable))
    # changes and the score are against the kept locked knee, not the first one
    assert s.change["stride_length_m"]["absolute"] == pytest.approx(
        s.measures.stride_length_m - base.measures.stride_length_m)
    # the best of the starts is stored under its own key and read back, with its starts, without solving
    assert s.prediction_id == request_key(sci, Device(), s.parameters and expand_grid({"k_a": [30]})[0].knee,
                                          DEFAULT_PATTERN, RESTARTS, engine_version(), restarts=True)
    knee = expand_grid({"k_a": [30]})[0].knee  # and so is every restart's own solve, so a stopped sweep loses none
    assert store.get_prediction_dict(request_key(sci, Device(), knee, DEFAULT_PATTERN, RESTARTS, engine_version(),
                                                 restarts=True, start="reference"))["measures"] == \
        s.starts[1].measures.model_dump()
    again = sweep(sci, Device(), {"k_a": [30]}, settings=RESTARTS, store=store)
    assert again.settings[0].from_cache and again.baseline.from_cache
    assert again.settings[0].starts == s.starts and again.settings[0].measures == s.measures
    assert csv_rows(best)[1]["starts"].startswith("best of")


# ----------------------------------------------------------------------------- a second start after an unconverged stop

def _pred(status: str, converged: bool, objective: float | None = 0.05, usable: bool | None = None,
          reason: str | None = None) -> dict:
    return {"status": status, "converged": converged, "usable": converged if usable is None else usable,
            "infeasible_reason": reason, "iterations": 7, "solve_time_s": 1.0, "measures": None,
            "extra": {"objective": objective}}


def test_only_a_stop_that_is_not_infeasibility_evidence_gets_a_second_start():
    assert needs_second_start(_pred("Maximum_Iterations_Exceeded", False))
    assert needs_second_start(_pred("Search_Direction_Becomes_Too_Small", False))
    # at the iteration limit with a hip torque on its bound: weak evidence, the path may be to blame
    assert needs_second_start(_pred("Maximum_Iterations_Exceeded", False, reason="hip torque at its bound"))
    assert not needs_second_start(_pred("Infeasible_Problem_Detected", False, reason="motor"))
    # a failed restoration proves nothing about the setting (solve.INFEASIBLE_STATUSES): another start may converge
    assert needs_second_start(_pred("Restoration_Failed", False))
    assert not needs_second_start(_pred("Solve_Succeeded", True))
    assert not needs_second_start(None)  # the solve raised: reported as failed, not solved again


def test_the_second_start_is_the_locked_knee_else_the_nearest_other_converged_setting():
    solved = [_solved("locked", None), _solved("k_a=20 deg", 20), _solved("k_a=30 deg", 30),
              _solved("k_a=50 deg", 50, converged=False)]
    params = {**KNEE_DEFAULTS, "k_a": 40.0}
    assert second_start("k_a=40 deg", params, "k_a=30 deg", solved).label == "locked"
    # first solved from the locked knee: its nearest converged neighbour, never an unconverged one
    assert second_start("k_a=40 deg", params, "locked", solved).label == "k_a=30 deg"
    assert second_start("k_a=40 deg", params, "locked", solved[:1]) is None  # no converged start left
    assert second_start("locked", _LOCKED_PARAMS, "reference", solved) is None  # the baseline is not retried


def test_after_a_second_start_the_result_carries_both_and_keeps_the_usable_one():
    stopped = {"prediction": _pred("Maximum_Iterations_Exceeded", False, 0.9)}
    record = StartRecord(start="k_a=30 deg", status="not_converged", converged=False, usable=False, iterations=1500)
    outcome, start = _after_second_start((record, stopped), {"prediction": _pred("Solve_Succeeded", True)}, "locked")
    starts = [StartRecord.model_validate(r) for r in outcome["prediction"]["extra"]["starts"]]
    assert start == "locked" and outcome["prediction"]["status"] == "Solve_Succeeded"
    assert [(r.start, r.kept, r.usable) for r in starts] == [("k_a=30 deg", False, False), ("locked", True, True)]
    assert outcome["prediction"]["extra"]["objective"] == 0.05  # the second solve's own extra is kept
    # the second solve raised: the first's unconverged prediction is the result, nothing is lost
    outcome, start = _after_second_start((record, stopped), {"error": "RuntimeError: boom"}, "locked")
    assert start == "k_a=30 deg" and outcome["prediction"]["extra"]["objective"] == 0.9
    assert [r["status"] for r in outcome["prediction"]["extra"]["starts"]] == ["not_converged", "failed"]
    assert _after_second_start((record, stopped), {"aborted": True}, "locked") == ({"aborted": True}, "locked")
    assert not record.kept  # the caller's record is not changed


class _FirstSolveStopped(InlineRunner):
    """Solves inline, but IPOPT stops the first solve of one knee setting after a few iterations: a real
    unconverged stop (Maximum_Iterations_Exceeded), at a point the test chooses."""

    def __init__(self, knee: dict, iterations: int = 3) -> None:
        self.knee, self.iterations, self.payloads = knee, iterations, []

    def submit(self, payload, on_iteration=None):
        if payload["knee"] == self.knee and not any(p["knee"] == self.knee for p in self.payloads):
            payload = {**payload, "settings": {**payload["settings"], "max_iterations": self.iterations}}
        self.payloads.append(payload)
        return super().submit(payload, on_iteration)


@pytest.mark.slow  # real solves: slow tier
@needs_engine
def test_a_setting_stopped_unconverged_is_solved_again_from_the_locked_knee(small_sweep, sci, tmp_path, kafo_cache):
    first, _ = small_sweep  # the coarse locked knee and k_a 30 from it; the locked knee copied to this test's store
    shared, store = ResultStore(kafo_cache), ResultStore(tmp_path)
    entry = shared.get(first.baseline.prediction_id)
    store.put(first.baseline.prediction_id, entry["prediction"], entry["request"])
    knee30 = expand_grid({"k_a": [30]})[0].knee
    runner = _FirstSolveStopped(knee30.model_dump(mode="json"))
    events = []
    result = sweep(sci, Device(), {"k_a": [20, 30]}, settings=COARSE, store=store, runner=runner,
                   progress=lambda e: events.append(e) if e.kind != "iteration" else None)
    s20, s30 = result.settings
    assert result.baseline.from_cache and s20.status == "solved" and s20.warm_start_from == "locked"
    # k_a 30 started from its neighbour k_a 20 and IPOPT stopped it at 3 iterations; then from the locked knee
    assert [p["warm_start"]["knee"]["k_a"] if p["warm_start"]["knee"] else "locked" for p in runner.payloads] == \
        ["locked", 20.0, "locked"]
    stopped, again_from = s30.starts
    assert (stopped.start, stopped.converged, stopped.iterations, stopped.kept) == ("k_a=20 deg", False, 3, False)
    assert (again_from.start, again_from.status) == ("locked", "solved")
    assert again_from.kept == again_from.usable  # kept when usable: not on the coarse preview (check.py)
    assert s30.status == "solved" and s30.converged and s30.warm_start_from == "locked"
    # the second solve is the solve from the locked knee: the single-start sweep's k_a 30 (same start, same solver)
    assert again_from.objective == pytest.approx(
        shared.load_prediction(first.settings[0].prediction_id).extra["objective"], rel=1e-9)
    assert s30.measures == again_from.measures and again_from.converged  # (usable: not on the coarse preview)
    # progress: the extra solve raises the total when it starts, and every solve is counted once
    finished = [e for e in events if e.kind == "finished"]
    assert [e.done for e in finished] == [1, 2, 3, 4] and [e.total for e in finished] == [3, 3, 4, 4]
    assert finished[2].label == "k_a=30 deg from k_a=20 deg"
    assert "solving again from locked" in finished[2].setting.error
    # nothing solved is lost: the stopped solve is stored under its start, the kept one under the setting's key
    kept_stop = store.get_prediction_dict(request_key(sci, Device(), knee30, DEFAULT_PATTERN, COARSE,
                                                      engine_version(), restarts=True, start="k_a=20 deg"))
    assert kept_stop["status"] == "Maximum_Iterations_Exceeded" and kept_stop["iterations"] == 3
    again = sweep(sci, Device(), {"k_a": [20, 30]}, settings=COARSE, store=store)
    assert again.settings[1].from_cache and again.settings[1].starts == s30.starts
    assert again.settings[1].measures == s30.measures
    assert ("kept the one from locked" if again_from.usable else "none usable") in csv_rows(result)[2]["starts"]
    # a sweep stopped during the second start: run again, it goes straight to the second start
    store.path(s30.prediction_id).unlink()
    recorder = _FirstSolveStopped({"k_a": -1.0})  # stops nothing, records what is solved
    resumed = sweep(sci, Device(), {"k_a": [20, 30]}, settings=COARSE, store=store, runner=recorder)
    assert [p["warm_start"]["knee"] for p in recorder.payloads] == [None]  # only k_a 30 from the locked knee
    timeless = lambda starts: [r.model_dump(exclude={"solve_time_s"}) for r in starts]  # noqa: E731
    assert timeless(resumed.settings[1].starts) == timeless(s30.starts)  # the same solves, solve times apart
    assert resumed.settings[1].measures == s30.measures


class _Timed(PoolRunner):
    """Two worker processes that note when each start was submitted and when it finished."""

    def __init__(self) -> None:
        super().__init__(2)
        self.log: list[tuple[str, float, Any]] = []

    def submit(self, payload, on_iteration=None):
        fut = super().submit(payload, on_iteration)
        name = "locked" if payload["knee"] is None else f"k_a={payload['knee']['k_a']:g}"
        self.log.append((f"{name} via {payload['settings']['via_mesh']}", time.monotonic(), fut))
        fut.add_done_callback(lambda f: setattr(f, "finished_at", time.monotonic()))
        return fut


def _sweep_with_a_coarse_route(sci, tmp_path, monkeypatch, needed: bool):
    """A k_a 30 sweep with restarts in two workers whose locked knee has a coarse route start, taken when
    ``needed`` (the route exists on the clinician mesh only; another tolerance, so that every solve is fresh)."""
    from kafo_tuner.study import restarts as restarts_module, sweep as sweep_module

    for module in (sweep_module, restarts_module):
        monkeypatch.setattr(module, "other_locked_route", lambda mesh: "coarse")
    monkeypatch.setattr(sweep_module, "needs_route_start", lambda first: needed)
    runner, events = _Timed(), []
    try:
        result = sweep(sci, Device(), {"k_a": [30]}, settings=RESTARTS.but(tolerance=2e-4),
                       store=ResultStore(tmp_path), runner=runner,
                       progress=lambda e: events.append(e) if e.kind != "iteration" else None)
    finally:
        runner.close()
    return runner, result, events


@pytest.mark.slow  # real solves in two worker processes: slow tier
@needs_engine
def test_the_locked_knees_fallback_route_runs_beside_the_settings_and_is_solved_once(sci, tmp_path, monkeypatch):
    # the first solve taken to need the fallback
    runner, result, events = _sweep_with_a_coarse_route(sci, tmp_path, monkeypatch, needed=True)
    names = [name for name, _, _ in runner.log]
    route = "locked via coarse"
    assert names.count(route) == 1  # taken up by the restarts, not solved again
    first, beside = runner.log[0], runner.log[names.index(route)]
    setting = runner.log[names.index("k_a=30 via None")]
    assert first[0] == "locked via None"
    assert first[2].finished_at <= beside[1] < setting[2].finished_at  # after the first solve, beside the setting
    base = result.baseline
    starts = [r.start for r in base.starts]
    assert starts[0] == "reference" and starts.count(route_start("coarse").label) == 1, starts
    assert all(r.converged for r in base.starts) and sum(r.kept for r in base.starts) == 1
    # every solve counted once; one more start for the setting when the locked knee keeps an optimum other than
    # its first solve (the setting starts again from it); the fallback is not planned, so it raises the total
    kept_base = next(r for r in base.starts if r.kept)
    extra = int(_another_optimum(base.starts[0], kept_base))
    assert [r.start for r in result.settings[0].starts].count(f"locked ({kept_base.start})") == extra
    assert [e.done for e in events if e.kind == "finished"] == list(range(1, len(runner.log) + 1))
    # a sweep stopped before the locked knee's best was stored loses nothing: run again, the fallback is read back
    store = ResultStore(tmp_path)
    store.path(base.prediction_id).unlink()
    recorder = _FirstSolveStopped({"k_a": -1.0})  # stops nothing, records what is solved
    again = sweep(sci, Device(), {"k_a": [30]}, settings=RESTARTS.but(tolerance=2e-4), store=store, runner=recorder)
    assert recorder.payloads == [] and sorted(r.start for r in again.baseline.starts) == sorted(starts)


@pytest.mark.slow  # real solves in two worker processes: slow tier
@needs_engine
def test_the_locked_knees_route_start_is_not_solved_when_its_first_solve_is_an_answer(sci, tmp_path, monkeypatch):
    runner, result, _ = _sweep_with_a_coarse_route(sci, tmp_path, monkeypatch, needed=False)
    assert "locked via coarse" not in [name for name, _, _ in runner.log]
    assert route_start("coarse").label not in [r.start for r in result.baseline.starts]
