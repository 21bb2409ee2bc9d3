"""Subject and Device validation: bad values are refused naming the field and the allowed range."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from kafo_tuner import Device, Subject
from kafo_tuner.cli.main import main


@pytest.mark.parametrize("field,value,fragment", [
    ("mass_kg", -3.0, "greater than 25"),
    ("mass_kg", math.nan, "finite"),
    ("height_m", 0.3, "greater than or equal to 1.2"),
    ("height_m", "tall", "valid number"),
    ("sex", "other", "'male' or 'female'"),
    ("hip_capacity", 0.0, "greater than 0"),
    ("hip_capacity", 1.2, "less than or equal to 1"),
])
def test_subject_rejects_bad_values(field, value, fragment):
    kwargs = {"mass_kg": 72.0, "height_m": 1.72, "sex": "male", field: value}
    with pytest.raises(ValidationError) as info:
        Subject(**kwargs)
    errors = info.value.errors()
    assert errors[0]["loc"] == (field,)
    assert fragment in errors[0]["msg"]


def test_device_defaults_and_rejections():
    d = Device()
    assert d.knee_motor_peak_torque_nm == 34.0
    with pytest.raises(ValidationError) as info:
        Device(knee_motor_peak_torque_nm=0.0)
    assert info.value.errors()[0]["loc"] == ("knee_motor_peak_torque_nm",)
    with pytest.raises(ValidationError):
        Device(crutch_mass_kg=math.inf)
    with pytest.raises(ValidationError):
        Device(unknown_field=1.0)


def test_crutch_length_scales_with_height():
    d = Device()
    short, tall = Subject(mass_kg=60, height_m=1.5, sex="female"), Subject(mass_kg=90, height_m=1.9, sex="male")
    assert d.crutch_length_for(tall) / d.crutch_length_for(short) == pytest.approx(1.9 / 1.5)
    assert Device(crutch_length_m=0.9).crutch_length_for(short) == 0.9


def test_cli_model_bad_input_exits_2_with_message(capsys):
    rc = main(["model", "--mass", "10", "--height", "1.72", "--sex", "male"])
    err = capsys.readouterr().err
    assert rc == 2 and "mass_kg" in err and "greater than 25" in err and "Traceback" not in err


def test_cli_model_prints_summary(capsys):
    assert main(["model", "--mass", "72", "--height", "1.72", "--sex", "male"]) == 0
    out = capsys.readouterr().out
    assert "77.40 kg" in out and "knee_angle_r" in out
