"""Every MAVLink id modules/ emits equals pymavlink's generated common dialect."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as m

from umca.modules import mavlink_commands as mc


@pytest.mark.parametrize("name", sorted(mc.MAV_CMD))
def test_command_id_matches_pymavlink(name: str) -> None:
    assert mc.MAV_CMD[name] == getattr(m, name)


def test_command_names_is_the_inverse() -> None:
    assert {v: k for k, v in mc.MAV_CMD.items()} == mc.COMMAND_NAMES
    assert len(mc.COMMAND_NAMES) == len(mc.MAV_CMD)


@pytest.mark.parametrize(("ours", "theirs"), [
    ("FRAME_GLOBAL_INT", "MAV_FRAME_GLOBAL_INT"),
    ("FRAME_MISSION", "MAV_FRAME_MISSION"),
    ("FRAME_GLOBAL_RELATIVE_ALT_INT", "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT"),
    ("MISSION_TYPE_MISSION", "MAV_MISSION_TYPE_MISSION"),
    ("MISSION_TYPE_FENCE", "MAV_MISSION_TYPE_FENCE"),
    ("AUTOPILOT_GENERIC", "MAV_AUTOPILOT_GENERIC"),
    ("AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_ARDUPILOTMEGA"),
    ("AUTOPILOT_PX4", "MAV_AUTOPILOT_PX4"),
    ("TYPE_QUADROTOR", "MAV_TYPE_QUADROTOR"),
])
def test_enum_value_matches_pymavlink(ours: str, theirs: str) -> None:
    assert getattr(mc, ours) == getattr(m, theirs)


def test_positional_and_navigation_sets_use_known_commands() -> None:
    known = set(mc.MAV_CMD.values())
    assert known >= mc.POSITIONAL
    assert known >= mc.NAVIGATION
    nav = {getattr(m, n) for n in ("MAV_CMD_NAV_WAYPOINT", "MAV_CMD_NAV_LOITER_TIME", "MAV_CMD_NAV_TAKEOFF",
                                    "MAV_CMD_NAV_LAND", "MAV_CMD_NAV_RETURN_TO_LAUNCH")}
    assert nav <= mc.NAVIGATION
    assert m.MAV_CMD_NAV_RETURN_TO_LAUNCH not in mc.POSITIONAL
    assert m.MAV_CMD_DO_SET_ROI_LOCATION in mc.POSITIONAL
    assert m.MAV_CMD_DO_SET_ROI_LOCATION not in mc.NAVIGATION
