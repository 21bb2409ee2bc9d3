"""Shared fixtures: the default SCI and healthy-subject models (built once per session)."""

from __future__ import annotations

import pytest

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
