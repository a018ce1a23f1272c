"""The simulated multicopter: its flight modes, arming, commands and failsafes, and the tick that
drives it all. Its other parts are mixins along their seams: :mod:`.executor` (plans and flying
them), :mod:`.physics` (motion, battery, GPS noise); :mod:`.state` holds the vocabulary they share.

Pure and synchronous. Time only moves through :meth:`Vehicle.step` (simulated seconds), the
random streams are seeded from the config, and everything the outside must hear about
(STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT changes, HOME_POSITION changes) is queued in
:attr:`Vehicle.outbox` for the server to send. Ground truth goes to the trace.

Local frame: x east, y north, z up, metres about the boot home; the ground is flat at z = 0.
"""

from __future__ import annotations

import math
import random

from . import missions as M
from .config import SimConfig
from .executor import MissionExecutor
from .flavour import ACCEPTED, DENIED, FAILED, TEMPORARILY_REJECTED, UNSUPPORTED, Flavour, Mode
from .geo import ip, to_global, to_local
from .physics import Physics
from .state import (  # noqa: F401 (the vehicle's vocabulary, imported from here by the server and tests)
    CRITICAL,
    ERROR_SEV,
    IN_AIR,
    INFO,
    LAND_ALT_LOW,
    LANDING,
    MS_ACTIVE,
    MS_COMPLETE,
    MS_NO_MISSION,
    MS_NOT_STARTED,
    MS_PAUSED,
    NOTICE,
    ON_GROUND,
    SAG_RECOVERY_S,
    TAKEOFF,
    WARNING,
    Active,
    Camera,
    FenceZone,
    G,
    Outgoing,
)
from .trace import Trace


class Vehicle(MissionExecutor, Physics):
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
        """A photo: where, the vehicle's attitude (roll, pitch, yaw degrees), and the ground the
        nadir camera saw (its gimbal holds it level: a rectangle of the field of view at the height
        above home, long side across the heading), as local (x, y) corners."""
        self.camera.photos += 1
        roll, pitch, yaw = self.attitude()
        height = max(self.pos[2], 0.0)
        across, along = (2.0 * height * math.tan(math.radians(f) / 2.0) for f in self.cfg.camera_fov_deg)
        ex, ey = math.cos(yaw), -math.sin(yaw)  # across the heading (yaw: bearing from north)
        fx, fy = math.sin(yaw), math.cos(yaw)  # along it
        corners = [(self.pos[0] + sa * across / 2 * ex + sf * along / 2 * fx,
                    self.pos[1] + sa * across / 2 * ey + sf * along / 2 * fy)
                   for sa, sf in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        self.record("photo", n=self.camera.photos, source=source, **self.where(),
                    attitude=[round(math.degrees(a), 2) for a in (roll, pitch, yaw)],
                    footprint=[[round(x, 2), round(y, 2)] for x, y in corners])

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








    # ------------------------------------------------------------------ PX4's mission check




    # ------------------------------------------------------------------ mission execution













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



    def _camera(self) -> None:
        cam = self.camera
        if cam.interval_s > 0 and self.t >= cam.next_at:
            self.take_photo("interval")
            cam.next_at = self.t + cam.interval_s
            if cam.remaining:
                cam.remaining -= 1
                if cam.remaining == 0:
                    cam.interval_s = 0.0
        if cam.trigger_dist > 0 and cam.last_trigger_xy is not None and math.hypot(
                self.pos[0] - cam.last_trigger_xy[0], self.pos[1] - cam.last_trigger_xy[1]) >= cam.trigger_dist:
            cam.last_trigger_xy = (self.pos[0], self.pos[1])
            self.take_photo("distance")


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
