"""DMM: the goal tree's shape, its leaves, alternatives, and failures named in operator terms."""

from __future__ import annotations

import json

import pytest
from chain_helpers import example, spec_of, square

from umca.modules.decision import MAX_DEPTH, DecisionContext, NodeState, build_goal_tree
from umca.modules.domain import parse_domain
from umca.modules.mission_schema import parse_mission
from umca.modules.planning import PlanningFailure, plan_mission

# A C-shaped zone around (0, 100) whose 4 m gap is closed by the 5 m safety margin.
C_ZONE = [[-30, 70], [30, 70], [30, 130], [2, 130], [2, 120], [20, 120], [20, 80],
          [-20, 80], [-20, 120], [-2, 120], [-2, 130], [-30, 130]]


def leaves(tree) -> list[tuple[str, str | None, str]]:
    return [(n.goal, n.subject, n.task) for n in tree.root.walk() if not n.children]


@pytest.mark.parametrize("name", ["basic", "complex", "dynamic"])
def test_tree_shape_for_the_examples(domain, name: str) -> None:
    spec = parse_mission(example(name))
    tree = build_goal_tree(domain, DecisionContext(spec))
    assert tree.ok and tree.failures() == []
    assert tree.levels == 3
    # root + airborne + (stop goal + at_location) per stop + mission_finished
    assert tree.size == 3 + 2 * len(spec.stop_ids())
    assert all(n.state is NodeState.ACHIEVED for n in tree.root.walk())
    as_json = json.loads(json.dumps(tree.to_dict()))
    assert as_json["ok"] is True and as_json["size"] == tree.size and as_json["levels"] == 3
    assert tree.to_dot().startswith("digraph goal_tree {") and tree.to_dot().count("->") == tree.size - 1


def test_leaf_tasks(domain) -> None:
    spec = spec_of(targets=[{"id": "T1", "at": [0, 100], "task": "photo"},
                            {"id": "T2", "at": [0, 50], "task": "video", "duration": 5},
                            {"id": "T3", "at": [50, 50], "task": "inspect", "duration": 5},
                            {"id": "T4", "at": [60, 60], "task": "drop"}])
    tree = build_goal_tree(domain, DecisionContext(spec))
    top = {(c.goal, c.subject): c.task for c in tree.root.children}
    assert tree.root.task == "fly_mission"
    assert top == {("airborne", None): "take_off", ("waypoint_passed", "W1"): "pass_waypoint",
                   ("waypoint_passed", "W2"): "pass_waypoint", ("target_serviced", "T1"): "take_photo",
                   ("target_serviced", "T2"): "record_video", ("target_serviced", "T3"): "inspect_target",
                   ("target_serviced", "T4"): "release_gripper", ("mission_finished", None): "return_home"}
    assert sorted(leaves(tree)) == sorted([("airborne", None, "take_off"), ("mission_finished", None, "return_home")]
                                          + [("at_location", s, "fly_to") for s in spec.stop_ids()])


def test_in_flight_tree_uses_the_done_and_airborne_alternatives(domain) -> None:
    spec = spec_of(finish="land")
    tree = build_goal_tree(domain, DecisionContext(spec, airborne=True, done_stops=frozenset({"W1"})))
    top = {(c.goal, c.subject): c.task for c in tree.root.children}
    assert top[("airborne", None)] == "already_airborne"
    assert top[("waypoint_passed", "W1")] == "already_passed"
    assert top[("waypoint_passed", "W2")] == "pass_waypoint"
    assert top[("mission_finished", None)] == "land_at_last_stop"


@pytest.mark.parametrize(("vehicle", "task"), [
    ({"gripper": True}, "release_gripper"),
    ({"gripper": False, "drop_servo": 9}, "release_servo"),
    ({"gripper": True, "drop_servo": 9}, "release_gripper"),  # the domain's order: first feasible
])
def test_drop_uses_gripper_or_servo(domain, vehicle: dict, task: str) -> None:
    spec = spec_of(vehicle=vehicle, targets=[{"id": "T1", "at": [0, 100], "task": "drop"}])
    tree = build_goal_tree(domain, DecisionContext(spec))
    assert {c.subject: c.task for c in tree.root.children}["T1"] == task


def test_drop_without_gripper_or_servo_fails_naming_both(domain) -> None:
    spec = spec_of(vehicle={"gripper": False}, targets=[{"id": "T1", "at": [0, 100], "task": "drop"}])
    tree = build_goal_tree(domain, DecisionContext(spec))
    assert not tree.ok
    (reason,) = tree.failures()
    assert reason.startswith("target T1: no feasible task")
    assert "gripper" in reason and "drop servo" in reason
    assert tree.failed_subjects() == ["T1"]


def test_camera_less_vehicle_with_a_photo_target_fails_naming_the_camera(domain) -> None:
    spec = spec_of(vehicle={"camera": False})
    tree = build_goal_tree(domain, DecisionContext(spec))
    assert not tree.ok and tree.root.state is NodeState.FAILED
    assert tree.failures() == ["target T1 needs a camera: the vehicle has none"]
    with pytest.raises(PlanningFailure, match="T1 needs a camera") as info:
        plan_mission(spec, domain)
    assert info.value.stage == "decision"


