"""Every PX4/ArduPilot difference lives in the simulator's ``Flavour`` or the agent's ``Dialect``
(issue 20, item 3): elsewhere nothing tests an autopilot's name. A new autopilot is then data in
two places, with its sources, not a hunt through branches."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from sources import python_sources

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("agent", "modules", "ground", "sitl_scripts", "experiments", "benchmarks")
HOMES = {ROOT / "sitl_scripts" / "sim" / "flavour.py", ROOT / "agent" / "dialect.py"}
NAME_TEST = re.compile(r"""(==|!=)\s*["'](px4|ardupilot)["']|["'](px4|ardupilot)["']\s*(==|!=)"""
                       r"""|\b(fl|flavour|dialect)\.name\s*(==|!=)""")


def name_tests(source: str) -> list[str]:
    return [f"line {n}: {line.strip()}" for n, line in enumerate(source.splitlines(), 1)
            if NAME_TEST.search(line.split("#", 1)[0])]


SOURCES = [p for p in python_sources(FOLDERS) if p not in HOMES]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_autopilot_name_is_tested_outside_the_flavour_and_the_dialect(path: Path) -> None:
    assert name_tests(path.read_text()) == []


@pytest.mark.parametrize("line", [
    'if self.fl.name == "px4":', "x = 1 if flavour == 'ardupilot' else 0", 'if "px4" != autopilot:',
    "if self.flavour.name != other:",
])
def test_the_check_finds_a_name_test(line: str) -> None:
    assert name_tests(line)


def test_the_check_leaves_lookups_and_comments_alone() -> None:
    assert name_tests('DIALECTS["px4"]\nflavour = "ardupilot"  # == "px4" in a comment\n') == []
