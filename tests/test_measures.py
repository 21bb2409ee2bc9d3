"""Clinical measures (DESIGN.md section 6) on motions whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kafo_tuner import Subject, build_model
from kafo_tuner.gait.measures import (
    Bilateral,
    ClinicalMeasures,
    cadence_steps_per_min,
    compute_measures,
    foot_clearance_m,
    hip_flexion_rom_deg,
    stride_length_m,
    swing_interval,
)

T = 1.0
N = 101  # closed grid: time[0] = 0, time[-1] = T, both ends are samples
TIME = np.linspace(0.0, T, N)
EDGE = math.sin(0.2 * math.pi)  # sin bump value 20 % into its swing


@pytest.fixture(scope="module")
def model():
    return build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))


@pytest.fixture(scope="module")
def standing(model):
    """A standing pose (soles on the ground), its pelvis height and its toe height."""
    q0 = np.zeros(len(model.coordinates))
    pelvis_height = -model.point_position(model.foot_mid_name("r"), q0)[1]
    q0[model.coordinates.index("pelvis_ty")] = pelvis_height
    toe = model.point_position(model.toe_name("r"), q0)[1]
    assert toe == pytest.approx(model.point_position(model.toe_name("l"), q0)[1], abs=1e-12)
    return q0, toe


def _col(model, name):
    return model.coordinates.index(name)


def _bump(t, start, duration, period=T):
    """sin half-wave over a swing [start, start + duration] (mod period), 0 elsewhere."""
    u = np.mod(t - start, period) / duration
    return np.where(u <= 1.0 + 1e-12, np.sin(np.pi * np.clip(u, 0.0, 1.0)), 0.0)


def _dip(t, start, duration, period=T):
    """1 + cos(2 pi u)/2 over a swing: 1.5 at the ends, lowest (0.5) at mid-swing."""
    u = np.mod(t - start, period) / duration
    return np.where(u <= 1.0 + 1e-12, 1.0 + 0.5 * np.cos(2 * np.pi * np.clip(u, 0.0, 1.0)), 0.0)


def _stance_from(swing_r, swing_l):
    stance = {"foot_r": ~swing_r, "foot_l": ~swing_l,
              "crutch_r": np.ones(N, bool), "crutch_l": np.ones(N, bool)}
    return stance


def _window(start, duration):
    u = np.mod(TIME - start, T) / duration
    return u <= 1.0 + 1e-12


def _lifted(standing, lift):
    q0, _ = standing
    q = np.tile(q0, (N, 1))
    q[:, 4] += lift  # pelvis_ty
    return q


# ----------------------------------------------------------------------------- foot clearance

def test_clearance_of_a_lifted_body_sin_bumps(model, standing):
    _, toe = standing
    h_r, h_l = 0.05, 0.03
    lift = h_r * _bump(TIME, 0.2, 0.5) + h_l * _bump(TIME, 0.75, 0.2)
    assert _col(model, "pelvis_ty") == 4
    q = _lifted(standing, lift)
    stance = _stance_from(_window(0.2, 0.5), _window(0.75, 0.2))
    got = foot_clearance_m(model, TIME, q, stance)
    # the bump is lowest at the edges of the middle 60 %: 20 % into the swing
    assert got["right"] == pytest.approx(toe + h_r * EDGE, abs=1e-12)
    assert got["left"] == pytest.approx(toe + h_l * EDGE, abs=1e-12)


def test_clearance_interior_minimum(model, standing):
    _, toe = standing
    h = 0.04
    lift = h * _dip(TIME, 0.2, 0.5) + h * _dip(TIME, 0.75, 0.2)
    q = _lifted(standing, lift)
    got = foot_clearance_m(model, TIME, q, _stance_from(_window(0.2, 0.5), _window(0.75, 0.2)))
    assert got["right"] == pytest.approx(toe + 0.5 * h, abs=1e-12)
    assert got["left"] == pytest.approx(toe + 0.5 * h, abs=1e-12)


def test_clearance_ignores_the_swing_edges(model, standing):
    """A deep dip inside the first or last 20 % of the swing does not count."""
    _, toe = standing
    lift = 0.05 * _bump(TIME, 0.2, 0.5) + 0.05 * _bump(TIME, 0.75, 0.2)
    lift[25] -= 0.04   # 10 % into the right swing
    lift[67] -= 0.04   # 94 % into it
    q = _lifted(standing, lift)
    got = foot_clearance_m(model, TIME, q, _stance_from(_window(0.2, 0.5), _window(0.75, 0.2)))
    assert got["right"] == pytest.approx(toe + 0.05 * EDGE, abs=1e-12)
    lift[45] -= 0.04   # mid-swing: counts
    q = _lifted(standing, lift)
    got = foot_clearance_m(model, TIME, q, _stance_from(_window(0.2, 0.5), _window(0.75, 0.2)))
    assert got["right"] == pytest.approx(toe + 0.05 - 0.04, abs=1e-12)


def test_clearance_window_between_samples_is_interpolated(model, standing):
    """Window edges that fall between samples use the linear interpolant there."""
    _, toe = standing
    time = np.linspace(0.0, T, 41)  # dt = 0.025; right swing 0.2 .. 0.65, edges at 0.29 and 0.56
    q0, _ = standing
    q = np.tile(q0, (time.size, 1))
    rise = np.clip((time - 0.2) / 0.45, 0.0, 1.0)  # linear lift 0 -> 1 over the swing: min at 20 %
    q[:, 4] += 0.1 * rise * (time <= 0.65 + 1e-12)
    swing_r = (time >= 0.2 - 1e-12) & (time <= 0.65 + 1e-12)
    swing_l = (time >= 0.8 - 1e-12) & (time <= 0.95 + 1e-12)
    stance = {"foot_r": ~swing_r, "foot_l": ~swing_l}
    got = foot_clearance_m(model, time, q, stance)
    assert got["right"] == pytest.approx(toe + 0.1 * 0.2, abs=1e-12)


def test_clearance_swing_wrapping_the_cycle_end(model, standing):
    _, toe = standing
    # right foot swings from 0.8 s to the end of the cycle and on to 0.3 s: 0.5 s in all
    lift = 0.05 * _bump(TIME, 0.8, 0.5) + 0.02 * _dip(TIME, 0.4, 0.3)
    q = _lifted(standing, lift)
    stance = _stance_from(_window(0.8, 0.5), _window(0.4, 0.3))
    assert not stance["foot_r"][0] and not stance["foot_r"][-1]
    got = foot_clearance_m(model, TIME, q, stance)
    assert got["right"] == pytest.approx(toe + 0.05 * EDGE, abs=1e-12)
    assert got["left"] == pytest.approx(toe + 0.01, abs=1e-12)
    # the interior minimum sits right after the wrap (mid-swing at 1.05 s = 0.05 s)
    lift = 0.04 * _dip(TIME, 0.8, 0.5) + 0.02 * _dip(TIME, 0.4, 0.3)
    got = foot_clearance_m(model, TIME, _lifted(standing, lift), stance)
    assert got["right"] == pytest.approx(toe + 0.02, abs=1e-12)


def test_swing_interval_unrolls_over_the_cycle_end():
    stance = ~_window(0.8, 0.5)
    idx, t = swing_interval(TIME, stance, "foot_r")
    assert idx[0] == 80 and idx[-1] == 30
    assert 0 not in idx  # sample 0 is the same instant as sample 100
    assert t[0] == pytest.approx(0.8) and t[-1] == pytest.approx(1.3)
    assert np.all(np.diff(t) > 0)
    idx, t = swing_interval(TIME, ~_window(0.2, 0.5))
    assert list(idx) == list(range(20, 71))


def test_fallback_without_points_positions(model, standing):
    class OnlyPointPosition:
        def __init__(self, inner):
            self._inner = inner
            self.coordinates = inner.coordinates
            self.point_position = inner.point_position
            self.toe_name = inner.toe_name
            self.foot_mid_name = inner.foot_mid_name
            self.crutch_tip_name = inner.crutch_tip_name

    lift = 0.05 * _bump(TIME, 0.2, 0.5) + 0.03 * _bump(TIME, 0.75, 0.2)
    q = _lifted(standing, lift)
    stance = _stance_from(_window(0.2, 0.5), _window(0.75, 0.2))
    assert foot_clearance_m(OnlyPointPosition(model), TIME, q, stance) == pytest.approx(
        foot_clearance_m(model, TIME, q, stance), abs=1e-14)


# ----------------------------------------------------------------------------- stride, cadence, hip ROM

def test_stride_of_a_translated_body(model, standing):
    q0, _ = standing
    v = 0.12
    q = np.tile(q0, (N, 1))
    q[:, _col(model, "arm_flex_r")] = 0.3   # any fixed posture: only the translation matters
    q[:, _col(model, "hip_flexion_l")] = -0.2
    q[:, _col(model, "pelvis_tx")] = v * TIME
    assert stride_length_m(model, q) == pytest.approx(v * T, abs=1e-12)


def test_stride_is_the_mean_of_feet_and_crutch_tips(model, standing):
    q0, _ = standing
    q = np.tile(q0, (3, 1))
    q[-1, _col(model, "arm_flex_r")] = 0.4   # only the right crutch tip moves between the ends
    q[1, _col(model, "pelvis_tx")] = 5.0     # intermediate samples do not matter
    tip = model.crutch_tip_name("r")
    dx = model.point_position(tip, q[-1])[0] - model.point_position(tip, q[0])[0]
    assert abs(dx) > 0.05
    assert stride_length_m(model, q) == pytest.approx(dx / 4, abs=1e-12)


@pytest.mark.parametrize("duration", [4.4, 3.59, 1.0])
def test_cadence(duration):
    time = 2.5 + np.linspace(0.0, duration, 57)  # need not start at 0
    assert cadence_steps_per_min(time) == pytest.approx(120.0 / duration, rel=1e-14)


def test_hip_flexion_rom(model, standing):
    q0, _ = standing
    q = np.tile(q0, (N, 1))
    a_r, a_l = math.radians(20.0), math.radians(13.0)
    q[:, _col(model, "hip_flexion_r")] = a_r * np.sin(2 * np.pi * TIME / T) + 0.1
    q[:, _col(model, "hip_flexion_l")] = a_l * np.sin(2 * np.pi * TIME / T + 0.5 * np.pi) - 0.2
    rom = hip_flexion_rom_deg(model, q)
    assert rom["right"] == pytest.approx(40.0, abs=1e-10)
    assert rom["left"] == pytest.approx(26.0, abs=1e-10)


# ----------------------------------------------------------------------------- all together

def _cycle(model, standing, v, h, a_deg, duration):
    q0, toe = standing
    q = np.tile(q0, (N, 1))
    q[:, _col(model, "pelvis_tx")] = v * TIME * duration
    q[:, 4] += h * _bump(TIME, 0.2, 0.5) + h * _bump(TIME, 0.75, 0.2)
    # each hip flexes only while its own foot is in stance, so the toe heights in swing stay known
    a = math.radians(a_deg)
    q[:, _col(model, "hip_flexion_r")] = a * _bump(TIME, 0.7, 0.5)
    q[:, _col(model, "hip_flexion_l")] = 0.5 * a * _bump(TIME, 0.0, 0.7)
    return TIME * duration, q, _stance_from(_window(0.2, 0.5), _window(0.75, 0.2)), toe


def test_compute_measures_and_change(model, standing):
    time, q, stance, toe = _cycle(model, standing, v=0.1, h=0.05, a_deg=10.0, duration=4.4)
    base = compute_measures(model, time, q, stance)
    assert isinstance(base, ClinicalMeasures)
    # the bumps were built on the unit-time grid and are scaled with it, so the answers hold
    assert base.foot_clearance_m.right == pytest.approx(toe + 0.05 * EDGE, abs=1e-12)
    assert base.foot_clearance_m.left == pytest.approx(toe + 0.05 * EDGE, abs=1e-12)
    assert base.stride_length_m == pytest.approx(0.44, abs=1e-12)
    assert base.cadence_steps_per_min == pytest.approx(120 / 4.4)
    assert base.hip_flexion_rom_deg.right == pytest.approx(10.0, abs=1e-10)
    assert base.hip_flexion_rom_deg.left == pytest.approx(5.0, abs=1e-10)

    time, q, stance, _ = _cycle(model, standing, v=0.15, h=0.05, a_deg=15.0, duration=3.3)
    new = compute_measures(model, time, q, stance)
    change = new.change_against(base)
    assert set(change) == {"foot_clearance_m", "stride_length_m", "cadence_steps_per_min", "hip_flexion_rom_deg"}
    assert change["hip_flexion_rom_deg"]["right"]["absolute"] == pytest.approx(5.0, abs=1e-9)
    assert change["hip_flexion_rom_deg"]["right"]["percent"] == pytest.approx(50.0, abs=1e-8)
    assert change["stride_length_m"]["absolute"] == pytest.approx(0.495 - 0.44, abs=1e-12)
    assert change["cadence_steps_per_min"]["percent"] == pytest.approx(100 * (4.4 / 3.3 - 1))
    assert change["foot_clearance_m"]["left"]["absolute"] == pytest.approx(0.0, abs=1e-12)
    # JSON round trip for the API
    assert ClinicalMeasures.model_validate_json(new.model_dump_json()) == new


def test_change_against_zero_baseline_has_no_percent():
    zero = ClinicalMeasures(foot_clearance_m=Bilateral(right=0.0, left=0.05), stride_length_m=0.5,
                            cadence_steps_per_min=30.0, hip_flexion_rom_deg=Bilateral(right=20.0, left=20.0))
    other = zero.model_copy(update={"foot_clearance_m": Bilateral(right=0.01, left=0.04)})
    change = other.change_against(zero)
    assert change["foot_clearance_m"]["right"] == {"absolute": pytest.approx(0.01), "percent": None}
    assert change["foot_clearance_m"]["left"]["percent"] == pytest.approx(-20.0)
    assert change["stride_length_m"] == {"absolute": 0.0, "percent": 0.0}


# ----------------------------------------------------------------------------- bad inputs

@pytest.fixture
def good(model, standing):
    time, q, stance, _ = _cycle(model, standing, v=0.1, h=0.05, a_deg=10.0, duration=1.0)
    return time, q, stance


@pytest.mark.parametrize("mutate, words", [
    (lambda t, q, s: (t.reshape(1, -1), q, s), "1-D"),
    (lambda t, q, s: (t[::-1], q, s), "strictly increasing"),
    (lambda t, q, s: (np.where(np.arange(N) == 3, np.nan, t), q, s), "non-finite"),
    (lambda t, q, s: (t, q[:, :30], s), "shape"),
    (lambda t, q, s: (t, q[:-1], s), "rows"),
    (lambda t, q, s: (t, np.where(np.arange(31) == 3, np.inf, q), s), "non-finite"),
    (lambda t, q, s: (t, q, {"foot_r": s["foot_r"]}), "foot_l"),
    (lambda t, q, s: (t, q, {**s, "hand_r": s["foot_r"]}), "unknown contact"),
    (lambda t, q, s: (t, q, {**s, "foot_l": s["foot_l"][:-1]}), "shape"),
    (lambda t, q, s: (t, q, {**s, "foot_l": np.full(N, 2)}), "boolean"),
    (lambda t, q, s: (t, q, {**s, "foot_r": np.ones(N, bool)}), "no swing found for foot_r"),
    (lambda t, q, s: (t, q, {**s, "foot_l": np.zeros(N, bool)}), "never in stance"),
    (lambda t, q, s: (t, q, {**s, "foot_r": ~(_window(0.1, 0.2) | _window(0.5, 0.2))}), "swings 2 times"),
    (lambda t, q, s: (t, q, {**s, "foot_r": np.arange(N) != 40}), "single sample"),
    (lambda t, q, s: (t, q, [1, 2]), "mapping"),
])
def test_bad_inputs_raise(model, good, mutate, words):
    time, q, stance = mutate(*good)
    with pytest.raises(ValueError, match=words):
        compute_measures(model, time, q, stance)


def test_short_inputs_raise(model):
    with pytest.raises(ValueError, match="at least 2"):
        cadence_steps_per_min([1.0])
    with pytest.raises(ValueError, match="shape"):
        stride_length_m(model, np.zeros((1, 31)))
    with pytest.raises(ValueError, match="shape"):
        hip_flexion_rom_deg(model, np.zeros(31))
