"""The vehicle adapter: MAVSDK 4 (native binding) to PX4 or ArduPilot, behind one small class.

Nothing outside this module sees a MAVSDK object. What differs between the autopilots is data in
a :class:`~agent.dialect.Dialect` (notes sections 1.8/1.9/7).

Every upload is confirmed by identity, not by coincidence: the final MISSION_ACK's ``opaque_id``
and MISSION_CURRENT's ``mission_id`` (MAVLink 2 extensions) name the plan the vehicle holds; where
the autopilot sends no id, or its uploads are not atomic, the mission is read back and compared
by what that autopilot keeps (:mod:`umca.modules.mission_readback`). A ``seq`` match alone never
confirms anything.

Commands go to the discovered autopilot's system and component, never a fixed 1/1. Telemetry
streams an autopilot must be asked for are asked for again whenever they stop: after a reboot
(its boot time goes back), after the link returns, or when they simply fall silent.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import re
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, replace

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.events import EventsAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mission_raw import MissionItem as WireItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync, ParamResult
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.autopilot import Autopilot

from umca.agent.dialect import DIALECTS, Dialect
from umca.agent.errors import CommandRefused, CommandRejected, LinkError, LinkTimeout, MissionInvalid
from umca.modules.command_refusal import Refusal, classify_refusal
from umca.modules.fence_status import FenceStatus
from umca.modules.mavlink_commands import MAV_CMD, MISSION_TYPE_FENCE, MISSION_TYPE_MISSION, RESULT_ACCEPTED
from umca.modules.mission_readback import readback_mismatch
from umca.modules.pilot_authority import HOLD, MISSION, RETURN
from umca.modules.trajectory import MissionItem

log = logging.getLogger("umca.vehicle")

VALID_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
# Messages ArduPilot must be asked for (notes 7.1): HEARTBEAT is always sent.
REQUESTED_STREAMS = {
    "SYS_STATUS": 1, "GPS_RAW_INT": 24, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33, "MISSION_CURRENT": 42, "VFR_HUD": 74, "BATTERY_STATUS": 147,
    "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245,
}
STREAM_RATE_HZ = 4.0
STREAM_SILENCE_S = 3.0  # no GLOBAL_POSITION_INT for this long while heartbeats arrive: ask again
REBOOT_BACKSTEP_S = 1.0  # the vehicle's boot time going back by more than this is a reboot
# Between attempts to arm or take off while the vehicle is not ready. Short: ArduPilot disarms ~10 s
# after an idle arming (notes 7.2) and may be armed before it has a position for GUIDED (notes 7.13),
# so a slow retry (and a simulator at speed-up) can chase the disarm.
RETRY_PERIOD_S = 0.2
TAKEN_OFF_M = 1.5  # above this (relative altitude, armed) the vehicle has taken off
STATUSTEXT_SETTLE_S = 0.15  # the autopilot's STATUSTEXT explaining a refusal follows its COMMAND_ACK
# A mode command is believed when the heartbeat shows the mode (issue 18: PX4 acknowledged a switch
# to Mission and stayed in AUTO.LOITER). Heartbeats come at 1 Hz of the vehicle's time, whatever a
# simulator's speed-up: the mode must show within MODE_SHOWN_BEATS of them (MODE_SHOWN_S of ours at most).
MODE_SHOWN_BEATS = 2
MODE_SHOWN_S = 3.0
# Between attempts to start the mission while the vehicle does not take it, in heartbeats (vehicle
# seconds), doubling to the cap, within arm_deadline_s. Never near 11: PX4 disarms that long after
# an arming without take-off (COM_DISARM_PRFLT + COM_SPOOLUP_TIME), and a re-arm starts PX4's
# checks again (it sets home on arming).
START_BACKOFF_BEATS = (1, 2, 4)
MISSION_STATE_NO_MISSION = 1
VALIDITY_WAIT_S = 3.0  # after the upload, for a mission reported NO_MISSION to be checked (home, fence)
# PX4's words for a mission its feasibility check refused (FeasibilityChecker.cpp, mission_base.cpp).
REJECTED_TEXT = re.compile(r"mission rejected|first waypoint far away|no valid mission|mission check failed",
                           re.IGNORECASE)
IDENTITY_WAIT_S = 2.0  # for a MISSION_CURRENT naming the new plan on the ground (1 Hz nominal)
ACK_GRACE_S = 0.1  # our copy of the final MISSION_ACK may follow MAVSDK's report of the upload
UINT16_MAX = 65535
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MISSION_RESULT_ACCEPTED = 0


# --- samples handed to the agent ------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class PositionSample:
    """GLOBAL_POSITION_INT: position and velocity at the vehicle's own time (``time_s`` since boot).

    The vehicle's clock, not ours, dates the fix: a simulator at 20x speed-up (or PX4 SITL with a
    speed factor) moves 20 m of its metres per wall second, and only its own time makes its
    positions and velocities agree.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float


@dataclass(frozen=True, slots=True)
class BatterySample:
    fraction: float  # 0..1 (MAVSDK 4 reports remaining_percent as 0..100)


@dataclass(frozen=True, slots=True)
class StatusSample:
    armed: bool | None = None
    in_air: bool | None = None
    mode: str | None = None


@dataclass(frozen=True, slots=True)
class MissionCurrentSample:
    seq: int  # the autopilot's numbering
    total: int  # 0 or UINT16_MAX: not reported
    state: int  # MISSION_STATE: 1 none, 2 not started, 3 active, 4 paused, 5 complete
    mission_id: int = 0  # the plan's id (MAVLink 2 extension); 0: not reported


@dataclass(frozen=True, slots=True)
class ItemReachedSample:
    seq: int  # MISSION_ITEM_REACHED.seq, the autopilot's numbering


@dataclass(frozen=True, slots=True)
class LinkSample:
    connected: bool


@dataclass(frozen=True, slots=True)
class StatusTextSample:
    text: str


Sample = (PositionSample | BatterySample | StatusSample | MissionCurrentSample | ItemReachedSample
          | LinkSample | StatusTextSample)


