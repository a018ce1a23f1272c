"""Two distributions from one repository (issue 20, item 6): ``umca``, what a companion computer
needs, and ``umca-ground`` (ground/), the console, ``umca inject``, the demo and the plots. They are
released together: same version, pinned to each other. ``make wheel-check`` builds both wheels and
reads what each carries (tests/wheel_contents.py)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from sources import python_sources

REPO = Path(__file__).resolve().parents[1]
BASE = tomllib.loads((REPO / "pyproject.toml").read_text())
GROUND = tomllib.loads((REPO / "ground" / "pyproject.toml").read_text())


def pins(requirements: list[str], name: str) -> set[str]:
    """The versions ``requirements`` pin ``name`` to (``name[extra]==V`` or ``name==V``)."""
    pattern = re.compile(rf"^{re.escape(name)}(\[[a-z,]+\])?==(?P<v>[0-9.]+)$")
    return {m["v"] for r in requirements if (m := pattern.match(r))}


def test_the_two_distributions_are_one_version_pinned_to_each_other() -> None:
    version = BASE["project"]["version"]
    assert GROUND["project"]["version"] == version
    base_extras = [r for extra in BASE["project"]["optional-dependencies"].values() for r in extra]
    assert pins(base_extras, "umca-ground") == {version}
    ground_requirements = GROUND["project"]["dependencies"] + [
        r for extra in GROUND["project"]["optional-dependencies"].values() for r in extra]
    assert pins(ground_requirements, "umca") == {version}


def test_the_base_wheel_packages_nothing_of_the_ground_side() -> None:
    packages = BASE["tool"]["setuptools"]["packages"]
    assert not [p for p in packages if p.startswith("umca.ground")]
    assert not [p for p in BASE["tool"]["setuptools"]["package-data"] if p.startswith("umca.ground")]
    assert set(GROUND["tool"]["setuptools"]["packages"]) == {"umca.ground", "umca.ground.console"}


def test_every_python_folder_of_the_ground_side_is_packaged() -> None:
    folders = {p.parent for p in python_sources(["ground"])}
    packaged = {REPO / "ground" / Path(*p.split(".")[2:]) for p in GROUND["tool"]["setuptools"]["packages"]}
    assert folders == packaged
