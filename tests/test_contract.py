"""The MQTT contract is declared once, in ``modules/contract.py`` (issue 20, item 1).

The agent, the console, ``umca inject``, the demo, the experiments, the benchmarks and the tests'
harnesses take the topic names, the payload version and the event types from it. A second
declaration -- a topic suffix written out, ``"v": 1`` in a payload, a ``PAYLOAD_VERSION = ...`` -- is
a contract that can drift; this test finds one in any source file but the contract's own. Tests
(``test_*.py``) may write the wire out: they check the contract from outside.
"""

from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

import pytest
from sources import python_sources

from umca.modules import contract

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("agent", "modules", "ground", "sitl_scripts", "experiments", "benchmarks", "tests")
CONTRACT = ROOT / "modules" / "contract.py"
SUFFIXES = frozenset(contract.SUFFIXES)


def _sources() -> list[Path]:
    found = []
    for path in python_sources(FOLDERS):
        if path == CONTRACT or path.name.startswith("test_"):
            continue
        found.append(path)
    return found


def _docstrings(tree: ast.AST) -> set[int]:
    """Line numbers of docstrings: prose may name a topic."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                lines.update(range(first.lineno, (first.end_lineno or first.lineno) + 1))
    return lines


def declarations(source: str) -> list[str]:
    """Every place ``source`` writes the contract out instead of importing it."""
    tree = ast.parse(source)
    prose = _docstrings(tree)
    found: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "PAYLOAD_VERSION" for t in targets):
                found.append(f"line {node.lineno}: PAYLOAD_VERSION declared")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr in ("publish", "_publish", "subscribe") and node.args \
                and isinstance(node.args[0], ast.Constant) and node.args[0].value in SUFFIXES:
            found.append(f"line {node.lineno}: topic written out: {node.args[0].value!r}")
        elif isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "v" and isinstance(value, ast.Constant) \
                        and value.value == contract.PAYLOAD_VERSION and not isinstance(value.value, bool):
                    found.append(f"line {node.lineno}: payload version written as {value.value!r}")
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type != tokenize.STRING or token.start[0] in prose:
            continue
        text = token.string.lstrip("rbuRBUfF").strip("'\"")
        # a topic: "events/reply" anywhere, or a path ending in a suffix ("umca/uav1/status",
        # f"{prefix}/status", "/plan"); a bare "status" is a word like any other
        if contract.REPLY in text or any(text.endswith(f"/{suffix}") for suffix in SUFFIXES):
            found.append(f"line {token.start[0]}: topic written out: {token.string}")
        if b'"v": 1' in token.string.encode() or "'v': 1" in token.string:
            found.append(f"line {token.start[0]}: payload version inside a string: {token.string[:40]}")
    return found


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_declares_the_contract_a_second_time(path: Path) -> None:
    assert declarations(path.read_text()) == []


@pytest.mark.parametrize("snippet", [
    'PAYLOAD_VERSION = 1',
    'x = {"v": 1, "id": "e"}',
    'client.publish("umca/uav1/events", b"")',
    'client.publish(f"{prefix}/{vid}/events/reply", b"")',
    'if topic.endswith("/status"): pass',
    'link.publish("events/reply", {})',
    'await link.publish("status", {})',
    "payload = b'{\"v\": 1, \"id\": \"x\"}'",
])
def test_the_check_finds_a_second_declaration(snippet: str) -> None:
    assert declarations(snippet)


def test_the_check_leaves_prose_and_other_strings_alone() -> None:
    assert declarations('"""Publishes on ``umca/VID/status``."""\nx = {"v": contract.PAYLOAD_VERSION}\n'
                        'name = "status"\nstate = "online"\nmode = "plan a mission"\n') == []


def test_topics_of_one_vehicle_and_of_every_vehicle() -> None:
    topics = contract.Topics.for_vehicle("fleet/umca", "uav7")
    assert (topics.events, topics.reply, topics.status) == (
        "fleet/umca/uav7/events", "fleet/umca/uav7/events/reply", "fleet/umca/uav7/status")
    assert contract.Topics.every_vehicle("umca", contract.REPLY) == "umca/+/events/reply"
    assert contract.Topics.split("umca/uav1/events/reply", "umca") == ("uav1", contract.REPLY)
    assert contract.Topics.split("umca/uav1/events", "umca") == ("uav1", contract.EVENTS)
    for foreign in ("umca/a/b/status", "other/uav1/status", "umca//status", "umca/uav1/telemetry"):
        assert contract.Topics.split(foreign, "umca") is None
