"""The declarative goal/task domain: the real file parses; inconsistent domains are rejected."""

from __future__ import annotations

import math
from typing import Any

import pytest
from chain_helpers import domain_data

from umca.modules.domain import DomainError, parse_domain
from umca.modules.mavlink_commands import MAV_CMD


def test_the_domain_file_parses(domain) -> None:
    assert domain.root == "mission_accomplished"
    assert {"airborne", "waypoint_passed", "target_serviced", "at_location", "mission_finished"} <= set(domain.goals)
    commands = {c.name for t in domain.tasks.values() for c in t.commands}
    assert {"MAV_CMD_NAV_TAKEOFF", "MAV_CMD_IMAGE_START_CAPTURE", "MAV_CMD_VIDEO_START_CAPTURE",
            "MAV_CMD_NAV_LOITER_TIME", "MAV_CMD_DO_SET_ROI_LOCATION", "MAV_CMD_DO_GRIPPER",
            "MAV_CMD_DO_SET_SERVO", "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_NAV_LAND"} <= commands
    for task in domain.tasks.values():
        for c in task.commands:
            assert c.command == MAV_CMD[c.name]


def test_templates_keep_variables_and_nan(domain) -> None:
    loiter = domain.tasks["record_video"].commands[1]
    assert loiter.params[0] == "$duration" and loiter.params[3] == 0.0 and loiter.at == "stop"  # ArduPilot: no NaN
    take_off = [c for t in domain.tasks.values() for c in t.commands if c.name == "MAV_CMD_NAV_TAKEOFF"]
    assert take_off and all(math.isnan(c.params[3]) for c in take_off)  # NaN yaw: "keep heading"
    servo = domain.tasks["release_servo"].commands[0]
    assert servo.params[:2] == ("$servo", "$servo_pwm")
    assert domain.tasks["inspect_target"].commands[0].at == "target"
    assert domain.tasks["inspect_target"].commands[0].altitude_m == 0.0


def edited(path: list[str], value: Any) -> dict[str, Any]:
    data = domain_data()
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


@pytest.mark.parametrize(("path", "value", "message"), [
    (["version"], 2, "domain.version"),
    (["root"], "world_peace", "domain.root: unknown goal 'world_peace'"),
    (["goals", "airborne", "tasks"], ["already_airborne", "teleport"], "goals.airborne.tasks: unknown task 'teleport'"),
    (["goals", "airborne", "tasks"], [], "goals.airborne: needs a non-empty 'tasks' list"),
    (["tasks", "take_off", "requires"], ["on_ground", "lucky"], "tasks.take_off.requires: unknown requirement 'lucky'"),
    (["tasks", "pass_waypoint", "preconditions"], [{"goal": "nirvana"}],
     "tasks.pass_waypoint.preconditions[0].goal: unknown goal 'nirvana'"),
    (["tasks", "fly_mission", "preconditions", 1, "for_each"], "obstacle",
     "tasks.fly_mission.preconditions[1].for_each"),
    (["tasks", "take_photo", "commands", 0, "command"], "MAV_CMD_DO_FLIP", "unknown MAVLink command 'MAV_CMD_DO_FLIP'"),
    (["tasks", "take_photo", "commands", 0, "params"], [0, 0, "$zoom", 0], "unknown parameter '$zoom'"),
    (["tasks", "take_photo", "commands", 0, "params"], [0, 0, 0, 0, 0], "at most 4 parameters"),
    (["tasks", "take_photo", "commands", 0, "at"], "moon", "expected 'stop' or 'target'"),
    (["tasks", "take_photo", "applies_to"], {"colour": "red"}, "tasks.take_photo.applies_to"),
])
def test_inconsistent_domains_are_rejected_naming_the_entry(path: list, value: Any, message: str) -> None:
    with pytest.raises(DomainError, match=None) as info:
        parse_domain(edited(path, value))
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_a_goal_only_achievable_through_itself_is_a_cycle() -> None:
    data = domain_data()
    # at_location -> fly_to; make fly_to need at_location again, with no other way
    data["tasks"]["fly_to"]["preconditions"] = [{"goal": "at_location"}]
    with pytest.raises(DomainError, match="cycle") as info:
        parse_domain(data)
    # the goals above it keep their way out (already_passed, already_serviced): only it is named
    assert str(info.value).endswith("(cycle): at_location")


def test_a_mutual_cycle_is_rejected() -> None:
    data = {"version": 1, "root": "a",
            "goals": {"a": {"tasks": ["ta"]}, "b": {"tasks": ["tb"]}},
            "tasks": {"ta": {"preconditions": [{"goal": "b"}]}, "tb": {"preconditions": [{"goal": "a"}]}}}
    with pytest.raises(DomainError, match=r"cycle.*a, b"):
        parse_domain(data)


def test_a_cycle_with_a_way_out_is_accepted() -> None:
    data = {"version": 1, "root": "a",
            "goals": {"a": {"tasks": ["loop", "leaf"]}},
            "tasks": {"loop": {"preconditions": [{"goal": "a"}]}, "leaf": {}}}
    assert set(parse_domain(data).goals) == {"a"}


def test_not_a_mapping() -> None:
    with pytest.raises(DomainError):
        parse_domain(["goals"])
    with pytest.raises(DomainError, match="needs 'goals' and 'tasks'"):
        parse_domain({"version": 1, "root": "a"})
