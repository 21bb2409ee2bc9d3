"""Shared fixtures: the default SCI and healthy-subject models (built once per session), and the order modules run in."""

from __future__ import annotations

import os

import pytest

pytest.register_assert_rewrite("prediction_checks")  # the shared physical checks report like test code

from api.testing import prepare_cache

from kafo_tuner import Subject, build_model


# The suite runs on two pytest-xdist workers, a whole module at a time (pyproject.toml), handed out in this
# order, then the rest: the longest modules first, so the two finish together. The service tests come first
# because they solve the coarse locked knee and k_a 30 that most other modules then read from the shared
# results cache. Serial seconds per module on 2 cores (session 19): converged mesh 662, constant rates 501,
# api 433, sweep 362, predict 273, Hermite-Simpson 260, fine mesh 259, full mesh 213, derivatives 84.
FIRST = ("test_api.py", "test_predict_converged_mesh.py", "test_constant_rates.py", "test_fine_mesh.py",
         "test_predict_full.py", "test_sweep.py", "test_predict.py", "test_hermite_simpson.py", "test_derivatives.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Longest modules first (``FIRST``); each module keeps its own order (the sort is stable)."""
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))


@pytest.fixture(scope="session")
def sci_subject() -> Subject:
    return Subject(mass_kg=72.0, height_m=1.72, sex="male")


@pytest.fixture(scope="session")
def sci_model(sci_subject):
    return build_model(sci_subject)


@pytest.fixture(scope="session")
def healthy_model():
    return build_model(Subject(mass_kg=54.0, height_m=1.62, sex="female"))


@pytest.fixture(scope="module")
def kafo_cache(tmp_path_factory):
    """One results cache for the whole test run (same path from every module and both workers), set as
    KAFO_CACHE_DIR. Writes are atomic (ResultStore.put), so a worker reads a whole result or none."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # each worker has its own base under the run's: share the run's
        base = base.parent
    path = prepare_cache(base / "kafo-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("KAFO_CACHE_DIR", str(path))
        yield path
