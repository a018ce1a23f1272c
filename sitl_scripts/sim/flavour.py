"""What differs between the ``px4`` and the ``ardupilot`` flavour of the simulated vehicle.

The vehicle asks its :class:`Flavour` instead of testing a name, so every PX4/ArduPilot
difference is listed here: heartbeat identity, flight-mode encoding, parameters and their
MAVLink types, stream defaults, mission item 0, upload atomicity, arming and takeoff rules.
Modes are named as the autopilot names them; each maps to one *behaviour* the physics knows:
``manual`` (no RC: sits on the ground, holds in the air), ``hold``, ``takeoff``, ``mission``,
``rtl``, ``land`` and ``guided``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

# MAV_PARAM_TYPE
UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9

# MAV_PROTOCOL_CAPABILITY bits
CAP_MISSION_FLOAT = 1
CAP_PARAM_FLOAT = 2
CAP_MISSION_INT = 4
CAP_COMMAND_INT = 8
CAP_PARAM_ENCODE_BYTEWISE = 16
CAP_SET_POSITION_TARGET_LOCAL_NED = 128
CAP_SET_POSITION_TARGET_GLOBAL_INT = 256
CAP_MAVLINK2 = 8192
CAP_MISSION_FENCE = 16384
CAP_MISSION_RALLY = 32768
CAP_PARAM_ENCODE_C_CAST = 131072

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class StoragePolicy:
    """How an autopilot keeps mission items, hence what a download gives back.

    ``frames`` maps the frame sent to the frame held; ``kept_params`` lists, per command, the
    params (1..4) the autopilot stores (the others read back 0.0; a command not listed keeps all
    four); ``nan_allowed`` lists, per command, the params that may be NaN (None: no NaN check);
    ``positional_only`` re-encodes only items with coordinates (PX4 keeps MISSION-frame items'
    params verbatim). x, y, z and the command always come back as sent.
    """

    frames: dict[int, int] = field(default_factory=dict)
    kept_params: dict[int, tuple[int, ...]] = field(default_factory=dict)
    nan_allowed: dict[int, tuple[int, ...]] | None = None
    positional_only: bool = False
    # The mission commands the autopilot's MAVLink parser knows, with coordinates and in
    # MAV_FRAME_MISSION; any other is refused at upload with MAV_MISSION_UNSUPPORTED. None: any.
    positional_commands: frozenset[int] | None = None
    mission_frame_commands: frozenset[int] | None = None


# PX4 (src/modules/mavlink/mavlink_mission.cpp, parse_mavlink_mission_item and
# format_mavlink_mission_item): a positional item is held as a mission_item_s and re-encoded on
# download in the *_INT frame of its altitude mode; of its params only those below survive
# (NAV_WAYPOINT loses param3, NAV_TAKEOFF its pitch, NAV_LAND its abort altitude). Items in
# MAV_FRAME_MISSION keep all seven params. NaN yaw stays NaN.
# The command lists are parse_mavlink_mission_item's two switches (mavlink_mission.cpp): measured on
# PX4 SITL, a mission with DO_SET_SERVO (183) is answered MISSION_ACK UNSUPPORTED (3).
PX4_STORAGE = StoragePolicy(
    frames={0: 5, 3: 6},
    kept_params={16: (1, 2, 4), 17: (3, 4), 19: (1, 2, 3, 4), 21: (2, 4), 22: (4,), 31: (1, 2, 4)},
    positional_only=True,
    positional_commands=frozenset({16, 17, 19, 21, 22, 31, 80, 201, 195, 84, 85, 4501, 5000, 5001, 5002, 5003,
                                   5004, 5100, 400, 212}),
    mission_frame_commands=frozenset({177, 80, 201, 42600, 211, 178, 179, 189, 2003, 203, 204, 205, 1000, 532,
                                      1001, 2000, 2001, 2500, 2501, 200, 206, 260, 214, 530, 534, 3000, 93, 20,
                                      196, 197, 112, 114, 187, 212, 400}),
)

# ArduPilot Copter, measured in notes section 7.10 (NAV_WAYPOINT, NAV_TAKEOFF, RTL,
# DO_CHANGE_SPEED, IMAGE_START_CAPTURE); the other rows follow AP_Mission's
# mavlink_int_to_mission_cmd. Frames come back as the non-INT frame of the altitude mode
# (6 -> 3, 5 -> 0, 11 -> 10) and MISSION (2) as GLOBAL (0). NaN is refused except in param4 of
# NAV_WAYPOINT/LAND/TAKEOFF (AP_Mission::sanity_check_params: MAV_MISSION_INVALID_PARAMn).
ARDUPILOT_STORAGE = StoragePolicy(
    frames={6: 3, 5: 0, 11: 10, 2: 0},
    kept_params={16: (1,), 17: (3,), 19: (1,), 20: (), 21: (1,), 22: (1,), 112: (1,),
                 177: (1, 2), 178: (1, 2, 3), 183: (1, 2), 189: (), 195: (), 197: (), 211: (1, 2),
                 2000: (1, 2, 3, 4), 2001: (1,)},
    nan_allowed={16: (4,), 21: (4,), 22: (4,)},
)


@dataclass(frozen=True)
class Mode:
    name: str
    custom_mode: int
    behaviour: str


# What both autopilots report in AUTOPILOT_VERSION; they differ in the parameter encoding.
COMMON_CAPABILITIES = (CAP_MISSION_FLOAT | CAP_PARAM_FLOAT | CAP_MISSION_INT | CAP_COMMAND_INT
                       | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_SET_POSITION_TARGET_GLOBAL_INT
                       | CAP_MAVLINK2 | CAP_MISSION_FENCE | CAP_MISSION_RALLY)

@dataclass
class Flavour:
    name: str
    autopilot: int  # MAV_AUTOPILOT in HEARTBEAT
    modes: tuple[Mode, ...]
    boot_mode: str
    hold_mode: str
    mission_mode: str
    rtl_mode: str
    land_mode: str
    takeoff_mode: str
    guided_mode: str
    params: dict[str, tuple[float, int]] = field(default_factory=dict)
    capabilities: int = 0
    flight_sw_version: int = 0
    streams_on_by_default: bool = True
    home_is_item0: bool = False
    atomic_upload: bool = True
    arm_refused_result: int = DENIED
    default_ekf_delay_s: float = 1.0
    storage: StoragePolicy = field(default_factory=StoragePolicy)
    # Plan ids (MAVLink opaque ids, mavlink/mavlink#2012): opaque_id in the final MISSION_ACK of
    # an upload and in MISSION_COUNT of a download, mission_id/fence_id/rally_points_id in
    # MISSION_CURRENT. PX4 sends its CRC32s since v1.14 (PX4-Autopilot#21839); ArduPilot does not
    # (GCS_MAVLINK::send_mission_current fills seq, total, state, mode; ardupilot#20834 is open).
    plan_ids: bool = True
    # Seconds after arming during which a NAV_TAKEOFF command is refused: no autopilot does this
    # (an injected fault only, --takeoff-refusal-s). Arm commands refused once the estimate is
    # first reported (notes 7.5, 7.11).
    default_takeoff_refusal_s: float = 0.0
    default_arm_refusals: int = 0
    # Two stages of the estimate (ArduCopter, measured on its SITL in the paper campaign of
    # 2026-12-22: "EKF3 IMU0 origin set", "Arming motors", then "Mode change to GUIDED failed:
    # requires position" until "EKF3 IMU0 is using GPS" ~20 s of vehicle time later). From the
    # origin, arming in a mode that needs no position works (AP_Arming_Copter::mandatory_gps_checks:
    # the position is checked only when the mode requires GPS, or ARMING_NEED_LOC); a position for
    # the GPS modes comes this much later (Copter::set_mode: requires_GPS && !position_ok ->
    # "requires position"). The default compresses the measured 20 s as default_ekf_delay_s does.
    default_position_lag_s: float = 0.0
    arm_needs_position_in_any_mode: bool = True
    origin_text: str = ""
    position_text: str = "GPS fix acquired, position estimate ready"
    # NAV_TAKEOFF as a command only in a mode with a user take-off (ArduCopter
    # Mode::do_user_takeoff_U_m: armed, landed, has_user_takeoff, above the vehicle), refused
    # without a STATUSTEXT; PX4 switches to AUTO.TAKEOFF from any mode.
    takeoff_needs_user_takeoff_mode: bool = False
    # GLOBAL_POSITION_INT at lat = lon = 0 until the position estimate is ready (ArduCopter streams
    # it so until its EKF has an origin, measured in tests/sitl; PX4 sends none then).
    zero_position_before_ekf: bool = False
    # STATUSTEXT only on a link where a ground station's HEARTBEAT (MAV_TYPE_GCS) was heard within
    # 2.5 s (PX4 streams/STATUSTEXT.hpp is_gcs_connected, mavlink_receiver.cpp; measured on PX4
    # SITL: nothing on the onboard link of a MAVSDK companion, whose words come by the events
    # protocol). ArduPilot sends its texts to every link.
    statustext_needs_gcs: bool = False
    # MISSION_ITEM_REACHED sent again this many times, once a second (PX4 mavlink_mission.cpp
    # "send the reached message another 10 times"; measured on PX4 SITL). ArduPilot: once.
    reached_repeats: int = 0
    # Which MISSION_ITEM_REACHED an item gets. "block": one per navigation item and the DO items
    # run after it, numbered by the last of them (measured on PX4 SITL: take-off 0, speed 1, T1's
    # waypoint 2, its photo 3 -> REACHED 1 and 3; MissionBase::set_mission_item_reached sends the
    # current index once the block is done). "nav": each navigation item as it completes, DO items
    # none (measured on ArduCopter SITL: REACHED for T1's waypoint, none for its photo).
    reached_numbering: str = "nav"
    # The navigator's feasibility check of an uploaded mission, run after each upload and home
    # change once it can (PX4 MissionBase::check_mission_valid): until it has passed, MISSION_CURRENT
    # says NO_MISSION and Mission cannot run (see the Vehicle's mission check). ArduPilot: none.
    checks_mission: bool = False
    preflight_disarm_text: str = "Disarming motors"
    # What a refused command answers (PX4 commander: DENIED; ArduPilot's GCS_MAVLINK handlers
    # return FAILED for a refusal by state: mode change, disarm in flight, reboot armed).
    refused_result: int = DENIED
    # The autopilot's own words (STATUSTEXT), by what happened; ``{}`` fields are filled in.
    texts: dict[str, str] = field(default_factory=dict)
    # Physical quantities read from parameters: (parameter, factor to SI). PX4 keeps m and m/s,
    # ArduCopter cm and cm/s (its parameter docs).
    quantities: dict[str, tuple[str, float]] = field(default_factory=dict)
    usb_ids: tuple[int, int] = (0x1209, 0x5740)  # AUTOPILOT_VERSION vendor/product (ArduPilot's pid.codes ids)
    # Behaviours, each with its source:
    sets_home_on_arming: bool = False       # PX4 Commander: home set at arming (MAV_CMD_DO_SET_HOME none)
    resets_mission_on_disarm: bool = False  # PX4 navigator: a disarmed vehicle's mission starts over
    # ArduCopter's arming refuses RTL/LAND, and AUTO without AUTO_OPTIONS bit 0 (AP_Arming_Copter,
    # Mode::allows_arming); PX4 arms in any of its modes here.
    checks_mode_at_arming: bool = False
    # ArduCopter refuses AUTO on the ground armed unless the current item is a take-off
    # ("Auto: Missing Takeoff Cmd", ModeAuto::init); PX4 takes off implicitly (below).
    auto_needs_takeoff_item_on_ground: bool = False
    # PX4 navigator: a mission started on the ground whose item is no take-off climbs to
    # MIS_TAKEOFF_ALT first (MissionBase: "takeoff needed"); ArduCopter does not.
    implicit_takeoff: bool = False
    # ArduCopter's NAV_TAKEOFF item on the ground waits for the pilot's throttle unless
    # AUTO_OPTIONS bit 1 (ModeAuto::takeoff_start); notes 7.2: arm then AUTO sits and disarms.
    auto_takeoff_waits_for_throttle: bool = False
    # PX4: reposition (DO_REPOSITION) holds at the point in its hold mode, refused on the ground;
    # ArduCopter flies there in GUIDED (changing mode only when asked, param2 bit 0).
    reposition_in_hold_mode: bool = False
    # PX4 pauses by switching to its hold mode (MAV_CMD_DO_PAUSE_CONTINUE -> AUTO.LOITER); ArduCopter
    # pauses inside AUTO (ModeAuto::pause) and refuses outside it.
    pauses_by_mode: bool = False
    # ArduCopter refuses MISSION_CLEAR_ALL while armed in AUTO (GCS_MAVLINK::handle_mission_clear_all).
    clear_denied_in_auto: bool = False
    # What the vehicle does when its mission ends or is cleared in flight: PX4 switches to its hold
    # mode (navigator); ArduCopter brakes and stays in AUTO.
    holds_by_mode_after_mission: bool = False
    # PX4's guidance aims at the leg's line only while "turning" (PositionSmoothing::_isTurning);
    # ArduCopter's AC_WPNav follows the line all along.
    aims_at_line_only_while_turning: bool = False
    honours_autocontinue: bool = False      # PX4 waits at an item with autocontinue=0; ArduPilot ignores it
    # ArduPilot's AP_Arming reports a failing pre-arm check every 30 s while disarmed; PX4: none.
    prearm_text_period_s: float = 0.0
    strict_frames: bool = False             # PX4's parser refuses a positional item in a non-global frame
    # NAV_TAKEOFF's param7: PX4 takes it as AMSL (MAVLink common.xml; a relative frame converted),
    # ArduCopter as metres above home (GCS_MAVLINK_Copter::handle_MAV_CMD_NAV_TAKEOFF).
    takeoff_altitude_amsl: bool = False

    def text(self, key: str, **fields: object) -> str:
        return self.texts[key].format(**fields)

    def quantity(self, name: str, param: Callable[[str], float]) -> float:
        """``name`` in SI units from the vehicle's parameters (``param(NAME)``)."""
        param_name, factor = self.quantities[name]
        return param(param_name) * factor

    def disarm_delay(self, param: Callable[[str], float], flown: bool) -> float:
        """Seconds on the ground, armed, before the autopilot disarms itself."""
        raise NotImplementedError

    def fence_action(self, param: Callable[[str], float]) -> str:
        """What a geofence breach does: none, warn, report, hold, rtl or land."""
        raise NotImplementedError

    def battery_failsafe_action(self, param: Callable[[str], float]) -> str:
        raise NotImplementedError

    def battery_warning_fraction(self, param: Callable[[str], float]) -> float:
        raise NotImplementedError

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def mode_from_custom(self, custom_mode: int) -> Mode | None:
        for m in self.modes:
            if m.custom_mode == custom_mode:
                return m
        return None

    def mode_from_command(self, param2: float, param3: float) -> Mode | None:
        """The mode asked for by MAV_CMD_DO_SET_MODE (param2 custom mode, param3 sub mode)."""
        raise NotImplementedError

    def encode_param(self, value: float, ptype: int) -> float:
        """PARAM_VALUE.param_value for a parameter (bytewise for PX4, C cast for ArduPilot)."""
        return float(value)

    def decode_param(self, wire: float, ptype: int) -> float:
        return float(wire)

    def mission_current_total(self, count: int) -> int:
        """MISSION_CURRENT.total for a plan of ``count`` items (ArduPilot leaves home out)."""
        return count