@dataclass(frozen=True, slots=True)
class UploadConfirmation:
    """How the last upload was confirmed: ``mission_id`` (MISSION_CURRENT names it), ``opaque_id``
    (the final MISSION_ACK named it), or ``readback`` (downloaded and compared)."""

    by: str
    mission_id: int | None
    resumed_at: int | None = None  # the item the vehicle was set to go on at, at the transfer's end

    def as_dict(self) -> dict[str, object]:
        return {"by": self.by, "mission_id": self.mission_id}


def battery_sample(battery: object) -> BatterySample:
    """MAVSDK 4's ``remaining_percent`` is 0..100 (NaN when unknown): 1 % is 1 %, never 100 %."""
    return BatterySample(float(getattr(battery, "remaining_percent", math.nan)) / 100.0)


def total_matches(reported: int, expected: int) -> bool:
    """MISSION_CURRENT.total agrees with a plan of ``expected`` items (ArduPilot leaves home out);
    0 and UINT16_MAX mean the autopilot does not report it, which is no disagreement."""
    return reported in (0, UINT16_MAX, expected, expected - 1)


class StreamWatch:
    """When to ask an autopilot for its telemetry again (notes 7.1: rates reset on every reboot).

    Fed the boot time of each GLOBAL_POSITION_INT and each heartbeat, in our monotonic seconds;
    ``due(now)`` says the streams should be requested again: never asked yet, the vehicle rebooted
    (boot time went back), or heartbeats arrive but positions have stopped for ``silence_s``.
    """

    def __init__(self, silence_s: float = STREAM_SILENCE_S) -> None:
        self.silence_s = silence_s
        self._asked_t: float | None = None
        self._position_t: float | None = None
        self._heartbeat_t: float | None = None
        self._boot_s: float | None = None
        self._rebooted = False

    def position(self, boot_s: float, now: float) -> bool:
        """Record a position's boot time; True if it shows a reboot (the boot time went back)."""
        rebooted = self._boot_s is not None and boot_s < self._boot_s - REBOOT_BACKSTEP_S
        if rebooted:
            self._rebooted = True
        self._boot_s = boot_s
        self._position_t = now
        return rebooted

    @property
    def boot_s(self) -> float | None:
        """The vehicle's boot time in the latest position (None: none yet)."""
        return self._boot_s

    def heartbeat(self, now: float) -> None:
        self._heartbeat_t = now

    def link_back(self) -> None:
        """The link returned after a loss: the autopilot may have rebooted meanwhile."""
        self._rebooted = True

    def asked(self, now: float) -> None:
        self._asked_t = now
        self._rebooted = False

    def due(self, now: float) -> bool:
        if self._asked_t is None or self._rebooted:
            return True
        if now - self._asked_t < self.silence_s:
            return False  # give the last request time to work
        last = self._position_t if self._position_t is not None else self._asked_t
        heard = self._heartbeat_t is not None and now - self._heartbeat_t < self.silence_s
        return heard and now - last >= self.silence_s


