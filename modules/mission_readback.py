"""Is the mission the vehicle holds the mission we sent? Compared by what the autopilot keeps.

An autopilot does not store MISSION_ITEM_INT verbatim (notes 7.10, measured on ArduCopter):
it returns ``GLOBAL_RELATIVE_ALT_INT`` (6) as ``GLOBAL_RELATIVE_ALT`` (3) and ``MISSION`` (2) as
``GLOBAL`` (0), a NaN "keep yaw" as 0, and drops the params it has no storage for (a Copter
waypoint's acceptance radius). A byte-for-byte comparison rejects every upload on a real
ArduPilot; a comparison that ignores too much accepts a torn one. So each autopilot's storage is
data (:class:`ReadbackRules`): which frames are one, which params each command keeps and how, and
whether NaN comes back as 0. What is compared: command, frame (canonical), x/y (±1 in 1e-7 deg),
z (±1 cm) and the kept params.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from umca.modules.mavlink_commands import (
    COMMAND_NAMES,
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_GLOBAL_TERRAIN_ALT,
    FRAME_GLOBAL_TERRAIN_ALT_INT,
    FRAME_MISSION,
    MAV_CMD,
)

XY_TOLERANCE = 1  # 1e-7 deg: one unit of rounding
Z_TOLERANCE_M = 0.01  # ArduPilot keeps altitude in whole centimetres
PARAM_TOLERANCE = 1e-4  # float32 storage of a value sent as float32

ALL_PARAMS = (1, 2, 3, 4)


class WireItem(Protocol):
    """What MISSION_ITEM_INT carries (MAVSDK's ``mission_raw.MissionItem`` fits)."""

    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass(frozen=True, slots=True)
class KeptParam:
    """One param an autopilot stores for a command; ``integer``: kept in an integer field (truncated)."""

    index: int
    integer: bool = False


@dataclass(frozen=True, slots=True)
class ReadbackRules:
    """How one autopilot stores mission items.

    ``kept``: the params stored per command; a command not listed keeps ``default_kept``.
    ``first_compared``: the first seq compared (ArduPilot's seq 0 is home, rewritten by the vehicle).
    """

    frames: Mapping[int, int] = field(default_factory=dict)
    kept: Mapping[int, tuple[KeptParam, ...]] = field(default_factory=dict)
    default_kept: tuple[KeptParam, ...] = tuple(KeptParam(i) for i in ALL_PARAMS)
    nan_is_zero: bool = False
    first_compared: int = 0

    def canonical_frame(self, frame: int) -> int:
        return self.frames.get(frame, frame)

    def params_of(self, command: int) -> tuple[KeptParam, ...]:
        return self.kept.get(command, self.default_kept)


def _kept(*indices: int, integer: tuple[int, ...] = ()) -> tuple[KeptParam, ...]:
    return tuple(KeptParam(i, i in integer) for i in indices)


_INT_FRAMES_AS_FLOAT = {FRAME_GLOBAL_INT: FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT_INT: FRAME_GLOBAL_RELATIVE_ALT,
                        FRAME_GLOBAL_TERRAIN_ALT_INT: FRAME_GLOBAL_TERRAIN_ALT}
_C = MAV_CMD

# ArduPilot (AP_Mission::mavlink_int_to_mission_cmd; measured on ArduCopter 4.7, notes 7.10).
ARDUPILOT_READBACK = ReadbackRules(
    frames={**_INT_FRAMES_AS_FLOAT, FRAME_MISSION: FRAME_GLOBAL},
    kept={
        _C["MAV_CMD_NAV_WAYPOINT"]: _kept(1, integer=(1,)),  # hold s in a uint16; no acceptance radius
        _C["MAV_CMD_NAV_LOITER_UNLIM"]: (),
        _C["MAV_CMD_NAV_LOITER_TIME"]: _kept(1, integer=(1,)),
        _C["MAV_CMD_NAV_RETURN_TO_LAUNCH"]: (),
        _C["MAV_CMD_NAV_LAND"]: (),
        _C["MAV_CMD_NAV_TAKEOFF"]: (),  # Copter keeps the altitude only
        _C["MAV_CMD_NAV_DELAY"]: _kept(1, 2, 3, 4),
        _C["MAV_CMD_CONDITION_DELAY"]: _kept(1),
        _C["MAV_CMD_CONDITION_YAW"]: _kept(1, 2, 3, 4),
        _C["MAV_CMD_DO_CHANGE_SPEED"]: _kept(1, 2, 3),
        _C["MAV_CMD_DO_SET_SERVO"]: _kept(1, 2, integer=(1, 2)),
        _C["MAV_CMD_DO_SET_ROI_LOCATION"]: (),
        _C["MAV_CMD_DO_SET_ROI_NONE"]: (),
        _C["MAV_CMD_DO_MOUNT_CONTROL"]: _kept(1, 2, 3),
        _C["MAV_CMD_DO_GRIPPER"]: _kept(1, 2, integer=(1, 2)),
        _C["MAV_CMD_IMAGE_START_CAPTURE"]: _kept(3),
        _C["MAV_CMD_IMAGE_STOP_CAPTURE"]: (),
    },
    nan_is_zero=True,
    first_compared=1,
)

# PX4 (mavlink_mission.cpp): params are kept as floats, NaN included; only the _INT frames come
# back as their float twins when the download is not in int mode.
PX4_READBACK = ReadbackRules(frames=dict(_INT_FRAMES_AS_FLOAT))


def _command_name(command: int) -> str:
    return COMMAND_NAMES.get(command, str(command)).removeprefix("MAV_CMD_")


def _num(value: float) -> str:
    return "NaN" if math.isnan(value) else f"{value:g}"


def _param(value: float, rules: ReadbackRules) -> float:
    return 0.0 if rules.nan_is_zero and math.isnan(value) else float(value)


def _param_differs(sent: float, held: float, kept: KeptParam, rules: ReadbackRules) -> bool:
    s, h = _param(sent, rules), _param(held, rules)
    if math.isnan(s) or math.isnan(h):
        return math.isnan(s) != math.isnan(h)
    if kept.integer:
        s = float(math.trunc(s))
    return abs(s - h) > PARAM_TOLERANCE * max(1.0, abs(s))


def item_mismatch(seq: int, sent: WireItem, held: WireItem, rules: ReadbackRules) -> str | None:
    """The first field in which ``held`` is not what the autopilot would keep of ``sent``, or None."""
    where = f"item {seq} ({_command_name(sent.command)})"
    if held.command != sent.command:
        return f"{where}: held command {_command_name(held.command)} != sent {_command_name(sent.command)}"
    if rules.canonical_frame(held.frame) != rules.canonical_frame(sent.frame):
        return f"{where}: held frame {held.frame} != sent {sent.frame}"
    for name in ("x", "y"):
        h, s = getattr(held, name), getattr(sent, name)
        if abs(h - s) > XY_TOLERANCE:
            return f"{where}: held {name} {h} != sent {s}"
    if abs(_param(held.z, rules) - _param(sent.z, rules)) > Z_TOLERANCE_M + 1e-6:
        return f"{where}: held z {_num(held.z)} != sent {_num(sent.z)}"
    for kept in rules.params_of(sent.command):
        name = f"param{kept.index}"
        h, s = getattr(held, name), getattr(sent, name)
        if _param_differs(s, h, kept, rules):
            return f"{where}: held {name} {_num(_param(h, rules))} != sent {_num(s)}"
    return None


def readback_mismatch(sent: Sequence[WireItem], held: Sequence[WireItem], rules: ReadbackRules) -> str | None:
    """Why the vehicle's mission is not the one sent (the first differing item and field), or None.

    Items are numbered by their seq on the wire (ArduPilot: seq 0 is home, not compared).
    """
    for seq in range(rules.first_compared, min(len(sent), len(held))):
        mismatch = item_mismatch(seq, sent[seq], held[seq], rules)
        if mismatch is not None:
            return mismatch
    if len(held) < len(sent):
        seq = len(held)
        name = _command_name(sent[seq].command)
        return f"item {seq} ({name}): missing (the vehicle holds {len(held)} of {len(sent)})"
    if len(held) > len(sent):
        return f"item {len(sent)}: held but not sent (the vehicle holds {len(held)}, {len(sent)} sent)"
    return None