def _px4_custom(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class PX4Flavour(Flavour):
    def __init__(self) -> None:
        modes = (
            Mode("MANUAL", _px4_custom(1), "manual"),
            Mode("ALTCTL", _px4_custom(2), "hold"),
            Mode("POSCTL", _px4_custom(3), "hold"),
            Mode("AUTO.READY", _px4_custom(4, 1), "hold"),
            Mode("AUTO.TAKEOFF", _px4_custom(4, 2), "takeoff"),
            Mode("AUTO.LOITER", _px4_custom(4, 3), "hold"),
            Mode("AUTO.MISSION", _px4_custom(4, 4), "mission"),
            Mode("AUTO.RTL", _px4_custom(4, 5), "rtl"),
            Mode("AUTO.LAND", _px4_custom(4, 6), "land"),
            Mode("ACRO", _px4_custom(5), "manual"),
            Mode("OFFBOARD", _px4_custom(6), "guided"),
            Mode("STABILIZED", _px4_custom(7), "manual"),
        )
        super().__init__(
            name="px4", autopilot=12, modes=modes, boot_mode="AUTO.LOITER",
            hold_mode="AUTO.LOITER", mission_mode="AUTO.MISSION", rtl_mode="AUTO.RTL",
            land_mode="AUTO.LAND", takeoff_mode="AUTO.TAKEOFF", guided_mode="AUTO.LOITER",
            params={
                "MIS_TAKEOFF_ALT": (2.5, REAL32),
                "MPC_XY_CRUISE": (5.0, REAL32),
                "MPC_XY_VEL_MAX": (12.0, REAL32),
                "MPC_ACC_HOR": (3.0, REAL32),
                "MPC_Z_VEL_MAX_UP": (3.0, REAL32),
                "MPC_Z_VEL_MAX_DN": (1.5, REAL32),
                "MPC_LAND_SPEED": (0.7, REAL32),
                "NAV_ACC_RAD": (2.0, REAL32),
                "RTL_RETURN_ALT": (60.0, REAL32),
                "RTL_DESCEND_ALT": (30.0, REAL32),
                "GF_ACTION": (2, INT32),
                "BAT_LOW_THR": (0.15, REAL32),
                "BAT_CRIT_THR": (0.07, REAL32),
                "COM_LOW_BAT_ACT": (3, INT32),
                "COM_DISARM_PRFLT": (10.0, REAL32),
                "COM_DISARM_LAND": (2.0, REAL32),
                "COM_SPOOLUP_TIME": (1.0, REAL32),  # the preflight disarm waits this on top (Commander.cpp)
                "MIS_DIST_1WP": (10000.0, REAL32),  # first waypoint farther from home: mission rejected
                # PX4 SITL's battery (battery_simulator, --battery px4-sitl): 100 % per SIM_BAT_DRAIN
                # seconds armed, never below SIM_BAT_MIN_PCT, full again when disarmed.
                "SIM_BAT_DRAIN": (60.0, REAL32),
                "SIM_BAT_MIN_PCT": (50.0, REAL32),
                "CAL_ACC0_ID": (1310988, INT32),
                "CAL_GYRO0_ID": (1310988, INT32),
                "CAL_MAG0_ID": (197388, INT32),
                "SYS_HITL": (0, INT32),
                "SYS_AUTOSTART": (4001, INT32),
                "MAV_SYS_ID": (1, INT32),
            },
            capabilities=COMMON_CAPABILITIES | CAP_PARAM_ENCODE_BYTEWISE,
            flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,
            streams_on_by_default=True, home_is_item0=False, atomic_upload=True,
            # TEMPORARILY_REJECTED: measured on PX4 SITL ("Preflight Fail: heading estimate not stable").
            arm_refused_result=TEMPORARILY_REJECTED, default_ekf_delay_s=1.0, storage=PX4_STORAGE,
            plan_ids=True, statustext_needs_gcs=True, reached_repeats=10, reached_numbering="block",
            checks_mission=True,
            # Commander::arm_disarm_reason_str (preflight_inaction), as PX4 logs it.
            preflight_disarm_text="Disarmed by auto preflight disarming",
            refused_result=DENIED,
            texts={
                "no_position": "Arming denied: GPS fix / position estimate not ready",
                "position_settling": "Arming denied: position estimate not settled",
                "battery_low": "Arming denied: low battery",
                "armed": "Armed by external command",
                "disarmed": "Disarmed by {reason}",
                "mission_finished": "Mission finished",
                "fence_breached": "Geofence breached",
                "reboot_armed": "Reboot denied: disarm first",
                "upload_timeout": "Operation timeout",
            },
            quantities={
                "cruise_speed": ("MPC_XY_CRUISE", 1.0), "accel": ("MPC_ACC_HOR", 1.0),
                "climb": ("MPC_Z_VEL_MAX_UP", 1.0), "descent": ("MPC_Z_VEL_MAX_DN", 1.0),
                "land_speed": ("MPC_LAND_SPEED", 1.0), "acceptance_radius": ("NAV_ACC_RAD", 1.0),
                "rtl_altitude": ("RTL_RETURN_ALT", 1.0), "battery_critical": ("BAT_CRIT_THR", 1.0),
            },
            usb_ids=(0x26AC, 0x0011),  # PX4 FMU (3D Robotics' vendor id), as PX4 reports it
            sets_home_on_arming=True, resets_mission_on_disarm=True, implicit_takeoff=True,
            reposition_in_hold_mode=True, pauses_by_mode=True, holds_by_mode_after_mission=True,
            aims_at_line_only_while_turning=True, honours_autocontinue=True, strict_frames=True,
            takeoff_altitude_amsl=True,
        )

    def disarm_delay(self, param: Callable[[str], float], flown: bool) -> float:
        # Commander: COM_DISARM_LAND after a landing; COM_DISARM_PRFLT (plus the spool-up time it
        # waits on top) when never flown
        return param("COM_DISARM_LAND") if flown else param("COM_DISARM_PRFLT") + param("COM_SPOOLUP_TIME")

    def fence_action(self, param: Callable[[str], float]) -> str:
        # GF_ACTION: 0 none, 1 warning, 2 hold, 3 return, 4 terminate (landed here), 5 land
        return {0: "none", 1: "warn", 2: "hold", 3: "rtl", 4: "land", 5: "land"}.get(int(param("GF_ACTION")), "warn")

    def battery_failsafe_action(self, param: Callable[[str], float]) -> str:
        # COM_LOW_BAT_ACT: 0 warning, 1 return, 2 land, 3 return at critical then land (returns here)
        act = int(param("COM_LOW_BAT_ACT"))
        return "none" if not act else ("rtl" if act in (2, 3) else "land")

    def battery_warning_fraction(self, param: Callable[[str], float]) -> float:
        return param("BAT_LOW_THR")

    def mode_from_command(self, param2: float, param3: float) -> Mode | None:
        main, sub = int(param2), int(param3)
        if main != 4:
            sub = 0
        return self.mode_from_custom(_px4_custom(main, sub))

    def encode_param(self, value: float, ptype: int) -> float:
        import struct

        if ptype == REAL32:
            return float(value)
        fmt = {INT32: "<i", UINT32: "<I", INT16: "<h", UINT16: "<H", INT8: "<b", UINT8: "<B"}[ptype]
        raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
        return struct.unpack("<f", raw)[0]

    def decode_param(self, wire: float, ptype: int) -> float:
        import struct

        if ptype == REAL32:
            return float(wire)
        raw = struct.pack("<f", wire)
        fmt = {INT32: "<i", UINT32: "<I", INT16: "<h", UINT16: "<H", INT8: "<b", UINT8: "<B"}[ptype]
        return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


# ArduCopter mode numbers (ArduCopter/mode.h)
ARDUCOPTER_MODES = {
    "STABILIZE": (0, "manual"), "ACRO": (1, "manual"), "ALT_HOLD": (2, "hold"),
    "AUTO": (3, "mission"), "GUIDED": (4, "guided"), "LOITER": (5, "hold"), "RTL": (6, "rtl"),
    "CIRCLE": (7, "hold"), "LAND": (9, "land"), "DRIFT": (11, "manual"), "SPORT": (13, "manual"),
    "POSHOLD": (16, "hold"), "BRAKE": (17, "hold"), "SMART_RTL": (21, "rtl"),
}


class ArduPilotFlavour(Flavour):
    def __init__(self) -> None:
        modes = tuple(Mode(n, num, b) for n, (num, b) in ARDUCOPTER_MODES.items())
        super().__init__(
            name="ardupilot", autopilot=3, modes=modes, boot_mode="STABILIZE",
            hold_mode="LOITER", mission_mode="AUTO", rtl_mode="RTL", land_mode="LAND",
            takeoff_mode="GUIDED", guided_mode="GUIDED", zero_position_before_ekf=True,
            params={
                "WPNAV_SPEED": (1000.0, REAL32),      # cm/s
                "WPNAV_SPEED_UP": (250.0, REAL32),    # cm/s
                "WPNAV_SPEED_DN": (150.0, REAL32),    # cm/s
                "WPNAV_ACCEL": (250.0, REAL32),       # cm/s/s
                "WPNAV_RADIUS": (200.0, REAL32),      # cm
                "LAND_SPEED": (50.0, REAL32),         # cm/s
                "RTL_ALT": (1500, INT32),             # cm
                "RTL_ALT_FINAL": (0, INT32),          # cm
                "AUTO_OPTIONS": (0, INT32),
                "DISARM_DELAY": (10, INT8),           # s
                "FENCE_ENABLE": (0, INT8),
                "FENCE_ACTION": (1, INT8),
                "BATT_FS_LOW_ACT": (2, INT8),         # 2 = RTL
                "BATT_LOW_PCT": (15.0, REAL32),       # sim stand-in for BATT_LOW_MAH/VOLT
                "SYSID_THISMAV": (1, INT16),
                "FRAME_CLASS": (1, INT8),
                "ARMING_CHECK": (1, INT32),
            },
            capabilities=COMMON_CAPABILITIES | CAP_PARAM_ENCODE_C_CAST,
            flight_sw_version=(4 << 24) | (7 << 16) | (0 << 8) | 0,
            streams_on_by_default=False, home_is_item0=True, atomic_upload=False,
            arm_refused_result=FAILED, default_ekf_delay_s=3.0, storage=ARDUPILOT_STORAGE,
            plan_ids=False, default_arm_refusals=1, default_position_lag_s=2.0,
            arm_needs_position_in_any_mode=False, origin_text="EKF3 IMU0 origin set",
            position_text="EKF3 IMU0 is using GPS", takeoff_needs_user_takeoff_mode=True,
            refused_result=FAILED,
            texts={
                "no_position": "Arm: Need Position Estimate",
                "position_settling": "Arm: Need Position Estimate",  # notes 7.11: refused once more
                "battery_low": "Arm: Battery below minimum",
                "mode_not_armable": "Arm: Mode not armable ({mode})",
                "prearm": "PreArm: Need Position Estimate",
                "armed": "Arming motors",
                "disarmed": "Disarming motors",
                "mission_finished": "Mission complete",
                "fence_breached": "Fence Breached",
                "reboot_armed": "Disarm before reboot",
                "upload_timeout": "Mission upload timeout",
                "missing_takeoff": "Auto: Missing Takeoff Cmd",
            },
            quantities={
                "cruise_speed": ("WPNAV_SPEED", 0.01), "accel": ("WPNAV_ACCEL", 0.01),
                "climb": ("WPNAV_SPEED_UP", 0.01), "descent": ("WPNAV_SPEED_DN", 0.01),
                "land_speed": ("LAND_SPEED", 0.01), "acceptance_radius": ("WPNAV_RADIUS", 0.01),
                "rtl_altitude": ("RTL_ALT", 0.01), "battery_critical": ("BATT_LOW_PCT", 0.01),
            },
            checks_mode_at_arming=True, auto_needs_takeoff_item_on_ground=True,
            auto_takeoff_waits_for_throttle=True, clear_denied_in_auto=True, prearm_text_period_s=30.0,
        )

    def disarm_delay(self, param: Callable[[str], float], flown: bool) -> float:
        # AP_Arming / Copter::auto_disarm_check: 2 s after a landing, DISARM_DELAY when never flown (notes 7.2)
        return 2.0 if flown else param("DISARM_DELAY")

    def fence_action(self, param: Callable[[str], float]) -> str:
        if int(param("FENCE_ENABLE")) != 1:
            return "none"
        # measured on Copter SITL: FENCE_ACTION=1 (RTL or land) landed on a polygon breach
        return {0: "report", 1: "land", 2: "land", 3: "rtl", 4: "hold", 5: "land"}.get(
            int(param("FENCE_ACTION")), "report")

    def battery_failsafe_action(self, param: Callable[[str], float]) -> str:
        # BATT_FS_LOW_ACT: 0 none, 1 land, 2 RTL (others: RTL here)
        return {0: "none", 1: "land", 2: "rtl"}.get(int(param("BATT_FS_LOW_ACT")), "rtl")

    def battery_warning_fraction(self, param: Callable[[str], float]) -> float:
        return param("BATT_LOW_PCT") / 100.0 + 0.05  # the sim's stand-in: a warning 5 % above the failsafe

    def mode_from_command(self, param2: float, param3: float) -> Mode | None:
        return self.mode_from_custom(int(param2))

    def mission_current_total(self, count: int) -> int:
        return max(count - 1, 0)


def make_flavour(name: str) -> Flavour:
    if name == "px4":
        return PX4Flavour()
    if name == "ardupilot":
        return ArduPilotFlavour()
    raise ValueError(f"unknown flavour {name!r} (px4 or ardupilot)")
