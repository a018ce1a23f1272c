"""modules/ is the pure core: no I/O, no clocks, no global randomness, no wire libraries."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

MODULES = Path(__file__).resolve().parent.parent / "modules"
FORBIDDEN = frozenset({
    "agent", "asyncio", "socket", "time", "datetime", "random", "mavsdk", "pymavlink",
    "aiomqtt", "os", "pathlib", "io", "subprocess", "threading", "sys",
})
SOURCES = sorted(MODULES.rglob("*.py"))


def impurities(source: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [] if node.level else [node.module or ""]
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            if name in {"open", "__import__", "import_module", "read_text", "write_text"}:
                found.append(f"line {node.lineno}: calls {name}()")
            continue
        else:
            continue
        for name in names:
            if name.removeprefix("umca.").split(".")[0] in FORBIDDEN:
                found.append(f"line {node.lineno}: imports {name}")
    return found


def test_the_modules_exist() -> None:
    names = {p.stem for p in SOURCES}
    assert {"mission", "mission_schema", "decision", "task_planning", "path_planning", "ordering",
            "routing", "trajectory", "validation", "planning"} <= names


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_module_is_pure(path: Path) -> None:
    assert impurities(path.read_text()) == []


@pytest.mark.parametrize("snippet", [
    "import time", "import os.path", "from datetime import datetime", "import random",
    "from pymavlink import mavutil", "import asyncio", "from agent.cli import main", "from umca.agent.cli import main",
    "from pathlib import Path", "import socket", "import aiomqtt", "import mavsdk",
    "x = open('f').read()", "def f(p):\n    return p.read_text()",
])
def test_the_checker_catches(snippet: str) -> None:
    assert impurities(snippet)


def test_the_checker_allows_relative_and_pure_imports() -> None:
    assert impurities("from . import mission\nimport numpy as np\nimport shapely\nimport math") == []
