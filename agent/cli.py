"""The ``umca`` command line: one sub-command per job, each in its own module.

Every sub-command module exposes ``configure(parser)`` (adds its arguments) and
``run(args) -> int`` (the exit code). The modules import their heavy dependencies
(MAVSDK, matplotlib, ...) inside ``run`` so that ``umca --help`` and ``umca plan`` stay fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("umca.agent.plan_cli", "plan a mission file offline: .plan, plan.json, map and tree"),
    "run": ("umca.agent.run_cli", "run the onboard agent against an autopilot and an MQTT broker"),
    "demo": ("umca.agent.demo_cli", "fly a demo: embedded broker, simulated vehicle, agent, events"),
    "sim": ("umca.sitl_scripts.sim_cli", "run the built-in simulated vehicle (MAVLink over UDP)"),
    "inject": ("umca.sitl_scripts.inject_cli", "publish one operator event over MQTT"),
    "console": ("umca.agent.console.cli", "the operator console: a live web map of every vehicle on the broker"),
    "experiment": ("umca.experiments.cli", "fly the paper's evaluation campaign through the agent; results and report"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (all of them when it is None)."""
    parser = argparse.ArgumentParser(
        prog="umca",
        description="UMCA onboard mission agent for mini-UAVs (PX4 / ArduPilot via MAVSDK 4).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if command is None or command == name:
            module = importlib.import_module(module_name)
            module.configure(sub_parser)
            sub_parser.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("umca: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
