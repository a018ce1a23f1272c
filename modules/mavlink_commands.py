"""MAVLink ids the planner emits (from the MAVLink common dialect), without importing pymavlink.

``modules`` stays free of wire libraries; ``tests/test_mavlink_ids.py`` checks every id here
against pymavlink's generated dialect so the two cannot drift apart.
"""

from __future__ import annotations

MAV_CMD: dict[str, int] = {
    "MAV_CMD_NAV_WAYPOINT": 16,
    "MAV_CMD_NAV_LOITER_UNLIM": 17,
    "MAV_CMD_NAV_LOITER_TIME": 19,
    "MAV_CMD_NAV_RETURN_TO_LAUNCH": 20,
    "MAV_CMD_NAV_LAND": 21,
    "MAV_CMD_NAV_TAKEOFF": 22,
    "MAV_CMD_NAV_DELAY": 93,
    "MAV_CMD_CONDITION_DELAY": 112,
    "MAV_CMD_CONDITION_YAW": 115,
    "MAV_CMD_DO_CHANGE_SPEED": 178,
    "MAV_CMD_DO_SET_SERVO": 183,
    "MAV_CMD_DO_SET_ROI_LOCATION": 195,
    "MAV_CMD_DO_SET_ROI_NONE": 197,
    "MAV_CMD_DO_DIGICAM_CONTROL": 203,
    "MAV_CMD_DO_MOUNT_CONTROL": 205,
    "MAV_CMD_DO_GRIPPER": 211,
    "MAV_CMD_IMAGE_START_CAPTURE": 2000,
    "MAV_CMD_IMAGE_STOP_CAPTURE": 2001,
    "MAV_CMD_VIDEO_START_CAPTURE": 2500,
    "MAV_CMD_VIDEO_STOP_CAPTURE": 2501,
    "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION": 5001,
    "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION": 5002,
    "MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION": 5004,
}
COMMAND_NAMES: dict[int, str] = {v: k for k, v in MAV_CMD.items()}

# MAV_FRAME
FRAME_GLOBAL_INT = 5
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT_INT = 6

# MAV_MISSION_TYPE
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1

# MAV_AUTOPILOT / MAV_TYPE, for the QGroundControl plan header
AUTOPILOT_GENERIC = 0
AUTOPILOT_ARDUPILOTMEGA = 3
AUTOPILOT_PX4 = 12
TYPE_QUADROTOR = 2

# Commands that carry a position in x/y/z (everything else is MAV_FRAME_MISSION).
POSITIONAL = frozenset({16, 17, 19, 21, 22, 195})
# Navigation commands: the vehicle moves to (or holds at) them; the legs between them are flown.
NAVIGATION = frozenset({16, 17, 19, 20, 21, 22})
