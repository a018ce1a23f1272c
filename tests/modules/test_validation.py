"""The independent check: hand-built item lists, no planner involved."""

from __future__ import annotations

import math

import pytest
from chain_helpers import spec_of, square

from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_MISSION, MAV_CMD
from umca.modules.trajectory import ItemRole, MissionItem, renumber
from umca.modules.validation import ValidationError, flown_legs, leg_clearances, validate_items

OBSTACLE = {"id": "O1", "polygon": square(50, 0, 10)}  # between home and W1 (100, 0)
SPEC = spec_of(obstacles=[OBSTACLE], targets=[{"id": "T1", "at": [0, 100], "task": "photo"}])
FRAME = LocalFrame(SPEC.origin)


def role_of(tag: str) -> dict:
    """``stop:W1`` -> the item's typed role and subject."""
    role, _, subject = tag.partition(":")
    return {"role": ItemRole(role), "subject": subject} if tag else {}


def at(cmd: str, point, *, params=(0.0, 2.0, 0.0, math.nan), z=30.0, tag="") -> MissionItem:
    lat, lon = FRAME.to_geodetic(point)
    return MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD[cmd], *params,
                       x=round(lat * 1e7), y=round(lon * 1e7), z=z, **role_of(tag))


def do(cmd: str, params=(0.0, 0.0, 0.0, 0.0), tag="") -> MissionItem:
    return MissionItem(0, FRAME_MISSION, MAV_CMD[cmd], *params, **role_of(tag))


def mission(*middle: MissionItem) -> tuple[MissionItem, ...]:
    return renumber((at("MAV_CMD_NAV_TAKEOFF", (0, 0), tag="takeoff"),
                     do("MAV_CMD_DO_CHANGE_SPEED", (1.0, 8.0, -1.0, 0.0)),
                     *middle,
                     do("MAV_CMD_NAV_RETURN_TO_LAUNCH")))


AROUND = (at("MAV_CMD_NAV_WAYPOINT", (50, 20)), at("MAV_CMD_NAV_WAYPOINT", (100, 0), tag="stop:W1"),
          at("MAV_CMD_NAV_WAYPOINT", (100, 100), tag="stop:W2"),
          at("MAV_CMD_NAV_WAYPOINT", (0, 100), params=(1.0, 2.0, 0.0, math.nan), tag="stop:T1"),
          do("MAV_CMD_IMAGE_START_CAPTURE", (0, 0, 1, 0), tag="task:T1"))


def problems(items, **kw) -> list[str]:
    kw.setdefault("start", (0.0, 0.0))
    kw.setdefault("on_ground", True)
    with pytest.raises(ValidationError) as info:
        validate_items(SPEC, items, **kw)
    assert str(info.value).startswith(info.value.problems[0])
    return info.value.problems


def test_a_safe_hand_built_mission_passes() -> None:
    # (50, 20) is 10 m off the obstacle's top edge: more than the 5 m margin
    validate_items(SPEC, mission(*AROUND), start=(0.0, 0.0), on_ground=True)


def test_a_leg_through_an_obstacle_is_caught() -> None:
    straight = (at("MAV_CMD_NAV_WAYPOINT", (100, 0), tag="stop:W1"), *AROUND[2:])
    found = problems(mission(*straight))
    assert found == ["leg item 0 -> item 2: 0.00 m from O1, less than the 5 m safety margin"]


def test_a_leg_inside_the_margin_is_caught() -> None:
    close = (at("MAV_CMD_NAV_WAYPOINT", (0, 13)), at("MAV_CMD_NAV_WAYPOINT", (100, 13)),
             *AROUND[1:])  # along y = 13: 3 m above the obstacle's top edge
    assert problems(mission(*close)) == ["leg item 2 -> item 3: 3.00 m from O1, less than the 5 m safety margin"]


def test_a_low_obstacle_is_flown_over() -> None:
    spec = spec_of(obstacles=[dict(OBSTACLE, height=10)], targets=[{"id": "T1", "at": [0, 100], "task": "photo"}])
    straight = (at("MAV_CMD_NAV_WAYPOINT", (100, 0), tag="stop:W1"), *AROUND[2:])
    validate_items(spec, mission(*straight), start=(0.0, 0.0), on_ground=True)


def test_no_fly_zones_are_checked_too() -> None:
    spec = spec_of(no_fly_zones=[{"id": "Z1", "polygon": square(50, 100, 5)}],
                   targets=[{"id": "T1", "at": [0, 100], "task": "photo"}])
    # W2 (100, 100) -> T1 (0, 100) crosses Z1
    with pytest.raises(ValidationError, match="from Z1"):
        validate_items(spec, mission(*AROUND), start=(0.0, 0.0), on_ground=True)


def test_return_to_launch_is_a_flown_leg() -> None:
    """RTL carries no position; the validator must still check the way home."""
    spec = spec_of(obstacles=[{"id": "O9", "polygon": square(0, 50, 10)}],
                   targets=[{"id": "T1", "at": [0, 100], "task": "photo"}])
    items = mission(*AROUND[1:])  # ... W2 (100, 100) -> T1 (0, 100), then RTL straight through O9
    legs = flown_legs(spec, items, (0.0, 0.0))
    assert legs[-1][1] == items[-1].seq and legs[-1][3] == spec.home
    with pytest.raises(ValidationError) as info:
        validate_items(spec, items, start=(0.0, 0.0), on_ground=True)
    assert info.value.problems == [f"leg item {items[-3].seq} -> item {items[-1].seq}: 0.00 m from O9, "
                                   "less than the 5 m safety margin"]


