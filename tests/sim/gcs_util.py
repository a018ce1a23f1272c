"""A small pymavlink ground station for protocol tests (blocking calls, real UDP)."""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from .mavsdk_util import offset


class GCS:
    def __init__(self, port: int) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                            source_component=190, dialect="ardupilotmega")
        self.mav = self.m.mav
        assert self.m.wait_heartbeat(timeout=10) is not None
        self._beat_t = 0.0
        self.texts: list[str] = []  # every STATUSTEXT seen, whatever a recv was waiting for
        self.beat()

    def text(self, text: str, timeout: float = 3.0) -> bool:
        """Has the vehicle said ``text`` (since this link opened), waiting up to ``timeout``?"""
        return text in self.texts or self.recv("STATUSTEXT", timeout, lambda m: m.text == text) is not None

    def beat(self) -> None:
        """A ground station's HEARTBEAT (MAV_TYPE_GCS): PX4 sends STATUSTEXT only to a link it heard one on
        within 2.5 s of its own time. Every 0.1 s of wall time: 1 Hz of vehicle time at a 10x speed-up."""
        if time.monotonic() - self._beat_t >= 0.1:
            self._beat_t = time.monotonic()
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self) -> None:
        self.m.close()

    def recv(self, types, timeout: float = 3.0, cond=None):
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            self.beat()
            wanted = [types] if isinstance(types, str) else list(types)
            msg = self.m.recv_match(type=[*wanted, "STATUSTEXT"], blocking=True, timeout=min(left, 0.1))
            if msg is not None and msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
                if "STATUSTEXT" not in wanted:
                    continue
            if msg is not None and (cond is None or cond(msg)):
                return msg
        return None

    def drain(self) -> None:
        while self.m.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float) -> int | None:
        p = (list(params) + [0.0] * 7)[:7]
        self.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.recv("COMMAND_ACK", 3.0, lambda m: m.command == command)
        return None if ack is None else ack.result

    def arm_when_ready(self, timeout: float = 10.0) -> None:
        """Arm, retrying while the vehicle refuses (position estimate not ready yet)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.command(400, 1) == 0:
                return
            time.sleep(0.1)
        raise AssertionError("vehicle never armed")

    def mode_when_ready(self, *params: float, timeout: float = 10.0) -> None:
        """MAV_CMD_DO_SET_MODE, retried while refused: ArduCopter refuses GUIDED until it has a
        position ("requires position"), which comes after the estimate's origin (notes 7.13)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.command(176, *params) == 0:
                return
            time.sleep(0.1)
        raise AssertionError(f"mode {params} never accepted")

    def item(self, seq: int, north: float, east: float, alt: float = 20.0, command: int = 16,
             frame: int = 6, mission_type: int = 0, p1: float = 0.0):
        lat, lon = offset(north, east)
        return self.mav.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, p1, 0, 0, 0,
                                                int(lat * 1e7), int(lon * 1e7), alt, mission_type)

    def upload(self, items, mission_type: int = 0, count: int | None = None,
               answer: int | None = None, wrong_first: bool = False, timeout: float = 5.0):
        """Upload ``items``; ``answer`` limits how many requests are answered, ``wrong_first``
        answers the first request with the wrong item. Returns (ACK or None, requests seen)."""
        self.drain()
        self.mav.mission_count_send(1, 1, len(items) if count is None else count, mission_type)
        answered, requests = 0, []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                            end - time.monotonic())
            if msg is None:
                return None, requests
            if msg.get_type() == "MISSION_ACK":
                return msg, requests
            requests.append((time.monotonic(), msg.seq))
            if answer is not None and answered >= answer:
                continue  # went silent
            if wrong_first and answered == 0:
                wrong = items[(msg.seq + 1) % len(items)]
                self.m.mav.send(wrong)
                answered += 1
                continue
            self.m.mav.send(items[msg.seq % len(items)])
            answered += 1
        return None, requests

    def download(self, mission_type: int = 0, legacy: bool = False):
        self.drain()
        self.mav.mission_request_list_send(1, 1, mission_type)
        count = self.recv("MISSION_COUNT", 3.0)
        assert count is not None
        items = []
        for seq in range(count.count):
            if legacy:
                self.mav.mission_request_send(1, 1, seq, mission_type)
            else:
                self.mav.mission_request_int_send(1, 1, seq, mission_type)
            it = self.recv("MISSION_ITEM_INT", 3.0, lambda m, s=seq: m.seq == s)
            assert it is not None, f"no item {seq}"
            items.append(it)
        self.mav.mission_ack_send(1, 1, 0, mission_type)
        return items


def key(items) -> list[tuple]:
    return [(i.seq, i.command, i.x, i.y, round(i.z, 2)) for i in items]
