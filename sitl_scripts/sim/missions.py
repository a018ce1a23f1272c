"""Stored plans (mission, fence, rally), item validation, and the upload state machine.

Pure logic: the server feeds it messages and the wall-clock time, and sends what it returns.
Timeouts run in wall time because the client on the other end counts wall time.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, replace

from .flavour import StoragePolicy

MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255

# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM5_X, INVALID_PARAM6_Y = 6, 10, 11
INVALID_SEQUENCE, DENIED, OPERATION_CANCELLED = 13, 14, 15
RESULT_NAMES = {
    0: "ACCEPTED", 1: "ERROR", 2: "UNSUPPORTED_FRAME", 3: "UNSUPPORTED", 4: "NO_SPACE",
    5: "INVALID", 6: "INVALID_PARAM1", 7: "INVALID_PARAM2", 8: "INVALID_PARAM3",
    9: "INVALID_PARAM4", 10: "INVALID_PARAM5_X", 11: "INVALID_PARAM6_Y", 12: "INVALID_PARAM7",
    13: "INVALID_SEQUENCE", 14: "DENIED", 15: "OPERATION_CANCELLED",
}

# MAV_FRAME
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_REL = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 5, 6
FRAME_GLOBAL_TERRAIN, FRAME_GLOBAL_TERRAIN_INT = 10, 11
GLOBAL_FRAMES = {FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT,
                 FRAME_GLOBAL_TERRAIN, FRAME_GLOBAL_TERRAIN_INT}
RELATIVE_FRAMES = {FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT, FRAME_GLOBAL_TERRAIN,
                   FRAME_GLOBAL_TERRAIN_INT}

# Commands the vehicle executes in a mission (MAV_CMD)
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_DELAY = 20, 21, 22, 31, 93
CONDITION_DELAY, CONDITION_DISTANCE, CONDITION_YAW = 112, 114, 115
DO_SET_MODE, DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME, DO_SET_SERVO = 176, 177, 178, 179, 183
DO_LAND_START, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE = 189, 195, 197
DO_DIGICAM_CONTROL, DO_MOUNT_CONTROL, DO_SET_CAM_TRIGG_DIST, DO_GRIPPER = 203, 205, 206, 211
DO_SET_CAM_TRIGG_INTERVAL = 214
IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE = 2000, 2001
VIDEO_START_CAPTURE, VIDEO_STOP_CAPTURE = 2500, 2501
FENCE_RETURN_POINT, FENCE_POLY_INCLUSION, FENCE_POLY_EXCLUSION = 5000, 5001, 5002
FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION, RALLY_POINT = 5003, 5004, 5100

NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME,
                NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_DELAY}
POSITIONAL = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_LAND,
              NAV_TAKEOFF, NAV_LOITER_TO_ALT, DO_SET_ROI_LOCATION}
DO_COMMANDS = {CONDITION_DELAY, CONDITION_DISTANCE, CONDITION_YAW, DO_JUMP, DO_CHANGE_SPEED,
               DO_SET_HOME, DO_SET_SERVO, DO_LAND_START, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE,
               DO_DIGICAM_CONTROL, DO_MOUNT_CONTROL, DO_SET_CAM_TRIGG_DIST, DO_GRIPPER,
               DO_SET_CAM_TRIGG_INTERVAL, IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE,
               VIDEO_START_CAPTURE, VIDEO_STOP_CAPTURE}
FENCE_COMMANDS = {FENCE_RETURN_POINT, FENCE_POLY_INCLUSION, FENCE_POLY_EXCLUSION,
                  FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION}
MISSION_COMMANDS = NAV_COMMANDS | DO_COMMANDS

MAX_ITEMS = 1000


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as stored: ``x``/``y`` are degE7 integers, ``z`` metres."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    def as_dict(self) -> dict:
        return {"seq": self.seq, "frame": self.frame, "command": self.command,
                "current": self.current, "autocontinue": self.autocontinue,
                "params": [self.param1, self.param2, self.param3, self.param4],
                "x": self.x, "y": self.y, "z": self.z}


def plan_crc32(items: list[MissionItem]) -> int:
    """Change-detection id for MISSION_ACK/MISSION_COUNT ``opaque_id`` (0 means "none")."""
    crc = 0
    for it in items:
        crc = zlib.crc32(struct.pack("<HHBB4fiifB", it.seq, it.command, it.frame, it.autocontinue,
                                     it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                     it.mission_type), crc)
    return crc or (1 if items else 0)


def validate_item(item: MissionItem, strict_frames: bool) -> int:
    """MAV_MISSION_RESULT for one item of its plan type (``strict_frames``: PX4's parser)."""
    mtype = item.mission_type
    if mtype == MISSION:
        allowed = MISSION_COMMANDS
    elif mtype == FENCE:
        allowed = FENCE_COMMANDS
    elif mtype == RALLY:
        allowed = {RALLY_POINT}
    else:
        return UNSUPPORTED
    if item.command not in allowed:
        return UNSUPPORTED
    positional = item.command in POSITIONAL or item.command in FENCE_COMMANDS \
        or item.command == RALLY_POINT
    if item.frame not in GLOBAL_FRAMES | {FRAME_MISSION}:
        return UNSUPPORTED_FRAME
    if strict_frames and item.command not in (NAV_RETURN_TO_LAUNCH, NAV_DELAY):
        if positional and item.frame not in GLOBAL_FRAMES:
            return UNSUPPORTED_FRAME
        if not positional and item.frame != FRAME_MISSION:
            return UNSUPPORTED_FRAME
    if positional and item.frame in GLOBAL_FRAMES:
        if abs(item.x) > 900_000_000:
            return INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return INVALID_PARAM6_Y
    if item.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION) and item.param1 <= 0:
        return INVALID_PARAM1
    return ACCEPTED


