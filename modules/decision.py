"""DMM: the recursive sub-goal tree (paper Algorithm 1), over the declarative domain.

``DMMExtend`` as in the paper: find a task that performs the node's goal; no task -> FAILURE;
a task without preconditions makes the node an achieved leaf (an atomic executable task);
otherwise one child per precondition, each extended recursively, and the node is achieved when
all its children are. Two additions a flight planner needs: when a task's sub-tree fails, the
next task for the same goal is tried (backtracking), and every failure carries the reason in
the operator's terms (``target T4 unreachable: enclosed by no-fly zone Z2``). A cycle in the
decomposition or a runaway depth fails the node instead of recursing forever.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from umca.modules.domain import Domain, TaskDef
from umca.modules.mission import MissionSpec, Target, area_kind

MAX_DEPTH = 12


class NodeState(enum.StrEnum):
    ON_PROCESS = "on process"
    ACHIEVED = "achieved"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class DecisionContext:
    """What the decision module may know about the world beyond the mission itself."""

    spec: MissionSpec
    unreachable: Mapping[str, str] = field(default_factory=dict)  # stop id -> why
    home_unreachable: str | None = None
    airborne: bool = False
    done_stops: frozenset[str] = frozenset()  # waypoints passed, targets serviced, areas and passes flown
    area_passes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # area -> its passes still to fly
    area_failures: Mapping[str, str] = field(default_factory=dict)  # area -> why it cannot be covered


@dataclass(frozen=True, slots=True)
class GoalNode:
    goal: str
    subject: str | None
    state: NodeState
    task: str | None = None
    children: tuple[GoalNode, ...] = ()
    reason: str = ""

    def walk(self) -> list[GoalNode]:
        out = [self]
        for child in self.children:
            out.extend(child.walk())
        return out

    def depth(self) -> int:
        return 1 + max((c.depth() for c in self.children), default=0)


@dataclass(frozen=True, slots=True)
class GoalTree:
    root: GoalNode

    @property
    def ok(self) -> bool:
        return self.root.state is NodeState.ACHIEVED

    @property
    def size(self) -> int:
        return len(self.root.walk())

    @property
    def levels(self) -> int:
        return self.root.depth()

    def failures(self) -> list[str]:
        """The reasons of the deepest failed nodes (the causes, not their consequences)."""
        out: list[str] = []
        for node in self.root.walk():
            deepest = node.state is NodeState.FAILED and not any(c.state is NodeState.FAILED for c in node.children)
            if deepest and node.reason not in out:
                out.append(node.reason)
        return out

    def failed_subjects(self) -> list[str]:
        return sorted({n.subject for n in self.root.walk()
                       if n.state is NodeState.FAILED and n.subject and n.goal == "target_serviced"})

    def to_dict(self) -> dict[str, Any]:
        def node(n: GoalNode, ident: str) -> dict[str, Any]:
            out: dict[str, Any] = {"id": ident, "goal": n.goal, "state": n.state.value}
            if n.subject:
                out["subject"] = n.subject
            if n.task:
                out["task"] = n.task
            if n.reason:
                out["reason"] = n.reason
            if n.children:
                out["children"] = [node(c, f"{ident}.{i}") for i, c in enumerate(n.children)]
            return out
        return {"ok": self.ok, "size": self.size, "levels": self.levels, "root": node(self.root, "n0")}

    def to_dot(self) -> str:
        colours = {NodeState.ACHIEVED: "palegreen", NodeState.FAILED: "salmon", NodeState.ON_PROCESS: "lightblue"}
        lines = ["digraph goal_tree {", '  node [shape=box, style="rounded,filled", fontname="Helvetica"];']

        def emit(n: GoalNode, ident: str) -> None:
            label = n.goal + (f"\\n{n.subject}" if n.subject else "") + (f"\\n[{n.task}]" if n.task else "")
            if n.reason:
                label += "\\n" + n.reason.replace('"', "'")
            fill = "orange" if n.state is NodeState.ACHIEVED and not n.children else colours[n.state]
            lines.append(f'  "{ident}" [label="{label}", fillcolor="{fill}"];')
            for i, c in enumerate(n.children):
                child_id = f"{ident}.{i}"
                emit(c, child_id)
                lines.append(f'  "{ident}" -> "{child_id}";')

        emit(self.root, "n0")
        lines.append("}")
        return "\n".join(lines) + "\n"


Requirement = Callable[[DecisionContext, str | None], str | None]


def _subject_kind(ctx: DecisionContext, subject: str | None) -> str:
    if subject is None:
        return "mission"
    if any(w.id == subject for w in ctx.spec.waypoints):
        return "waypoint"
    area = next((a for a in ctx.spec.areas if a.id == subject), None)
    if area is not None:
        return area_kind(area)
    if "#" in subject and subject.split("#")[0] in ctx.area_passes:
        return "pass"
    return "target"


def _reachable(ctx: DecisionContext, subject: str | None) -> str | None:
    if subject is not None and subject in ctx.unreachable:
        return f"unreachable: {ctx.unreachable[subject]}"
    return None


def _home_reachable(ctx: DecisionContext, _: str | None) -> str | None:
    return None if ctx.home_unreachable is None else f"home unreachable: {ctx.home_unreachable}"


def _has_camera(ctx: DecisionContext, _: str | None) -> str | None:
    return None if ctx.spec.vehicle.has_camera else "needs a camera: the vehicle has none"


def _has_gripper(ctx: DecisionContext, _: str | None) -> str | None:
    return None if ctx.spec.vehicle.has_gripper else "needs a gripper: the vehicle has none"


def _has_drop_servo(ctx: DecisionContext, _: str | None) -> str | None:
    return None if ctx.spec.vehicle.drop_servo is not None else "needs a drop servo: the vehicle has none"


def _airborne(ctx: DecisionContext, _: str | None) -> str | None:
    return None if ctx.airborne else "the vehicle is on the ground"


def _on_ground(ctx: DecisionContext, _: str | None) -> str | None:
    return None if not ctx.airborne else "the vehicle is already airborne"


def _coverable(ctx: DecisionContext, subject: str | None) -> str | None:
    return ctx.area_failures.get(subject) if subject is not None else None


def _done(ctx: DecisionContext, subject: str | None) -> str | None:
    return None if subject in ctx.done_stops else "not done yet"


def _pending(ctx: DecisionContext, subject: str | None) -> str | None:
    return None if subject not in ctx.done_stops else "already done"


# Requirements that select between alternatives by the vehicle's progress, not feasibility.
STATE_REQUIREMENTS = frozenset({"airborne", "on_ground", "done", "pending"})

REQUIREMENTS: dict[str, Requirement] = {
    "reachable": _reachable,
    "home_reachable": _home_reachable,
    "has_camera": _has_camera,
    "has_gripper": _has_gripper,
    "has_drop_servo": _has_drop_servo,
    "coverable": _coverable,
    "airborne": _airborne,
    "on_ground": _on_ground,
    "done": _done,
    "pending": _pending,
}


def _applies(task: TaskDef, ctx: DecisionContext, target: Target | None, subject: str | None = None) -> bool:
    for key, value in task.applies_to:
        if key == "task" and (target is None or target.task != value):
            return False
        if key == "area" and not any(a.id == subject and area_kind(a) == value for a in ctx.spec.areas):
            return False
        if key == "finish" and ctx.spec.finish.value != value:
            return False
    return True


def build_goal_tree(domain: Domain, ctx: DecisionContext) -> GoalTree:
    """DMM(G): the sub-goal tree for the domain's root goal over this mission."""
    targets = {t.id: t for t in ctx.spec.targets}
    return GoalTree(_extend(domain, ctx, targets, domain.root, None, ()))


