"""The vehicle's MAVLink protocols against a plain pymavlink ground station (real UDP)."""

from __future__ import annotations

import itertools
import struct
import time

import pytest

from umca.sitl_scripts.sim.harness import running_sim

from .gcs_util import GCS, key

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]
PX4_MISSION = (4 << 16) | (4 << 24)


def route(gcs: GCS, n: int, east: float = 0.0, home0: bool = False, mission_type: int = 0):
    items = []
    if home0:
        items.append(gcs.item(0, 0, 0, alt=488.0, frame=0))
    for i in range(n):
        cmd = 22 if home0 and i == 0 else 16
        items.append(gcs.item(len(items), 40.0 * i, east, command=cmd))
    return items


def fly(gcs: GCS, flavour: str) -> None:
    """Arm and start the mission the way each autopilot needs it."""
    if flavour == "px4":
        gcs.arm_when_ready()
        assert gcs.command(176, 1, 4, 4) == 0
    else:
        gcs.mode_when_ready(1, 4)                       # GUIDED, once it has a position
        gcs.arm_when_ready()
        take_off_when_allowed(gcs, 10.0)
        assert gcs.recv("GLOBAL_POSITION_INT", 10, lambda m: m.relative_alt > 8000)
        assert gcs.command(300) == 0                    # MISSION_START


def take_off_when_allowed(gcs: GCS, altitude: float, timeout: float = 10.0) -> int:
    """ArduPilot refuses the take-off for a few seconds after arming (notes 7.11): retry.
    Returns how many times it was refused."""
    refused = 0
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if gcs.command(22, 0, 0, 0, 0, 0, 0, altitude) == 0:
            return refused
        refused += 1
        time.sleep(0.05)
    raise AssertionError("take-off never accepted")


def keeps_flying(gcs: GCS, after_seq: int) -> bool:
    return gcs.recv("MISSION_ITEM_REACHED", 10, lambda m: m.seq > after_seq) is not None


def airborne_and_answering(gcs: GCS) -> bool:
    pos = gcs.recv("GLOBAL_POSITION_INT", 3, lambda m: m.relative_alt > 15_000)
    return pos is not None and gcs.command(512, 148) == 0


def request_streams(gcs: GCS) -> None:
    gcs.mav.request_data_stream_send(1, 1, 0, 10, 1)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_broken_uploads(flavour, tmp_path):
    home0 = flavour == "ardupilot"
    async with running_sim(flavour=flavour, speedup=10, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "0.3")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            if flavour == "ardupilot":
                request_streams(gcs)
            old = route(gcs, 7, home0=home0)
            ack, _ = gcs.upload(old)
            assert ack.type == 0
            fly(gcs, flavour)
            reached = gcs.recv("MISSION_ITEM_REACHED", 10, lambda m: m.seq >= 1 + home0)
            assert reached is not None
            new = route(gcs, 5, east=80.0, home0=home0)

            # 1. the client stops after one item: re-requests at ~250 ms, then a cancel ack
            ack, requests = gcs.upload(new, count=5, answer=1)
            assert ack is not None and ack.type == 15  # MAV_MISSION_OPERATION_CANCELLED
            retries = [t for t, seq in requests if seq == 1]
            assert len(retries) == 6  # first request + 5 retries
            gaps = [b - a for a, b in itertools.pairwise(retries)]
            assert all(0.2 < g < 0.5 for g in gaps)
            held = gcs.download()
            if flavour == "px4":  # double-buffered: the previous mission is still in force
                assert key(held) == key(old)
                assert keeps_flying(gcs, reached.seq)
            else:  # ArduPilot: truncated to COUNT, first item overwritten in place (notes 7.4)
                assert len(held) == 5
                assert key(held[1:]) == key(old[1:5])
            assert airborne_and_answering(gcs)

            # 2. a wrong count: COUNT says 7, the client only has 5 items and repeats item 0
            too_few = new[:5]
            ack, requests = gcs.upload(too_few + [too_few[0]] * 2, count=7, answer=5)
            assert ack is not None and ack.type == 15
            if flavour == "px4":
                assert key(gcs.download()) == key(old)
            else:
                assert len(gcs.download()) == 5

            # 3. out of order: the vehicle drops the wrong item, asks again, then accepts
            ack, requests = gcs.upload(new, wrong_first=True)
            assert ack is not None and ack.type == 0
            assert [seq for _, seq in requests][:2] == [0, 0]
            assert key(gcs.download())[1:] == key(new)[1:]

            # 4. an invalid item is refused with the proper result
            bad = route(gcs, 3, east=-50.0, home0=home0)
            bad[1] = gcs.item(1, 0, 0, frame=1)  # MAV_FRAME_LOCAL_NED
            ack, _ = gcs.upload(bad)
            assert ack.type == 2  # MAV_MISSION_UNSUPPORTED_FRAME
            assert airborne_and_answering(gcs)
        finally:
            gcs.close()
    uploads = sim.events("upload")
    assert [u["result"] for u in uploads] == [
        "ACCEPTED", "OPERATION_CANCELLED", "OPERATION_CANCELLED", "ACCEPTED",
        "UNSUPPORTED_FRAME"]
    assert sim.events("track")[-1]["armed"]