def check_command(item: MissionItem, policy: StoragePolicy) -> int:
    """MAV_MISSION_UNSUPPORTED for a command the autopilot's parser does not know in that frame."""
    if item.mission_type != MISSION:
        return ACCEPTED
    known = policy.mission_frame_commands if item.frame == FRAME_MISSION else policy.positional_commands
    return ACCEPTED if known is None or item.command in known else UNSUPPORTED


def check_nan(item: MissionItem, policy: StoragePolicy) -> int:
    """MAV_MISSION_INVALID_PARAMn for a NaN/inf param the autopilot refuses, else ACCEPTED."""
    if policy.nan_allowed is None or item.mission_type != MISSION:
        return ACCEPTED
    allowed = policy.nan_allowed.get(item.command, ())
    for n, value in enumerate((item.param1, item.param2, item.param3, item.param4), start=1):
        if math.isinf(value) or (math.isnan(value) and n not in allowed):
            return INVALID_PARAM1 + n - 1
    return ACCEPTED


def stored_form(item: MissionItem, policy: StoragePolicy) -> MissionItem:
    """The mission item as the autopilot keeps it, i.e. as a download returns it.

    Fence and rally plans are kept as sent: only mission items were measured (notes 7.10).
    """
    if item.mission_type != MISSION:
        return item
    if policy.positional_only and item.frame == FRAME_MISSION:
        return item
    params = [item.param1, item.param2, item.param3, item.param4]
    kept = policy.kept_params.get(item.command)
    if kept is not None:
        params = [p if n in kept else 0.0 for n, p in enumerate(params, start=1)]
    if policy.nan_allowed is not None:  # ArduPilot: a NaN it let through is held as 0
        params = [0.0 if math.isnan(p) else p for p in params]
    return replace(item, frame=policy.frames.get(item.frame, item.frame), param1=params[0],
                   param2=params[1], param3=params[2], param4=params[3])


