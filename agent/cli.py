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
from types import ModuleType

# name -> (module, one-line help, what installs it: None where the base wheel, `pip install umca`, has it all)
SUBCOMMANDS: dict[str, tuple[str, str, str | None]] = {
    "plan": ("umca.agent.plan_cli", "plan a mission file offline: .plan, plan.json, map and tree", None),
    "run": ("umca.agent.run_cli", "run the onboard agent against an autopilot and an MQTT broker", None),
    "demo": ("umca.ground.demo_cli", "fly a demo: embedded broker, simulated vehicle, agent, events", "umca[demo]"),
    "sim": ("umca.sitl_scripts.sim_cli", "run the built-in simulated vehicle (MAVLink over UDP)", "umca[sim]"),
    "inject": ("umca.ground.inject_cli", "publish one operator event over MQTT", "umca-ground"),
    "console": ("umca.ground.console.cli", "the operator console: a live web map of every vehicle on the broker",
                "umca[console]"),
    "experiment": ("umca.experiments.cli", "fly the paper's evaluation campaign through the agent; results and report",
                   "umca[sim]"),
}
# What the extras bring (the ground side is the umca-ground distribution): missing, a sub-command that
# needs one says which to install, in one line, instead of a traceback.
OPTIONAL = frozenset({"umca.ground", "pymavlink", "amqtt", "matplotlib", "aiohttp"})


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (all of them when it is None)."""
    parser = argparse.ArgumentParser(
        prog="umca",
        description="UMCA onboard mission agent for mini-UAVs (PX4 / ArduPilot via MAVSDK 4).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text, extra) in SUBCOMMANDS.items():
        if command is not None and command != name:
            sub.add_parser(name, help=help_text, description=help_text)
            continue
        module = _load(name)
        if module is None:
            hint = f"{help_text} (not installed here: pip install '{extra}')"
            sub.add_parser(name, help=hint, description=hint)
            continue
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        module.configure(sub_parser)
        sub_parser.set_defaults(_run=module.run)
    return parser


def _load(command: str) -> ModuleType | None:
    """``command``'s module, or None where what installs it is missing (re-raised for the base wheel's)."""
    module_name, _, extra = SUBCOMMANDS[command]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if extra is None or _optional(exc) is None:
            raise
        return None


def _optional(exc: ModuleNotFoundError) -> str | None:
    """The optional package ``exc`` is missing, if it is one the extras bring."""
    name = exc.name or ""
    return next((p for p in OPTIONAL if name == p or name.startswith(p + ".")), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in SUBCOMMANDS and "-h" not in argv and "--help" not in argv:
        try:
            importlib.import_module(SUBCOMMANDS[command][0])
        except ModuleNotFoundError as exc:
            extra, missing = SUBCOMMANDS[command][2], _optional(exc)
            if extra is None or missing is None:
                raise
            print(f"umca {command}: {missing} is not installed here: pip install '{extra}'", file=sys.stderr)
            return 2
    parser = build_parser(command if command in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("umca: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