async def test_px4_fence_rules_and_clear(tmp_path):
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.api_port)
        try:
            two = [gcs.item(i, 10 * i, 10, alt=0, command=5002, frame=5, mission_type=1, p1=2)
                   for i in range(2)]
            ack, _ = gcs.upload(two, mission_type=1)
            assert ack.type == 6 and ack.mission_type == 1  # INVALID_PARAM1: < 3 vertices
            circle = [gcs.item(0, 50, 50, alt=0, command=5004, frame=5, mission_type=1, p1=15)]
            ack, _ = gcs.upload(circle, mission_type=1)
            assert ack.type == 0
            assert len(ack.get_msgbuf()) - 12 == 8  # opaque_id (CRC32) travels as an extension
            (opaque,) = struct.unpack("<I", ack.get_msgbuf()[14:18])
            assert opaque != 0
            rally = [gcs.item(0, -20, -20, alt=30, command=5100, frame=6, mission_type=2)]
            ack, _ = gcs.upload(rally, mission_type=2)
            assert ack.type == 0
            assert key(gcs.download(mission_type=2)) == key(rally)
            fence_in_mission = [gcs.item(0, 1, 1, command=5002, frame=5, p1=3)]
            ack, _ = gcs.upload(fence_in_mission)
            assert ack.type == 3  # UNSUPPORTED
            gcs.mav.mission_clear_all_send(1, 1, 255)
            assert gcs.recv("MISSION_ACK", 3).type == 0
            assert gcs.download(mission_type=1) == [] and gcs.download(mission_type=2) == []
        finally:
            gcs.close()


async def test_legacy_requests_and_mavwp_loader_download(tmp_path):
    from pymavlink import mavwp

    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            items = route(gcs, 4)
            legacy = [gcs.mav.mission_item_encode(1, 1, i.seq, 3, i.command, 0, 1, 0, 0, 0, 0,
                                                  i.x / 1e7, i.y / 1e7, i.z, 0) for i in items]
            ack, _ = gcs.upload(legacy)  # float MISSION_ITEMs are accepted
            assert ack.type == 0
            # pymavlink's waypoint loader, fed by legacy MISSION_REQUESTs, as MAVProxy does
            loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
            for it in gcs.download(legacy=True):
                loader.add(it)
            path = tmp_path / "mission.txt"
            loader.save(str(path))
            again = mavwp.MAVWPLoader()
            assert again.load(str(path)) == 4
            # float32 MISSION_ITEM lat/lon lose a few centimetres, as on any autopilot
            assert all(abs(int(again.wp(i).x) - it.x) < 30 for i, it in enumerate(items))
            gcs.mav.mission_set_current_send(1, 1, 2)  # the deprecated message still works
            assert gcs.recv("MISSION_CURRENT", 3, lambda m: m.seq == 2) is not None
            assert gcs.command(224, 3) == 0
            assert gcs.recv("MISSION_CURRENT", 3, lambda m: m.seq == 3) is not None
            assert gcs.command(224, 9) != 0
        finally:
            gcs.close()