def validate_plan(items: list[MissionItem]) -> int:
    """Whole-plan checks: fence polygons are runs of vertices that agree on a count >= 3."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (FENCE_POLY_INCLUSION, FENCE_POLY_EXCLUSION):
            n = int(it.param1)
            if n < 3 or i + n > len(items):
                return INVALID_PARAM1
            if any(v.command != it.command or int(v.param1) != n for v in items[i:i + n]):
                return INVALID_PARAM1
            i += n
        else:
            i += 1
    return ACCEPTED


class MissionStore:
    """The three plans the vehicle holds, each item in its stored form (``policy``);
    ``atomic`` selects PX4's double-buffered writes."""

    def __init__(self, atomic: bool, policy: StoragePolicy | None = None) -> None:
        self.atomic = atomic
        self.policy = policy or StoragePolicy()
        self.plans: dict[int, list[MissionItem]] = {MISSION: [], FENCE: [], RALLY: []}

    def items(self, mission_type: int) -> list[MissionItem]:
        return self.plans[mission_type]

    def opaque_id(self, mission_type: int) -> int:
        return plan_crc32(self.plans[mission_type])

    def begin_upload(self, mission_type: int, count: int) -> None:
        if not self.atomic:  # ArduPilot truncates at MISSION_COUNT and writes in place
            del self.plans[mission_type][count:]

    def write_item(self, item: MissionItem) -> None:
        if self.atomic:
            return
        plan = self.plans[item.mission_type]
        item = stored_form(item, self.policy)
        if item.seq < len(plan):
            plan[item.seq] = item
        else:
            plan.append(item)

    def commit(self, mission_type: int, items: list[MissionItem]) -> None:
        self.plans[mission_type] = [stored_form(it, self.policy) for it in items]

    def clear(self, mission_type: int) -> None:
        for t in (MISSION, FENCE, RALLY) if mission_type == ALL else (mission_type,):
            self.plans[t] = []


@dataclass
class UploadOutcome:
    """What the server must do next: request ``request`` or send ACK ``ack``."""

    request: int | None = None
    ack: int | None = None
    committed: list[MissionItem] | None = None
    current_seq: int = -1
    failed: bool = False


class Upload:
    """One vehicle-side upload transfer (the vehicle drives the sequence)."""

    def __init__(self, mission_type: int, count: int, partner: tuple[int, int], now: float,
                 strict_frames: bool, item_timeout: float = 0.25, max_retries: int = 5,
                 policy: StoragePolicy | None = None) -> None:
        self.mission_type = mission_type
        self.count = count
        self.partner = partner
        self.strict_frames = strict_frames
        self.policy = policy or StoragePolicy()
        self.item_timeout = item_timeout
        self.max_retries = max_retries
        self.items: list[MissionItem] = []
        self.current_seq = -1
        self.retries = 0
        self.last_request = now
        self.done = False

    @property
    def expected(self) -> int:
        return len(self.items)

    def start(self, now: float) -> UploadOutcome:
        if self.count > MAX_ITEMS:
            self.done = True
            return UploadOutcome(ack=NO_SPACE, failed=True)
        if self.count == 0:
            self.done = True
            return UploadOutcome(ack=ACCEPTED, committed=[])
        self.last_request = now
        return UploadOutcome(request=0)

    def on_item(self, item: MissionItem, now: float) -> UploadOutcome:
        if item.seq != self.expected:  # out of order: drop it, ask again for the expected one
            self.last_request = now
            return UploadOutcome(request=self.expected)
        result = validate_item(item, self.strict_frames)
        if result == ACCEPTED:
            result = check_command(item, self.policy)
        if result == ACCEPTED:
            result = check_nan(item, self.policy)
        if result != ACCEPTED:
            self.done = True
            return UploadOutcome(ack=result, failed=True)
        if item.current:
            self.current_seq = item.seq
        self.items.append(replace(item, current=0))
        self.retries = 0
        if len(self.items) < self.count:
            self.last_request = now
            return UploadOutcome(request=self.expected)
        self.done = True
        result = validate_plan(self.items)
        if result != ACCEPTED:
            return UploadOutcome(ack=result, failed=True)
        return UploadOutcome(ack=ACCEPTED, committed=self.items, current_seq=self.current_seq)

    def poll(self, now: float) -> UploadOutcome | None:
        """Re-request after the item timeout; give up (cancelled) after ``max_retries``."""
        if self.done or now - self.last_request < self.item_timeout:
            return None
        if self.retries >= self.max_retries:
            self.done = True
            return UploadOutcome(ack=OPERATION_CANCELLED, failed=True)
        self.retries += 1
        self.last_request = now
        return UploadOutcome(request=self.expected)
