"""Slow tier: the Moco peer (benchmarks/moco_peer.py) states the same problem on both sides.

Both solvers, a few iterations on a small uniform mesh: each one's own objective must equal the objective
recomputed here from its solution's nodes by one trapezoidal quadrature. If OpenSim and kafo-tuner were handed
different problems (weights, scales, reference, mesh), the benchmark's comparison would mean nothing.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "moco_peer.py"


@pytest.fixture(scope="module")
def peer():
    spec = importlib.util.spec_from_file_location("moco_peer", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["moco_peer"] = module
    spec.loader.exec_module(module)
    return module


def test_both_solvers_minimise_the_stated_objective(peer, tmp_path):
    data = peer.problem_data(6)
    kafo = peer.solve_kafo(data, 1e-4, 10)
    moco = peer.solve_moco(peer.moco_job(data, tmp_path, 1e-4, 10))
    for r in (kafo, moco):
        assert peer.shared_objective(data, r["q"], r["tau"]) == pytest.approx(r["objective"], rel=1e-6), r["solver"]
    # Moco's stop file lands in its own folder, not in the caller's
    assert not list(Path.cwd().glob("delete_this_to_stop_optimization_*.txt"))


def test_too_few_intervals_for_opensim_splines_is_refused(peer, capsys):
    with pytest.raises(SystemExit) as stop:
        peer.main(["--intervals", "4"])
    assert stop.value.code == 2 and "at least 5" in capsys.readouterr().err
