"""The MAVLink side of the simulated vehicle: UDP links, streams, commands, protocols.

Two links like PX4 SITL's: each sends to a default peer (127.0.0.1:API_PORT and
127.0.0.1:GCS_PORT) from its own socket, and answers whoever last talked to it. Each link keeps
its own message-interval table and upload transfer, as autopilots do per MAVLink instance.
Physics runs in fixed simulated-time steps, ``speedup`` times faster than the wall clock;
every MAVLink timestamp is simulated time.
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

os.environ.setdefault("MAVLINK20", "1")

import contextlib

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

from . import missions as M
from .config import SimConfig
from .faults import DOWN, UP, LinkFaults
from .flavour import ACCEPTED, DENIED, FAILED, UNSUPPORTED, make_flavour
from .geo import ip
from .trace import Trace
from .vehicle import ON_GROUND, Vehicle

SYSID, COMPID = 1, 1
MAV_TYPE_GCS = 6
GCS_HEARTBEAT_TIMEOUT_S = 2.5  # PX4 telemetry_status HEARTBEAT_TIMEOUT_US
MIN_WALL_INTERVAL = 0.04  # never stream one message faster than 25 Hz wall, whatever the speed-up
TICK_WALL = 0.01

HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE = 0, 1, 2, 24, 30
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, MISSION_CURRENT, VFR_HUD = 32, 33, 42, 74
AUTOPILOT_VERSION, BATTERY_STATUS, HOME_POSITION, EXTENDED_SYS_STATE = 148, 147, 242, 245

# PX4-like default rates in simulated Hz; ArduPilot streams nothing but HEARTBEAT until asked.
PX4_STREAMS = {SYS_STATUS: 2, SYSTEM_TIME: 1, GPS_RAW_INT: 5, ATTITUDE: 10,
               LOCAL_POSITION_NED: 10, GLOBAL_POSITION_INT: 10, MISSION_CURRENT: 1, VFR_HUD: 4,
               BATTERY_STATUS: 1, HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 2}
# ArduPilot REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> the messages we have
DATA_STREAM_GROUPS = {
    2: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT, EXTENDED_SYS_STATE),  # EXTENDED_STATUS
    6: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),                        # POSITION
    10: (ATTITUDE,),                                                     # EXTRA1
    11: (VFR_HUD,),                                                      # EXTRA2
    12: (BATTERY_STATUS, SYSTEM_TIME),                                   # EXTRA3
}

SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 0x200000 | 0x2000000)
GPS_BIT, PREARM_BIT = 32, 0x10000000

CMD_NAMES = {v.name: k for k, v in mavlink.enums["MAV_CMD"].items()}
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}


def cmd_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry else str(command)


def pack(mav: mavlink.MAVLink, msg, extension: bytes = b"") -> bytes:
    """Pack ``msg``; ``extension`` appends MAVLink 2 extension fields newer than pymavlink's XML
    (``opaque_id`` on MISSION_ACK/COUNT, the plan ids on MISSION_CURRENT)."""
    frame = msg.pack(mav)
    if not extension:
        return frame
    plen = frame[1]
    payload = frame[10:10 + plen].ljust(type(msg).unpacker.size, b"\0") + extension
    payload = payload.rstrip(b"\0") or b"\0"
    header = bytes([0xFD, len(payload), 0, 0]) + frame[4:10]
    crc = x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", msg.crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


@dataclass
class Link:
    name: str
    default_peer: tuple[str, int]
    flavour_streams_on: bool
    peer: tuple[str, int] = ("127.0.0.1", 0)
    transport: asyncio.DatagramTransport | None = None
    mav: mavlink.MAVLink = field(default_factory=lambda: mavlink.MAVLink(None, SYSID, COMPID))
    intervals: dict[int, float] = field(default_factory=dict)  # msgid -> simulated seconds
    next_due: dict[int, float] = field(default_factory=dict)   # msgid -> wall time
    upload: M.Upload | None = None
    last_done: tuple[int, int, int, int] | None = None  # type, count, result, opaque id
    gcs_heard_t: float | None = None  # vehicle time of the last ground-station HEARTBEAT on this link
    faults: LinkFaults | None = None
    clock: Callable[[], float] = lambda: 0.0  # vehicle time, for the faults' silent windows

    def __post_init__(self) -> None:
        self.peer = self.default_peer
        self.mav.robust_parsing = True
        self.reset()

    def reset(self) -> None:
        """The link as the autopilot boots it: default streams only, no transfer, seq 0."""
        self.intervals = {HEARTBEAT: 1.0}
        if self.flavour_streams_on:
            self.intervals.update({k: 1.0 / hz for k, hz in PX4_STREAMS.items()})
        self.next_due = {}
        self.upload = None
        self.last_done = None
        self.mav.seq = 0

    def send(self, data: bytes) -> None:
        if self.faults is not None:
            if not self.faults.passes(DOWN, self.clock()):
                return
            if self.faults.delay_s > 0:
                asyncio.get_running_loop().call_later(self.faults.delay_s, self._sendto, data)
                return
        self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(data, self.peer)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, server: SimServer, index: int) -> None:
        self.server, self.index = server, index

    @property
    def link(self) -> Link:
        """The server's link now (a new flight replaces the links, the sockets stay)."""
        return self.server.links[self.index]

    def datagram_received(self, data: bytes, addr) -> None:
        faults = self.link.faults
        if faults is not None:
            if not faults.passes(UP, self.link.clock()):
                return
            if faults.delay_s > 0:
                asyncio.get_running_loop().call_later(faults.delay_s, self._deliver, data, addr)
                return
        self._deliver(data, addr)

    def _deliver(self, data: bytes, addr) -> None:
        self.link.peer = (addr[0], addr[1])
        try:
            msgs = self.link.mav.parse_buffer(data) or []
        except Exception:  # a garbled datagram must never take the vehicle down
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            try:
                self.server.handle(self.link, msg)
            except Exception as exc:  # keep flying and answering, but say so
                self.server.vehicle.record("error", where=msg.get_type(), error=repr(exc))

    def error_received(self, exc: Exception) -> None:
        pass  # nobody listening on the peer port (ICMP unreachable): keep sending


