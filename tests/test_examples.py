"""Slow tier: every script in ``examples/`` runs as a user would run it, and says what it promises.

Each runs in its own process on the shared results cache (tests/conftest.py), so the coarse solves the other
modules made are read back where the script asks for them through the cache (the sweep, the OpenSim export,
the REST call); ``predict`` itself always solves.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from api.testing import running_server
from kafo_tuner.model.opensim_files import read_storage

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("kafo_cache")]
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str, cwd: Path, timeout_s: float = 1800) -> str:
    """Run one example; its standard output (the test fails with its error output if it exits non-zero)."""
    done = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout_s)
    assert done.returncode == 0, f"{script} exited {done.returncode}:\n{done.stderr[-3000:]}"
    return done.stdout


def test_every_example_is_run_here():
    tested = {"predict_locked_knee.py", "sweep_knee_flexion.py", "patients_own_walk.py", "rest_api_sweep.py",
              "export_opensim.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_predict_locked_knee(tmp_path):
    out = run("predict_locked_knee.py", cwd=tmp_path)
    assert "converged: True" in out
    assert re.search(r"stride 0\.\d+ m, cadence \d+\.\d steps/min", out), out


def test_sweep_reads_a_recommendation_or_says_why_not(tmp_path):
    out = run("sweep_knee_flexion.py", cwd=tmp_path)
    rows = [line for line in out.splitlines() if "stride " in line]
    assert len(rows) == 3 and rows[0].strip().startswith("locked:"), out  # the baseline and both settings solved
    # the coarse mesh is a preview: it fails the check between nodes, so no setting may be recommended there
    assert "recommendation: locked" in out and "no setting of the grid is eligible" in out, out
    assert out.count("not eligible, ") == 2, out


def test_patients_own_walk(tmp_path):
    out = run("patients_own_walk.py", cwd=tmp_path)
    assert "converged: True" in out and "'cadence_steps_per_min': 30.23" in out, out


def test_export_writes_files_opensim_reads(tmp_path):
    out = run("export_opensim.py", str(tmp_path / "x"), cwd=tmp_path)
    assert {"model.osim", "model.mot", "ground_reactions.sto"} <= {p.name for p in (tmp_path / "x").iterdir()}
    labels, data, in_degrees = read_storage(tmp_path / "x" / "model.mot")
    assert in_degrees and labels[0] == "time" and data.shape[1] == len(labels) and data.shape[0] > 2
    if importlib.util.find_spec("opensim") is None:  # the oracle is optional; not imported here (its own CasADi)
        return
    assert re.search(r"OpenSim \S+ reads it: 31 coordinates", out), out


def test_rest_api_example_against_a_running_service(tmp_path, kafo_cache):
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.db'}", "KAFO_CACHE_DIR": str(kafo_cache),
           "KAFO_WORKERS": "1"}
    with running_server(env, log=tmp_path / "serve.log") as server:
        out = run("rest_api_sweep.py", server.url, cwd=tmp_path)
    assert "submitted" in out and "finished: done" in out and "recommendation:" in out and "figures:" in out
