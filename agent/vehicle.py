"""The vehicle adapter: MAVSDK 4 (native binding) to PX4 or ArduPilot, behind one small class.

Nothing outside this module sees a MAVSDK object. What differs between the autopilots lives in
a :class:`Dialect` (notes section 1.8/1.9/7): ArduPilot's seq 0 is home; ArduPilot streams no
telemetry until asked; ArduPilot does not take off from an AUTO start on the ground; ArduPilot
uploads are not atomic and keep flying the old current item; PX4 takes the item marked
``current=1`` as the resume point of an in-flight upload.

Every upload is confirmed: the mission is downloaded again and compared item by item where the
autopilot is not atomic, the current item is set, and MISSION_CURRENT must report it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem as WireItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.autopilot import Autopilot

from agent.errors import CommandRejected, LinkError, LinkTimeout
from modules.mavlink_commands import MAV_CMD
from modules.trajectory import MissionItem

log = logging.getLogger("umca.vehicle")

VALID_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
# Messages ArduPilot must be asked for (notes 7.1): HEARTBEAT is always sent.
ARDUPILOT_STREAMS = {
    "SYS_STATUS": 1, "GPS_RAW_INT": 24, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33, "MISSION_CURRENT": 42, "VFR_HUD": 74, "BATTERY_STATUS": 147,
    "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245,
}
STREAM_RATE_HZ = 4.0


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
    fraction: float


@dataclass(frozen=True, slots=True)
class StatusSample:
    armed: bool | None = None
    in_air: bool | None = None
    mode: str | None = None


@dataclass(frozen=True, slots=True)
class MissionCurrentSample:
    seq: int  # the autopilot's numbering
    total: int
    state: int  # MISSION_STATE: 1 none, 2 not started, 3 active, 4 paused, 5 complete


@dataclass(frozen=True, slots=True)
class LinkSample:
    connected: bool


@dataclass(frozen=True, slots=True)
class StatusTextSample:
    text: str


Sample = (PositionSample | BatterySample | StatusSample | MissionCurrentSample
          | LinkSample | StatusTextSample)


# --- dialects -------------------------------------------------------------------------------

def _wire(item: MissionItem, seq: int, current: bool) -> WireItem:
    return WireItem(seq=seq, frame=item.frame, command=item.command, current=1 if current else 0,
                    autocontinue=item.autocontinue, param1=float(item.param1), param2=float(item.param2),
                    param3=float(item.param3), param4=float(item.param4), x=int(item.x), y=int(item.y),
                    z=float(item.z), mission_type=item.mission_type)


class Dialect:
    """PX4: items go as they are; the resume item is marked ``current``; uploads are atomic."""

    name = "px4"
    offset = 0  # autopilot seq = our index + offset
    atomic_upload = True

    def to_wire(self, items: Sequence[MissionItem], home: tuple[float, float, float],
                resume: int | None) -> list[WireItem]:
        # MAVSDK insists on exactly one item flagged current (CURRENT_INVALID otherwise).
        current = 0 if resume is None else resume
        return [_wire(item, k, k == current) for k, item in enumerate(items)]

    def fence_to_wire(self, fence: Sequence[MissionItem]) -> list[WireItem]:
        return [_wire(item, k, False) for k, item in enumerate(fence)]


class ArduPilotDialect(Dialect):
    """ArduPilot: a home placeholder at seq 0; verify uploads; set the current item explicitly."""

    name = "ardupilot"
    offset = 1
    atomic_upload = False

    def to_wire(self, items: Sequence[MissionItem], home: tuple[float, float, float],
                resume: int | None) -> list[WireItem]:
        lat, lon, amsl = home
        # ArduPilot ignores the current flag (the current item is set afterwards); MAVSDK wants one.
        placeholder = WireItem(seq=0, frame=0, command=MAV_CMD["MAV_CMD_NAV_WAYPOINT"], current=1, autocontinue=1,
                               param1=0.0, param2=0.0, param3=0.0, param4=0.0,
                               x=round(lat * 1e7), y=round(lon * 1e7), z=float(amsl), mission_type=0)
        return [placeholder] + [_wire(item, k + 1, False) for k, item in enumerate(items)]


def _same_item(a: WireItem, b: WireItem) -> bool:
    def close(p: float, q: float) -> bool:
        return (math.isnan(p) and math.isnan(q)) or abs(p - q) <= 1e-3 * max(1.0, abs(p))
    return (a.command == b.command and a.frame == b.frame and abs(a.x - b.x) <= 1 and abs(a.y - b.y) <= 1
            and close(a.z, b.z) and all(close(getattr(a, f"param{i}"), getattr(b, f"param{i}")) for i in range(1, 5)))


# --- the link -------------------------------------------------------------------------------

class VehicleLink:
    """One autopilot over one MAVSDK connection. Use as ``async with VehicleLink(url) as v:``."""

    def __init__(self, url: str, *, connect_timeout_s: float = 30.0, logger: logging.Logger | None = None) -> None:
        if not url.startswith(VALID_SCHEMES):
            raise LinkError(f"vehicle url {url!r}: expected one of {', '.join(s + '...' for s in VALID_SCHEMES)}")
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.log = logger or log
        self.dialect: Dialect = Dialect()
        self.home: tuple[float, float, float] | None = None  # lat, lon, amsl
        self._mavsdk: Mavsdk | None = None
        self._fence_uploaded: bool | None = None  # None: unknown (clear it on the first upload)
        self.autopilot = "unknown"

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
            self.dialect = ArduPilotDialect() if self.autopilot == "ardupilot" else Dialect()
            self.mission = MissionRawAsync(system)
            self.telemetry = TelemetryAsync(system)
            self.action = ActionAsync(system)
            self.param = ParamAsync(system)
            self.direct = MavlinkDirectAsync(system)
            self.log.info("vehicle: %s autopilot on %s", self.autopilot, self.url)
            if self.autopilot == "ardupilot":
                await self.request_streams()
        except BaseException:
            await self._mavsdk.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._mavsdk is not None:
            await self._mavsdk.__aexit__(None, None, None)
            self._mavsdk = None

    # -- commands ----------------------------------------------------------------------------

    async def command_long(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """Send COMMAND_LONG and return the MAV_RESULT of its final COMMAND_ACK."""
        fields = {"target_system": 1, "target_component": 1, "command": command, "confirmation": 0}
        for k in range(7):
            fields[f"param{k + 1}"] = float(params[k]) if k < len(params) else 0.0
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
        message = MavlinkMessage(message_name="COMMAND_LONG", system_id=0, component_id=0, target_system_id=1,
                                 target_component_id=1, fields_json=json.dumps(fields))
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
        """ArduPilot sends nothing but heartbeats until each message is requested (notes 7.1)."""
        interval_us = 1e6 / STREAM_RATE_HZ
        for name, msg_id in ARDUPILOT_STREAMS.items():
            result = await self.command_long(511, msg_id, interval_us)
            if result != 0:
                self.log.warning("vehicle: stream %s refused (MAV_RESULT %d)", name, result)

    async def _call(self, what: str, coro) -> None:  # type: ignore[no-untyped-def]
        try:
            async with asyncio.timeout(30.0):
                await coro
        except TimeoutError:
            raise LinkTimeout(f"{what}: no answer within 30 s") from None
        except MavsdkError as exc:
            raise CommandRejected(getattr(exc, "result", exc), what) from exc

    async def arm(self, *, timeout_s: float = 90.0) -> None:
        """Arm, retrying while the autopilot refuses for a passing reason (EKF not ready, notes 7.5)."""
        deadline = asyncio.get_running_loop().time() + timeout_s
        while True:
            try:
                await self._call("arm", self.action.arm())
                return
            except CommandRejected as exc:
                if asyncio.get_running_loop().time() > deadline:
                    raise CommandRejected(exc.result, f"arm (refused for {timeout_s:g} s)") from exc
                self.log.info("vehicle: arming refused (%s); retrying", exc)
                await asyncio.sleep(1.0)

    async def take_off_and_start(self, altitude_m: float, *,
                                 start_mission: Callable[[], bool] = lambda: True) -> None:
        """Arm and start the uploaded mission from the ground, as each autopilot needs it.

        ``start_mission`` is asked once airborne (ArduPilot's climb can take a while): False leaves
        the vehicle holding at altitude, e.g. when the operator paused meanwhile.
        """
        await self.arm()
        if self.autopilot == "ardupilot":
            # AUTO from the ground does not take off (notes 7.2): GUIDED take-off first.
            await self._call("set_takeoff_altitude", self.action.set_takeoff_altitude(altitude_m))
            await self._call("takeoff", self.action.takeoff())
            await self._wait_altitude(altitude_m * 0.9, timeout_s=120.0, until=lambda: not start_mission())
            if not start_mission():
                return
        await self._call("start_mission", self.mission.start_mission())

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
        await self._call("hold", self.action.hold())

    async def resume(self) -> None:
        await self._call("start_mission", self.mission.start_mission())

    async def return_home(self) -> None:
        await self._call("return_to_launch", self.action.return_to_launch())

    async def set_speed(self, speed_m_s: float) -> None:
        await self._call("set_current_speed", self.action.set_current_speed(speed_m_s))

    async def set_current(self, index: int) -> None:
        """Make our item ``index`` the current one (autopilot numbering handled here)."""
        await self._call("set_current_mission_item", self.mission.set_current_mission_item(index + self.dialect.offset))

    # -- mission transfer ----------------------------------------------------------------------

    async def upload(self, items: Sequence[MissionItem], fence: Sequence[MissionItem], *,
                     resume: int | None, in_flight: bool, wait_current: Callable[[int], asyncio.Future] | None = None) -> None:
        """Upload mission and fence; in flight, continue at our item ``resume``; confirm it all."""
        if self.home is None:
            raise LinkError("upload: the vehicle has not reported a home position yet")
        wire = self.dialect.to_wire(items, self.home, resume if in_flight else None)
        await self.upload_fence(fence)
        await self._call("upload_mission", self.mission.upload_mission(wire))
        if not self.dialect.atomic_upload:
            await self._verify(wire)
        if in_flight and resume is not None:
            target_seq = resume + self.dialect.offset
            if self.autopilot == "ardupilot" or wait_current is None:
                await self.set_current(resume)
            if wait_current is not None:
                try:
                    async with asyncio.timeout(5.0):
                        await wait_current(target_seq)
                except TimeoutError:
                    # PX4 may keep the old index if the current flag was ignored: set it and wait again.
                    await self.set_current(resume)
                    try:
                        async with asyncio.timeout(5.0):
                            await wait_current(target_seq)
                    except TimeoutError:
                        raise LinkTimeout(f"upload: MISSION_CURRENT never reported item {target_seq}") from None

    async def upload_fence(self, fence: Sequence[MissionItem]) -> None:
        """Replace the vehicle's geofence (exclusion polygons); an empty fence clears it."""
        fence_wire = self.dialect.fence_to_wire(fence)
        if fence_wire:
            await self._call("upload_geofence", self.mission.upload_geofence(fence_wire))
        elif self._fence_uploaded is not False:
            await self._clear_fence()
        self._fence_uploaded = bool(fence_wire)

    async def _clear_fence(self) -> None:
        """MAVSDK will not upload an empty list: clear the fence plan with MISSION_CLEAR_ALL.

        The vehicle's MISSION_ACK must be in before the next transfer starts, or MAVSDK takes it
        for an answer in that transfer and fails it (PROTOCOL_ERROR).
        """
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
        fields = {"target_system": 1, "target_component": 1, "mission_type": 1}
        message = MavlinkMessage(message_name="MISSION_CLEAR_ALL", system_id=0, component_id=0, target_system_id=1,
                                 target_component_id=1, fields_json=json.dumps(fields))
        acks = self.direct.subscribe_message("MISSION_ACK")
        try:
            waiter = asyncio.ensure_future(anext(acks))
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
        """Non-atomic autopilots: read the mission back and compare (notes 7.4)."""
        try:
            async with asyncio.timeout(30.0):
                held = await self.mission.download_mission()
        except TimeoutError:
            raise LinkTimeout("upload check: mission download timed out") from None
        except MavsdkError as exc:
            raise CommandRejected(getattr(exc, "result", exc), "upload check: download_mission") from exc
        # seq 0 is home on ArduPilot: the autopilot rewrites it with its own home.
        if len(held) != len(wire) or not all(_same_item(a, b) for a, b in zip(held[1:], wire[1:], strict=False)):
            raise CommandRejected("MISMATCH", f"upload check: the vehicle holds {len(held)} items that differ "
                                  f"from the {len(wire)} sent")

    # -- telemetry ---------------------------------------------------------------------------

    async def stream(self, sink: Callable[[Sample], None]) -> None:
        """Feed every telemetry sample to ``sink`` until cancelled: one subscription per stream."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._pump(self.direct.subscribe_message("GLOBAL_POSITION_INT"), _global_position, sink),
                           name="position")
            tg.create_task(self._pump(self.telemetry.subscribe_battery(), lambda b: BatterySample(
                float(b.remaining_percent) / 100.0 if b.remaining_percent > 1.0 else float(b.remaining_percent)), sink),
                name="battery")
            tg.create_task(self._pump(self.telemetry.subscribe_armed(), lambda a: StatusSample(armed=bool(a)), sink),
                           name="armed")
            tg.create_task(self._pump(self.telemetry.subscribe_in_air(), lambda a: StatusSample(in_air=bool(a)), sink),
                           name="in_air")
            tg.create_task(self._pump(self.telemetry.subscribe_flight_mode(), lambda m: StatusSample(
                mode=getattr(m, "name", str(m)).lower()), sink), name="mode")
            tg.create_task(self._pump(self.telemetry.subscribe_status_text(), lambda s: StatusTextSample(s.text), sink),
                           name="statustext")
            tg.create_task(self._pump(self.system.is_connected_state(), lambda c: LinkSample(bool(c)), sink),
                           name="link")
            tg.create_task(self._pump(self.direct.subscribe_message("MISSION_CURRENT"), _mission_current, sink),
                           name="mission_current")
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

    async def _home(self, sink: Callable[[Sample], None]) -> None:
        if self.autopilot == "ardupilot":
            with contextlib.suppress(MavsdkError):
                await self.telemetry.set_rate_home(1.0)
        async for home in self.telemetry.subscribe_home():
            if math.isfinite(home.latitude_deg) and math.isfinite(home.longitude_deg):
                self.home = (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)


def _global_position(message) -> PositionSample | None:  # type: ignore[no-untyped-def]
    try:
        f = json.loads(message.fields_json)
        return PositionSample(f["time_boot_ms"] / 1e3, f["lat"] / 1e7, f["lon"] / 1e7, f["relative_alt"] / 1e3,
                              f["vx"] / 100.0, f["vy"] / 100.0, f["vz"] / 100.0)
    except (ValueError, TypeError, KeyError):
        return None


def _mission_current(message) -> MissionCurrentSample | None:  # type: ignore[no-untyped-def]
    try:
        fields = json.loads(message.fields_json)
        return MissionCurrentSample(int(fields.get("seq", 0)), int(fields.get("total", 0)),
                                    int(fields.get("mission_state", 0)))
    except (ValueError, TypeError):
        return None
