"""The declarative goal/task domain (``config/domain.yaml``), parsed and checked.

Parsing checks everything that can be checked without a mission: unknown goals, tasks,
requirements and MAVLink commands, bad parameter templates, and goals that can only be achieved
through themselves (a cycle with no way out).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from umca.modules.mavlink_commands import MAV_CMD

KNOWN_REQUIREMENTS = frozenset({
    "reachable", "home_reachable", "has_camera", "has_gripper", "has_drop_servo",
    "airborne", "on_ground", "done", "pending", "coverable",
})
FOR_EACH = frozenset({"waypoint", "target", "area", "pass"})
TEMPLATE_VARIABLES = frozenset({"duration", "servo", "servo_pwm"})
APPLIES_TO_KEYS = frozenset({"task", "finish", "area"})


class DomainError(ValueError):
    """The domain file is inconsistent. One line, naming the entry."""


Param = float | str  # a number, or "$variable"


@dataclass(frozen=True, slots=True)
class CommandTemplate:
    command: int
    name: str
    params: tuple[Param, Param, Param, Param]
    at: str | None = None  # None (non-positional), "stop" or "target"
    altitude_m: float | None = None  # None: cruise altitude


@dataclass(frozen=True, slots=True)
class Precondition:
    goal: str
    for_each: str | None = None


@dataclass(frozen=True, slots=True)
class TaskDef:
    name: str
    applies_to: tuple[tuple[str, str], ...] = ()
    requires: tuple[str, ...] = ()
    preconditions: tuple[Precondition, ...] = ()
    commands: tuple[CommandTemplate, ...] = ()


@dataclass(frozen=True, slots=True)
class GoalDef:
    name: str
    tasks: tuple[str, ...]
    description: str = ""


@dataclass(frozen=True, slots=True)
class Domain:
    root: str
    goals: Mapping[str, GoalDef]
    tasks: Mapping[str, TaskDef]

    def tasks_for(self, goal: str) -> tuple[TaskDef, ...]:
        return tuple(self.tasks[name] for name in self.goals[goal].tasks)


def _param(value: Any, where: str) -> Param:
    if isinstance(value, str):
        if value.lower() == "nan":
            return math.nan
        if value.startswith("$") and value[1:] in TEMPLATE_VARIABLES:
            return value
        raise DomainError(f"{where}: unknown parameter {value!r} (use a number, nan or one of "
                          + ", ".join("$" + v for v in sorted(TEMPLATE_VARIABLES)) + ")")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DomainError(f"{where}: parameter must be a number, nan or $variable")
    return float(value)


def _command(data: Any, where: str) -> CommandTemplate:
    if not isinstance(data, Mapping):
        raise DomainError(f"{where}: expected a mapping")
    name = data.get("command")
    if name not in MAV_CMD:
        raise DomainError(f"{where}.command: unknown MAVLink command {name!r}")
    raw = list(data.get("params", [0, 0, 0, 0]))
    if len(raw) > 4:
        raise DomainError(f"{where}.params: at most 4 parameters (x, y, z are the position)")
    raw += [0] * (4 - len(raw))
    at = data.get("at")
    if at not in (None, "stop", "target"):
        raise DomainError(f"{where}.at: expected 'stop' or 'target', got {at!r}")
    altitude = data.get("altitude")
    if altitude is not None and (isinstance(altitude, bool) or not isinstance(altitude, int | float)):
        raise DomainError(f"{where}.altitude: expected a number")
    params = tuple(_param(p, f"{where}.params[{i}]") for i, p in enumerate(raw))
    return CommandTemplate(MAV_CMD[name], name, params, at, None if altitude is None else float(altitude))  # type: ignore[arg-type]


def parse_domain(data: Any) -> Domain:
    if not isinstance(data, Mapping):
        raise DomainError("domain: expected a mapping")
    if data.get("version") != 1:
        raise DomainError(f"domain.version: unsupported {data.get('version')!r} (expected 1)")
    goals_raw = data.get("goals")
    tasks_raw = data.get("tasks")
    if not isinstance(goals_raw, Mapping) or not isinstance(tasks_raw, Mapping):
        raise DomainError("domain: needs 'goals' and 'tasks' mappings")
    tasks: dict[str, TaskDef] = {}
    for name, body in tasks_raw.items():
        where = f"tasks.{name}"
        body = body or {}
        if not isinstance(body, Mapping):
            raise DomainError(f"{where}: expected a mapping")
        applies = body.get("applies_to", {}) or {}
        if not isinstance(applies, Mapping) or not set(applies) <= APPLIES_TO_KEYS:
            raise DomainError(f"{where}.applies_to: keys must be among {sorted(APPLIES_TO_KEYS)}")
        requires = tuple(body.get("requires", []) or [])
        for r in requires:
            if r not in KNOWN_REQUIREMENTS:
                raise DomainError(f"{where}.requires: unknown requirement {r!r}")
        pres = []
        for i, pre in enumerate(body.get("preconditions", []) or []):
            if not isinstance(pre, Mapping) or "goal" not in pre:
                raise DomainError(f"{where}.preconditions[{i}]: expected {{goal: NAME}}")
            if pre["goal"] not in goals_raw:
                raise DomainError(f"{where}.preconditions[{i}].goal: unknown goal {pre['goal']!r}")
            each = pre.get("for_each")
            if each is not None and each not in FOR_EACH:
                raise DomainError(f"{where}.preconditions[{i}].for_each: expected one of "
                                  f"{', '.join(sorted(FOR_EACH))}")
            pres.append(Precondition(pre["goal"], each))
        commands = tuple(_command(c, f"{where}.commands[{i}]") for i, c in enumerate(body.get("commands", []) or []))
        tasks[name] = TaskDef(name, tuple(sorted((str(k), str(v)) for k, v in applies.items())),
                              requires, tuple(pres), commands)
    goals: dict[str, GoalDef] = {}
    for name, body in goals_raw.items():
        if not isinstance(body, Mapping) or not body.get("tasks"):
            raise DomainError(f"goals.{name}: needs a non-empty 'tasks' list")
        for t in body["tasks"]:
            if t not in tasks:
                raise DomainError(f"goals.{name}.tasks: unknown task {t!r}")
        goals[name] = GoalDef(name, tuple(body["tasks"]), str(body.get("description", "")))
    root = data.get("root")
    if root not in goals:
        raise DomainError(f"domain.root: unknown goal {root!r}")
    domain = Domain(root, goals, tasks)
    _check_grounded(domain)
    return domain


def _check_grounded(domain: Domain) -> None:
    """Every goal must have some task whose sub-goals do not lead back to the goal itself."""
    grounded: set[str] = set()
    changed = True
    while changed:
        changed = False
        for goal in domain.goals.values():
            if goal.name in grounded:
                continue
            for task in domain.tasks_for(goal.name):
                if all(p.goal in grounded for p in task.preconditions):
                    grounded.add(goal.name)
                    changed = True
                    break
    missing = sorted(set(domain.goals) - grounded)
    if missing:
        raise DomainError("domain: goals that can only be achieved through themselves (cycle): " + ", ".join(missing))
