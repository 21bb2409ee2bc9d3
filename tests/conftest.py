"""Shared fixtures: the default SCI and healthy-subject models (built once per session)."""

from __future__ import annotations

import pytest

pytest.register_assert_rewrite("prediction_checks")  # the shared physical checks report like test code

from api.testing import prepare_cache

from kafo_tuner import Subject, build_model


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
    """One results cache for the whole test session (same path from every module), set as KAFO_CACHE_DIR."""
    path = prepare_cache(tmp_path_factory.getbasetemp() / "kafo-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("KAFO_CACHE_DIR", str(path))
        yield path