class HeartbeatWatch:
    """The link is lost after ``timeout_s`` without a heartbeat from the autopilot (config
    ``vehicle.heartbeat_timeout_s``), and back with the next one."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.last_t: float | None = None
        self.connected = True

    def beat(self, now: float) -> bool:
        """Record a heartbeat; True if it ends a loss."""
        self.last_t = now
        back = not self.connected
        self.connected = True
        return back

    def check(self, now: float) -> bool:
        """True once, when the silence passes the timeout."""
        if self.connected and self.last_t is not None and now - self.last_t > self.timeout_s:
            self.connected = False
            return True
        return False


# --- the link -------------------------------------------------------------------------------

class VehicleLink:
    """One autopilot over one MAVSDK connection. Use as ``async with VehicleLink(url) as v:``."""

    def __init__(self, url: str, *, connect_timeout_s: float = 30.0, heartbeat_timeout_s: float = 3.0,
                 arm_deadline_s: float = 60.0, enable_fence: bool = False,
                 logger: logging.Logger | None = None) -> None:
        if not url.startswith(VALID_SCHEMES):
            raise LinkError(f"vehicle url {url!r}: expected one of {', '.join(s + '...' for s in VALID_SCHEMES)}")
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.arm_deadline_s = arm_deadline_s
        self.enable_fence = enable_fence
        self.log = logger or log
        self.dialect: Dialect = DIALECTS["px4"]
        self.home: tuple[float, float, float] | None = None  # lat, lon, amsl
        self._mavsdk: Mavsdk | None = None
        self._fence_uploaded: bool | None = None  # None: unknown (clear it on the first upload)
        self.autopilot = "unknown"
        self.target = (1, AUTOPILOT_COMPONENT)  # the discovered autopilot's (system, component)
        self.armed: bool | None = None
        self.waiting: str | None = None  # why the vehicle keeps us waiting (arming, take-off)
        self.fence = FenceStatus(None, "not read yet")
        self.fence_zones = 0  # exclusion zones in the fence last uploaded
        self.confirmation: UploadConfirmation | None = None
        # The opaque id of a mission transfer the autopilot acknowledged (an atomic one: it holds that
        # mission now) and the agent has not confirmed yet; None when the last upload was confirmed.
        self.transferred: int | None = None
        self._upload_mark = 0
        self.mission_current: MissionCurrentSample | None = None
        self._next_mission_current = asyncio.Event()  # set (and replaced) by each MISSION_CURRENT
        self.rel_alt_m = 0.0  # the latest GLOBAL_POSITION_INT: a take-off whose ACK was lost still climbs
        self.autopilot_mode = ""  # HEARTBEAT.custom_mode in the autopilot's own words (LOITER, AUTO.MISSION)
        self.heartbeat_armed: bool | None = None  # HEARTBEAT.base_mode's armed flag: the vehicle's word
        self._next_heartbeat = asyncio.Event()  # set (and replaced) by each heartbeat of the autopilot
        self._beats = 0  # heartbeats of the autopilot so far: its clock, at 1 Hz
        self._texts: collections.deque[tuple[int, str, bool]] = collections.deque(maxlen=32)
        self.health_problems: tuple[str, ...] = ()  # PX4's latest health and arming report, its words
        self._text_count = 0
        self._streams = StreamWatch()
        self._heartbeats = HeartbeatWatch(heartbeat_timeout_s)

    async def __aenter__(self) -> VehicleLink:
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        await self._mavsdk.__aenter__()
        try:
            await self._mavsdk.add_any_connection(self.url)
            system = await self._mavsdk.first_autopilot(timeout_s=self.connect_timeout_s)
            if system is None:
                raise LinkTimeout(f"no autopilot answered on {self.url} within {self.connect_timeout_s:g} s")
            self.system = system
            kind = await system.autopilot_type()
            self.autopilot = {Autopilot.PX4: "px4", Autopilot.ARDUPILOT: "ardupilot"}.get(kind, "generic")
            self.dialect = DIALECTS[self.autopilot]
            self.target = await _target_of(system)
            self.mission = MissionRawAsync(system)
            self.telemetry = TelemetryAsync(system)
            self.action = ActionAsync(system)
            self.param = ParamAsync(system)
            self.direct = MavlinkDirectAsync(system)
            self.events = EventsAsync(system) if self.dialect.speaks_events else None
            self.log.info("vehicle: %s autopilot %d/%d on %s", self.autopilot, *self.target, self.url)
            if self.dialect.needs_streams:
                await self.request_streams()
            await self._check_fence()
        except BaseException:
            await self._mavsdk.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._mavsdk is not None:
            await self._mavsdk.__aexit__(None, None, None)
            self._mavsdk = None

    # -- commands ----------------------------------------------------------------------------

    def _message(self, name: str, fields: dict[str, object]) -> MavlinkMessage:
        system, component = self.target
        body = {"target_system": system, "target_component": component, **fields}
        return MavlinkMessage(message_name=name, system_id=0, component_id=0, target_system_id=system,
                              target_component_id=component, fields_json=json.dumps(body))

    async def command_long(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """Send COMMAND_LONG to the autopilot and return the MAV_RESULT of its final COMMAND_ACK."""
        message = self._message("COMMAND_LONG", command_long_fields(command, params))
        try:
            async with asyncio.timeout(timeout_s):
                ack = await self.direct.send_command(message)
        except TimeoutError:
            raise LinkTimeout(f"command {command}: no acknowledgement within {timeout_s:g} s") from None
        except MavsdkError as exc:
            raise LinkError(f"command {command}: {exc}") from exc
        try:
            return int(json.loads(ack.fields_json or "{}").get("result", -1))
        except (ValueError, AttributeError):
            return -1

    async def request_streams(self) -> None:
        """Ask for every message the agent needs (ArduPilot sends only heartbeats until asked, notes 7.1)."""
        self._streams.asked(time.monotonic())
        interval_us = 1e6 / STREAM_RATE_HZ
        for name, msg_id in REQUESTED_STREAMS.items():
            result = await self.command_long(MAV_CMD["MAV_CMD_SET_MESSAGE_INTERVAL"], msg_id, interval_us)
            if result != RESULT_ACCEPTED:
                self.log.warning("vehicle: stream %s refused (MAV_RESULT %d)", name, result)

    async def _call(self, what: str, coro) -> None:  # type: ignore[no-untyped-def]
        try:
            async with asyncio.timeout(30.0):
                await coro
        except TimeoutError:
            raise LinkTimeout(f"{what}: no answer within 30 s") from None
        except MavsdkError as exc:
            raise CommandRejected(getattr(exc, "result", exc), what) from exc

    # -- arming and take-off -------------------------------------------------------------------

    async def _attempt(self, command: int, *params: float) -> int | None:
        """One command; None when no acknowledgement came (a lost ACK, or the link busy or failing
        for a moment, is retried like a passing refusal until the deadline)."""
        try:
            return await self.command_long(command, *params)
        except LinkError as exc:
            self.log.info("vehicle: command %d not acknowledged (%s); retrying", command, exc)
            return None

    async def _until_accepted(self, what: str, attempt: Callable[[], Awaitable[int | Refusal | None]],
                              deadline: float, backoff: Sequence[float] = (RETRY_PERIOD_S,),
                              beats: bool = False) -> None:
        """Repeat ``attempt`` while the vehicle refuses for a passing reason, until ``deadline``.

        The autopilot's STATUSTEXT since the attempt explains the refusal; it becomes ``waiting``
        (shown in the status), is logged in the autopilot's own words, and decides, with the
        MAV_RESULT, whether waiting can help. An attempt may also judge itself (a :class:`Refusal`:
        the command was accepted but the vehicle's state does not show it). The pause between
        attempts follows ``backoff``, its last value repeated: seconds, or with ``beats`` the
        vehicle's heartbeats (its seconds, at any speed-up; as many of ours at most).
        """
        loop = asyncio.get_running_loop()
        tries = 0
        while True:
            mark = self._text_count
            result = await attempt()
            if result == RESULT_ACCEPTED:
                self.waiting = None
                return
            await asyncio.sleep(STATUSTEXT_SETTLE_S)
            refusal = result if isinstance(result, Refusal) else \
                classify_refusal(result, self._texts_since(mark), self.dialect.passing_results)
            code = result.reason if isinstance(result, Refusal) else result
            if not refusal.passing:
                self.waiting = None
                raise CommandRefused(code, what, f"refused: {refusal.reason}")
            if loop.time() >= deadline:
                self.waiting = None
                raise CommandRefused(code, what, f"still refused after {self.arm_deadline_s:g} s: {refusal.reason}")
            if self.waiting != f"waiting for the vehicle: {refusal.reason}":
                self.log.warning("vehicle: %s refused (%s); retrying", what, refusal.reason)
            self.waiting = f"waiting for the vehicle: {refusal.reason}"
            pause = backoff[min(tries, len(backoff) - 1)]
            if beats:
                await self._await_heartbeats(int(pause), float(pause))
            else:
                await asyncio.sleep(pause)
            tries += 1

    def _texts_since(self, mark: int) -> list[str]:
        """The autopilot's words since ``mark``: its warnings and worse where it said any, else all.
        A refusal's reason is a warning; an INFO that came meanwhile ("EKF3 IMU0 is using GPS",
        measured right after "Mode change to GUIDED failed: requires position") is not one."""
        since = [(text, serious) for n, text, serious in self._texts if n > mark]
        serious = [text for text, grave in since if grave]
        return serious or [text for text, _ in since]

    async def _arm_once(self) -> int | None:
        return await self._attempt(MAV_CMD["MAV_CMD_COMPONENT_ARM_DISARM"], 1.0)

    async def arm(self, *, deadline: float | None = None) -> None:
        """Arm, retrying while the autopilot refuses for a passing reason (EKF not ready, notes 7.5)."""
        deadline = deadline if deadline is not None else asyncio.get_running_loop().time() + self.arm_deadline_s
        await self._until_accepted("arm", self._arm_once, deadline)

    async def _guided_takeoff_once(self, altitude_m: float) -> int | None:
        """Re-arm if the vehicle disarmed meanwhile (ArduPilot disarms ~10 s after an idle arming),
        select the take-off mode and take off: the first refusal is the result."""
        if self.armed and self.rel_alt_m > TAKEN_OFF_M:
            return RESULT_ACCEPTED  # it climbs: an earlier take-off was accepted, its ACK lost
        if self.armed is False:
            result = await self._arm_once()
            if result != RESULT_ACCEPTED:
                return result
        mode = self.dialect.guided_takeoff_mode
        assert mode is not None
        result = await self._attempt(MAV_CMD["MAV_CMD_DO_SET_MODE"], MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if result != RESULT_ACCEPTED:
            return result
        # Position 0/0: take off where it stands (mavlink_direct's JSON cannot carry NaN).
        return await self._attempt(MAV_CMD["MAV_CMD_NAV_TAKEOFF"], 0, 0, 0, 0, 0, 0, altitude_m)

    async def take_off_and_start(self, altitude_m: float, *,
                                 start_mission: Callable[[], bool] = lambda: True) -> None:
        """Arm and start the uploaded mission from the ground, as each autopilot needs it.

        Every step is believed from the vehicle's state, not from a command's ack: armed from the
        heartbeat, the mission mode from the heartbeat, the mission taken as valid from
        MISSION_CURRENT (where the autopilot says so). Arming and take-off are retried while refused
        for a passing reason, up to ``arm_deadline_s`` in all; the mission start with back-off for
        as long again, re-arming a vehicle that disarmed itself meanwhile (PX4's
        COM_DISARM_PRFLT). ``start_mission`` is asked once airborne (ArduPilot's climb can take a
        while): False leaves the vehicle holding at altitude, e.g. when the operator paused.
        """
        deadline = asyncio.get_running_loop().time() + self.arm_deadline_s
        await self.arm(deadline=deadline)
        if self.dialect.guided_takeoff_mode is not None:
            # AUTO from the ground does not take off (notes 7.2): a GUIDED take-off first.
            await self._until_accepted("take-off", lambda: self._guided_takeoff_once(altitude_m), deadline)
            await self._wait_altitude(altitude_m * 0.9, timeout_s=120.0, until=lambda: not start_mission())
            if not start_mission():
                return
        await self._until_accepted("mission start", lambda: self._start_mission_once(rearm=True),
                                   deadline + self.arm_deadline_s, backoff=START_BACKOFF_BEATS, beats=True)

    async def _start_mission_once(self, *, rearm: bool) -> int | Refusal | None:
        """One start of the mission, believed only when the heartbeat shows the mission mode (armed,
        for a launch) and MISSION_CURRENT, where it tells, a valid mission. ``rearm``: arm again a
        vehicle that disarmed itself while refusing the mission (a launch, never a resume)."""
        if rearm and self.heartbeat_armed is False and not self.rel_alt_m > TAKEN_OFF_M:
            result = await self._arm_once()  # it disarmed itself while refusing the mission
            if result != RESULT_ACCEPTED:
                return result
        mark = self._text_count
        result = await self._attempt(MAV_CMD["MAV_CMD_DO_SET_MODE"], *self.dialect.mission_mode_command)
        if result not in (RESULT_ACCEPTED, None):
            return result  # refused outright: the code (and its STATUSTEXT) say whether to wait
        return await self._shown(MISSION, mark, armed=True if rearm else None)

    async def _shown(self, mode: str, mark: int, *, armed: bool | None = None) -> int | Refusal:
        """ACCEPTED once the heartbeat shows ``mode`` (and ``armed``), else a passing refusal in the
        autopilot's words: its STATUSTEXT since ``mark``, or what its heartbeat still shows."""
        loop = asyncio.get_running_loop()
        until = loop.time() + MODE_SHOWN_S
        beats_then = self._beats
        while True:
            in_mode = self.dialect.is_in(mode, self.autopilot_mode)
            if in_mode and (armed is None or self.heartbeat_armed == armed):
                if mode == MISSION and self.dialect.reports_validity and self.mission_current is not None \
                        and self.mission_current.state == MISSION_STATE_NO_MISSION:
                    return Refusal(True, self._words(mark, "the autopilot reports no valid mission "
                                                           "(MISSION_CURRENT: NO_MISSION)"))
                return RESULT_ACCEPTED
            if loop.time() >= until or self._beats - beats_then >= MODE_SHOWN_BEATS:
                shown = self.autopilot_mode or "no heartbeat"
                if armed and self.heartbeat_armed is False:
                    shown += ", disarmed"
                return Refusal(True, self._words(mark, f"accepted, but the vehicle stays in {shown}"))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(0.05, until - loop.time())):
                    await self._next_heartbeat.wait()

    async def _await_heartbeats(self, count: int, at_most_s: float) -> None:
        """Until ``count`` more heartbeats have come (the vehicle's seconds), or ``at_most_s`` of ours."""
        until = self._beats + count
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(at_most_s):
                while self._beats < until:
                    await self._next_heartbeat.wait()

    def _words(self, mark: int, fallback: str) -> str:
        """The autopilot's own explanation since ``mark`` (its latest STATUSTEXT or event), else its
        health report's problems (PX4), with ``fallback`` (what its state shows)."""
        texts = [t.strip() for t in self._texts_since(mark) if t.strip()]
        if texts:
            return f"{texts[-1]} ({fallback})"
        if self.health_problems:
            return f"{'; '.join(self.health_problems[:3])} ({fallback})"
        return fallback

    async def _wait_altitude(self, altitude_m: float, timeout_s: float,
                             until: Callable[[], bool] = lambda: False) -> None:
        """Until the vehicle is at ``altitude_m``, or ``until()`` says to stop waiting."""
        positions = self.telemetry.subscribe_position()
        try:
            async with asyncio.timeout(timeout_s):
                async for position in positions:
                    if position.relative_altitude_m >= altitude_m or until():
                        return
        except TimeoutError:
            raise LinkTimeout(f"take-off: {altitude_m:.0f} m not reached within {timeout_s:g} s") from None
        finally:
            await positions.aclose()

    async def hold(self) -> None:
        await self._select(HOLD, "hold", self.action.hold)

    async def resume(self) -> None:
        """Back into the mission (from a hold): retried with back-off while the vehicle does not
        take it, for ``arm_deadline_s``, since an operator waits for the answer."""
        deadline = asyncio.get_running_loop().time() + self.arm_deadline_s
        await self._until_accepted("mission start", lambda: self._start_mission_once(rearm=False), deadline,
                                   backoff=START_BACKOFF_BEATS, beats=True)

    async def return_home(self) -> None:
        await self._select(RETURN, "return_to_launch", self.action.return_to_launch)

    async def _select(self, mode: str, what: str, command: Callable[[], Awaitable[None]]) -> None:
        """A safety mode (hold, return): once, and believed only from the heartbeat."""
        mark = self._text_count
        await self._call(what, command())
        shown = await self._shown(mode, mark)
        if shown != RESULT_ACCEPTED:
            assert isinstance(shown, Refusal)
            raise CommandRejected("NOT_SHOWN", f"{what}: {shown.reason}")

    async def set_speed(self, speed_m_s: float) -> None:
        await self._call("set_current_speed", self.action.set_current_speed(speed_m_s))

    async def camera_off(self) -> int:
        """Stop distance triggering (MAV_CMD_DO_SET_CAM_TRIGG_DIST, distance 0); the MAV_RESULT."""
        return await self.command_long(MAV_CMD["MAV_CMD_DO_SET_CAM_TRIGG_DIST"], 0.0, 0.0, 0.0, timeout_s=1.0)

    async def set_current(self, index: int) -> None:
        """Make our item ``index`` the current one (autopilot numbering handled here)."""
        await self._call("set_current_mission_item", self.mission.set_current_mission_item(index + self.dialect.offset))

    # -- fence parameters ----------------------------------------------------------------------

    async def _read_int_param(self, name: str) -> int | None:
        """An integer parameter, whatever MAVLink type the autopilot gives it (notes 7.7); None if unreadable."""
        for read in (self.param.get_param_int, self.param.get_param_float):
            try:
                async with asyncio.timeout(3.0):
                    return int(await read(name))
            except MavsdkError as exc:
                if getattr(exc, "result", None) != ParamResult.WRONG_TYPE:
                    return None
            except TimeoutError:
                return None
        return None

    async def _fence_params(self, *, all_of_them: bool) -> dict[str, int | None]:
        """The dialect's fence parameters, in order; reading stops once the fence is known to be off
        (a missing parameter costs MAVSDK's retries, seconds, at connect) unless ``all_of_them``."""
        params: dict[str, int | None] = {}
        for name in self.dialect.fence_params:
            params[name] = await self._read_int_param(name)
            if not all_of_them and self.dialect.fence_status(params).enforced is False:
                break
        return params

    async def _check_fence(self) -> None:
        """Is the uploaded fence enforced? Optionally (``vehicle.enable_fence``) make it so."""
        params = await self._fence_params(all_of_them=self.enable_fence)
        self.fence = self.dialect.fence_status(params)
        if self.enable_fence and self.fence.enforced is not True:
            for name, value in self.dialect.fence_enable(params).items():
                try:
                    async with asyncio.timeout(3.0):
                        await self.param.set_param_int(name, value)
                    self.log.info("vehicle: fence: %s set to %d (vehicle.enable_fence)", name, value)
                except (MavsdkError, TimeoutError) as exc:
                    self.log.warning("vehicle: fence: could not set %s=%d: %s", name, value, exc)
            self.fence = self.dialect.fence_status(await self._fence_params(all_of_them=True))
        level = logging.INFO if self.fence.enforced else logging.WARNING
        self.log.log(level, "vehicle: geofence %s (%s)", {True: "enforced", False: "NOT enforced",
                                                        None: "enforcement unknown"}[self.fence.enforced],
                     self.fence.why)

    # -- mission transfer ----------------------------------------------------------------------

    async def upload(self, items: Sequence[MissionItem], fence: Sequence[MissionItem], *, resume: int | None,
                     in_flight: bool,
                     wait_current: Callable[[int, int | None], Awaitable[None]] | None = None,
                     resume_now: Callable[[], int] | None = None) -> UploadConfirmation:
        """Upload mission and fence; in flight, continue at our item ``resume``; confirm it all.

        ``wait_current(seq, mission_id)`` waits for a MISSION_CURRENT at ``seq`` of the plan
        ``mission_id`` (None: the autopilot names no plan; the read-back confirmed it instead).
        ``resume_now()``, asked when the transfer has ended, may move ``resume`` on where the
        vehicle flies on into the new plan at once (ArduPilot).
        """
        if self.home is None:
            raise LinkError("upload: the vehicle has not reported a home position yet")
        wire = self.dialect.to_wire(items, self.home, resume if in_flight else None)
        mark = self._text_count
        self._upload_mark = mark
        await self.upload_fence(fence)
        opaque_id = await self._upload_mission(wire)
        self.transferred = opaque_id if self.dialect.atomic_upload else None
        # An autopilot whose uploads are not atomic (ArduPilot) flies on into the new plan as soon
        # as the transfer ends (at the running item's index + 1): set the resume item at once. Set
        # after the read-back, which can take seconds on a lossy link, it would send the vehicle
        # back over stops it has flown meanwhile (the mission rewound and serviced twice).
        early = in_flight and resume is not None and not self.dialect.atomic_upload
        resumed_at = None
        if early:
            assert resume is not None
            resumed_at = resume_now() if resume_now is not None else resume
            await self.set_current(resumed_at)
        confirmation = await self._confirm(wire, opaque_id, wait=not in_flight)
        if resumed_at is not None:
            confirmation = replace(confirmation, resumed_at=resumed_at)
        if in_flight and resume is not None and not early:
            try:
                await self._continue_at(resume, confirmation.mission_id, wait_current)
            except LinkTimeout:
                self._raise_if_invalid(opaque_id, mark)
                raise
            if confirmation.by == "opaque_id" and self._reports_mission_id():
                confirmation = UploadConfirmation("mission_id", confirmation.mission_id)
        if opaque_id and self.dialect.reports_validity:
            await self._check_valid(opaque_id, mark, in_flight=in_flight)
        self.confirmation = confirmation
        self.transferred = None
        return confirmation

    def transferred_invalid(self) -> str | None:
        """Why the mission of the last completed, unconfirmed transfer is not valid, if the vehicle
        says so (its MISSION_CURRENT names that mission NO_MISSION): PX4 then holds it, and loiters."""
        m = self.mission_current
        if not self.transferred or m is None or m.mission_id != self.transferred or m.state != MISSION_STATE_NO_MISSION:
            return None
        refusals = [t.strip() for t in self._texts_since(self._upload_mark) if REJECTED_TEXT.search(t)]
        return refusals[-1] if refusals else "MISSION_CURRENT reports no valid mission"

    async def _check_valid(self, opaque_id: int, mark: int, *, in_flight: bool) -> None:
        """Did the autopilot take the mission ``opaque_id`` as valid? "Uploaded" is not "valid": PX4's
        navigator checks feasibility after the transfer and reports NO_MISSION in MISSION_CURRENT
        for a mission it refuses, with its reason in a STATUSTEXT (issue 18). Raises MissionInvalid.

        A NO_MISSION without a refusal may be a check not run yet (PX4 waits for a home position
        and a loaded geofence): it gets ``VALIDITY_WAIT_S``; on the ground the launch then waits for
        it as for any other refusal, in flight it is a failed upload (the vehicle would loiter)."""
        named = await self._mission_current_names(opaque_id)
        loop = asyncio.get_running_loop()
        until = loop.time() + VALIDITY_WAIT_S
        while named and self.mission_current is not None and \
                self.mission_current.state == MISSION_STATE_NO_MISSION:
            self._raise_if_invalid(opaque_id, mark)
            if loop.time() >= until:
                if in_flight:
                    raise MissionInvalid(f"MISSION_CURRENT reports no valid mission {VALIDITY_WAIT_S:g} s "
                                         f"after the upload")
                self.log.warning("vehicle: the autopilot has not taken the mission as valid yet "
                                 "(MISSION_CURRENT: NO_MISSION); the launch waits for it")
                return
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(0.05, until - loop.time())):
                    await self._next_mission_current.wait()

    def _raise_if_invalid(self, opaque_id: int, mark: int) -> None:
        """MissionInvalid if the vehicle reports mission ``opaque_id`` as no valid mission and has
        said why (a refusal in its STATUSTEXT since ``mark``)."""
        m = self.mission_current
        if opaque_id == 0 or m is None or m.mission_id != opaque_id or m.state != MISSION_STATE_NO_MISSION:
            return
        refusals = [t for t in self._texts_since(mark) if REJECTED_TEXT.search(t)]
        if refusals:
            raise MissionInvalid(refusals[-1].strip())

    async def _continue_at(self, resume: int, mission_id: int | None,
                           wait_current: Callable[[int, int | None], Awaitable[None]] | None) -> None:
        target_seq = resume + self.dialect.offset
        if wait_current is None:
            await self.set_current(resume)
            return
        try:
            async with asyncio.timeout(5.0):
                await wait_current(target_seq, mission_id)
        except TimeoutError:
            # PX4 may keep the old index if the current flag was ignored: set it and wait again.
            await self.set_current(resume)
            try:
                async with asyncio.timeout(5.0):
                    await wait_current(target_seq, mission_id)
            except TimeoutError:
                raise LinkTimeout(f"upload: MISSION_CURRENT never reported item {target_seq}") from None

    def _reports_mission_id(self) -> bool:
        return self.mission_current is not None and self.mission_current.mission_id != 0

    async def _confirm(self, wire: Sequence[WireItem], opaque_id: int, *, wait: bool) -> UploadConfirmation:
        """Identity where the autopilot gives one; a read-back where it does not, or where its
        uploads are not atomic and MISSION_CURRENT does not name the new plan."""
        if opaque_id and self.dialect.atomic_upload:
            return UploadConfirmation("opaque_id", opaque_id)
        if opaque_id and wait and await self._mission_current_names(opaque_id):
            return UploadConfirmation("mission_id", opaque_id)
        await self._verify(wire)
        return UploadConfirmation("readback", opaque_id or None)

    async def _mission_current_names(self, mission_id: int) -> bool:
        """Does the vehicle's MISSION_CURRENT (the latest, or the next within IDENTITY_WAIT_S) name
        ``mission_id``? False when it names another plan, none (0), or does not come."""
        if self.mission_current is not None and self.mission_current.mission_id == mission_id:
            return True
        try:
            async with asyncio.timeout(IDENTITY_WAIT_S):
                await self._next_mission_current.wait()
        except TimeoutError:
            return False
        return self.mission_current is not None and self.mission_current.mission_id == mission_id

    async def cancel_upload(self) -> None:
        """Abandon a mission transfer in progress (its caller was cancelled), so that the next
        upload does not find the protocol busy. Harmless when none is running."""
        with contextlib.suppress(Exception):
            await self.mission.cancel_mission_upload()

    async def _upload_mission(self, wire: Sequence[WireItem]) -> int:
        """Upload the mission plan; the ``opaque_id`` of the vehicle's final MISSION_ACK (0: none)."""
        acks = self.direct.subscribe_message("MISSION_ACK")
        opaque: list[int] = []
        seen = asyncio.Event()

        async def collect() -> None:
            async for message in acks:
                found = _accepted_opaque_id(message, self.target[0])
                if found is not None:
                    opaque.append(found)
                    seen.set()

        collector = asyncio.ensure_future(collect())
        try:
            await asyncio.sleep(0)
            await self._call("upload_mission", self.mission.upload_mission(wire))
            # MAVSDK hands the final ACK to both subscribers; ours may run a moment later.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(ACK_GRACE_S):
                    await seen.wait()
        finally:
            collector.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await collector
            await acks.aclose()
        return opaque[-1] if opaque else 0

    async def upload_fence(self, fence: Sequence[MissionItem]) -> None:
        """Replace the vehicle's geofence (exclusion polygons); an empty fence clears it."""
        fence_wire = self.dialect.fence_to_wire(fence)
        if fence_wire:
            await self._call("upload_geofence", self.mission.upload_geofence(fence_wire))
        elif self._fence_uploaded is not False:
            await self._clear_fence()
        self._fence_uploaded = bool(fence_wire)
        self.fence_zones = len({item.subject for item in fence})

    async def _clear_fence(self) -> None:
        """MAVSDK will not upload an empty list: clear the fence plan with MISSION_CLEAR_ALL.

        The vehicle's MISSION_ACK must be in before the next transfer starts, or MAVSDK takes it
        for an answer in that transfer and fails it (PROTOCOL_ERROR).
        """
        message = self._message("MISSION_CLEAR_ALL", {"mission_type": MISSION_TYPE_FENCE})
        acks = self.direct.subscribe_message("MISSION_ACK")
        waiter = asyncio.ensure_future(anext(acks))
        try:
            await asyncio.sleep(0)
            await self.direct.send_message(message)
            async with asyncio.timeout(2.0):
                await waiter
        except TimeoutError:
            self.log.warning("vehicle: no acknowledgement for clearing the fence")
        except MavsdkError as exc:
            raise LinkError(f"clear fence: {exc}") from exc
        finally:
            waiter.cancel()
            await acks.aclose()

    async def _verify(self, wire: Sequence[WireItem]) -> None:
        """Read the mission back and compare it by what this autopilot keeps (notes 7.4, 7.10)."""
        try:
            async with asyncio.timeout(30.0):
                held = await self.mission.download_mission()
        except TimeoutError:
            raise LinkTimeout("upload check: mission download timed out") from None
        except MavsdkError as exc:
            raise CommandRejected(getattr(exc, "result", exc), "upload check: download_mission") from exc
        mismatch = readback_mismatch(wire, held, self.dialect.readback)
        if mismatch is not None:
            raise CommandRejected("MISMATCH", f"upload check: {mismatch}")

    # -- telemetry ---------------------------------------------------------------------------

    async def stream(self, sink: Callable[[Sample], None]) -> None:
        """Feed every telemetry sample to ``sink`` until cancelled: one subscription per stream."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._pump(self.direct.subscribe_message("GLOBAL_POSITION_INT"), self._position, sink),
                           name="position")
            tg.create_task(self._pump(self.telemetry.subscribe_battery(), battery_sample, sink), name="battery")
            tg.create_task(self._pump(self.telemetry.subscribe_armed(), self._armed, sink), name="armed")
            tg.create_task(self._pump(self.telemetry.subscribe_in_air(), lambda a: StatusSample(in_air=bool(a)), sink),
                           name="in_air")
            tg.create_task(self._pump(self.telemetry.subscribe_flight_mode(), lambda m: StatusSample(
                mode=getattr(m, "name", str(m)).lower()), sink), name="mode")
            tg.create_task(self._pump(self.telemetry.subscribe_status_text(), self._status_text, sink),
                           name="statustext")
            tg.create_task(self._pump(self.direct.subscribe_message("MISSION_CURRENT"), self._mission_current, sink),
                           name="mission_current")
            tg.create_task(self._pump(self.direct.subscribe_message("MISSION_ITEM_REACHED"), self._item_reached,
                                      sink), name="item_reached")
            tg.create_task(self._pump(self.direct.subscribe_message("HEARTBEAT"), self._heartbeat, sink),
                           name="heartbeat")
            tg.create_task(self._watch_link(sink), name="link")
            if self.events is not None:
                tg.create_task(self._vehicle_words(sink), name="events")
            tg.create_task(self._home(sink), name="home")

    async def _pump(self, stream, convert, sink) -> None:  # type: ignore[no-untyped-def]
        async for raw in stream:
            sample = convert(raw)
            if sample is None:
                continue
            try:
                sink(sample)
            except Exception:  # the consumer's bug must not tear the link down
                self.log.exception("vehicle: handling %s failed", type(sample).__name__)

    def _position(self, message) -> PositionSample | None:  # type: ignore[no-untyped-def]
        if message.system_id != self.target[0]:
            return None
        sample = _global_position(message)
        if sample is not None:
            self.rel_alt_m = sample.rel_alt_m
            before = self._streams.boot_s
            if self._streams.position(sample.time_s, time.monotonic()):
                self.log.warning("vehicle: the autopilot rebooted (boot time %.1f s, was %.1f s)",
                                 sample.time_s, before)
        return sample

    def _armed(self, armed: object) -> StatusSample:
        self.armed = bool(armed)
        return StatusSample(armed=self.armed)

    def _status_text(self, status) -> StatusTextSample:  # type: ignore[no-untyped-def]
        return self._record_text(status.text, _serious(status.type))

    def _record_text(self, text: str, serious: bool = True) -> StatusTextSample:
        self._text_count += 1
        self._texts.append((self._text_count, text, serious))
        return StatusTextSample(text)

    def _mission_current(self, message) -> MissionCurrentSample | None:  # type: ignore[no-untyped-def]
        sample = _mission_current(message)
        if sample is not None:
            self.mission_current = sample
            self._next_mission_current.set()
            self._next_mission_current = asyncio.Event()
        return sample

    async def _vehicle_words(self, sink: Callable[[Sample], None]) -> None:
        """PX4's events (its words, as STATUSTEXT would carry them to a ground station) and its
        health report; an autopilot without them leaves this quiet, never the link down."""
        assert self.events is not None
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._pump(self.events.subscribe_events(), self._event, sink), name="event")
                tg.create_task(self._health(), name="health")
        except* MavsdkError as group:
            self.log.warning("vehicle: no events from the autopilot (%s)", "; ".join(map(str, group.exceptions)))

    async def _health(self) -> None:
        assert self.events is not None
        async for report in self.events.subscribe_health_and_arming_checks():
            self.health_problems = tuple(p.message for p in report.all_problems if p.message)

    def _event(self, event) -> StatusTextSample:  # type: ignore[no-untyped-def]
        return self._record_text(str(event.message), _serious(event.log_level))

    def _item_reached(self, message) -> ItemReachedSample | None:  # type: ignore[no-untyped-def]
        if message.system_id != self.target[0]:
            return None
        try:
            return ItemReachedSample(int(json.loads(message.fields_json)["seq"]))
        except (ValueError, TypeError, KeyError):
            return None

    def _heartbeat(self, message) -> LinkSample | None:  # type: ignore[no-untyped-def]
        if (message.system_id, message.component_id) != self.target:
            return None
        with contextlib.suppress(ValueError, TypeError, AttributeError, KeyError):
            fields = json.loads(message.fields_json)
            self.autopilot_mode = self.dialect.mode_name(int(fields["custom_mode"]))
            self.heartbeat_armed = bool(int(fields["base_mode"]) & MAV_MODE_FLAG_SAFETY_ARMED)
        self._beats += 1
        self._next_heartbeat.set()
        self._next_heartbeat = asyncio.Event()
        if self._heartbeats.beat(time.monotonic()):
            self.log.info("vehicle: heartbeat back")
            self._streams.link_back()
            return LinkSample(True)
        self._streams.heartbeat(time.monotonic())
        return None

    async def _watch_link(self, sink: Callable[[Sample], None]) -> None:
        """Heartbeat timeout (``vehicle.heartbeat_timeout_s``): report the loss; ask for the streams
        again when they are due (reboot, link back, silence). A silence as long as the connect
        timeout ends the link, and the agent connects anew."""
        self._heartbeats.beat(time.monotonic())
        period = min(0.5, self._heartbeats.timeout_s / 3)
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            if self._heartbeats.check(now):
                self.log.warning("vehicle: no heartbeat for %.1f s: link lost", self._heartbeats.timeout_s)
                sink(LinkSample(False))
            if not self._heartbeats.connected and now - (self._heartbeats.last_t or now) > self.connect_timeout_s:
                raise LinkTimeout(f"no heartbeat for {self.connect_timeout_s:g} s")
            if self._heartbeats.connected and self.dialect.needs_streams and self._streams.due(now):
                self.log.info("vehicle: requesting the telemetry streams again")
                with contextlib.suppress(LinkError):
                    await self.request_streams()

    async def _home(self, sink: Callable[[Sample], None]) -> None:
        # HOME_POSITION is among the streams asked for at connect (REQUESTED_STREAMS). No
        # telemetry.set_rate_home here: MAVSDK runs it as a blocking native call in a worker thread,
        # and one still pending when the link closes never returns (seen in CI under load: the
        # thread pool, and the process with it, could not shut down).
        async for home in self.telemetry.subscribe_home():
            if math.isfinite(home.latitude_deg) and math.isfinite(home.longitude_deg):
                self.home = (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)


async def _target_of(system) -> tuple[int, int]:  # type: ignore[no-untyped-def]
    """The autopilot's system id and component (autopilot 1 when it has one, else its first)."""
    system_id = int(await system.get_system_id())
    components = [int(c) for c in await system.component_ids()]
    component = AUTOPILOT_COMPONENT if AUTOPILOT_COMPONENT in components or not components else components[0]
    return system_id, component


