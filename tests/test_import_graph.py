"""The layers import one way: CLI -> agent shell -> mission control -> planning chain.

The onboard agent's runtime path (``umca run``) must not pull in the simulator, the embedded
broker, the experiments or the plotting libraries: those are the demo's (``umca[demo]``).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ONBOARD = ["umca.agent.cli", "umca.agent.run_cli", "umca.agent.app"]
NOT_ONBOARD = ("umca.sitl_scripts", "umca.experiments", "umca.ground", "aiohttp", "matplotlib", "amqtt",
               "pymavlink")


def loaded_after(*modules: str) -> list[str]:
    code = ("import importlib, json, sys\n"
            f"for m in {list(modules)!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout)


def test_the_onboard_agent_loads_nothing_of_the_demo() -> None:
    loaded = loaded_after(*ONBOARD)
    assert [m for m in loaded if m.startswith(NOT_ONBOARD)] == []


@pytest.mark.parametrize("layer", ["umca.modules.mission_control", "umca.modules.planning"])
def test_the_pure_layers_load_no_shell_and_no_io_library(layer: str) -> None:
    loaded = loaded_after(layer)
    assert [m for m in loaded if m.startswith(("umca.agent", "mavsdk", "aiomqtt", *NOT_ONBOARD))] == []


def test_mission_control_uses_the_planning_chain_and_the_supervision_modules_by_name() -> None:
    loaded = set(loaded_after("umca.modules.mission_control"))
    # USEM, EPM, SAM, TSM feed it; the planning chain's plan is what it uploads.
    assert {"umca.modules.state_estimation", "umca.modules.perception", "umca.modules.situation",
            "umca.modules.task_supervision", "umca.modules.planning"} <= loaded


def test_the_checker_sees_a_demo_import() -> None:
    assert any(m.startswith("umca.sitl_scripts") for m in loaded_after("umca.sitl_scripts.sim.trace"))


# Mission control's parts, lowest first: a part imports only parts of a lower layer (``step`` in the
# package's __init__ imports them all). A handler that needs another layer's decision moves it down.
MISSION_CONTROL_LAYERS = (("messages",), ("state",), ("torn", "first_leg", "assessment"), ("replanning",),
                          ("vehicle_reports", "operator", "supervision"))


MISSION_CONTROL = Path(__file__).resolve().parent.parent / "modules" / "mission_control"


def mission_control_imports(part: str) -> set[str]:
    tree = ast.parse((MISSION_CONTROL / f"{part}.py").read_text())
    prefix = "umca.modules.mission_control."
    return {node.module.removeprefix(prefix) for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(prefix)}


def test_mission_control_parts_import_one_way() -> None:
    below: set[str] = set()
    for layer in MISSION_CONTROL_LAYERS:
        for part in layer:
            assert mission_control_imports(part) <= below, (part, mission_control_imports(part) - below)
        below |= set(layer)
    assert {p.stem for p in MISSION_CONTROL.glob("*.py")} == below | {"__init__"}, "a part missing from the layers"
