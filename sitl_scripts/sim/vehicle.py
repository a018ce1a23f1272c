"""The simulated multicopter: physics, flight modes, mission execution and commands.

Pure and synchronous. Time only moves through :meth:`Vehicle.step` (simulated seconds), the
random streams are seeded from the config, and everything the outside must hear about
(STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT changes, HOME_POSITION changes) is queued in
:attr:`Vehicle.outbox` for the server to send. Ground truth goes to the trace.

Local frame: x east, y north, z up, metres about the boot home; the ground is flat at z = 0.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from . import missions as M
from .config import SimConfig
from .flavour import ACCEPTED, DENIED, FAILED, TEMPORARILY_REJECTED, UNSUPPORTED, Flavour, Mode
from .geo import ip, point_in_polygon, to_global, to_local
from .trace import Trace

# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4
# MISSION_STATE
MS_NO_MISSION, MS_NOT_STARTED, MS_ACTIVE, MS_PAUSED, MS_COMPLETE = 1, 2, 3, 4, 5
# MAV_SEVERITY
CRITICAL, ERROR_SEV, WARNING, NOTICE, INFO = 2, 3, 4, 5, 6

G = 9.81
LAND_ALT_LOW = 10.0  # below this the landing descent slows to the land speed
SAG_RECOVERY_S = 10.0  # a take-off's voltage sag (--battery-sag) recovers over this long


@dataclass
class FenceZone:
    kind: str  # "exclusion" or "inclusion"
    polygon: list[tuple[float, float]] | None = None
    circle: tuple[float, float, float] | None = None  # x, y, radius

    def contains(self, x: float, y: float) -> bool:
        if self.polygon is not None:
            return point_in_polygon(x, y, self.polygon)
        cx, cy, r = self.circle  # type: ignore[misc]
        return (x - cx) ** 2 + (y - cy) ** 2 <= r * r


@dataclass
class Active:
    """The nav item being flown (a copy: ArduPilot keeps flying it after an upload)."""

    seq: int
    command: int
    target: tuple[float, float, float]
    hold_s: float = 0.0
    radius: float = 2.0
    arrived_at: float | None = None
    phase: str = ""  # RTL/land/takeoff phases
    implicit: bool = False  # PX4's climb before a mission that starts on the ground
    origin: tuple[float, float] | None = None  # where the leg to it starts (see _crossing_point)


@dataclass
class Camera:
    photos: int = 0
    interval_s: float = 0.0
    remaining: int = 0  # 0 with interval > 0: until stopped
    next_at: float = 0.0
    trigger_dist: float = 0.0
    last_trigger_xy: tuple[float, float] | None = None
    video: bool = False


@dataclass
class Outgoing:
    kind: str  # statustext | item_reached | mission_current | home
    args: tuple = field(default_factory=tuple)


class Vehicle:
    def __init__(self, config: SimConfig, flavour: Flavour, trace: Trace | None = None) -> None:
        self.cfg = config
        self.fl = flavour
        self.trace = trace or Trace(None)
        self.params: dict[str, list] = {k: [v, t] for k, (v, t) in flavour.params.items()}
        for name, value in config.params:
            self.params[name][0] = value
        self.rng_wind = random.Random(config.seed * 1000003 + 1)
        self.rng_gps = random.Random(config.seed * 1000003 + 2)
        self.rng_refusal = random.Random(config.seed * 1000003 + 3)
        self.t = 0.0
        self.boot_at = 0.0  # vehicle time of the last (re)boot; MAVLink timestamps count from it
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.armed = False
        self.mode: Mode = flavour.mode(flavour.boot_mode)
        self.landed = ON_GROUND
        self.home_lat, self.home_lon, self.home_alt = config.home
        self.home_xyz = (0.0, 0.0, 0.0)
        self.home_set = False
        self.ekf_delay = (config.ekf_delay_s if config.ekf_delay_s is not None
                          else flavour.default_ekf_delay_s)
        self.ekf_ready = False  # the estimate has its origin (health bits, a position streamed)
        self.position_lag = (config.position_lag_s if config.position_lag_s is not None
                             else flavour.default_position_lag_s)
        self.position_ready = False  # a position the GPS modes accept (ArduCopter's position_ok)
        self.next_prearm_text = 0.0
        self.takeoff_refusal_s = (config.takeoff_refusal_s if config.takeoff_refusal_s is not None
                                  else flavour.default_takeoff_refusal_s)
        self.takeoff_refused_until = 0.0
        self.arm_refusals = (config.arm_refusals if config.arm_refusals is not None
                             else flavour.default_arm_refusals)
        self.arm_refusals_left = self.arm_refusals
        self.store = M.MissionStore(atomic=flavour.atomic_upload, policy=flavour.storage)
        self.cur = 1 if flavour.home_is_item0 else 0
        self.active: Active | None = None
        self.mission_state = MS_NO_MISSION
        self.paused = False
        self.jump_counts: dict[int, int] = {}
        self.speed_override: float | None = None
        self.setpoint: tuple[float, float, float] | None = None
        # Mission guidance: the point the vehicle heads for on a leg (None: the setpoint itself).
        self.aim: tuple[float, float] | None = None
        self._leg_origin: tuple[float, float] | None = None  # the nav item just reached
        self.guided_target: tuple[float, float, float] | None = None
        self.rtl: Active | None = None  # RTL / LAND state for the rtl and land behaviours
        self.roi: tuple[float, float, float] | None = None
        self.camera = Camera()
        self.fence: list[FenceZone] = []
        self.in_breach = False
        self.battery_wh = config.battery_wh
        self.sim_battery = 1.0  # --battery px4-sitl: PX4 SITL's battery_simulator charge (0..1)
        self.takeoff_t: float | None = None  # the last take-off (the sag of --battery-sag follows it)
        self.battery_warned = False
        self.battery_failsafe = False
        self.landed_since = 0.0
        self.armed_since = 0.0
        self.flown_since_arming = False
        self.wind = self._wind_vector(config.wind_speed, config.wind_from_deg)
        self.gust = [0.0, 0.0]
        self.gust_sigma = (config.gust_sigma if config.gust_sigma is not None
                           else 0.3 * config.wind_speed)
        self.gps_err = [0.0, 0.0, 0.0]
        self.outbox: list[Outgoing] = []
        # PX4's mission check (Flavour.checks_mission): valid once checked; the check runs at
        # ``mission_check_at`` (vehicle time), after each upload and each home change.
        self.mission_valid = not flavour.checks_mission
        self.mission_check_at: float | None = None
        self._reached_again: tuple[int, int, float] | None = None  # PX4's repeats: seq, left, next at
        self._block_reached: int | None = None  # "block" numbering: the REACHED still to send
        self._next_track = 0.0
        self._last_mission_current: tuple[int, int] | None = None
        self.trace.record(0.0, "start", flavour=flavour.name, home=list(config.home),
                          seed=config.seed, speedup=config.speedup,
                          wind=[config.wind_speed, config.wind_from_deg],
                          gps_noise_m=config.gps_noise_m, battery_wh=config.battery_wh)
        if config.world:
            self.trace.record(0.0, "world", file=config.world_file, obstacles=[
                {"name": o.name, "polygon": [list(p) for p in o.polygon], "height_m": o.height_m}
                for o in config.world])

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _wind_vector(speed: float, from_deg: float) -> tuple[float, float]:
        to = math.radians(from_deg + 180.0)
        return speed * math.sin(to), speed * math.cos(to)

    def param(self, name: str) -> float:
        return self.params[name][0]

    def record(self, ev: str, **fields) -> None:
        self.trace.record(self.t, ev, **fields)

    def say(self, severity: int, text: str) -> None:
        self.outbox.append(Outgoing("statustext", (severity, text)))
        self.record("statustext", severity=severity, text=text)

    def lat_lon(self, x: float, y: float) -> tuple[float, float]:
        return to_global(self.cfg.home[0], self.cfg.home[1], x, y)

    def local_xy(self, lat: float, lon: float) -> tuple[float, float]:
        return to_local(self.cfg.home[0], self.cfg.home[1], lat, lon)

    def where(self) -> dict:
        lat, lon = self.lat_lon(self.pos[0], self.pos[1])
        return {"lat": round(lat, 8), "lon": round(lon, 8), "alt": round(self.pos[2], 2),
                "x": round(self.pos[0], 2), "y": round(self.pos[1], 2)}

    @property
    def since_boot(self) -> float:
        """Seconds since the autopilot (re)booted: what ``time_boot_ms`` counts."""
        return self.t - self.boot_at

    @property
    def airborne(self) -> bool:
        return self.landed != ON_GROUND

    @property
    def position_ok(self) -> bool:
        return self.ekf_ready and self.position_ready

    def reported_battery_fraction(self) -> float:
        """What the battery monitor reports: the charge, less the voltage sag of a take-off
        (--battery-sag: a pack under take-off load reads low for a few seconds, then recovers)."""
        since = self.t - self.takeoff_t if self.takeoff_t is not None else math.inf
        sag = self.cfg.battery_sag * max(0.0, 1.0 - since / SAG_RECOVERY_S) if since >= 0 else 0.0
        return max(0.0, self.battery_fraction - sag)

    @property
    def battery_fraction(self) -> float:
        if self.cfg.battery_model == "px4-sitl":
            return self.sim_battery
        return max(0.0, self.battery_wh / self.cfg.battery_wh) if self.cfg.battery_wh > 0 else 0.0

    def cruise_speed(self) -> float:
        if self.speed_override:
            return self.speed_override
        return self.fl.quantity("cruise_speed", self.param)

    def limits(self) -> tuple[float, float, float, float]:
        """(max horizontal accel, climb rate, descent rate, landing speed)."""
        return tuple(self.fl.quantity(q, self.param)  # type: ignore[return-value]
                     for q in ("accel", "climb", "descent", "land_speed"))

    def acceptance_radius(self) -> float:
        return self.fl.quantity("acceptance_radius", self.param)

    def rtl_altitude(self) -> float:
        return self.fl.quantity("rtl_altitude", self.param)

    def item_target(self, item: M.MissionItem) -> tuple[float, float, float]:
        """Local (x, y, z-above-home) of a positional item; 0/0 lat/lon means "here"."""
        if item.x == 0 and item.y == 0:
            x, y = self.pos[0], self.pos[1]
        else:
            x, y = self.local_xy(item.lat, item.lon)
        if item.frame in M.RELATIVE_FRAMES:
            z = item.z
        elif item.frame in (M.FRAME_GLOBAL, M.FRAME_GLOBAL_INT):
            z = item.z - self.home_alt
        else:
            z = self.pos[2]
        return x, y, z

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode, reason: str) -> int:
        """Switch flight mode as the autopilot would; returns a MAV_RESULT."""
        b = mode.behaviour
        if b != "manual" and not self.position_ok:
            self.say(CRITICAL, f"Mode change to {mode.name} failed: requires position")
            return self.fl.refused_result
        if b == "mission":
            plan = self.store.items(M.MISSION)
            first = 1 if self.fl.home_is_item0 else 0
            if len(plan) <= first:
                self.say(CRITICAL, "Mode change to mission failed: no mission")
                return self.fl.refused_result
            if not self.mission_valid and mode.name != self.mode.name:
                # Mission cannot run until the navigator has checked the mission (issue 18, measured
                # on PX4 SITL: the switch was acknowledged, the heartbeat stayed in AUTO.LOITER, and
                # "Switching to Mission is currently not available" came; Commander::printRejectMode).
                self.say(CRITICAL, "Switching to Mission is currently not available")
                self.record("mode_refused", mode=mode.name, reason="mission not valid")
                return ACCEPTED
            if self.fl.auto_needs_takeoff_item_on_ground and self.armed and not self.airborne:
                start = self.cur if self.mission_state != MS_COMPLETE else first
                start = max(start, first)
                if start >= len(plan) or plan[start].command != M.NAV_TAKEOFF:
                    self.say(CRITICAL, self.fl.text("missing_takeoff"))
                    return self.fl.refused_result
        if mode.name == self.mode.name and b != "takeoff":
            return ACCEPTED
        old = self.mode
        self.mode = mode
        self.record("mode", mode=mode.name, previous=old.name, reason=reason)
        self._enter_behaviour(old)
        return ACCEPTED

    def _enter_behaviour(self, old: Mode) -> None:
        b = self.mode.behaviour
        if old.behaviour == "mission" and b != "mission" and self.mission_state == MS_ACTIVE:
            self.mission_state = MS_PAUSED
            self.active = None
            self._mission_current_changed()
        self.paused = False
        if b in ("hold", "manual"):
            self.guided_target = None
            self.setpoint = self._braking_point() if self.airborne else None
        elif b == "guided":
            self.guided_target = self._braking_point() if self.airborne else None
        elif b == "rtl":
            self.rtl = Active(-1, M.NAV_RETURN_TO_LAUNCH, self.home_xyz, phase="climb")
        elif b == "land":
            self.rtl = Active(-1, M.NAV_LAND, (self.pos[0], self.pos[1], 0.0), phase="descend")
        elif b == "takeoff":
            alt = self.guided_target[2] if self.guided_target else self.param("MIS_TAKEOFF_ALT")
            self.guided_target = (self.pos[0], self.pos[1], alt)
        elif b == "mission":
            self._start_mission()

    def _braking_point(self) -> tuple[float, float, float]:
        acc = self.limits()[0]
        vx, vy = self.vel[0], self.vel[1]
        v = math.hypot(vx, vy)
        d = v * v / (2 * acc) if acc > 0 else 0.0
        if v > 0.01:
            return (self.pos[0] + vx / v * d, self.pos[1] + vy / v * d, max(self.pos[2], 0.0))
        return (self.pos[0], self.pos[1], self.pos[2])

    # ------------------------------------------------------------------ arming
    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = None
            needs_position = self.fl.arm_needs_position_in_any_mode or self.mode.behaviour != "manual"
            if not (self.position_ok if needs_position else self.ekf_ready):
                reason = self.fl.text("no_position")
            elif self.arm_refusals_left > 0:
                # the health bits report a position before the arming checks accept it
                # (notes 7.5: health OK ~20 s before arming; 7.11: arm FAILED once)
                self.arm_refusals_left -= 1
                reason = self.fl.text("position_settling")
            elif not self.home_set:
                reason = "Arming denied: home position not set"
            elif self.battery_fraction < self._battery_low_fraction():
                reason = self.fl.text("battery_low")
            elif self.fl.checks_mode_at_arming:
                b = self.mode.behaviour
                if b in ("rtl", "land") or (
                        b == "mission" and not int(self.param("AUTO_OPTIONS")) & 1):
                    reason = self.fl.text("mode_not_armable", mode=self.mode.name)
            if reason:
                self.say(CRITICAL, reason)
                self.record("arm_refused", reason=reason)
                return self.fl.arm_refused_result
        self.armed = True
        self.flown_since_arming = False
        self.armed_since = self.t
        if self.takeoff_refusal_s > 0:  # seeded: a client cannot count on an exact time
            self.takeoff_refused_until = self.t + self.takeoff_refusal_s * \
                self.rng_refusal.uniform(0.75, 1.25)
        self.landed_since = self.t
        if self.fl.sets_home_on_arming:
            self._set_home(self.pos[0], self.pos[1], self.pos[2], announce=False)
        self.record("armed", armed=True, **self.where())
        self.say(INFO, self.fl.text("armed"))
        if self.mode.behaviour == "mission":
            self._start_mission()
        return ACCEPTED

    def disarm(self, force: bool = False, reason: str = "command") -> int:
        if not self.armed:
            return ACCEPTED
        if self.airborne and not force:
            self.say(CRITICAL, "Disarming denied: not landed")
            return self.fl.refused_result
        self.armed = False
        self.record("armed", armed=False, reason=reason, **self.where())
        if reason == "preflight inaction":
            self.say(INFO, self.fl.preflight_disarm_text)
        else:
            self.say(INFO, self.fl.text("disarmed", reason=reason))
        if self.airborne:  # forced in the air: falls
            self.setpoint = None
        self.guided_target = None
        if self.fl.resets_mission_on_disarm and self.mission_state in (MS_COMPLETE, MS_PAUSED, MS_ACTIVE):
            self.cur = 0
            self.active = None
            self.mission_state = MS_NOT_STARTED if self.store.items(M.MISSION) else MS_NO_MISSION
            self._mission_current_changed()
        return ACCEPTED

    def _battery_low_fraction(self) -> float:
        return self.fl.quantity("battery_critical", self.param)

    def _set_home(self, x: float, y: float, z: float, announce: bool = True) -> None:
        lat, lon = self.lat_lon(x, y)
        self.home_xyz = (x, y, z)
        self.home_lat, self.home_lon, self.home_alt = lat, lon, self.cfg.home[2] + z
        self.home_set = True
        if self.fl.checks_mission and self.store.items(M.MISSION):
            self._schedule_mission_check()  # PX4 checks the mission again on every home change
        self.outbox.append(Outgoing("home"))
        self.record("home", lat=lat, lon=lon, alt_amsl=self.home_alt)
        if announce:
            self.say(INFO, "home set")

    # ------------------------------------------------------------------ commands
    def takeoff(self, alt_param7: float) -> int:
        """MAV_CMD_NAV_TAKEOFF as a command (not a mission item)."""
        if not self.armed:
            self.say(CRITICAL, "Takeoff denied: disarmed")
            return self.fl.refused_result
        if self.t < self.takeoff_refused_until and not self.airborne:
            # an injected fault (--takeoff-refusal-s), refused without a word like ArduCopter's
            self.record("takeoff_refused", reason="just armed (injected)",
                        armed_for=round(self.t - self.armed_since, 2))
            return FAILED
        if not self.fl.takeoff_needs_user_takeoff_mode:
            alt = (alt_param7 - self.home_alt if math.isfinite(alt_param7)
                   else self.param("MIS_TAKEOFF_ALT"))
            alt = max(alt, 1.0)
            self.guided_target = (self.pos[0], self.pos[1], alt)
            self.mode = self.fl.mode(self.fl.takeoff_mode)
            self.record("mode", mode=self.mode.name, previous="", reason="takeoff command")
            return ACCEPTED
        if self.mode.behaviour not in ("guided", "hold"):
            # Mode::do_user_takeoff_U_m: no user take-off in this mode, refused without a word
            self.record("takeoff_refused", reason=f"mode {self.mode.name} has no user take-off")
            return FAILED
        if self.airborne:
            return FAILED
        alt = alt_param7 if math.isfinite(alt_param7) and alt_param7 > 0 else 1.0
        self.guided_target = (self.pos[0], self.pos[1], alt)
        self.setpoint = self.guided_target
        self.record("takeoff", target_alt=alt)
        return ACCEPTED

    def reposition(self, x: float, y: float, z: float, speed: float, change_mode: bool) -> int:
        if self.fence_enforced() and any(
                z_.kind == "exclusion" and z_.contains(x, y) for z_ in self.fence):
            self.say(CRITICAL, "Reposition denied: target inside a fence exclusion zone")
            return DENIED
        if speed > 0:
            self.speed_override = speed
        if self.fl.reposition_in_hold_mode:
            if not self.airborne:
                return DENIED
            if self.mode.name != self.fl.hold_mode:
                self.set_mode(self.fl.mode(self.fl.hold_mode), "reposition")
            self.setpoint = (x, y, z)
            return ACCEPTED
        if self.mode.behaviour != "guided":
            if not change_mode:
                return DENIED
            self.set_mode(self.fl.mode(self.fl.guided_mode), "reposition")
        self.guided_target = (x, y, z)
        return ACCEPTED

    def set_guided_position(self, x: float, y: float, z: float) -> bool:
        if self.mode.behaviour != "guided" or not self.airborne:
            return False
        self.guided_target = (x, y, z)
        return True

    def pause_continue(self, resume: bool) -> int:
        if self.fl.pauses_by_mode:
            target = self.fl.mission_mode if resume else self.fl.hold_mode
            return self.set_mode(self.fl.mode(target), "pause/continue")
        if self.mode.behaviour != "mission":
            return FAILED
        self.paused = not resume
        if self.paused:
            self.setpoint = self._braking_point()
        self.mission_state = MS_PAUSED if self.paused else MS_ACTIVE
        self._mission_current_changed()
        return ACCEPTED

    def change_speed(self, speed: float) -> int:
        if speed > 0:
            self.speed_override = speed
            self.record("speed", speed=speed)
        elif speed == -2:  # "return to default"
            self.speed_override = None
        return ACCEPTED

    def mission_start(self, first: float = 0.0) -> int:
        if not self.mission_valid:
            # Commander.cpp VEHICLE_CMD_MISSION_START with auto_mission_missing
            self.say(CRITICAL, "Mission start denied! No valid mission")
            return DENIED
        mode = self.fl.mode(self.fl.mission_mode)
        result = self.set_mode(mode, "mission start")
        if result == ACCEPTED and self.mode.behaviour == "mission" and \
                self.mission_state in (MS_NOT_STARTED, MS_PAUSED, MS_COMPLETE) and \
                self.active is None:
            self._start_mission()
        return result

    def set_current(self, seq: int) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT."""
        plan = self.store.items(M.MISSION)
        if seq < 0:
            seq = self.cur
        if seq >= len(plan):
            self.say(WARNING, f"Mission set current: invalid sequence {seq}")
            return FAILED
        if self.fl.home_is_item0 and seq == 0:
            seq = 1 if len(plan) > 1 else 0
        self.cur = seq
        self.jump_counts.clear()
        self.record("set_current", seq=seq)
        if self.mode.behaviour == "mission" and (self.airborne or self.armed):
            self.mission_state = MS_ACTIVE
            self._begin_item(seq)
        else:
            self.active = None
            if self.mission_state in (MS_COMPLETE, MS_NO_MISSION):
                self.mission_state = MS_NOT_STARTED
        self._mission_current_changed(force=True)
        return ACCEPTED

    def land(self) -> int:
        return self.set_mode(self.fl.mode(self.fl.land_mode), "land command")

    def reboot(self) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN on the ground: a fresh boot that keeps the plans
        (ArduPilot's EEPROM, PX4's dataman) and the parameters; the estimate starts again."""
        if self.armed:
            self.say(CRITICAL, self.fl.text("reboot_armed"))
            return self.fl.refused_result
        self.boot_at = self.t
        self.record("reboot", **self.where())
        self.mode = self.fl.mode(self.fl.boot_mode)
        self.ekf_ready = self.position_ready = False
        self.next_prearm_text = self.t
        self.home_set = False
        self.arm_refusals_left = self.arm_refusals
        self.takeoff_refused_until = 0.0
        self.active = self.rtl = self.roi = None
        self.setpoint = self.guided_target = self.speed_override = None
        self.paused = False
        self.jump_counts.clear()
        self.camera = Camera()
        self.in_breach = False
        self.cur = 1 if self.fl.home_is_item0 else 0
        self.mission_state = MS_NOT_STARTED if self.store.items(M.MISSION) else MS_NO_MISSION
        self._mission_current_changed(force=True)
        return ACCEPTED

    def return_to_launch(self) -> int:
        return self.set_mode(self.fl.mode(self.fl.rtl_mode), "rtl command")

    def hold(self) -> int:
        return self.set_mode(self.fl.mode(self.fl.hold_mode), "hold command")

    # camera, payload, roi -------------------------------------------------------------------
    def take_photo(self, source: str) -> None:
        self.camera.photos += 1
        self.record("photo", n=self.camera.photos, source=source, **self.where())

    def image_start(self, interval: float, count: int, source: str) -> None:
        if interval <= 0 or count == 1:
            self.take_photo(source)
            self.camera.interval_s = 0.0
            return
        self.camera.interval_s = interval
        self.camera.remaining = count
        self.take_photo(source)
        if self.camera.remaining:
            self.camera.remaining -= 1
        self.camera.next_at = self.t + interval

    def image_stop(self) -> None:
        self.camera.interval_s = 0.0
        self.camera.trigger_dist = 0.0

    def video(self, on: bool, source: str) -> None:
        self.camera.video = on
        self.record("video", state="start" if on else "stop", source=source, **self.where())

    def gripper(self, action: int, source: str) -> None:
        if action == 0:
            self.record("drop", by="gripper", source=source, **self.where())
        else:
            self.record("grab", source=source, **self.where())

    def servo(self, number: int, pwm: float, source: str) -> None:
        self.record("servo", servo=number, pwm=pwm, source=source, **self.where())

    def set_roi(self, lat: float | None, lon: float | None, alt: float = 0.0) -> None:
        if lat is None or lon is None:
            self.roi = None
            self.record("roi", roi=None)
            return
        x, y = self.local_xy(lat, lon)
        self.roi = (x, y, alt)
        self.record("roi", roi=[lat, lon, alt])

    def do_command_effect(self, command: int, p: tuple, source: str) -> int | None:
        """Effects shared by commands and mission DO items; None when not one of them."""
        if command == M.DO_CHANGE_SPEED:
            return self.change_speed(p[1])
        if command == M.IMAGE_START_CAPTURE:
            self.image_start(p[1], ip(p[2]), source)
            return ACCEPTED
        if command == M.IMAGE_STOP_CAPTURE:
            self.image_stop()
            return ACCEPTED
        if command == M.DO_DIGICAM_CONTROL:
            if ip(p[4]) == 1:
                self.take_photo(source)
            return ACCEPTED
        if command == M.DO_SET_CAM_TRIGG_DIST:
            self.camera.trigger_dist = max(p[0], 0.0)
            self.camera.last_trigger_xy = (self.pos[0], self.pos[1])
            if ip(p[2]) == 1 and p[0] > 0:
                self.take_photo(source)
            return ACCEPTED
        if command == M.DO_SET_CAM_TRIGG_INTERVAL:
            if p[0] > 0:
                self.image_start(p[0] / 1000.0, 0, source)
            else:
                self.image_stop()
            return ACCEPTED
        if command == M.VIDEO_START_CAPTURE:
            self.video(True, source)
            return ACCEPTED
        if command == M.VIDEO_STOP_CAPTURE:
            self.video(False, source)
            return ACCEPTED
        if command == M.DO_GRIPPER:
            self.gripper(ip(p[1]), source)
            return ACCEPTED
        if command == M.DO_SET_SERVO:
            self.servo(ip(p[0]), p[1], source)
            return ACCEPTED
        if command == M.DO_SET_ROI_NONE:
            self.set_roi(None, None)
            return ACCEPTED
        if command in (M.DO_MOUNT_CONTROL, M.CONDITION_YAW, M.DO_LAND_START):
            return ACCEPTED
        return None

    # ------------------------------------------------------------------ plans
    def on_upload_begin(self, mission_type: int, count: int) -> None:
        self.store.begin_upload(mission_type, count)

    def on_upload_item(self, item: M.MissionItem) -> None:
        self.store.write_item(item)

    def on_upload_done(self, mission_type: int, items: list[M.MissionItem], marked: int) -> None:
        """A complete, accepted upload (both flavours end up holding exactly ``items``)."""
        old_id = self.store.opaque_id(mission_type)
        self.store.commit(mission_type, items)
        if mission_type == M.FENCE:
            self._build_fence()
        if mission_type != M.MISSION:
            return
        changed = old_id != self.store.opaque_id(mission_type)
        if not items:
            self._mission_cleared()
            return
        if self.fl.checks_mission:
            self._schedule_mission_check()
        if self.fl.atomic_upload:
            # swapped whole: the vehicle starts the new plan at the marked item (PX4 mavlink_mission.cpp)
            if not changed:
                return
            seq = marked if marked >= 0 else min(max(self.cur, 0), len(items) - 1)
            self.cur = seq
            self.jump_counts.clear()
            if self.mode.behaviour == "mission" and self.mission_state == MS_ACTIVE:
                self._begin_item(seq)
            else:
                self.active = None
                self.mission_state = MS_NOT_STARTED
            self._mission_current_changed(force=True)
        else:
            # ArduPilot: the running command carries on; the index now points into the new plan
            if self.mission_state in (MS_NO_MISSION,):
                self.mission_state = MS_NOT_STARTED
                self.cur = 1
            self._mission_current_changed(force=True)

    def on_upload_failed(self, mission_type: int) -> None:
        if mission_type == M.FENCE:
            self._build_fence()
        if mission_type == M.MISSION and not self.store.items(M.MISSION):
            self._mission_cleared()
        self._mission_current_changed(force=True)

    def clear(self, mission_type: int) -> int:
        if (self.fl.clear_denied_in_auto and mission_type in (M.MISSION, M.ALL)
                and self.mode.behaviour == "mission" and self.armed):
            self.say(WARNING, "Mission clear denied: in AUTO")
            return M.DENIED
        self.store.clear(mission_type)
        if mission_type in (M.FENCE, M.ALL):
            self._build_fence()
        if mission_type in (M.MISSION, M.ALL):
            self._mission_cleared()
        return M.ACCEPTED

    def _mission_cleared(self) -> None:
        self.cur = 1 if self.fl.home_is_item0 else 0
        self.active = None
        self.mission_state = MS_NO_MISSION
        if self.mode.behaviour == "mission" and self.airborne and self.fl.holds_by_mode_after_mission:
            self.set_mode(self.fl.mode(self.fl.hold_mode), "mission cleared")
        elif self.mode.behaviour == "mission" and self.airborne:
            self.setpoint = self._braking_point()
        self._mission_current_changed(force=True)

    def _build_fence(self) -> None:
        zones: list[FenceZone] = []
        items = self.store.items(M.FENCE)
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (M.FENCE_POLY_INCLUSION, M.FENCE_POLY_EXCLUSION):
                n = max(int(it.param1), 1)
                poly = [self.local_xy(v.lat, v.lon) for v in items[i:i + n]]
                if len(poly) >= 3:
                    kind = "exclusion" if it.command == M.FENCE_POLY_EXCLUSION else "inclusion"
                    zones.append(FenceZone(kind, polygon=poly))
                i += n
                continue
            if it.command in (M.FENCE_CIRCLE_INCLUSION, M.FENCE_CIRCLE_EXCLUSION):
                cx, cy = self.local_xy(it.lat, it.lon)
                kind = "exclusion" if it.command == M.FENCE_CIRCLE_EXCLUSION else "inclusion"
                zones.append(FenceZone(kind, circle=(cx, cy, it.param1)))
            i += 1
        self.fence = zones
        self.in_breach = False
        self.record("fence_loaded", zones=[
            {"kind": z.kind, "polygon": z.polygon, "circle": z.circle} for z in zones])

    def fence_enforced(self) -> bool:
        """A breach does something (more than a warning or a report)."""
        return self.fl.fence_action(self.param) not in ("none", "warn", "report")

    # ------------------------------------------------------------------ PX4's mission check
    def _schedule_mission_check(self) -> None:
        """PX4 checks at once when it can (MissionBase::onMissionUpdate); --px4-mission-check makes
        it wait, as it does for a valid home and a loaded geofence."""
        if self.cfg.mission_check_s <= 0:
            self._run_mission_check()
            return
        self.mission_valid = False
        self.mission_check_at = self.t + self.cfg.mission_check_s
        self._mission_current_changed(force=True)

    def _run_mission_check(self) -> None:
        """PX4's MissionFeasibility, the checks a multicopter mission of ours can meet (their words
        from FeasibilityChecker.cpp); the mission is valid until a later upload or home change."""
        self.mission_check_at = None
        if not self.home_set:
            # canRunMissionFeasibility: no home yet, no check; setting the home checks it
            self.mission_valid = False
            self._mission_current_changed(force=True)
            return
        problem = self.mission_problem(self.store.items(M.MISSION))
        self.mission_valid = problem is None
        self.record("mission_check", valid=self.mission_valid, problem=problem)
        if problem is not None:
            self.say(CRITICAL, problem)
            if self.mode.behaviour == "mission" and self.airborne:
                # mission_base.cpp update_mission; measured on PX4 SITL: MISSION_CURRENT NO_MISSION and
                # the heartbeat in AUTO.LOITER right after an in-flight upload it refused.
                self.say(CRITICAL, "No valid mission available, loitering")
                self.set_mode(self.fl.mode(self.fl.hold_mode), "no valid mission")
        self._mission_current_changed(force=True)

    def mission_problem(self, plan: list[M.MissionItem]) -> str | None:
        found_position = False
        for item in plan:
            positional = item.command in M.POSITIONAL or item.command == M.NAV_TAKEOFF
            if item.command == M.NAV_TAKEOFF:
                if found_position:
                    return "Mission rejected: takeoff not first waypoint item"
                if item.frame in M.RELATIVE_FRAMES and item.z <= 0:
                    return "Mission rejected: Takeoff altitude below home altitude!"
            if positional and not found_position and item.frame != M.FRAME_MISSION:
                found_position = True
                x, y, _ = self.item_target(item)
                far = math.hypot(x - self.home_xyz[0], y - self.home_xyz[1])
                if far >= self.param("MIS_DIST_1WP") > 0:
                    return f"First waypoint far away from home: {int(far)}m. Correct mission loaded?"
        return None

    def _repeat_reached(self) -> None:
        """PX4 sends MISSION_ITEM_REACHED again, once a second, ``Flavour.reached_repeats`` times."""
        if self._reached_again is None or self.t < self._reached_again[2]:
            return
        seq, left, _ = self._reached_again
        self.outbox.append(Outgoing("item_reached", (seq,)))
        self._reached_again = (seq, left - 1, self.t + 1.0) if left > 1 else None

    # ------------------------------------------------------------------ mission execution
    def _mission_current_changed(self, force: bool = False) -> None:
        key = (self.cur, self.mission_state)
        if force or key != self._last_mission_current:
            self._last_mission_current = key
            self.outbox.append(Outgoing("mission_current"))
            self.record("mission_current", seq=self.cur, state=self.mission_state)

    def _start_mission(self) -> None:
        plan = self.store.items(M.MISSION)
        first = 1 if self.fl.home_is_item0 else 0
        if len(plan) <= first:
            return
        if self.mission_state == MS_COMPLETE or self.cur >= len(plan):
            self.cur = first
            self.jump_counts.clear()
        self.cur = max(self.cur, first)
        self.mission_state = MS_ACTIVE
        self._mission_current_changed()
        if not self.armed:
            self.active = None
            return
        self._begin_item(self.cur)

    def _begin_item(self, seq: int) -> None:
        """Make ``seq`` current; DO items run at once, a nav item becomes :attr:`active`.

        The leg to it starts at the nav item just reached (the autopilot goes on along the mission),
        else where the vehicle is: after a start, a new current item or an upload in flight both
        autopilots fly to the item from their position (PX4: the triplet's previous setpoint is
        invalid; ArduPilot AC_WPNav: the origin is the stopping point)."""
        origin, self._leg_origin = self._leg_origin, None
        plan = self.store.items(M.MISSION)
        for _ in range(len(plan) + 1):
            if seq >= len(plan):
                self._mission_complete()
                return
            self.cur = seq
            self._mission_current_changed()
            item = plan[seq]
            if item.command in M.NAV_COMMANDS:
                self._end_of_block()
                self.active = self._make_active(item)
                self.active.origin = origin or (self.pos[0], self.pos[1])
                if not self.airborne and item.command != M.NAV_TAKEOFF and \
                        self.fl.implicit_takeoff:
                    alt = max(self.param("MIS_TAKEOFF_ALT"), self.active.target[2])
                    self.active = Active(seq, M.NAV_TAKEOFF, (self.pos[0], self.pos[1], alt),
                                         implicit=True)
                return
            self._run_do_item(item)
            if item.command == M.DO_JUMP:
                target = int(item.param1)
                repeats = int(item.param2)
                done = self.jump_counts.get(seq, 0)
                if repeats < 0 or done < repeats:
                    self.jump_counts[seq] = done + 1
                    self._reached(item)
                    seq = target
                    continue
            self._reached(item)
            seq += 1
        self._mission_complete()

    def _run_do_item(self, item: M.MissionItem) -> None:
        p = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        source = f"mission:{item.seq}"
        if item.command == M.DO_SET_ROI_LOCATION:
            x, y, z = self.item_target(item)
            self.set_roi(item.lat, item.lon, z)
        elif item.command == M.DO_SET_HOME:
            if item.param1 == 1 or (item.x == 0 and item.y == 0):
                self._set_home(self.pos[0], self.pos[1], 0.0)
            else:
                x, y, _ = self.item_target(item)
                self._set_home(x, y, 0.0)
        elif item.command == M.IMAGE_START_CAPTURE:
            self.image_start(item.param2, int(item.param3), source)
        elif item.command not in (M.DO_JUMP, M.CONDITION_DELAY, M.CONDITION_DISTANCE):
            self.do_command_effect(item.command, p, source)

    def _make_active(self, item: M.MissionItem) -> Active:
        c = item.command
        radius = self.acceptance_radius()
        hold = 0.0
        if c == M.NAV_WAYPOINT:
            hold = max(item.param1, 0.0)
            if item.param2 > 0:
                radius = item.param2
        elif c == M.NAV_LOITER_TIME:
            hold = max(item.param1, 0.0)
        elif c == M.NAV_LOITER_TURNS:
            r = abs(item.param3) or 10.0
            hold = abs(item.param1) * 2 * math.pi * r / max(self.cruise_speed(), 1.0)
        elif c == M.NAV_DELAY:
            hold = max(item.param1, 0.0)
        if c == M.NAV_TAKEOFF:
            tz = self.item_target(item)[2]
            target = (self.pos[0], self.pos[1], max(tz, 1.0))
        elif c in (M.NAV_RETURN_TO_LAUNCH,):
            return Active(item.seq, c, self.home_xyz, phase="climb")
        elif c == M.NAV_DELAY:
            target = (self.pos[0], self.pos[1], self.pos[2])
        elif c == M.NAV_LAND:
            x, y, _ = self.item_target(item)
            return Active(item.seq, c, (x, y, 0.0), phase="approach")
        else:
            target = self.item_target(item)
        return Active(item.seq, c, target, hold_s=hold, radius=radius)

    def _reached(self, item_or_seq) -> None:
        """An item is done: the trace records it (ground truth); MISSION_ITEM_REACHED goes out as the
        flavour numbers it (``Flavour.reached_numbering``): "nav" now, for navigation items only;
        "block" once the DO items after a navigation item have run, with the last one's number."""
        seq = item_or_seq if isinstance(item_or_seq, int) else item_or_seq.seq
        plan = self.store.items(M.MISSION)
        command = plan[seq].command if seq < len(plan) else None
        self.record("item_reached", seq=seq, command=command, **self.where())
        if self.fl.reached_numbering == "block":
            self._block_reached = seq
        elif command in M.NAV_COMMANDS or command is None:
            self._send_reached(seq)

    def _end_of_block(self) -> None:
        if self._block_reached is not None:
            self._send_reached(self._block_reached)
            self._block_reached = None

    def _send_reached(self, seq: int) -> None:
        self.outbox.append(Outgoing("item_reached", (seq,)))
        if self.fl.reached_repeats:
            self._reached_again = (seq, self.fl.reached_repeats, self.t + 1.0)

    def _mission_complete(self) -> None:
        self._end_of_block()
        plan = self.store.items(M.MISSION)
        self.active = None
        self.cur = max(len(plan) - 1, 0)
        self.mission_state = MS_COMPLETE
        self._mission_current_changed()
        self.record("mission_complete")
        self.say(INFO, self.fl.text("mission_finished"))
        if self.airborne:
            self.setpoint = self._braking_point()
            if self.fl.holds_by_mode_after_mission:
                self.set_mode(self.fl.mode(self.fl.hold_mode), "mission finished")

    def _update_mission(self) -> None:
        if self.mission_state != MS_ACTIVE or not self.armed or self.paused:
            return
        a = self.active
        if a is None:
            self._begin_item(self.cur)
            return
        if a.command == M.NAV_TAKEOFF:
            if not self.airborne and self.fl.auto_takeoff_waits_for_throttle and \
                    not int(self.param("AUTO_OPTIONS")) & 2:
                self.setpoint = None  # ArduPilot waits for the throttle: it sits
                return
            self.setpoint = a.target
            if self.pos[2] >= a.target[2] - 0.5:
                if a.implicit:
                    self.active = None
                    self._begin_item(a.seq)
                else:
                    self._item_done(a)
            return
        if a.command in (M.NAV_RETURN_TO_LAUNCH, M.NAV_LAND):
            if self._fly_return_or_land(a):
                self._item_done(a)
            return
        self.setpoint = a.target
        self.aim = self._crossing_point(a)
        if a.command == M.NAV_LOITER_UNLIM:
            return
        dxy = math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1])
        if a.arrived_at is None:
            if a.command == M.NAV_DELAY or (dxy <= a.radius and abs(self.pos[2] - a.target[2]) < 1.0):
                a.arrived_at = self.t
            else:
                return
        if self.t - a.arrived_at >= a.hold_s:
            self._item_done(a)

    def _crossing_point(self, a: Active) -> tuple[float, float] | None:
        """Where the vehicle heads on the leg to ``a`` (its speed still comes from the distance to
        the item): a point on the line from the leg's origin to the item, 5 m (or the acceptance
        radius) ahead, so that after a turn or a gust the vehicle comes back to the line it was
        planned on instead of pursuing the item from wherever it drifted to.

        PX4 (PositionSmoothing::_getCrossingPoint/_getL1Point, multicopter AUTO.MISSION) does this
        only while "turning": speed > 0.2 m/s, more than 10 degrees (cos 0.98) between the velocity
        and the direction to the item, outside its acceptance radius; else it aims at the item.
        ArduPilot (AC_WPNav's S-curve) moves its position target along the origin-destination line
        all the way: modelled as the same look-ahead point at all times.
        """
        if a.origin is None:
            return None
        px, py = self.pos[0], self.pos[1]
        tx, ty = a.target[0], a.target[1]
        to_x, to_y = tx - px, ty - py
        dist = math.hypot(to_x, to_y)
        if dist <= a.radius:
            return None
        if self.fl.aims_at_line_only_while_turning:
            speed = math.hypot(self.vel[0], self.vel[1])
            if speed <= 0.2 or (self.vel[0] * to_x + self.vel[1] * to_y) / (speed * dist) >= 0.98:
                return None
        ox, oy = a.origin
        length = math.hypot(tx - ox, ty - oy)
        if length < 1e-6:
            return None
        ux, uy = (tx - ox) / length, (ty - oy) / length
        along = (px - ox) * ux + (py - oy) * uy
        if along >= length:
            return None  # past the item: straight at it
        cx, cy = ox + ux * along, oy + uy * along
        crosstrack = math.hypot(cx - px, cy - py)
        l1 = max(a.radius, 5.0)
        ahead = math.sqrt(l1 * l1 - crosstrack * crosstrack) if l1 > crosstrack else 0.0
        return (cx + ux * ahead, cy + uy * ahead)

    def _item_done(self, a: Active) -> None:
        self._reached(a.seq)
        plan = self.store.items(M.MISSION)
        if self.fl.honours_autocontinue and a.seq < len(plan) and not plan[a.seq].autocontinue:
            self.active = Active(a.seq, M.NAV_LOITER_UNLIM, (self.pos[0], self.pos[1], self.pos[2]))
            return
        if a.command == M.NAV_LAND or (a.command == M.NAV_RETURN_TO_LAUNCH and not self.airborne):
            self.active = None
            self._mission_complete()
            return
        self.active = None
        self._leg_origin = (a.target[0], a.target[1])
        self._begin_item(a.seq + 1)

    def _fly_return_or_land(self, a: Active) -> bool:
        """Drive RTL (climb, return, descend) or LAND phases; True once landed."""
        if a.phase == "climb":
            if not self.airborne:
                return True
            alt = max(self.pos[2], self.rtl_altitude())
            self.setpoint = (self.pos[0], self.pos[1], alt)
            if self.pos[2] >= alt - 0.5:
                a.phase = "return"
                a.target = (self.home_xyz[0], self.home_xyz[1], alt)
        if a.phase == "return":
            self.setpoint = a.target
            if math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1]) < 1.0:
                a.phase = "descend"
        if a.phase == "approach":
            self.setpoint = (a.target[0], a.target[1], self.pos[2])
            if math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1]) < 1.0:
                a.phase = "descend"
        if a.phase == "descend":
            self.setpoint = (self.setpoint or self.pos)[0:2] + (-1.0,)  # type: ignore[operator]
            if not self.airborne:
                return True
        return False

    # ------------------------------------------------------------------ the tick
    def step(self, dt: float) -> None:
        self.t += dt
        if not self.ekf_ready and not self.armed and self.t >= self.next_prearm_text \
                and self.fl.prearm_text_period_s > 0:
            self.next_prearm_text = self.t + self.fl.prearm_text_period_s
            self.say(CRITICAL, self.fl.text("prearm"))
        if not self.ekf_ready and self.since_boot >= self.ekf_delay:
            self.ekf_ready = True
            if self.fl.origin_text:
                self.say(INFO, self.fl.origin_text)
            if not self.home_set:
                self._set_home(self.pos[0], self.pos[1], 0.0)
        if self.ekf_ready and not self.position_ready and self.since_boot >= self.ekf_delay + self.position_lag:
            self.position_ready = True
            self.say(INFO, self.fl.position_text)
        if self.mission_check_at is not None and self.t >= self.mission_check_at:
            self._run_mission_check()
        self._repeat_reached()
        self._behave()
        self._physics(dt)
        self._ground_logic()
        self._check_fence()
        self._battery(dt)
        self._camera()
        self._gps_noise(dt)
        if self.t >= self._next_track:
            self._next_track = self.t + 1.0 / self.cfg.trace_hz
            self.trace_sample()

    def trace_sample(self) -> None:
        speed = math.sqrt(sum(v * v for v in self.vel))
        self.record("track", **self.where(), vz=round(self.vel[2], 2), speed=round(speed, 2),
                    mode=self.mode.name, armed=self.armed, landed=self.landed,
                    battery_wh=round(self.battery_wh, 4))

    def _behave(self) -> None:
        self.aim = None  # set again below while a mission leg is flown
        b = self.mode.behaviour
        if not self.armed:
            self.setpoint = None
            return
        if b == "mission":
            if self.paused:
                return
            self._update_mission()
        elif b in ("guided", "takeoff"):
            if self.guided_target is not None:
                self.setpoint = self.guided_target
            if b == "takeoff" and self.guided_target and \
                    self.pos[2] >= self.guided_target[2] - 0.3:
                self.set_mode(self.fl.mode(self.fl.hold_mode), "takeoff complete")
                self.setpoint = self.guided_target
        elif b in ("rtl", "land"):
            if self.rtl is None:
                self._enter_behaviour(self.mode)
            if self.rtl is not None:
                self._fly_return_or_land(self.rtl)
        # hold / manual keep their setpoint

    def _physics(self, dt: float) -> None:
        acc_max, climb, descent, land_speed = self.limits()
        self._update_gust(dt)
        if not self.armed or self.setpoint is None:
            if self.airborne and not self.armed:  # free fall with drag
                self.vel[2] = max(self.vel[2] - G * dt, -15.0)
                self.vel[0] *= 0.98
                self.vel[1] *= 0.98
            elif self.airborne:  # armed, nothing to do: hover
                self.setpoint = (self.pos[0], self.pos[1], self.pos[2])
            else:
                self.vel = [0.0, 0.0, 0.0]
                self.acc = [0.0, 0.0, 0.0]
                return
        if self.setpoint is not None and self.armed:
            sx, sy, sz = self.setpoint
            dx, dy = sx - self.pos[0], sy - self.pos[1]
            dist = math.hypot(dx, dy)
            vmax = self.cruise_speed()
            if self.mode.behaviour == "guided" or self.mode.name == self.fl.hold_mode:
                vmax = self.speed_override or vmax
            vdes = min(vmax, math.sqrt(2 * acc_max * dist * 0.8), 1.5 * dist)
            vdx, vdy = (dx / dist * vdes, dy / dist * vdes) if dist > 1e-6 else (0.0, 0.0)
            if self.aim is not None:  # the direction from mission guidance, the speed as above
                hx, hy = self.aim[0] - self.pos[0], self.aim[1] - self.pos[1]
                heading = math.hypot(hx, hy)
                if heading > 1e-6:
                    vdx, vdy = hx / heading * vdes, hy / heading * vdes
            dz = sz - self.pos[2]
            if sz < 0:  # landing: descend to the ground
                vdz = -descent if self.pos[2] > LAND_ALT_LOW else -land_speed
            else:
                vdz = max(-descent, min(climb, 1.5 * dz))
            ax, ay = (vdx - self.vel[0]) / 0.5, (vdy - self.vel[1]) / 0.5
            a = math.hypot(ax, ay)
            if a > acc_max:
                ax, ay = ax / a * acc_max, ay / a * acc_max
            az = max(-3.0, min(3.0, (vdz - self.vel[2]) / 0.3))
            if self.airborne:  # gusts push the airframe; the controller fights back
                ax += 0.4 * self.gust[0]
                ay += 0.4 * self.gust[1]
            self.acc = [ax, ay, az]
            self.vel[0] += ax * dt
            self.vel[1] += ay * dt
            self.vel[2] += az * dt
            if not self.airborne and self.vel[2] <= 0:
                self.vel = [0.0, 0.0, 0.0]
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        if self.pos[2] <= 0.0:
            self.pos[2] = 0.0
            if self.vel[2] < 0:
                self.vel = [0.0, 0.0, 0.0]
        speed_xy = math.hypot(self.vel[0], self.vel[1])
        if self.roi is not None:
            self.yaw = math.atan2(self.roi[0] - self.pos[0], self.roi[1] - self.pos[1])
        elif speed_xy > 0.5:
            self.yaw = math.atan2(self.vel[0], self.vel[1])

    def _update_gust(self, dt: float) -> None:
        if self.gust_sigma <= 0:
            return
        tau = 3.0
        k = math.sqrt(2 * dt / tau) * self.gust_sigma
        for i in range(2):
            self.gust[i] += -self.gust[i] * dt / tau + k * self.rng_wind.gauss(0.0, 1.0)

    def _ground_logic(self) -> None:
        was = self.landed
        if self.pos[2] <= 0.05 and self.vel[2] <= 0.05:
            if was != ON_GROUND and (self.setpoint is None or self.setpoint[2] <= 0.3 or not self.armed):
                self.landed = ON_GROUND
                self.landed_since = self.t
                self.record("landed", **self.where())
        elif self.pos[2] > 0.3:
            if was == ON_GROUND:
                self.flown_since_arming = True
                self.takeoff_t = self.t
                self.record("takeoff_started", **self.where())
            climbing = self.vel[2] > 0.3
            descending = self.setpoint is not None and self.setpoint[2] < 0 and self.vel[2] < -0.1
            self.landed = TAKEOFF if climbing and self.pos[2] < 3 else \
                LANDING if descending else IN_AIR
        if self.armed and self.landed == ON_GROUND:
            climb_intent = self.setpoint is not None and self.setpoint[2] > 0.3
            if climb_intent:
                self.landed_since = self.t
                return
            delay = self.fl.disarm_delay(self.param, self.flown_since_arming)
            if self.t - self.landed_since >= delay:
                self.disarm(reason="landing" if self.flown_since_arming else "preflight inaction")

    def _check_fence(self) -> None:
        if not self.fence or not self.armed:
            return
        x, y = self.pos[0], self.pos[1]
        breached = None
        inclusions = [z for z in self.fence if z.kind == "inclusion"]
        for i, z in enumerate(self.fence):
            if z.kind == "exclusion" and z.contains(x, y):
                breached = (i, z)
                break
        if breached is None and inclusions and not any(z.contains(x, y) for z in inclusions):
            breached = (self.fence.index(inclusions[0]), inclusions[0])
        if breached is None:
            self.in_breach = False
            return
        if self.in_breach:
            return
        self.in_breach = True
        action = self._fence_action()
        self.record("fence_breach", zone=breached[0], kind=breached[1].kind, action=action,
                    **self.where())
        self.say(CRITICAL, self.fl.text("fence_breached"))
        if action == "hold":
            self.set_mode(self.fl.mode(self.fl.hold_mode), "fence breach")
            self.setpoint = (self.pos[0], self.pos[1], self.pos[2])
        elif action == "rtl":
            self.set_mode(self.fl.mode(self.fl.rtl_mode), "fence breach")
        elif action == "land":
            self.set_mode(self.fl.mode(self.fl.land_mode), "fence breach")

    def _fence_action(self) -> str:
        return self.fl.fence_action(self.param)

    def _battery(self, dt: float) -> None:
        if self.cfg.battery_model == "px4-sitl":
            self._px4_sitl_battery(dt)
        if not self.armed:
            return
        air = math.hypot(self.vel[0] - self.wind[0] - self.gust[0],
                         self.vel[1] - self.wind[1] - self.gust[1])
        power = self.cfg.hover_power_w * (1 + 0.004 * air * air) + 20.0 * max(self.vel[2], 0.0)
        if not self.airborne:
            power *= 0.1
        self.battery_wh = max(0.0, self.battery_wh - power * dt / 3600.0)
        frac = self.battery_fraction
        warn = self.fl.battery_warning_fraction(self.param)
        if not self.battery_warned and frac < warn:
            self.battery_warned = True
            self.say(WARNING, f"Low battery: {frac * 100:.0f}% remaining")
        if not self.battery_failsafe and frac < self._battery_low_fraction() and self.airborne:
            self.battery_failsafe = True
            action = self.fl.battery_failsafe_action(self.param)
            self.record("battery_failsafe", remaining=round(frac, 3), action=action, **self.where())
            self.say(CRITICAL, "Battery failsafe: " + action)
            if action == "rtl":
                self.set_mode(self.fl.mode(self.fl.rtl_mode), "battery failsafe")
            elif action == "land":
                self.set_mode(self.fl.mode(self.fl.land_mode), "battery failsafe")

    def _px4_sitl_battery(self, dt: float) -> None:
        """PX4 SITL's battery_simulator (BatterySimulator.cpp): while armed the charge falls by
        dt / SIM_BAT_DRAIN, never below SIM_BAT_MIN_PCT; disarmed it is full again. Measured on PX4
        SITL with SIM_BAT_DRAIN 60: BATTERY_STATUS 100 % to 50 % in about 30 s after arming."""
        if not self.armed:
            self.sim_battery = 1.0
            return
        drain = max(self.param("SIM_BAT_DRAIN"), 1e-3)
        floor = min(max(self.param("SIM_BAT_MIN_PCT"), 0.0), 100.0) / 100.0
        self.sim_battery = max(floor, self.sim_battery - dt / drain)

    def _camera(self) -> None:
        cam = self.camera
        if cam.interval_s > 0 and self.t >= cam.next_at:
            self.take_photo("interval")
            cam.next_at = self.t + cam.interval_s
            if cam.remaining:
                cam.remaining -= 1
                if cam.remaining == 0:
                    cam.interval_s = 0.0
        if cam.trigger_dist > 0 and cam.last_trigger_xy is not None:
            if math.hypot(self.pos[0] - cam.last_trigger_xy[0],
                          self.pos[1] - cam.last_trigger_xy[1]) >= cam.trigger_dist:
                cam.last_trigger_xy = (self.pos[0], self.pos[1])
                self.take_photo("distance")

    def _gps_noise(self, dt: float) -> None:
        sigma = self.cfg.gps_noise_m
        if sigma <= 0:
            return
        tau = 5.0  # Gauss-Markov: GPS error wanders slowly rather than jumping every fix
        k = math.sqrt(2 * dt / tau)
        for i, s in enumerate((sigma, sigma, 1.5 * sigma)):
            self.gps_err[i] += -self.gps_err[i] * dt / tau + k * s * self.rng_gps.gauss(0.0, 1.0)

    # ------------------------------------------------------------------ what MAVLink reports
    def reported_position(self) -> tuple[float, float, float, float, float, float]:
        """(lat, lon, alt AMSL, rel alt, local x, local y) with GPS noise; truth stays exact."""
        x = self.pos[0] + self.gps_err[0]
        y = self.pos[1] + self.gps_err[1]
        z = self.pos[2] + self.gps_err[2]
        lat, lon = self.lat_lon(x, y)
        return lat, lon, self.cfg.home[2] + z, z - self.home_xyz[2], x, y

    def mission_current_fields(self) -> tuple[int, int, int]:
        plan = self.store.items(M.MISSION)
        state = self.mission_state if plan and self.mission_valid else MS_NO_MISSION
        return self.cur, self.fl.mission_current_total(len(plan)), state

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) from the horizontal acceleration (small-angle multicopter)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a_fwd = self.acc[0] * s + self.acc[1] * c
        a_right = self.acc[0] * c - self.acc[1] * s
        return math.atan2(a_right, G), -math.atan2(a_fwd, G), self.yaw

    def sensors_ok(self) -> bool:
        return self.ekf_ready


__all__ = ["ACCEPTED", "DENIED", "FAILED", "TEMPORARILY_REJECTED", "UNSUPPORTED", "Vehicle"]