def test_camera_less_vehicle_may_still_fly_waypoints_and_drops(domain) -> None:
    spec = spec_of(vehicle={"camera": False}, targets=[{"id": "T1", "at": [0, 100], "task": "drop"}])
    assert build_goal_tree(domain, DecisionContext(spec)).ok


def test_unreachable_stop_reason_comes_from_the_context(domain) -> None:
    spec = spec_of()
    ctx = DecisionContext(spec, unreachable={"W2": "inside no-fly zone Z1"})
    tree = build_goal_tree(domain, ctx)
    assert tree.failures() == ["waypoint W2 unreachable: inside no-fly zone Z1"]
    failed = [n for n in tree.root.walk() if n.state is NodeState.FAILED]
    # the cause (at_location W2), its goal (waypoint_passed W2) and the root
    assert {(n.goal, n.subject) for n in failed} == {("at_location", "W2"), ("waypoint_passed", "W2"),
                                                      ("mission_accomplished", None)}


def test_home_unreachable_fails_return_home_but_not_land(domain) -> None:
    ctx = DecisionContext(spec_of(), home_unreachable="enclosed by no-fly zone Z9")
    assert build_goal_tree(domain, ctx).failures() == ["home unreachable: enclosed by no-fly zone Z9"]
    assert build_goal_tree(domain, DecisionContext(spec_of(finish="land"), home_unreachable="x")).ok


def test_target_enclosed_by_a_no_fly_zone_is_named(domain) -> None:
    spec = spec_of(targets=[{"id": "T1", "at": [200, 200], "task": "photo"},
                            {"id": "T4", "at": [0, 100], "task": "photo"}],
                   no_fly_zones=[{"id": "Z1", "polygon": square(500, 500, 10)}, {"id": "Z2", "polygon": C_ZONE}])
    with pytest.raises(PlanningFailure) as info:
        plan_mission(spec, domain)
    assert "T4 unreachable" in info.value.reason
    assert "enclosed by no-fly zone Z2" in info.value.reason
    assert "T1" not in info.value.reason and "Z1" not in info.value.reason
    assert info.value.tree is not None and info.value.tree.failed_subjects() == ["T4"]
    assert set(info.value.unreachable) == {"T4"}


def test_start_shut_in_says_so(domain) -> None:
    ring = [[x, y - 100] for x, y in C_ZONE]  # around home (0, 0)
    with pytest.raises(PlanningFailure, match="the start is enclosed by no-fly zone Z9"):
        plan_mission(spec_of(no_fly_zones=[{"id": "Z9", "polygon": ring}]), domain)


def chain_domain(length: int) -> dict:
    goals = {f"g{i}": {"tasks": [f"t{i}"]} for i in range(length)}
    tasks = {f"t{i}": ({"preconditions": [{"goal": f"g{i + 1}"}]} if i + 1 < length else {}) for i in range(length)}
    return {"version": 1, "root": "g0", "goals": goals, "tasks": tasks}


def test_runaway_depth_fails_instead_of_recursing(domain) -> None:
    ctx = DecisionContext(spec_of())
    assert build_goal_tree(parse_domain(chain_domain(MAX_DEPTH)), ctx).ok
    tree = build_goal_tree(parse_domain(chain_domain(MAX_DEPTH + 5)), ctx)
    assert not tree.ok
    assert tree.failures() == [f"mission: decomposition deeper than {MAX_DEPTH} levels"]
    assert tree.levels == MAX_DEPTH + 1


def test_a_cycle_is_cut_and_the_next_alternative_taken() -> None:
    data = {"version": 1, "root": "a", "goals": {"a": {"tasks": ["loop", "leaf"]}},
            "tasks": {"loop": {"preconditions": [{"goal": "a"}]}, "leaf": {}}}
    tree = build_goal_tree(parse_domain(data), DecisionContext(spec_of()))
    assert tree.ok and tree.root.task == "leaf" and tree.size == 1


def test_a_cycle_without_alternative_fails_naming_the_cycle() -> None:
    data = {"version": 1, "root": "a", "goals": {"a": {"tasks": ["loop", "leaf"]}},
            "tasks": {"loop": {"preconditions": [{"goal": "a"}]}, "leaf": {"requires": ["has_camera"]}}}
    tree = build_goal_tree(parse_domain(data), DecisionContext(spec_of(vehicle={"camera": False})))
    assert not tree.ok
    assert tree.failures() == ["mission: goal a depends on itself (cycle)"]


def test_a_task_kind_with_no_domain_entry_fails_clearly(domain) -> None:
    from dataclasses import replace
    spec = spec_of()
    odd = replace(spec, targets=(replace(spec.targets[0], task="spray"),))
    tree = build_goal_tree(domain, DecisionContext(odd))
    assert tree.failures() == ["target T1: no task achieves target_serviced for a spray task"]
