"""Crutch patterns as data: which contacts swing in which phase of the cycle (``models/patterns``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..data import load_json, models_dir

CONTACTS = ("foot_r", "foot_l", "crutch_r", "crutch_l")


@dataclass(frozen=True)
class Phase:
    """One phase of the cycle: contacts in the air, default duration fraction, knee cycle start."""

    name: str
    swing: frozenset[str]
    fraction: float
    knee: str | None = None  # "r"/"l": this leg's knee trajectory starts at the phase start


@dataclass(frozen=True)
class CrutchPattern:
    """A crutch gait pattern: ordered phases of one cycle plus reference-walk settings."""

    name: str
    phases: tuple[Phase, ...]
    reference: dict

    def stance(self, phase: Phase, contact: str) -> bool:
        """True if ``contact`` is on the ground during ``phase``."""
        return contact not in phase.swing


def available_patterns() -> list[str]:
    """Names of the patterns stored under ``models/patterns``."""
    return sorted(p.stem for p in (models_dir() / "patterns").glob("*.json"))


def load_pattern(name: str) -> CrutchPattern:
    """Read a pattern by name; unknown names raise ValueError listing the known ones."""
    known = available_patterns()
    if name not in known:
        raise ValueError(f"unknown crutch pattern {name!r}; known patterns: {', '.join(known)}")
    raw = load_json(f"patterns/{name}.json")
    phases = []
    for p in raw["phases"]:
        unknown = set(p["swing"]) - set(CONTACTS)
        if unknown:
            raise ValueError(f"pattern {name!r}: unknown contacts {sorted(unknown)}")
        phases.append(Phase(p["name"], frozenset(p["swing"]), float(p["fraction"]), p.get("knee")))
    total = sum(p.fraction for p in phases)
    if abs(total - 1.0) > 1e-9:
        raise ValueError(f"pattern {name!r}: phase fractions sum to {total}, not 1")
    return CrutchPattern(raw["name"], tuple(phases), raw.get("reference", {}))
