"""``kafo-tuner sweep``: clear messages and exit 2 on bad input; a real coarse sweep writes its files."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

from kafo_tuner.cli.main import build_parser, main

try:
    from kafo_tuner import predict  # noqa: F401

    ENGINE = True
except ImportError:  # pragma: no cover
    ENGINE = False

SUBJECT = ["--mass", "72", "--height", "1.72", "--sex", "male"]

pytestmark = pytest.mark.usefixtures("kafo_cache")  # shared results cache (tests/conftest.py)




@pytest.mark.parametrize("args, words", [
    (["--mass", "12", "--height", "1.72", "--sex", "male", "--ka", "30"], "mass_kg"),
    ([*SUBJECT, "--ka", "30", "--ks", "3"], "not monotonic"),
    ([*SUBJECT, "--ka", "95"], "[0, 90]"),
    ([*SUBJECT, "--ka", "20", "20"], "distinct"),
    ([*SUBJECT, "--ka", "30", "--left-ka", "30", "--left-ks", "3"], "left leg"),
    ([*SUBJECT, "--ka", "30", "--pattern", "hop"], "unknown crutch pattern 'hop'"),
    ([*SUBJECT, "--ka", "30", "--workers", "0"], "--workers 0"),
    ([*SUBJECT, "--ka", "30", "--left-ka", "20", "--symmetric"], "one knee trajectory for both legs"),
    ([*SUBJECT, "--ka", "30", "--tol", "0"], "--tol 0.0: Input should be greater than 0"),
    ([*SUBJECT, "--ka", "30", "--max-iter", "0"], "--max-iter 0: Input should be greater than or equal to 1"),
    ([*SUBJECT, "--ka", *[str(v) for v in range(7)], "--tc", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9"],
     "at most 48"),
])
def test_bad_input_exits_2_with_a_message(tmp_path, capsys, args, words):
    rc = main(["sweep", *args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and "Traceback" not in err
    assert not (tmp_path / "out" / "sweep.json").exists()


def test_predict_refuses_a_tolerance_before_solving(tmp_path, capsys):
    rc = main(["predict", *SUBJECT, "--tol", "0.5", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "--tol 0.5: Input should be less than or equal to 0.01" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_missing_hsl_library_exits_2_before_solving(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("KAFO_HSLLIB", str(tmp_path / "libhsl.so"))
    for command in (["predict", *SUBJECT], ["sweep", *SUBJECT, "--ka", "30"]):
        rc = main([*command, "--linear-solver", "ma97", "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert rc == 2 and "linear solver ma97 needs the HSL library" in err and "Traceback" not in err
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", [["sweep", *SUBJECT, "--ka", "30"], ["predict", *SUBJECT, "--ka", "30"]])
@pytest.mark.parametrize("where, words", [("file", "exists and is not a directory"),
                                          ("under_file", "is a file, not a directory"),
                                          ("cache_file", "--cache-dir"),
                                          ("unwritable", "is not writable")])
def test_bad_directories_exit_2_before_any_work(tmp_path, capsys, command, where, words):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    out = {"file": a_file, "under_file": a_file / "out", "unwritable": locked / "out"}.get(where, tmp_path / "out")
    extra = ["--cache-dir", str(a_file)] if where == "cache_file" else []
    if where == "cache_file" and command[0] == "predict":
        pytest.skip("predict has no --cache-dir")
    if where == "unwritable" and os.geteuid() == 0:
        pytest.skip("root may write anywhere")
    rc = main([*command, *extra, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_console_script_reports_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "kafo_tuner.cli.main", "sweep", "--mass", "72", "--height", "1.72",
                           "--sex", "robot", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


@pytest.mark.slow  # a real sweep: slow tier
@pytest.mark.skipif(not ENGINE, reason="prediction engine not available")
def test_sweep_writes_json_csv_dashboard_and_opensim_files(tmp_path, capsys):
    out = tmp_path / "results"
    rc = main(["sweep", *SUBJECT, "--ka", "30", "--mesh", "coarse", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "2/2 predictions" in captured.err and "recommendation:" in captured.out
    data = json.loads((out / "sweep.json").read_text())
    assert data["baseline"]["status"] == "solved" and data["settings"][0]["parameters"]["k_a"] == 30
    assert data["recommendation"]["rule"]
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["label"] for r in rows] == ["locked", "k_a=30 deg"]
    assert float(rows[1]["stride_length_m"]) > 0 and rows[1]["change_cadence_pct"] != ""
    html = (out / "dashboard.html").read_text()
    assert "plotly.js v" in html and "Plotly.newPlot" in html and 'src="http' not in html
    assert "Recommended" in html and data["recommendation"]["reason"][:20] in html.replace("&#x27;", "'")
    for name in ("locked.mot", "locked.sto", "setting_0.mot", "setting_0.sto"):
        assert (out / "predictions" / name).stat().st_size > 1000


def test_a_preset_and_a_flag_that_overrides_it_exit_2_on_a_bad_value(tmp_path, capsys):
    """--preset fills the settings; a flag given as well overrides it and is checked like any other."""
    rc = main(["sweep", *SUBJECT, "--ka", "30", "--preset", "clinician", "--tol", "0.5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "--tol 0.5" in err and "Traceback" not in err and not (tmp_path / "o").exists()


def test_the_settings_flags_build_the_preset_with_the_overrides():
    from kafo_tuner.cli.main import settings_from_args

    args = build_parser().parse_args(["sweep", *SUBJECT, "--preset", "clinician", "--max-iter", "3000",
                                      "--restarts", "--out", "x"])
    settings = settings_from_args(args)
    assert (settings.mesh, settings.symmetric, settings.tolerance) == ("dense_swing_fine", True, 1e-8)
    assert settings.max_iterations == 3000 and settings.restarts


def test_without_any_settings_flag_the_cli_solves_the_clinician_path_and_a_flag_alone_changes_the_defaults():
    from kafo_tuner.cli.main import settings_from_args

    plain = settings_from_args(build_parser().parse_args(["sweep", *SUBJECT, "--out", "x"]))
    assert plain.preset == "clinician" and not plain.is_preview
    coarse = settings_from_args(build_parser().parse_args(["sweep", *SUBJECT, "--mesh", "coarse", "--out", "x"]))
    assert coarse.preset is None and (coarse.mesh, coarse.symmetric, coarse.tolerance) == ("coarse", False, 1e-4)
