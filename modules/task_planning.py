"""TPM: the goal tree -> an ordered task plan -> MAVLink command sequences (paper Algorithm 2).

Phase 1 walks the tree and lists its atomic tasks so that every task comes after the tasks its
goal depends on (a sub-goal's task before its parent's; stops in an order that respects waypoint
order, ``after`` and priority tiers). Phase 2 maps each abstract task to the MAVLink commands its
domain entry names, with parameters resolved from the mission (``$duration``, ``$servo``...).
The spatial order of the stops is left to the path planner, which must keep the precedence
constraints this module hands it.
"""

from __future__ import annotations

import graphlib
import math
from collections.abc import Mapping
from dataclasses import dataclass

from umca.modules.decision import GoalNode, GoalTree
from umca.modules.domain import CommandTemplate, Domain
from umca.modules.mission import MissionSpec
from umca.modules.mission_schema import precedence


class TaskPlanningError(ValueError):
    """The goal tree cannot be turned into a plan (it failed, or the domain is incomplete)."""


@dataclass(frozen=True, slots=True)
class Command:
    """One MAVLink command of a task, parameters resolved; positions are added by the TGM."""

    command: int
    name: str
    params: tuple[float, float, float, float]
    at: str | None = None  # None (non-positional), "stop" or "target"
    altitude_m: float | None = None


@dataclass(frozen=True, slots=True)
class PlannedTask:
    task: str
    goal: str
    subject: str | None
    commands: tuple[Command, ...] = ()


@dataclass(frozen=True, slots=True)
class TaskPlan:
    sequence: tuple[PlannedTask, ...]  # P = (a0 .. an), dependency-respecting
    stops: tuple[str, ...]  # the stops and areas still to visit, in a valid order
    precedence: Mapping[str, frozenset[str]]  # stop -> stops that must come first
    start: PlannedTask | None  # take-off, when on the ground
    finish: PlannedTask | None
    service: Mapping[str, tuple[PlannedTask, ...]]  # stop -> tasks with commands at that stop

    @property
    def command_count(self) -> int:
        return sum(len(t.commands) for t in self.sequence)


def _resolve(template: CommandTemplate, spec: MissionSpec, subject: str | None) -> Command:
    target = next((t for t in spec.targets if t.id == subject), None)
    values = {
        "duration": target.duration_s if target else 0.0,
        "servo": float(spec.vehicle.drop_servo or 0),
        "servo_pwm": float(spec.vehicle.drop_servo_pwm),
    }
    params = tuple(values[p[1:]] if isinstance(p, str) else p for p in template.params)
    return Command(template.command, template.name, params, template.at, template.altitude_m)  # type: ignore[arg-type]


def plan_tasks(tree: GoalTree, domain: Domain, spec: MissionSpec,
               done_stops: frozenset[str] = frozenset()) -> TaskPlan:
    if not tree.ok:
        raise TaskPlanningError("; ".join(tree.failures()) or "the goal tree failed")
    stops = tuple(s for s in (*spec.stop_ids(), *spec.area_ids()) if s not in done_stops)
    full = precedence(spec)
    prec = {s: frozenset(p for p in full[s] if p not in done_stops) for s in stops}
    stop_order = tuple(graphlib.TopologicalSorter({s: set(prec[s]) for s in stops}).static_order())
    rank = {s: i for i, s in enumerate(stop_order)}

    sequence: list[PlannedTask] = []
    service: dict[str, list[PlannedTask]] = {s: [] for s in stops}
    start: PlannedTask | None = None
    finish: PlannedTask | None = None

    def visit(node: GoalNode) -> None:
        children = list(node.children)
        # Stops' sub-trees follow the precedence order; the others keep the domain's order.
        stop_children = sorted((c for c in children if c.subject in rank and c.subject != node.subject),
                               key=lambda c: rank[c.subject])  # type: ignore[index]
        it = iter(stop_children)
        ordered = [next(it) if (c.subject in rank and c.subject != node.subject) else c for c in children]
        for child in ordered:
            visit(child)
        if node.task is None:
            return
        task_def = domain.tasks[node.task]
        planned = PlannedTask(node.task, node.goal, node.subject,
                              tuple(_resolve(c, spec, node.subject) for c in task_def.commands))
        sequence.append(planned)
        nonlocal start, finish
        if node.goal == "airborne":
            start = planned if planned.commands else None
        elif node.goal == "mission_finished":
            finish = planned
        elif node.subject in service and planned.commands:
            service[node.subject].append(planned)

    visit(tree.root)
    for task in sequence:
        for cmd in task.commands:
            if any(math.isinf(p) for p in cmd.params):
                raise TaskPlanningError(f"task {task.task}: infinite parameter in {cmd.name}")
    return TaskPlan(tuple(sequence), stop_order, prec, start, finish,
                    {s: tuple(v) for s, v in service.items()})
