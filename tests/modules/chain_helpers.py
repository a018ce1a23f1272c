"""Shared helpers for the planning-chain tests: the real domain file and mission builders."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from umca.modules.domain import Domain, parse_domain
from umca.modules.mission import MissionSpec
from umca.modules.mission_schema import parse_mission

CONFIG = Path(__file__).resolve().parents[2] / "config"
ORIGIN = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}


def load_domain() -> Domain:
    return parse_domain(yaml.safe_load((CONFIG / "domain.yaml").read_text()))


def domain_data() -> dict[str, Any]:
    return yaml.safe_load((CONFIG / "domain.yaml").read_text())


def example(name: str) -> dict[str, Any]:
    return yaml.safe_load((CONFIG / "missions" / f"{name}.yaml").read_text())


def mission_data(**overrides: Any) -> dict[str, Any]:
    """A small valid mission mapping; keyword arguments replace top-level keys."""
    data: dict[str, Any] = {
        "version": 1,
        "origin": dict(ORIGIN),
        "cruise_altitude": 30,
        "cruise_speed": 8,
        "safety_margin": 5,
        "waypoints": [{"id": "W1", "at": [100, 0]}, {"id": "W2", "at": [100, 100]}],
        "targets": [{"id": "T1", "at": [0, 100], "task": "photo"}],
    }
    data.update(copy.deepcopy(overrides))
    return data


def spec_of(**overrides: Any) -> MissionSpec:
    return parse_mission(mission_data(**overrides))


def square(cx: float, cy: float, half: float) -> list[list[float]]:
    return [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]