BIND_TRIES = 20


async def _bind_clear_of(loop: asyncio.AbstractEventLoop, protocol: Callable[[], asyncio.DatagramProtocol],
                         host: str, peers: set[int]) -> asyncio.DatagramTransport:
    """A UDP socket on a port the kernel picks, but never one of the ``peers``' ports.

    The peers' ports are usually picked as free a moment before (bound, then released), so the
    kernel may hand one of them to this socket: the simulator's GCS link would then send to its own
    API socket, which takes the sender for the agent and answers it instead -- a loop between the
    simulator's two sockets, and an agent that never hears an autopilot (seen once in CI: the
    demo's agent timed out on "no autopilot answered")."""
    for _ in range(BIND_TRIES):
        transport, _ = await loop.create_datagram_endpoint(protocol, local_addr=(host, 0))
        if transport.get_extra_info("sockname")[1] not in peers:
            return transport
        transport.close()
    raise OSError(f"no local UDP port clear of the peer ports {sorted(peers)} after {BIND_TRIES} tries")


class SimServer:
    def __init__(self, config: SimConfig, api_port: int, gcs_port: int,
                 trace_path: str | None = None, bind_host: str = "127.0.0.1") -> None:
        self.api_port, self.gcs_port = api_port, gcs_port
        self.bind_host = bind_host
        self.dt = 1.0 / config.physics_hz
        self._boot(config, trace_path)

    def _boot(self, config: SimConfig, trace_path: str | None) -> None:
        """Everything a flight starts from: a fresh vehicle on the ground at home, fresh links."""
        self.cfg = config
        self.flavour = make_flavour(config.flavour)
        self.trace = Trace(trace_path)
        self.vehicle = Vehicle(config, self.flavour, self.trace)
        on = self.flavour.streams_on_by_default
        faults = LinkFaults(config.loss_pct, config.latency_ms, config.link_drops, config.seed,
                            uplink_drop_on_upload_s=config.uplink_drop_on_upload_s)
        # faults hit the API link only: the ground station stays a clean view of the vehicle
        self.links = [Link("api", ("127.0.0.1", self.api_port), on,
                           faults=faults if faults.active else None, clock=self.vehicle_time),
                      Link("gcs", ("127.0.0.1", self.gcs_port), on)]
        if faults.active:
            self.vehicle.record("link_faults", link="api", loss_pct=config.loss_pct,
                                latency_ms=config.latency_ms,
                                drops=[list(d) for d in config.link_drops],
                                uplink_drop_on_upload_s=config.uplink_drop_on_upload_s)
        self._rebooting = False
        self.boot_unix = time.time()
        self._after_ack: list[tuple] = []
        self._wall0 = time.monotonic()

    def new_flight(self, seed: int, trace_path: str | None) -> None:
        """End this flight's trace and start another flight on the same sockets, as a simulator
        process started afresh with ``seed`` and ``trace_path`` would: a new vehicle (on the
        ground at home, full battery, no mission, parameters at their defaults, clock at 0), new
        links (boot-time streams, peers back to the default ports, no transfer), new random
        streams. Nothing of the previous flight survives but the UDP sockets."""
        self._end_trace()
        transports = [link.transport for link in self.links]
        self._boot(replace(self.cfg, seed=seed), trace_path)
        for link, transport in zip(self.links, transports, strict=True):
            link.transport = transport

    def _end_trace(self) -> None:
        self.vehicle.trace_sample()
        self.vehicle.record("end")
        self.trace.close()

    def vehicle_time(self) -> float:
        return self.vehicle.t

    # ------------------------------------------------------------------ lifecycle
    async def run(self, stop: asyncio.Event, ready: asyncio.Event | None = None) -> None:
        loop = asyncio.get_running_loop()
        peers = {self.api_port, self.gcs_port}
        for index, link in enumerate(self.links):
            link.transport = await _bind_clear_of(
                loop, lambda index=index: _Protocol(self, index), self.bind_host, peers)
        if ready is not None:
            ready.set()
        self._wall0 = time.monotonic()
        last_flush = self._wall0
        try:
            while not stop.is_set():
                now = time.monotonic()
                sim_target = (now - self._wall0) * self.cfg.speedup
                steps = 0
                while self.vehicle.t + self.dt <= sim_target and steps < 400:
                    self.vehicle.step(self.dt)
                    self._drain_outbox()
                    steps += 1
                if steps == 400:  # we cannot keep up: slow the clock rather than spiral
                    self._wall0 = now - self.vehicle.t / self.cfg.speedup
                self._streams(now)
                self._poll_uploads(now)
                if now - last_flush > 1.0:
                    self.trace.flush()
                    last_flush = now
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), TICK_WALL)
        finally:
            self._end_trace()
            for link in self.links:
                if link.transport is not None:
                    link.transport.close()

    # ------------------------------------------------------------------ sending
    def _send(self, link: Link, msg, extension: bytes = b"") -> None:
        link.send(pack(link.mav, msg, extension))

    def _broadcast(self, build) -> None:
        for link in self.links:
            built = build(link)
            if built is not None:
                msg, ext = built if isinstance(built, tuple) else (built, b"")
                self._send(link, msg, ext)

    def _drain_outbox(self) -> None:
        v = self.vehicle
        while v.outbox:
            out = v.outbox.pop(0)
            if out.kind == "statustext":
                sev, text = out.args
                self._broadcast(lambda ln, s=sev, t=text: ln.mav.statustext_encode(
                    s, t.encode()[:50]) if self._hears_texts(ln) else None)
            elif out.kind == "item_reached":
                self._broadcast(lambda ln, s=out.args[0]: ln.mav.mission_item_reached_encode(s))
            elif out.kind == "mission_current":
                self._broadcast(lambda ln: self.build(ln, MISSION_CURRENT))
            elif out.kind == "home":
                self._broadcast(lambda ln: self.build(ln, HOME_POSITION))

    def _streams(self, now: float) -> None:
        for link in self.links:
            for msgid, interval in list(link.intervals.items()):
                if interval <= 0:
                    continue
                if now >= link.next_due.get(msgid, 0.0):
                    link.next_due[msgid] = now + max(interval / self.cfg.speedup,
                                                     MIN_WALL_INTERVAL)
                    built = self.build(link, msgid)
                    if built is not None:
                        msg, ext = built if isinstance(built, tuple) else (built, b"")
                        self._send(link, msg, ext)

    def build(self, link: Link, msgid: int):
        """The message ``msgid`` now, or None if the vehicle does not have it."""
        v, mav, fl = self.vehicle, link.mav, self.flavour
        t_ms = int(v.since_boot * 1000) & 0xFFFFFFFF
        if msgid == HEARTBEAT:
            base = 1 | 16 | (128 if v.armed else 0)
            if v.mode.behaviour != "manual":
                base |= 8
            if v.mode.behaviour in ("mission", "rtl", "land", "takeoff"):
                base |= 4
            status = 4 if v.armed else 3
            return mav.heartbeat_encode(2, fl.autopilot, base, v.mode.custom_mode, status, 3)
        if msgid == SYS_STATUS:
            health = SENSORS | ((GPS_BIT | PREARM_BIT) if v.ekf_ready else 0)
            if v.ekf_ready and v.battery_fraction < v._battery_low_fraction():
                health &= ~PREARM_BIT
            volts = self._volts()
            return mav.sys_status_encode(SENSORS | PREARM_BIT, SENSORS | PREARM_BIT, health, 250,
                                         int(volts * 1000), int(self._amps() * 100),
                                         int(v.reported_battery_fraction() * 100), 0, 0, 0, 0, 0, 0)
        if msgid == SYSTEM_TIME:
            return mav.system_time_encode(int((self.boot_unix + v.t) * 1e6), t_ms)
        if msgid == GPS_RAW_INT:
            lat, lon, amsl, _, _, _ = v.reported_position()
            fix = 3 if v.since_boot >= min(1.0, v.ekf_delay) else 1
            speed = math.hypot(v.vel[0], v.vel[1])
            cog = int((math.degrees(math.atan2(v.vel[0], v.vel[1])) % 360) * 100)
            return mav.gps_raw_int_encode(int(v.since_boot * 1e6), fix, int(lat * 1e7), int(lon * 1e7),
                                          int(amsl * 1000), 80, 120, int(speed * 100),
                                          cog if speed > 0.2 else 65535, 12)
        if msgid == GLOBAL_POSITION_INT:
            lat, lon, amsl, rel, _, _ = v.reported_position()
            if fl.zero_position_before_ekf and not v.ekf_ready:
                lat = lon = amsl = rel = 0.0
            hdg = int((math.degrees(v.yaw) % 360) * 100)
            return mav.global_position_int_encode(
                t_ms, int(lat * 1e7), int(lon * 1e7), int(amsl * 1000), int(rel * 1000),
                int(v.vel[1] * 100), int(v.vel[0] * 100), int(-v.vel[2] * 100), hdg)
        if msgid == LOCAL_POSITION_NED:
            _, _, _, _, x, y = v.reported_position()
            z = v.pos[2] + v.gps_err[2]
            return mav.local_position_ned_encode(t_ms, y, x, -z, v.vel[1], v.vel[0], -v.vel[2])
        if msgid == ATTITUDE:
            roll, pitch, yaw = v.attitude()
            if yaw > math.pi:
                yaw -= 2 * math.pi
            return mav.attitude_encode(t_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)
        if msgid == VFR_HUD:
            speed = math.hypot(v.vel[0], v.vel[1])
            air = math.hypot(v.vel[0] - v.wind[0], v.vel[1] - v.wind[1])
            throttle = 0 if not v.armed else (15 if not v.airborne else 50)
            return mav.vfr_hud_encode(air, speed, int(math.degrees(v.yaw) % 360), throttle,
                                      self.cfg.home[2] + v.pos[2], v.vel[2])
        if msgid == EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(0, v.landed)
        if msgid == BATTERY_STATUS:
            volts = self._volts()
            cells = [int(volts * 1000)] + [65535] * 9
            used_wh = self.cfg.battery_wh - v.battery_wh
            return mav.battery_status_encode(
                0, 1, 1, 32767, cells, int(self._amps() * 100), int(used_wh / 14.8 * 1000),
                int(used_wh * 36), int(v.reported_battery_fraction() * 100),
                int(v.battery_wh / max(self.cfg.hover_power_w, 1) * 3600))
        if msgid == HOME_POSITION:
            if not v.home_set:
                return None
            hx, hy, hz = v.home_xyz
            return mav.home_position_encode(int(v.home_lat * 1e7), int(v.home_lon * 1e7),
                                            int(v.home_alt * 1000), hy, hx, -hz, [1, 0, 0, 0],
                                            0, 0, 0, int(v.since_boot * 1e6))
        if msgid == MISSION_CURRENT:
            seq, total, state = v.mission_current_fields()
            mode = 1 if v.mode.behaviour == "mission" else 2
            msg = mav.mission_current_encode(seq, total, state, mode)
            if not fl.plan_ids:
                return msg
            ids = struct.pack("<III", v.store.opaque_id(M.MISSION), v.store.opaque_id(M.FENCE),
                              v.store.opaque_id(M.RALLY))
            return msg, ids
        if msgid == AUTOPILOT_VERSION:
            uid = (self.cfg.seed * 2654435761 + 0x5EED) & 0xFFFFFFFFFFFFFFFF
            return mav.autopilot_version_encode(
                fl.capabilities, fl.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                *fl.usb_ids,
                uid)
        return None

    def _volts(self) -> float:
        return 14.0 + 2.8 * self.vehicle.reported_battery_fraction()

    def _amps(self) -> float:
        v = self.vehicle
        if not v.armed:
            return 0.3
        return (self.cfg.hover_power_w * (1.0 if v.airborne else 0.1)) / self._volts()

    def _hears_texts(self, link: Link) -> bool:
        """Is a STATUSTEXT sent on ``link``? PX4 sends them only where a ground station's heartbeat
        came within 2.5 s (Flavour.statustext_needs_gcs); ArduPilot everywhere."""
        if not self.flavour.statustext_needs_gcs:
            return True
        return link.gcs_heard_t is not None and self.vehicle.t - link.gcs_heard_t <= GCS_HEARTBEAT_TIMEOUT_S

    def _on_heartbeat(self, link: Link, msg) -> None:
        if msg.type == MAV_TYPE_GCS:
            link.gcs_heard_t = self.vehicle.t

    # ------------------------------------------------------------------ receiving
    def handle(self, link: Link, msg) -> None:
        kind = msg.get_type()
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return
        target = getattr(msg, "target_system", SYSID)
        if target not in (0, SYSID):
            return
        handler(link, msg)

    def _ack(self, link: Link, msg, command: int, result: int) -> None:
        self._send(link, link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                     msg.get_srcComponent()))

    def _on_command_long(self, link: Link, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        result = self.command(link, msg.command, p, None)
        self._ack(link, msg, msg.command, result)
        self._flush_after_ack(link)

    def _on_command_int(self, link: Link, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        result = self.command(link, msg.command, p, msg.frame)
        self._ack(link, msg, msg.command, result)
        self._flush_after_ack(link)

    def _flush_after_ack(self, link: Link) -> None:
        """Messages a command asked for go out after its COMMAND_ACK, as PX4 orders them; a
        reboot happens after its ACK: every link comes back with its boot-time streams."""
        while self._after_ack:
            msg, ext = self._after_ack.pop(0)
            self._send(link, msg, ext)
        if self._rebooting:
            self._rebooting = False
            for each in self.links:
                each.reset()

    def _position_from_params(self, p: tuple, frame: int | None) -> tuple[float, float, float]:
        """Local (x, y, z above home) from a command's lat/lon/alt (NaN = keep current)."""
        v = self.vehicle
        if frame is None:
            lat, lon, alt = p[4], p[5], p[6]
            relative = False
        else:
            lat, lon, alt = p[4] / 1e7, p[5] / 1e7, p[6]
            relative = frame in M.RELATIVE_FRAMES
            if p[4] == 0 and p[5] == 0:
                lat = lon = math.nan
        if math.isfinite(lat) and math.isfinite(lon):
            x, y = v.local_xy(lat, lon)
        else:
            x, y = v.pos[0], v.pos[1]
        z = v.pos[2] if not math.isfinite(alt) else alt if relative else alt - v.home_alt
        return x, y, z

    def command(self, link: Link, command: int, p: tuple, frame: int | None) -> int:
        v = self.vehicle
        result = self._command(link, command, p, frame)
        if command not in (511, 512, 520, 510):
            v.record("command", command=command, name=cmd_name(command),
                     params=[None if isinstance(x, float) and not math.isfinite(x) else x
                             for x in p], result=RESULT_NAMES.get(result, result))
        return result

    def _command(self, link: Link, command: int, p: tuple, frame: int | None) -> int:
        v, fl = self.vehicle, self.flavour
        if command == 400:
            force = ip(p[1]) == 21196
            return v.arm(force) if ip(p[0]) == 1 else v.disarm(force)
        if command == 22:
            alt = p[6]
            if frame is not None and frame in M.RELATIVE_FRAMES and fl.takeoff_altitude_amsl:
                alt = alt + v.home_alt
            return v.takeoff(alt)
        if command == 300:
            return v.mission_start(p[0])
        if command == 193:
            return v.pause_continue(ip(p[0]) == 1)
        if command == 176:
            mode = fl.mode_from_command(p[1], p[2])
            if mode is None:
                return DENIED
            return v.set_mode(mode, "command")
        if command == 20:
            return v.return_to_launch()
        if command == 21:
            return v.land()
        if command == 17:
            return v.hold()
        if command == 178:
            return v.change_speed(p[1])
        if command == 192:
            x, y, z = self._position_from_params(p, frame)
            return v.reposition(x, y, z, p[0], bool(ip(p[1]) & 1))
        if command == 195:
            lat, lon = (p[4], p[5]) if frame is None else (p[4] / 1e7, p[5] / 1e7)
            v.set_roi(lat, lon, p[6])
            return ACCEPTED
        if command == 224:
            return v.set_current(ip(p[0]))
        if command == 179:
            if ip(p[0]) == 1:
                v._set_home(v.pos[0], v.pos[1], 0.0)
            else:
                x, y, _ = self._position_from_params(p, frame)
                v._set_home(x, y, 0.0)
            return ACCEPTED
        if command == 511:
            return self._set_interval(link, ip(p[0]), p[1])
        if command == 510:
            interval = link.intervals.get(ip(p[0]), 0.0)
            self._after_ack.append((link.mav.message_interval_encode(
                ip(p[0]), int(interval * 1e6) if interval > 0 else -1), b""))
            return ACCEPTED
        if command == 512:
            return self._request_message(link, ip(p[0]))
        if command == 520:
            return self._request_message(link, AUTOPILOT_VERSION)
        if command == 410:
            return self._request_message(link, HOME_POSITION)
        if command == 246:
            return self._reboot(ip(p[0]))
        effect = v.do_command_effect(command, p, "command")
        if effect is not None:
            return effect
        return UNSUPPORTED

    def _reboot(self, autopilot_action: int) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1: 0 nothing, 1 reboot; shutdown is not simulated."""
        if autopilot_action == 0:
            return ACCEPTED
        if autopilot_action != 1:
            return UNSUPPORTED
        result = self.vehicle.reboot()
        self._rebooting = result == ACCEPTED
        return result

    def _set_interval(self, link: Link, msgid: int, interval_us: float) -> int:
        if msgid not in PX4_STREAMS and msgid != HEARTBEAT:
            return UNSUPPORTED
        if interval_us < 0:
            link.intervals[msgid] = 0.0
        elif interval_us == 0:
            default = PX4_STREAMS.get(msgid, 1.0)
            link.intervals[msgid] = 1.0 / default
        else:
            link.intervals[msgid] = interval_us / 1e6
        link.next_due[msgid] = 0.0
        return ACCEPTED

    def _request_message(self, link: Link, msgid: int) -> int:
        built = self.build(link, msgid)
        if built is None:
            return UNSUPPORTED if msgid not in (HOME_POSITION,) else FAILED
        self._after_ack.append(built if isinstance(built, tuple) else (built, b""))
        return ACCEPTED

    def _on_set_mode(self, link: Link, msg) -> None:
        mode = self.flavour.mode_from_custom(msg.custom_mode)
        if mode is not None:
            self.vehicle.set_mode(mode, "SET_MODE")

    def _on_request_data_stream(self, link: Link, msg) -> None:
        groups = DATA_STREAM_GROUPS if msg.req_stream_id == 0 else \
            {msg.req_stream_id: DATA_STREAM_GROUPS.get(msg.req_stream_id, ())}
        rate = msg.req_message_rate if msg.start_stop else 0
        for ids in groups.values():
            for msgid in ids:
                link.intervals[msgid] = 1.0 / rate if rate > 0 else 0.0
                link.next_due[msgid] = 0.0

    def _on_timesync(self, link: Link, msg) -> None:
        if msg.tc1 == 0:
            self._send(link, link.mav.timesync_encode(int(self.vehicle.since_boot * 1e9), msg.ts1))

    def _on_set_position_target_global_int(self, link: Link, msg) -> None:
        if msg.type_mask & 0b111 == 0b111:
            return  # velocity/acceleration-only targets are not simulated
        p = (0, 0, 0, 0, msg.lat_int, msg.lon_int, msg.alt)
        x, y, z = self._position_from_params(p, msg.coordinate_frame)
        self.vehicle.set_guided_position(x, y, z)

    def _on_set_position_target_local_ned(self, link: Link, msg) -> None:
        if msg.type_mask & 0b111 == 0b111:
            return
        self.vehicle.set_guided_position(msg.y, msg.x, -msg.z)

    # parameters ------------------------------------------------------------------------------
    def _param_value(self, link: Link, name: str):
        names = sorted(self.vehicle.params)
        value, ptype = self.vehicle.params[name]
        return link.mav.param_value_encode(name.encode(), self.flavour.encode_param(value, ptype),
                                           ptype, len(names), names.index(name))

    def _on_param_request_list(self, link: Link, msg) -> None:
        for name in sorted(self.vehicle.params):
            self._send(link, self._param_value(link, name))

    def _on_param_request_read(self, link: Link, msg) -> None:
        names = sorted(self.vehicle.params)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return
            name = names[msg.param_index]
        else:
            name = _param_name(msg.param_id)
            if name not in self.vehicle.params:
                return
        self._send(link, self._param_value(link, name))

    def _on_param_set(self, link: Link, msg) -> None:
        name = _param_name(msg.param_id)
        entry = self.vehicle.params.get(name)
        if entry is None:
            return
        if msg.param_type == entry[1]:
            value = self.flavour.decode_param(msg.param_value, entry[1])
            if entry[1] != 9:
                value = round(value)
            entry[0] = value
            self.vehicle.record("param_set", name=name, value=value)
        self._broadcast(lambda ln: self._param_value(ln, name))

    # mission protocol ------------------------------------------------------------------------
    def _mission_ack(self, link: Link, msg, mission_type: int, result: int,
                     opaque: int = 0) -> None:
        ack = link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                          mission_type)
        self._send(link, ack, self._opaque(opaque))

    def _opaque(self, opaque: int) -> bytes:
        """The ``opaque_id`` extension, for flavours that send plan ids."""
        return struct.pack("<I", opaque) if opaque and self.flavour.plan_ids else b""

    def _request(self, link: Link, seq: int) -> None:
        up = link.upload
        assert up is not None
        self._send(link, link.mav.mission_request_int_encode(up.partner[0], up.partner[1], seq,
                                                             up.mission_type))

    def _on_mission_count(self, link: Link, msg) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in (M.MISSION, M.FENCE, M.RALLY):
            self._mission_ack(link, msg, mtype, M.UNSUPPORTED)
            return
        up = M.Upload(mtype, msg.count, (msg.get_srcSystem(), msg.get_srcComponent()),
                      time.monotonic(), strict_frames=self.flavour.strict_frames,
                      policy=self.flavour.storage)
        link.upload = up
        link.last_done = None
        if mtype == M.MISSION and link.faults is not None and \
                link.faults.mission_upload_begun(self.vehicle_time(), self.vehicle.airborne):
            self.vehicle.record("uplink_drop", link=link.name, seconds=link.faults.uplink_drop_on_upload_s)
        outcome = up.start(time.monotonic())
        if outcome.request is not None:
            self.vehicle.on_upload_begin(mtype, msg.count)
        self._apply_upload(link, msg, up, outcome)

    def _on_mission_item_int(self, link: Link, msg) -> None:
        self._upload_item(link, msg, M.MissionItem(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
            msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z,
            getattr(msg, "mission_type", 0)))

    def _on_mission_item(self, link: Link, msg) -> None:
        self._upload_item(link, msg, M.MissionItem(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
            msg.param2, msg.param3, msg.param4, round(msg.x * 1e7), round(msg.y * 1e7),
            msg.z, getattr(msg, "mission_type", 0)))

    def _upload_item(self, link: Link, msg, item: M.MissionItem) -> None:
        up = link.upload
        if up is None or up.done:
            done = link.last_done
            if done and item.mission_type == done[0] and item.seq == done[1] - 1:
                self._mission_ack(link, msg, done[0], done[2], done[3])  # our ACK was lost
            return
        if item.mission_type != up.mission_type:
            return
        outcome = up.on_item(item, time.monotonic())
        if (outcome.ack is None or outcome.ack == M.ACCEPTED) and item.seq == len(up.items) - 1:
            self.vehicle.on_upload_item(up.items[-1])
        self._apply_upload(link, msg, up, outcome)

    def _apply_upload(self, link: Link, msg, up: M.Upload, outcome: M.UploadOutcome) -> None:
        v = self.vehicle
        if outcome.request is not None:
            self._request(link, outcome.request)
            return
        if outcome.ack is None:
            return
        opaque = 0
        if outcome.committed is not None:
            v.on_upload_done(up.mission_type, outcome.committed, outcome.current_seq)
            opaque = v.store.opaque_id(up.mission_type)
        elif outcome.failed:
            v.on_upload_failed(up.mission_type)
        result_name = M.RESULT_NAMES.get(outcome.ack, str(outcome.ack))
        v.record("upload", mission_type=up.mission_type, count=up.count,
                 received=len(up.items), result=result_name,
                 accepted=outcome.committed is not None, link=link.name, opaque_id=opaque,
                 held=len(v.store.items(up.mission_type)))
        if outcome.ack == M.OPERATION_CANCELLED:
            v.say(4, self.flavour.text("upload_timeout"))
        link.last_done = (up.mission_type, up.count, outcome.ack, opaque)
        self._mission_ack(link, msg, up.mission_type, outcome.ack, opaque)

    def _poll_uploads(self, now: float) -> None:
        for link in self.links:
            up = link.upload
            if up is None or up.done:
                continue
            outcome = up.poll(now)
            if outcome is None:
                continue
            if outcome.request is not None:
                self._request(link, outcome.request)
            else:
                fake = _Src(*up.partner)
                self._apply_upload(link, fake, up, outcome)

    def _on_mission_request_list(self, link: Link, msg) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in (M.MISSION, M.FENCE, M.RALLY):
            self._mission_ack(link, msg, mtype, M.UNSUPPORTED)
            return
        count = len(self.vehicle.store.items(mtype))
        if self.flavour.home_is_item0 and mtype == M.MISSION:
            count = max(count, 1)  # ArduPilot always holds home at seq 0
        opaque = self.vehicle.store.opaque_id(mtype)
        cmsg = link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), count,
                                             mtype)
        self._send(link, cmsg, self._opaque(opaque))

    def _download_item(self, link: Link, msg) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in (M.MISSION, M.FENCE, M.RALLY):
            return
        items = self.vehicle.store.items(mtype)
        seq = msg.seq
        v = self.vehicle
        if self.flavour.home_is_item0 and mtype == M.MISSION and seq == 0:
            # all zeros until the vehicle has a home (notes 7.10), then its home
            item = M.MissionItem(0, M.FRAME_GLOBAL, M.NAV_WAYPOINT, 0, 1)
            if v.home_set:
                item = replace(item, x=round(v.home_lat * 1e7), y=round(v.home_lon * 1e7),
                               z=v.home_alt)
        elif seq < len(items):
            item = items[seq]
        else:
            self._mission_ack(link, msg, mtype, M.INVALID_SEQUENCE)
            return
        current = 1 if (mtype == M.MISSION and seq == v.cur) else 0
        self._send(link, link.mav.mission_item_int_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), item.seq, item.frame, item.command,
            current, item.autocontinue, item.param1, item.param2, item.param3, item.param4,
            item.x, item.y, item.z, mtype))

    _on_mission_request_int = _download_item
    _on_mission_request = _download_item  # legacy request: answered with MISSION_ITEM_INT

    def _on_mission_ack(self, link: Link, msg) -> None:
        pass  # end of a download; during an upload both autopilots ignore a client's cancel

    def _on_mission_clear_all(self, link: Link, msg) -> None:
        mtype = getattr(msg, "mission_type", 0)
        result = self.vehicle.clear(mtype)
        self.vehicle.record("clear", mission_type=mtype, result=M.RESULT_NAMES[result])
        self._mission_ack(link, msg, mtype, result)

    def _on_mission_set_current(self, link: Link, msg) -> None:
        if self.vehicle.set_current(msg.seq) != ACCEPTED:
            self._broadcast(lambda ln: self.build(ln, MISSION_CURRENT))


@dataclass
class _Src:
    """Stands in for the last message of a transfer when the vehicle acks on a timeout."""

    sysid: int
    compid: int

    def get_srcSystem(self) -> int:
        return self.sysid

    def get_srcComponent(self) -> int:
        return self.compid


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return raw.split("\0", 1)[0]


__all__ = ["FAILED", "ON_GROUND", "SimServer"]
