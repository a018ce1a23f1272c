"""A pilot's ground station on the SITL's second serial port: the ground truth and the pilot's hand.

The SITL sends serial1 to ``gcs_port`` (``umca sim --external``); this pymavlink link listens there,
asks for its own streams (ArduPilot's rates are per link and default to 0) and records, in a
background thread, every GLOBAL_POSITION_INT (the autopilot's own position estimate, not the agent's
view of it), HEARTBEAT (mode, armed), STATUSTEXT and CAMERA_FEEDBACK. ``set_mode`` is what a pilot's
mode switch sends.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from umca.modules.geodesy import LocalFrame

# ArduCopter custom modes.
STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND = 0, 3, 4, 5, 6, 9
# PX4 custom modes (main << 16 | sub << 24) and what MAV_CMD_DO_SET_MODE takes for them.
PX4_HOLD, PX4_MISSION = (4 << 16) | (3 << 24), (4 << 16) | (4 << 24)
PX4_MODE_PARAMS = {PX4_HOLD: (1, 4, 3), PX4_MISSION: (1, 4, 4)}
MODE_NAMES = {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
              PX4_HOLD: "AUTO.LOITER", PX4_MISSION: "AUTO.MISSION", (4 << 16) | (5 << 24): "AUTO.RTL",
              (4 << 16) | (6 << 24): "AUTO.LAND", (4 << 16) | (2 << 24): "AUTO.TAKEOFF"}
ARMED_FLAG = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
STREAMS_HZ = {"GLOBAL_POSITION_INT": 10.0, "MISSION_CURRENT": 4.0, "EXTENDED_SYS_STATE": 4.0}


@dataclass(frozen=True)
class Fix:
    t: float  # wall clock (time.monotonic)
    boot_ms: int
    x: float  # local metres about the mission origin
    y: float
    rel_alt: float


@dataclass(frozen=True)
class Beat:
    t: float
    mode: int
    armed: bool


class GroundStation:
    def __init__(self, url: str, frame: LocalFrame) -> None:
        self.frame = frame
        self.link = mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                               dialect="ardupilotmega")
        self.fixes: list[Fix] = []
        self.beats: list[Beat] = []
        self.texts: list[tuple[float, str]] = []
        self.camera: list[tuple[float, tuple[float, float]]] = []
        self.acks: list[tuple[float, int, int]] = []  # (t, command, result)
        self.current: list[tuple[float, int]] = []  # MISSION_CURRENT (t, seq), changes only
        self.landed: list[tuple[float, int]] = []  # EXTENDED_SYS_STATE (t, landed_state), changes only
        self._sticks_centred = False
        self._last_override = 0.0
        self._last_beat = 0.0
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="ground-station", daemon=True)

    def start(self, timeout: float = 30.0) -> None:
        if self.link.wait_heartbeat(timeout=timeout) is None:
            raise AssertionError(f"no heartbeat from the SITL on the ground-station link in {timeout:g} s")
        self._thread.start()
        self.request_streams()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.link.close()

    def request_streams(self) -> None:
        for name, hz in STREAMS_HZ.items():
            msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
            self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.link.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                continue
            now = time.monotonic()
            if now - self._last_beat >= 0.2:  # as a ground station: PX4 sends STATUSTEXT only while it hears one
                # (within 2.5 s of its own time; 0.2 s of wall time is 1 s of vehicle time at speed-up 5)
                self._last_beat = now
                with self._send_lock:
                    self.link.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
            if self._sticks_centred and now - self._last_override > 0.2:
                self._override(1500)
                self._last_override = now
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                x, y = self.frame.to_local(msg.lat / 1e7, msg.lon / 1e7)
                self.fixes.append(Fix(now, msg.time_boot_ms, x, y, msg.relative_alt / 1e3))
            elif kind == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (self.link.target_system, 1):
                # (ArduPilot routes the agent's own heartbeats onto this link too.)
                self.beats.append(Beat(now, msg.custom_mode, bool(msg.base_mode & ARMED_FLAG)))
            elif kind == "STATUSTEXT":
                self.texts.append((now, msg.text))
            elif kind == "CAMERA_FEEDBACK":
                self.camera.append((now, self.frame.to_local(msg.lat / 1e7, msg.lng / 1e7)))
            elif kind == "MISSION_CURRENT":
                if not self.current or self.current[-1][1] != msg.seq:
                    self.current.append((now, msg.seq))
            elif kind == "EXTENDED_SYS_STATE":
                if not self.landed or self.landed[-1][1] != msg.landed_state:
                    self.landed.append((now, msg.landed_state))
            elif kind == "COMMAND_ACK":
                self.acks.append((now, msg.command, msg.result))

    def command(self, command: int, *params: float) -> None:
        p = (list(params) + [0.0] * 7)[:7]
        with self._send_lock:
            self.link.mav.command_long_send(self.link.target_system, 1, command, 0, *p)

    def centre_sticks(self, on: bool) -> None:
        """A pilot's hands on the sticks, centred (RC_CHANNELS_OVERRIDE, refreshed at 5 Hz), or off
        (released). The SITL has no RC: its throttle reads low, and in LOITER a low throttle is
        the pilot asking to descend, so without this a pilot's Hold lands the copter."""
        self._sticks_centred = on
        if not on:
            for _ in range(3):
                self._override(0)  # 0: back to the RC input

    def _override(self, pwm: int) -> None:
        ignore = 65535
        with self._send_lock:
            self.link.mav.rc_channels_override_send(self.link.target_system, 1, pwm, pwm, pwm, pwm,
                                                    ignore, ignore, ignore, ignore)

    def set_mode(self, custom_mode: int, timeout: float = 5.0) -> float:
        """Switch mode as a pilot's ground station does (MAV_CMD_DO_SET_MODE, then SET_MODE as the
        fallback); returns the wall time the autopilot first reported it."""
        asked = time.monotonic()
        end = asked + timeout
        self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                     *PX4_MODE_PARAMS.get(custom_mode,
                                          (mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)))
        while time.monotonic() < end:
            beat = next((b for b in self.beats if b.t >= asked and b.mode == custom_mode), None)
            if beat is not None:
                return beat.t
            time.sleep(0.05)
            if time.monotonic() - asked > 1.0:
                with self._send_lock:
                    self.link.mav.set_mode_send(self.link.target_system,
                                                mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        raise AssertionError(f"the SITL did not switch to {MODE_NAMES.get(custom_mode, custom_mode)} "
                             f"in {timeout:g} s; last texts: {self.texts[-5:]}")

    def save(self, path: os.PathLike[str] | str) -> None:
        """The whole record as JSON lines (``fix``, ``beat``, ``text``, ``current``, ``ack``)."""
        rows = [{"ev": "fix", **dataclasses.asdict(f)} for f in self.fixes]
        rows += [{"ev": "beat", "t": b.t, "mode": MODE_NAMES.get(b.mode, b.mode), "armed": b.armed}
                 for b in self.beats]
        rows += [{"ev": "text", "t": t, "text": text} for t, text in self.texts]
        rows += [{"ev": "current", "t": t, "seq": seq} for t, seq in self.current]
        rows += [{"ev": "landed_state", "t": t, "state": state} for t, state in self.landed]
        rows += [{"ev": "ack", "t": t, "command": c, "result": r} for t, c, r in self.acks]
        with open(path, "w") as out:
            for row in sorted(rows, key=lambda r: r["t"]):
                out.write(json.dumps(row) + "\n")

    # --- what the record shows ---------------------------------------------------------------

    def mode(self) -> int | None:
        return self.beats[-1].mode if self.beats else None

    def modes_since(self, t: float) -> list[int]:
        return [b.mode for b in self.beats if b.t >= t]

    def airborne(self, fixes: list[Fix] | None = None) -> list[Fix]:
        return [f for f in (self.fixes if fixes is None else fixes) if f.rel_alt > 1.0]

    def take_offs(self) -> int:
        """Climbs from the ground (below 0.5 m) through 3 m."""
        count, low = 0, True
        for f in self.fixes:
            if low and f.rel_alt > 3.0:
                count, low = count + 1, False
            elif f.rel_alt < 0.5:
                low = True
        return count

    def closest(self, at: tuple[float, float], since: float = 0.0) -> float:
        return min((math.dist((f.x, f.y), at) for f in self.airborne() if f.t >= since), default=math.inf)

    def first_within(self, at: tuple[float, float], radius_m: float, since: float = 0.0) -> Fix | None:
        return next((f for f in self.airborne() if f.t >= since and math.dist((f.x, f.y), at) <= radius_m), None)
