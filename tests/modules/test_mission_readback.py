"""Read-back by what the autopilot keeps: the measured ArduCopter pairs pass, real differences do not."""

from __future__ import annotations

import dataclasses
import math

import pytest

from umca.modules.mission_readback import ARDUPILOT_READBACK, PX4_READBACK, readback_mismatch


@dataclasses.dataclass(frozen=True)
class Item:
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0


LAT, LON = 473977420, 85455940


def sent_mission() -> list[Item]:
    """A planned mission as the agent sends it to ArduPilot (home placeholder at seq 0)."""
    return [
        Item(0, 16, x=LAT, y=LON, z=488.0),
        Item(6, 22, param4=math.nan, x=LAT, y=LON, z=20.0),
        Item(2, 178, 1.0, 8.0, -1.0, 0.0),
        Item(6, 16, 3.0, 2.0, 0.0, math.nan, LAT + 3000, LON, 20.0),
        Item(2, 2000, 0.0, 0.0, 1.0, 0.0),
        Item(6, 16, 0.0, 2.0, 0.0, math.nan, LAT + 3000, LON + 4000, 20.0),
        Item(2, 20),
    ]


def held_by_ardupilot(sent: list[Item], home: Item | None = None) -> list[Item]:
    """What ArduCopter 4.7 returned for it (notes 7.10)."""
    frames = {6: 3, 5: 0, 2: 0}
    kept = {16: (1,), 22: (), 178: (1, 2, 3), 2000: (3,), 20: ()}
    held = [home or Item(0, 16)]  # seq 0: zeros while the vehicle has no home yet
    for item in sent[1:]:
        params = {f"param{i}": (getattr(item, f"param{i}") if i in kept[item.command] else 0.0) for i in range(1, 5)}
        params = {k: 0.0 if math.isnan(v) else v for k, v in params.items()}
        held.append(dataclasses.replace(item, frame=frames.get(item.frame, item.frame), **params))
    return held


def test_what_ardupilot_keeps_is_the_mission_sent() -> None:
    sent = sent_mission()
    assert readback_mismatch(sent, held_by_ardupilot(sent), ARDUPILOT_READBACK) is None


def test_seq0_is_home_and_not_compared() -> None:
    sent = sent_mission()
    home = Item(0, 16, x=LAT + 17, y=LON - 9, z=491.37)
    assert readback_mismatch(sent, held_by_ardupilot(sent, home), ARDUPILOT_READBACK) is None


def test_an_exact_echo_also_passes() -> None:
    sent = sent_mission()
    assert readback_mismatch(sent, sent, ARDUPILOT_READBACK) is None
    assert readback_mismatch(sent[1:], sent[1:], PX4_READBACK) is None


def test_rounding_within_one_unit_and_one_centimetre_passes() -> None:
    sent = sent_mission()
    held = held_by_ardupilot(sent)
    held[3] = dataclasses.replace(held[3], x=held[3].x + 1, y=held[3].y - 1, z=held[3].z + 0.0099)
    assert readback_mismatch(sent, held, ARDUPILOT_READBACK) is None


@pytest.mark.parametrize(("change", "expected"), [
    ({"x": LAT + 3010}, "item 3 (NAV_WAYPOINT): held x 473980430 != sent 473980420"),
    ({"y": LON + 10}, "item 3 (NAV_WAYPOINT): held y 85455950 != sent 85455940"),
    ({"z": 20.05}, "item 3 (NAV_WAYPOINT): held z 20.05 != sent 20"),
    ({"command": 19}, "item 3 (NAV_WAYPOINT): held command NAV_LOITER_TIME != sent NAV_WAYPOINT"),
    ({"param1": 0.0}, "item 3 (NAV_WAYPOINT): held param1 0 != sent 3"),
    ({"frame": 0}, "item 3 (NAV_WAYPOINT): held frame 0 != sent 6"),
])
def test_a_real_difference_is_caught(change: dict, expected: str) -> None:
    sent = sent_mission()
    held = held_by_ardupilot(sent)
    held[3] = dataclasses.replace(held[3], **change)
    assert readback_mismatch(sent, held, ARDUPILOT_READBACK) == expected


def test_a_stored_param_of_a_do_command_is_caught() -> None:
    sent = sent_mission()
    held = held_by_ardupilot(sent)
    held[2] = dataclasses.replace(held[2], param2=5.0)
    assert readback_mismatch(sent, held, ARDUPILOT_READBACK) == "item 2 (DO_CHANGE_SPEED): held param2 5 != sent 8"


def test_a_truncated_mission_is_caught() -> None:
    sent = sent_mission()
    held = held_by_ardupilot(sent)[:2]  # an upload abandoned after the first item (notes 7.4)
    assert readback_mismatch(sent, held, ARDUPILOT_READBACK) == \
        "item 2 (DO_CHANGE_SPEED): missing (the vehicle holds 2 of 7)"


def test_an_extra_item_is_caught() -> None:
    sent = sent_mission()
    held = [*held_by_ardupilot(sent), Item(3, 16, x=LAT, y=LON, z=20.0)]
    assert readback_mismatch(sent, held, ARDUPILOT_READBACK) == \
        "item 7: held but not sent (the vehicle holds 8, 7 sent)"


def test_px4_keeps_nan_and_the_acceptance_radius() -> None:
    sent = sent_mission()[1:]
    held = [dataclasses.replace(i, frame={6: 3}.get(i.frame, i.frame)) for i in sent]
    assert readback_mismatch(sent, held, PX4_READBACK) is None
    held[2] = dataclasses.replace(held[2], param2=0.0)
    assert readback_mismatch(sent, held, PX4_READBACK) == "item 2 (NAV_WAYPOINT): held param2 0 != sent 2"
    held[2] = dataclasses.replace(sent[2], param4=0.0)
    assert readback_mismatch(sent, held, PX4_READBACK) == "item 2 (NAV_WAYPOINT): held param4 0 != sent NaN"


def test_px4_compares_seq0() -> None:
    sent = sent_mission()[1:]
    held = [dataclasses.replace(sent[0], z=30.0), *sent[1:]]
    assert readback_mismatch(sent, held, PX4_READBACK) == "item 0 (NAV_TAKEOFF): held z 30 != sent 20"
