"""TPM: the task sequence respects the tree's dependencies; commands are resolved from the mission."""

from __future__ import annotations

import math

import pytest
from chain_helpers import example, spec_of

from umca.modules.decision import DecisionContext, build_goal_tree
from umca.modules.mavlink_commands import MAV_CMD
from umca.modules.mission_schema import parse_mission, precedence
from umca.modules.task_planning import TaskPlanningError, plan_tasks

TARGETS = [
    {"id": "T1", "at": [0, 100], "task": "photo", "priority": 1},
    {"id": "T2", "at": [0, 50], "task": "video", "duration": 7, "after": ["W2"]},
    {"id": "T3", "at": [50, 50], "task": "inspect", "duration": 4, "after": ["T2"]},
    {"id": "T4", "at": [60, 60], "task": "drop", "priority": 1},
]


def plan_of(domain, spec, **ctx):
    tree = build_goal_tree(domain, DecisionContext(spec, **ctx))
    return plan_tasks(tree, domain, spec, ctx.get("done_stops", frozenset()))


def names(commands) -> list[str]:
    return [c.name for c in commands]


def test_sequence_puts_every_task_after_its_sub_goals(domain) -> None:
    spec = spec_of(targets=TARGETS)
    plan = plan_of(domain, spec)
    tasks = [(t.task, t.subject) for t in plan.sequence]
    assert tasks[0] == ("take_off", None)
    assert tasks[-1] == ("fly_mission", None) and tasks[-2] == ("return_home", None)
    for stop in spec.stop_ids():  # fly_to(stop) before the stop's own task
        fly = tasks.index(("fly_to", stop))
        own = next(k for k, (_, s) in enumerate(tasks) if s == stop and k != fly)
        assert fly < own
    assert plan.start is not None and names(plan.start.commands) == ["MAV_CMD_NAV_TAKEOFF"]
    assert plan.finish is not None and names(plan.finish.commands) == ["MAV_CMD_NAV_RETURN_TO_LAUNCH"]


@pytest.mark.parametrize("name", ["basic", "complex", "dynamic"])
def test_stop_order_respects_precedence(domain, name: str) -> None:
    spec = parse_mission(example(name))
    plan = plan_of(domain, spec)
    assert sorted(plan.stops) == sorted(spec.stop_ids())
    pos = {s: k for k, s in enumerate(plan.stops)}
    for stop, before in precedence(spec).items():
        assert plan.precedence[stop] == before
        assert all(pos[b] < pos[stop] for b in before)
    # the tree's stop sub-trees are planned in the same order
    order = [t.subject for t in plan.sequence if t.task == "fly_to"]
    assert order == list(plan.stops)


def test_constrained_stop_order(domain) -> None:
    plan = plan_of(domain, spec_of(targets=TARGETS))
    pos = {s: k for k, s in enumerate(plan.stops)}
    assert pos["W1"] < pos["W2"] < pos["T2"] < pos["T3"]
    for high in ("T1", "T4"):
        assert pos[high] < pos["T2"] and pos[high] < pos["T3"]


def test_commands_are_resolved_from_the_mission(domain) -> None:
    plan = plan_of(domain, spec_of(targets=TARGETS))
    assert names(plan.service["T1"][0].commands) == ["MAV_CMD_IMAGE_START_CAPTURE"]
    video = plan.service["T2"][0].commands
    assert names(video) == ["MAV_CMD_VIDEO_START_CAPTURE", "MAV_CMD_NAV_LOITER_TIME", "MAV_CMD_VIDEO_STOP_CAPTURE"]
    assert video[1].params[0] == 7.0 and video[1].at == "stop"
    inspect = plan.service["T3"][0].commands
    assert names(inspect) == ["MAV_CMD_DO_SET_ROI_LOCATION", "MAV_CMD_NAV_LOITER_TIME", "MAV_CMD_DO_SET_ROI_NONE"]
    assert inspect[0].at == "target" and inspect[1].params[0] == 4.0
    assert plan.service["T4"][0].commands[0].params == (1.0, 0.0, 0.0, 0.0)  # gripper 1, release
    assert plan.service["W1"] == () and plan.service["W2"] == ()
    assert plan.command_count == 1 + 1 + 3 + 3 + 1 + 1  # takeoff, photo, video, inspect, drop, rtl


def test_servo_parameters(domain) -> None:
    spec = spec_of(vehicle={"gripper": False, "drop_servo": 9, "drop_servo_pwm": 1100},
                   targets=[{"id": "T1", "at": [0, 100], "task": "drop"}])
    (cmd,) = plan_of(domain, spec).service["T1"][0].commands
    assert (cmd.command, cmd.params) == (MAV_CMD["MAV_CMD_DO_SET_SERVO"], (9.0, 1100.0, 0.0, 0.0))


def test_in_flight_plan_leaves_out_done_stops_and_takeoff(domain) -> None:
    spec = spec_of(targets=TARGETS, finish="land")
    done = frozenset({"W1", "T1"})
    plan = plan_of(domain, spec, airborne=True, done_stops=done)
    assert set(plan.stops) == set(spec.stop_ids()) - done
    assert plan.start is None
    assert plan.precedence["W2"] == frozenset()  # W1 is done: no longer a constraint
    assert plan.precedence["T2"] == frozenset({"W2", "T4"})
    assert names(plan.finish.commands) == ["MAV_CMD_NAV_LAND"] and math.isnan(plan.finish.commands[0].params[3])


def test_a_failed_tree_cannot_be_planned(domain) -> None:
    spec = spec_of(vehicle={"camera": False})
    tree = build_goal_tree(domain, DecisionContext(spec))
    with pytest.raises(TaskPlanningError, match="T1 needs a camera"):
        plan_tasks(tree, domain, spec)