async def test_ardupilot_streams_off_until_requested_per_link():
    async with running_sim(flavour="ardupilot", speedup=10) as sim:
        api, gcs = GCS(sim.api_port), GCS(sim.gcs_port)
        try:
            assert api.recv("GLOBAL_POSITION_INT", 1.0) is None
            assert api.recv("HEARTBEAT", 2.0).autopilot == 3
            assert api.command(511, 33, 200_000) == 0
            assert api.recv("GLOBAL_POSITION_INT", 2.0) is not None
            gcs.drain()
            assert gcs.recv("GLOBAL_POSITION_INT", 1.0) is None  # a link asks for its own
            request_streams(gcs)
            assert gcs.recv("SYS_STATUS", 2.0) is not None
            assert gcs.recv("BATTERY_STATUS", 2.0) is not None
            assert api.recv("HOME_POSITION", 1.0) is None  # not streamed unless requested
            assert api.command(512, 242) == 0
            assert api.recv("HOME_POSITION", 2.0) is not None
        finally:
            api.close()
            gcs.close()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_parameters_commands_and_identity(flavour):
    async with running_sim(flavour=flavour, speedup=10, extra_args=("--ekf-delay", "10")) as sim:
        gcs = GCS(sim.api_port)
        try:
            hb = gcs.recv("HEARTBEAT", 3)
            assert hb.autopilot == (12 if flavour == "px4" else 3) and hb.type == 2
            refused = gcs.command(400, 1)  # the position estimate is not ready yet
            text = gcs.recv("STATUSTEXT", 2, lambda m: "rm" in m.text)
            if flavour == "ardupilot":  # MAV_RESULT_FAILED, as ArduPilot answers
                assert refused == 4 and text.text == "Arm: Need Position Estimate"
            else:  # TEMPORARILY_REJECTED, as PX4 SITL answered (issue 18)
                assert refused == 1 and text.text.startswith("Arming denied")
            gcs.mav.param_request_list_send(1, 1)
            first = gcs.recv("PARAM_VALUE", 3)
            names = {first.param_id}
            while (p := gcs.recv("PARAM_VALUE", 0.5)) is not None:
                names.add(p.param_id)
            assert len(names) == first.param_count
            name, value = ("RTL_ALT", 3000) if flavour == "ardupilot" else ("GF_ACTION", 3)
            wire = float(value) if flavour == "ardupilot" else \
                struct.unpack("<f", struct.pack("<i", value))[0]
            gcs.mav.param_set_send(1, 1, name.encode(), wire, 6)
            echo = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == name)
            assert echo.param_type == 6 and echo.param_value == pytest.approx(wire)
            gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
            assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == name).param_value == \
                pytest.approx(wire)

            assert gcs.command(246, 2) == 3  # shutting the autopilot down is not simulated
            assert gcs.command(31000) == 3
            assert gcs.command(512, 148) == 0
            version = gcs.recv("AUTOPILOT_VERSION", 3)
            assert version.capabilities & (4 | 16384 | 32768 | 8) == 4 | 16384 | 32768 | 8
            gcs.arm_when_ready()
            gcs.mav.command_int_send(1, 1, 6, 2000, 0, 0, 0, 0, 1, 0, 0, 0, 0)  # photo, INT
            assert gcs.recv("COMMAND_ACK", 3, lambda m: m.command == 2000).result == 0
            assert gcs.command(400, 0) == 0
        finally:
            gcs.close()
