"""What differs between PX4 and ArduPilot, as data: one :class:`Dialect` per autopilot.

The vehicle adapter asks its dialect instead of testing a name (notes sections 1.8, 1.9, 7):
ArduPilot's seq 0 is home; ArduPilot streams no telemetry until asked; ArduPilot does not take off
from an AUTO start on the ground (GUIDED take-off first); ArduPilot uploads are not atomic and keep
flying the old current item; ArduPilot answers passing pre-arm refusals with FAILED; each stores
mission items its own way and names its fence parameters differently. PX4 takes the item marked
``current=1`` as the resume point of an in-flight upload.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from umca.modules.command_refusal import ARDUPILOT_PASSING, PX4_PASSING
from umca.modules.fence_status import (
    ARDUPILOT_FENCE_PARAMS,
    PX4_FENCE_PARAMS,
    FenceStatus,
    ardupilot_fence_enable,
    ardupilot_fence_status,
    px4_fence_enable,
    px4_fence_status,
)
from umca.modules.mavlink_commands import AUTOPILOT_ARDUPILOTMEGA, AUTOPILOT_PX4, FRAME_GLOBAL, NAV_WAYPOINT
from umca.modules.mission_readback import ARDUPILOT_READBACK, PX4_READBACK, ReadbackRules
from umca.modules.pilot_authority import HOLD, MISSION, RETURN
from umca.modules.trajectory import MissionItem

if TYPE_CHECKING:  # MAVSDK's wire type, imported where one is built: `umca plan` needs none of MAVSDK
    from mavsdk.asyncio.plugins.mission_raw import MissionItem as WireItem

FenceParams = Mapping[str, int | None]

# HEARTBEAT.custom_mode as each autopilot names it, for the operator ("pilot has control (LOITER)").
# ArduCopter: the mode numbers of ArduCopter's mode.h (Mode::Number).
ARDUCOPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                    17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
                    22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
# PX4: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h).
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_AUTO_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                  9: "PRECLAND", 10: "VTOL_TAKEOFF"}


# What each of the agent's modes is in the autopilot's own words (HEARTBEAT custom_mode, named as
# above): what the heartbeat must show before a mode command is believed (issue 18: PX4 answered
# a switch to Mission "accepted" and stayed in AUTO.LOITER). MAVSDK's hold() selects LOITER on
# ArduCopter (notes 7.6); a pilot's POSHOLD or BRAKE is a hold too.
PX4_MODES = {MISSION: frozenset({"AUTO.MISSION"}), HOLD: frozenset({"AUTO.LOITER"}),
             RETURN: frozenset({"AUTO.RTL"})}
ARDUCOPTER_AGENT_MODES = {MISSION: frozenset({"AUTO"}), HOLD: frozenset({"LOITER", "POSHOLD", "BRAKE"}),
                          RETURN: frozenset({"RTL", "SMART_RTL"})}


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MODE_{main}")
    return f"{name}.{PX4_AUTO_MODES.get(sub, sub)}" if main == 4 else name


def ardupilot_mode_name(custom_mode: int) -> str:
    return ARDUCOPTER_MODES.get(custom_mode, f"MODE_{custom_mode}")


# PX4 takes a multicopter waypoint as reached only within the item's own acceptance radius
# (MissionBlock::is_mission_item_reached_or_completed). Measured on PX4 SITL (SIH, speed-up 5): at a
# 0.5 m corner after a 75-degree turn at 8 m/s it overshot by 4 m and crept on for 45 s of vehicle
# time without reaching it (the agent's stall supervision replanned). Its stops, at 2 m, never did.
PX4_MIN_ACCEPTANCE_M = 2.0


def _wire_item(**fields: object) -> WireItem:
    from mavsdk.asyncio.plugins.mission_raw import MissionItem as WireItem

    return WireItem(**fields)  # type: ignore[arg-type]


def _wire(item: MissionItem, seq: int, current: bool, min_acceptance_m: float = 0.0) -> WireItem:
    param2 = float(item.param2)
    if item.command == NAV_WAYPOINT and 0.0 < param2 < min_acceptance_m:
        param2 = min_acceptance_m
    return _wire_item(seq=seq, frame=item.frame, command=item.command, current=1 if current else 0,
                    autocontinue=item.autocontinue, param1=float(item.param1), param2=param2,
                    param3=float(item.param3), param4=float(item.param4), x=int(item.x), y=int(item.y),
                    z=float(item.z), mission_type=item.mission_type)


@dataclass(frozen=True)
class Dialect:
    """PX4 (and the generic default): items go as they are; the resume item is marked ``current``."""

    name: str = "px4"
    offset: int = 0  # autopilot seq = our index + offset
    atomic_upload: bool = True
    needs_streams: bool = False  # telemetry must be requested (SET_MESSAGE_INTERVAL)
    guided_takeoff_mode: int | None = None  # custom mode to take off in before the mission starts
    readback: ReadbackRules = PX4_READBACK
    passing_results: frozenset[int] = PX4_PASSING
    fence_params: tuple[str, ...] = PX4_FENCE_PARAMS
    fence_status: Callable[[FenceParams], FenceStatus] = px4_fence_status
    fence_enable: Callable[[FenceParams], dict[str, int]] = px4_fence_enable
    mode_name: Callable[[int], str] = px4_mode_name
    modes: Mapping[str, frozenset[str]] = field(default_factory=lambda: PX4_MODES)
    # MISSION_CURRENT.mission_state says whether the autopilot took the mission as valid: PX4's
    # navigator checks feasibility after the upload and reports NO_MISSION for one it rejects
    # (mavlink_mission.cpp update_mission_state; issue 18: "uploaded" is not "valid").
    reports_validity: bool = True
    # PX4 sends its STATUSTEXT only to a link that hears a ground station's heartbeat, which a
    # companion must not fake (it would mask the real ground station's loss); its words reach an
    # onboard client through the events protocol (MAVSDK's events plugin), and its health report
    # says which modes cannot run and why (measured on PX4 SITL, issue 18).
    speaks_events: bool = True
    # MAV_CMD_DO_SET_MODE's params for the mission mode (custom mode enabled; PX4 AUTO.MISSION is
    # main mode 4, sub mode 4, px4_custom_mode.h), sent by the agent itself and then believed from
    # the heartbeat (MAVSDK's start_mission waits on its own terms; on a refusing PX4 it hung).
    mission_mode_command: tuple[float, ...] = (1.0, 4.0, 4.0)
    min_acceptance_m: float = PX4_MIN_ACCEPTANCE_M  # a waypoint's acceptance radius, at least
    mav_autopilot: int = AUTOPILOT_PX4  # MAV_AUTOPILOT: a QGroundControl plan's firmwareType

    def is_in(self, mode: str, autopilot_mode: str) -> bool:
        """Does the autopilot's mode (its own name) mean the agent's ``mode``?"""
        return autopilot_mode in self.modes.get(mode, frozenset())

    def to_wire(self, items: Sequence[MissionItem], home: tuple[float, float, float],
                resume: int | None) -> list[WireItem]:
        # MAVSDK insists on exactly one item flagged current (CURRENT_INVALID otherwise).
        current = 0 if resume is None else resume
        return [_wire(item, k, k == current, self.min_acceptance_m) for k, item in enumerate(items)]

    def fence_to_wire(self, fence: Sequence[MissionItem]) -> list[WireItem]:
        return [_wire(item, k, False) for k, item in enumerate(fence)]


@dataclass(frozen=True)
class ArduPilotDialect(Dialect):
    """ArduPilot: a home placeholder at seq 0; verify uploads; set the current item explicitly."""

    name: str = "ardupilot"
    offset: int = 1
    atomic_upload: bool = False
    needs_streams: bool = True
    guided_takeoff_mode: int | None = 4  # ArduCopter GUIDED (notes 7.2)
    readback: ReadbackRules = ARDUPILOT_READBACK
    passing_results: frozenset[int] = ARDUPILOT_PASSING
    fence_params: tuple[str, ...] = ARDUPILOT_FENCE_PARAMS
    fence_status: Callable[[FenceParams], FenceStatus] = ardupilot_fence_status
    fence_enable: Callable[[FenceParams], dict[str, int]] = ardupilot_fence_enable
    mode_name: Callable[[int], str] = ardupilot_mode_name
    modes: Mapping[str, frozenset[str]] = field(default_factory=lambda: ARDUCOPTER_AGENT_MODES)
    reports_validity: bool = False  # AP_Mission refuses a bad item at upload (MISSION_ACK), never later
    speaks_events: bool = False  # its STATUSTEXT goes to every link
    mission_mode_command: tuple[float, ...] = (1.0, 3.0)  # ArduCopter AUTO (mode.h)
    min_acceptance_m: float = 0.0  # ArduCopter ignores the item's radius (WPNAV_RADIUS, notes 7.10)
    mav_autopilot: int = AUTOPILOT_ARDUPILOTMEGA

    def to_wire(self, items: Sequence[MissionItem], home: tuple[float, float, float],
                resume: int | None) -> list[WireItem]:
        lat, lon, amsl = home
        # ArduPilot ignores the current flag (the current item is set afterwards); MAVSDK wants one.
        placeholder = _wire_item(seq=0, frame=FRAME_GLOBAL, command=NAV_WAYPOINT, current=1, autocontinue=1,
                               param1=0.0, param2=0.0, param3=0.0, param4=0.0,
                               x=round(lat * 1e7), y=round(lon * 1e7), z=float(amsl), mission_type=0)
        return [placeholder] + [_wire(item, k + 1, False) for k, item in enumerate(items)]


DIALECTS: dict[str, Dialect] = {"px4": Dialect(), "ardupilot": ArduPilotDialect(),
                                "generic": Dialect(name="generic", speaks_events=False)}