def test_flown_legs_and_clearances_are_exact() -> None:
    items = mission(*AROUND)
    legs = flown_legs(SPEC, items, (0.0, 0.0))
    # takeoff is a vertical climb: the first leg starts at the takeoff item
    assert [(a, b) for a, b, _, _ in legs] == [(0, 2), (2, 3), (3, 4), (4, 5), (5, 7)]
    assert legs[0][2] == (0.0, 0.0)
    assert legs[0][3] == pytest.approx((50.0, 20.0), abs=0.02)
    clear = leg_clearances(SPEC, items, (0.0, 0.0))
    assert len(clear) == len(legs)
    # both legs around O1 pass its top corners (40, 10) and (60, 10) at 6 / sqrt(1.16) m
    assert clear[0].distance_m == pytest.approx(6 / math.sqrt(1.16), abs=0.02)
    assert clear[1].distance_m == pytest.approx(6 / math.sqrt(1.16), abs=0.02)
    assert clear[2].distance_m == pytest.approx(40.0, abs=0.02)  # W1 -> W2 along x = 100
    assert clear[4].distance_m == pytest.approx(40.0, abs=0.02)  # RTL: T1 (0, 100) -> home along x = 0


def test_airborne_start_leg_from_the_vehicle() -> None:
    items = renumber((do("MAV_CMD_DO_CHANGE_SPEED", (1.0, 8.0, -1.0, 0.0)), *AROUND,
                      do("MAV_CMD_NAV_RETURN_TO_LAUNCH")))
    (found,) = problems(items, start=(20.0, 0.0), on_ground=False)  # vehicle -> (50, 20) clips O1
    assert found.startswith("leg vehicle -> item 1:")
    # a vehicle already inside a keep-out may leave it on its first leg
    validate_items(SPEC, items, start=(20.0, 0.0), on_ground=False, escaping=("O1",))


@pytest.mark.parametrize(("bad", "message"), [
    (at("MAV_CMD_NAV_WAYPOINT", (100, 200), z=500), "altitude 500 m outside 2..120 m"),
    (at("MAV_CMD_NAV_WAYPOINT", (100, 200), params=(0, 0, 0, math.nan)), "acceptance radius 0 m"),
    (at("MAV_CMD_NAV_WAYPOINT", (100, 200), params=(-1, 2, 0, math.nan)), "hold time -1 s"),
    (at("MAV_CMD_NAV_LOITER_TIME", (100, 200), params=(7200, 0, 0, math.nan)), "loiter time 7200 s"),
    (do("MAV_CMD_DO_CHANGE_SPEED", (1, 40, -1, 0)), "speed 40 m/s outside (0, 15]"),
    (do("MAV_CMD_DO_SET_SERVO", (0, 1900, 0, 0)), "servo 0 / PWM 1900 out of range"),
    (do("MAV_CMD_DO_GRIPPER", (1, 5, 0, 0)), "gripper action 5"),
    (do("MAV_CMD_IMAGE_START_CAPTURE", (math.inf, 0, 1, 0)), "parameter not a finite number"),
    (MissionItem(0, FRAME_MISSION, MAV_CMD["MAV_CMD_NAV_WAYPOINT"], 0, 2, 0), "positional command in frame 2"),
    (MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD["MAV_CMD_NAV_WAYPOINT"], 0, 2, 0, 0, 0, 0, z=30),
     "invalid latitude/longitude"),
    (MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD["MAV_CMD_DO_GRIPPER"], 1, 0),
     "non-positional command in frame 6"),
])
def test_bad_items_are_caught(bad: MissionItem, message: str) -> None:
    items = mission(*AROUND, bad)
    found = [p for p in problems(items) if message in p]
    assert found and found[0].startswith(f"item {len(AROUND) + 2} (")


def test_structure_problems() -> None:
    no_takeoff = renumber(mission(*AROUND)[1:])
    assert "mission: starts on the ground without a take-off" in problems(no_takeoff)
    no_end = renumber(mission(*AROUND)[:-1])
    assert "mission: does not end with return-to-launch or land" in problems(no_end)
    missing_photo = mission(*AROUND[:-1])
    assert problems(missing_photo) == ["target T1: no photo command"]
    twice = mission(*AROUND, AROUND[3])
    assert problems(twice) == ["target T1: visited 2 times, expected once"]
    validate_items(SPEC, mission(*AROUND[:3]), start=(0.0, 0.0), on_ground=True, pending_targets=[])
    shuffled = list(mission(*AROUND))
    shuffled[2], shuffled[3] = shuffled[3], shuffled[2]
    assert any("seq" in p for p in problems(tuple(shuffled)))
    with pytest.raises(ValidationError, match="no items"):
        validate_items(SPEC, (), start=(0.0, 0.0), on_ground=True)


def test_too_many_items() -> None:
    spec = spec_of(vehicle={"max_items": 5}, obstacles=[OBSTACLE],
                   targets=[{"id": "T1", "at": [0, 100], "task": "photo"}])
    with pytest.raises(ValidationError, match="more than the vehicle's 5"):
        validate_items(spec, mission(*AROUND), start=(0.0, 0.0), on_ground=True)