def command_long_fields(command: int, params: Sequence[float]) -> dict[str, object]:
    """COMMAND_LONG's fields but the target (which the link fills in); unused params are 0."""
    fields: dict[str, object] = {"command": command, "confirmation": 0}
    for k in range(7):
        fields[f"param{k + 1}"] = float(params[k]) if k < len(params) else 0.0
    return fields


def _accepted_opaque_id(message, system_id: int) -> int | None:  # type: ignore[no-untyped-def]
    """The ``opaque_id`` of an accepting MISSION_ACK for the mission plan from ``system_id`` (0: none sent)."""
    if message.system_id != system_id:
        return None
    try:
        fields = json.loads(message.fields_json)
    except ValueError:
        return None
    if int(fields.get("type", -1)) != MISSION_RESULT_ACCEPTED or \
            int(fields.get("mission_type", MISSION_TYPE_MISSION)) != MISSION_TYPE_MISSION:
        return None
    return int(fields.get("opaque_id", 0) or 0)


SERIOUS_LEVELS = frozenset({"WARNING", "ERROR", "CRITICAL", "ALERT", "EMERGENCY"})


def _serious(level: object) -> bool:
    """A STATUSTEXT severity or an event's log level (MAVSDK enums) of a warning or worse; unknown
    counts as serious, so that nothing the autopilot said is hidden for want of a level."""
    name = getattr(level, "name", None)
    return name is None or str(name).upper() in SERIOUS_LEVELS


def _global_position(message) -> PositionSample | None:  # type: ignore[no-untyped-def]
    try:
        f = json.loads(message.fields_json)
        if f["lat"] == 0 and f["lon"] == 0:
            return None  # ArduPilot streams 0, 0 until its EKF has an origin: no position yet
        return PositionSample(f["time_boot_ms"] / 1e3, f["lat"] / 1e7, f["lon"] / 1e7, f["relative_alt"] / 1e3,
                              f["vx"] / 100.0, f["vy"] / 100.0, f["vz"] / 100.0)
    except (ValueError, TypeError, KeyError):
        return None


def _mission_current(message) -> MissionCurrentSample | None:  # type: ignore[no-untyped-def]
    try:
        fields = json.loads(message.fields_json)
        return MissionCurrentSample(int(fields.get("seq", 0)), int(fields.get("total", 0)),
                                    int(fields.get("mission_state", 0)), int(fields.get("mission_id", 0) or 0))
    except (ValueError, TypeError):
        return None