def _extend(domain: Domain, ctx: DecisionContext, targets: Mapping[str, Target], goal: str,
            subject: str | None, path: tuple[tuple[str, str | None], ...]) -> GoalNode:
    who = f"{_subject_kind(ctx, subject)} {subject}" if subject else "mission"
    if (goal, subject) in path:
        return GoalNode(goal, subject, NodeState.FAILED, reason=f"{who}: goal {goal} depends on itself (cycle)")
    if len(path) >= MAX_DEPTH:
        return GoalNode(goal, subject, NodeState.FAILED, reason=f"{who}: decomposition deeper than {MAX_DEPTH} levels")
    target = targets.get(subject) if subject else None
    rejected: list[str] = []
    failed_attempt: GoalNode | None = None
    for task in domain.tasks_for(goal):
        if not _applies(task, ctx, target, subject):
            continue
        unmet = next(((name, r) for name, r in ((n, REQUIREMENTS[n](ctx, subject)) for n in task.requires) if r), None)
        if unmet:
            if unmet[0] not in STATE_REQUIREMENTS:  # "not serviced yet" explains nothing
                rejected.append(f"{task.name}: {unmet[1]}")
            continue
        if not task.preconditions:
            return GoalNode(goal, subject, NodeState.ACHIEVED, task.name)
        children = []
        for pre in task.preconditions:
            for sub in _subjects(ctx, pre.for_each, subject):
                children.append(_extend(domain, ctx, targets, pre.goal, sub, (*path, (goal, subject))))
        if all(c.state is NodeState.ACHIEVED for c in children):
            return GoalNode(goal, subject, NodeState.ACHIEVED, task.name, tuple(children))
        reasons = [c.reason for c in children if c.state is NodeState.FAILED]
        failed_attempt = GoalNode(goal, subject, NodeState.FAILED, task.name, tuple(children), "; ".join(reasons))
    if failed_attempt is not None:
        return failed_attempt
    if not rejected:
        kind = f" for a {target.task} task" if target else ""
        return GoalNode(goal, subject, NodeState.FAILED, reason=f"{who}: no task achieves {goal}{kind}")
    # A single candidate's complaint is the reason, a predicate of the subject ("target T4
    # unreachable: ...", "target T1 needs a camera: ..."); several are listed.
    if len(rejected) == 1:
        detail = rejected[0].split(": ", 1)[1]
        return GoalNode(goal, subject, NodeState.FAILED, reason=f"{who} {detail}" if subject else detail)
    return GoalNode(goal, subject, NodeState.FAILED, reason=f"{who}: no feasible task ({'; '.join(rejected)})")


def _subjects(ctx: DecisionContext, for_each: str | None, subject: str | None) -> list[str | None]:
    if for_each == "waypoint":
        return [w.id for w in ctx.spec.waypoints]
    if for_each == "target":
        return [t.id for t in ctx.spec.targets]
    if for_each == "area":
        return [a.id for a in ctx.spec.areas]
    if for_each == "pass":
        return list(ctx.area_passes.get(subject or "", ()))
    return [subject]
