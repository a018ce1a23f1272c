"""The flavours behave as the real autopilots were measured or documented to (issue 7, item 7).

Every test talks to the simulator over real UDP with a plain pymavlink client.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
import time

import pytest

from umca.sitl_scripts.sim.harness import running_sim

from .gcs_util import GCS
from .test_pymavlink_protocol import fly, route

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]
NAN = float("nan")
ARDU_LOITER, PX4_HOLD = 5, (4 << 16) | (3 << 24)


def extension(msg, base_len: int, fmt: str) -> tuple | None:
    """MAVLink 2 extension fields newer than pymavlink's XML, or None when not sent."""
    buf = msg.get_msgbuf()
    payload = buf[10:10 + buf[1]]
    if len(payload) <= base_len:
        return None
    return struct.unpack(fmt, payload[base_len:].ljust(struct.calcsize(fmt), b"\0"))


def raw_item(gcs: GCS, seq: int, frame: int, command: int, params, north=0.0, east=0.0,
             alt=20.0, current=0):
    from .mavsdk_util import offset

    lat, lon = offset(north, east) if frame != 2 else (0.0, 0.0)
    return gcs.mav.mission_item_int_encode(1, 1, seq, frame, command, current, 1, *params,
                                           int(lat * 1e7), int(lon * 1e7), alt, 0)


def planned(gcs: GCS) -> list:
    """The shape an agent uploads: home placeholder, frame 6 positions, frame 2 DO items."""
    return [
        raw_item(gcs, 0, 0, 16, (0, 0, 0, 0), alt=488.0),
        raw_item(gcs, 1, 6, 22, (0, 0, 0, NAN), current=1),
        raw_item(gcs, 2, 6, 16, (0, 2.0, 0, NAN), north=40),
        raw_item(gcs, 3, 2, 178, (1, 8, -1, 0), alt=0.0),
        raw_item(gcs, 4, 2, 2000, (0, 0, 1, 0), alt=0.0),
        raw_item(gcs, 5, 5, 16, (0, 2.0, 0, NAN), north=40, east=40, alt=508.0),
        raw_item(gcs, 6, 2, 20, (0, 0, 0, 0), alt=0.0),
    ]


async def test_ardupilot_returns_missions_as_it_keeps_them():
    # a long estimate delay: the first download happens before the vehicle has a home
    async with running_sim(flavour="ardupilot", speedup=10, extra_args=("--ekf-delay", "25")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            sent = planned(gcs)
            ack, _ = gcs.upload(sent)
            assert ack.type == 0
            held = gcs.download()
            assert [(h.frame, h.command, h.x, h.y, h.z, h.param1, h.param2, h.param3, h.param4)
                    for h in held[:1]] == [(0, 16, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0)]  # no home yet
            assert [h.frame for h in held[1:]] == [3, 3, 0, 0, 0, 0]
            assert [h.param4 for h in held[1:3]] == [0.0, 0.0]      # NaN yaw -> 0
            assert held[2].param2 == 0.0                            # radius not stored
            assert (held[3].param1, held[3].param2, held[3].param3) == (1.0, 8.0, -1.0)
            assert held[4].param3 == 1.0
            for s, h in zip(sent[1:], held[1:], strict=False):
                assert (h.command, h.x, h.y) == (s.command, s.x, s.y)
                assert h.z == pytest.approx(s.z)
            # ArduPilot refuses NaN outside param4 of waypoint/take-off/land
            bad = [*sent[:3], raw_item(gcs, 3, 6, 19, (5, 0, 0, NAN), north=40)]
            ack, _ = gcs.upload(bad)
            assert ack.type == 9  # MAV_MISSION_INVALID_PARAM4
            assert gcs.recv("STATUSTEXT", 5, lambda m: "using GPS" in m.text) is not None
            gcs.upload(sent)
            home = gcs.download()[0]
            assert abs(home.x - 473977420) < 20 and home.z == pytest.approx(488.0, abs=0.1)
        finally:
            gcs.close()


async def test_px4_returns_positions_in_int_frames_and_do_items_verbatim():
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            sent = planned(gcs)[1:]
            sent = [gcs.mav.mission_item_int_encode(1, 1, i, s.frame if s.frame != 5 else 0,
                                                    s.command, int(i == 0), 1, s.param1,
                                                    s.param2, 1.5, s.param4, s.x, s.y, s.z, 0)
                    for i, s in enumerate(sent)]
            ack, _ = gcs.upload(sent)
            assert ack.type == 0
            held = gcs.download()
            assert [h.frame for h in held] == [6, 6, 2, 2, 5, 2]    # GLOBAL (0) -> GLOBAL_INT
            assert held[1].param2 == 2.0 and held[1].param3 == 0.0 and math.isnan(held[1].param4)
            assert held[2].param3 == 1.5                            # MISSION frame: verbatim
        finally:
            gcs.close()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_plan_ids_in_mission_ack_count_and_mission_current(flavour):
    async with running_sim(flavour=flavour, speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            home0 = flavour == "ardupilot"
            if home0:
                gcs.mav.request_data_stream_send(1, 1, 0, 10, 1)
            ack, _ = gcs.upload(route(gcs, 3, home0=home0))
            first = extension(ack, 4, "<I")
            ack2, _ = gcs.upload(route(gcs, 4, east=30.0, home0=home0))
            second = extension(ack2, 4, "<I")
            gcs.drain()
            current = gcs.recv("MISSION_CURRENT", 3)
            ids = extension(current, 6, "<III")
            gcs.mav.mission_request_list_send(1, 1, 0)
            count_ids = extension(gcs.recv("MISSION_COUNT", 3), 5, "<I")
            if flavour == "px4":  # CRC32 ids since PX4 v1.14
                assert first[0] and second[0] and first != second
                assert ids[0] == second[0] and count_ids == second
                fence = [gcs.item(0, 50, 50, alt=0, command=5004, frame=5, mission_type=1, p1=15)]
                fack, _ = gcs.upload(fence, mission_type=1)
                fid = extension(fack, 4, "<I")[0]
                assert gcs.recv("MISSION_CURRENT", 3, lambda m: extension(m, 6, "<III")[1] == fid)
            else:  # ArduPilot fills seq, total, state and mode only; no opaque ids
                assert first is None and second is None and count_ids is None and ids is None
                assert current.total == 4  # home left out
        finally:
            gcs.close()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_ground_station_mode_switch_holds_until_switched_back(flavour, tmp_path):
    hold = ARDU_LOITER if flavour == "ardupilot" else PX4_HOLD
    async with running_sim(flavour=flavour, speedup=10, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "0.3")) as sim:
        api, pilot = GCS(sim.api_port), GCS(sim.gcs_port)
        try:
            if flavour == "ardupilot":
                api.mav.request_data_stream_send(1, 1, 0, 10, 1)
            ack, _ = api.upload(route(api, 6, home0=flavour == "ardupilot"))
            assert ack.type == 0
            fly(api, flavour)
            reached = api.recv("MISSION_ITEM_REACHED", 15, lambda m: m.seq >= 2)
            assert reached is not None
            # the pilot's switch on the ground-station link: SET_MODE message
            pilot.mav.set_mode_send(1, 1, hold)
            hb = api.recv("HEARTBEAT", 3, lambda m: m.custom_mode == hold)
            assert hb is not None
            api.drain()
            # 30 s of vehicle time: no item reached (PX4 repeats its last REACHED 10 times, 1 Hz)
            repeats = []
            while (again := api.recv("MISSION_ITEM_REACHED", 3)) is not None:
                repeats.append(again.seq)
            assert len(set(repeats)) <= 1 and (flavour == "px4" or not repeats), repeats
            assert api.recv("HEARTBEAT", 2).custom_mode == hold
            still = api.recv("GLOBAL_POSITION_INT", 2)
            assert abs(still.vx) + abs(still.vy) < 30  # cm/s: holding, not flying the mission
            # switched back with MAV_CMD_DO_SET_MODE from the same link
            mission = (1, 3) if flavour == "ardupilot" else (1, 4, 4)
            pilot.drain()  # its socket filled up while the pilot watched
            assert pilot.command(176, *mission) == 0
            assert api.recv("MISSION_ITEM_REACHED", 15, lambda m: m.seq > reached.seq)
        finally:
            api.close()
            pilot.close()
    modes = [e for e in sim.events("mode") if e["reason"] in ("SET_MODE", "command")]
    assert [m["reason"] for m in modes][-2:] == ["SET_MODE", "command"]


async def test_ardupilot_takes_off_at_once_when_ready_in_guided_and_arms_before_a_position(tmp_path):
    """notes 7.13 and the ArduCopter SITL of the paper campaign (2026-12-22): GUIDED set on a ready
    vehicle, ARM, NAV_TAKEOFF at once: accepted the first time. Before the position, arming in
    STABILIZE works and GUIDED is refused ("requires position")."""
    async with running_sim(flavour="ardupilot", speedup=5, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "1", "--position-lag-s", "5")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            time.sleep(0.4)  # 2 s of vehicle time: the origin, not yet a position
            assert gcs.command(400, 1) == 4     # MAV_RESULT_FAILED once (notes 7.11)
            assert gcs.recv("STATUSTEXT", 2).text == "Arm: Need Position Estimate"
            assert gcs.command(400, 1) == 0     # STABILIZE needs no position
            assert gcs.command(176, 1, 4) == 4  # GUIDED: FAILED
            assert gcs.recv("STATUSTEXT", 2, lambda m: "GUIDED" in m.text).text == \
                "Mode change to GUIDED failed: requires position"
            assert gcs.command(22, 0, 0, 0, 0, 0, 0, 10.0) == 4  # STABILIZE: no user take-off
            assert gcs.command(400, 0) == 0
            assert gcs.recv("STATUSTEXT", 3, lambda m: m.text == "EKF3 IMU0 is using GPS")
            assert gcs.command(176, 1, 4) == 0  # GUIDED now
            assert gcs.command(400, 1) == 0 and gcs.command(22, 0, 0, 0, 0, 0, 0, 10.0) == 0
            time.sleep(1.0)  # streams are off on this link: the trace has the climb
        finally:
            gcs.close()
    assert [e["reason"] for e in sim.events("takeoff_refused")] == ["mode STABILIZE has no user take-off"]
    assert max(e["alt"] for e in sim.events("track")) > 3.0


@pytest.mark.parametrize("speedup", [1, 5, 20])
async def test_a_standard_client_loop_takes_off_at_any_speedup(tmp_path, speedup):
    """issue 20: MAVSDK 4's arm() then takeoff() at once, again every 2 s of wall time (a common retry
    loop), from boot. ArduCopter refuses by mode and estimate, not for a while after each arming
    (notes 7.13: the real SITL at speed-up 5 flew on the third try); with DISARM_DELAY, a refusal
    window after every arm would refuse such a loop for ever above speed-up ~5."""
    from mavsdk.plugins.action import ActionError

    from .mavsdk_util import connect

    async with running_sim(flavour="ardupilot", speedup=speedup, trace=tmp_path / "t.jsonl") as sim, \
            connect(sim) as drone:
        await drone.request_streams()
        tries = 0
        while True:
            tries += 1
            with contextlib.suppress(ActionError):
                await drone.action.arm()
            try:
                await drone.action.takeoff()
                break
            except ActionError:
                if tries == 15:
                    raise AssertionError(f"15 tries over 30 s at speed-up {speedup}: never took off") from None
                await asyncio.sleep(2.0)
        await drone.wait_altitude(1.5, timeout=30.0)
    assert sim.events("takeoff") and tries <= 5


async def test_ardupilot_disarms_when_armed_on_the_ground_without_take_off(tmp_path):
    async with running_sim(flavour="ardupilot", speedup=10, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "0.3", "--arm-refusals", "0")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            gcs.arm_when_ready()
            assert gcs.recv("STATUSTEXT", 3, lambda m: m.text == "Disarming motors") is not None
        finally:
            gcs.close()
    armed = sim.events("armed")
    assert [a["armed"] for a in armed] == [True, False] and armed[1]["reason"] == "preflight inaction"
    assert armed[1]["t"] - armed[0]["t"] == pytest.approx(10.0, abs=0.1)  # DISARM_DELAY


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_reboot_restarts_boot_time_and_streams_and_keeps_the_mission(flavour, tmp_path):
    async with running_sim(flavour=flavour, speedup=5, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "0.5")) as sim:
        gcs = GCS(sim.api_port)
        try:
            mission = route(gcs, 3, home0=flavour == "ardupilot")
            assert gcs.upload(mission)[0].type == 0
            before = gcs.download()
            # a client's own stream request: SYSTEM_TIME at 5 Hz
            assert gcs.command(511, 2, 200_000) == 0
            assert gcs.recv("SYSTEM_TIME", 2, lambda m: m.time_boot_ms > 5000) is not None
            assert gcs.command(246, 1) == 0
            assert gcs.command(512, 2) == 0
            assert gcs.recv("SYSTEM_TIME", 2).time_boot_ms < 2500  # boot time from 0 again
            gcs.drain()
            if flavour == "ardupilot":  # stream rates back to 0: a client must ask again
                assert gcs.recv("SYSTEM_TIME", 1.0) is None
            else:  # PX4's default rate (1 Hz), not the client's 5 Hz
                stamps = []
                end = time.monotonic() + 1.0
                while (m := gcs.recv("SYSTEM_TIME", end - time.monotonic())) is not None:
                    stamps.append(m.time_boot_ms)
                assert 3 <= len(stamps) <= 7
            assert gcs.recv("HEARTBEAT", 2).base_mode & 128 == 0
            after = gcs.download()
            assert [(i.command, i.x, i.y) for i in after[1:]] == \
                [(i.command, i.x, i.y) for i in before[1:]]
            gcs.arm_when_ready()
            assert gcs.command(246, 1) != 0  # never while armed
        finally:
            gcs.close()
    assert len(sim.events("reboot")) == 1


async def test_api_link_loss_and_latency_leave_the_gcs_link_clean():
    async with running_sim(flavour="px4", speedup=10, seed=3, loss_pct=40.0,
                           latency_ms=150.0) as sim:
        api, gcs = GCS(sim.api_port), GCS(sim.gcs_port)
        try:
            api.drain()
            gcs.drain()
            end = time.monotonic() + 2.0
            counts = {"api": 0, "gcs": 0}
            while time.monotonic() < end:
                if api.recv("HEARTBEAT", 0.01) is not None:
                    counts["api"] += 1
                if gcs.recv("HEARTBEAT", 0.01) is not None:
                    counts["gcs"] += 1
            assert counts["gcs"] >= 15
            assert 0.35 < counts["api"] / counts["gcs"] < 0.85  # 60 % of packets get through
            rtts = []
            for _ in range(10):
                api.drain()
                t0 = time.monotonic()
                rtts.append(None if api.command(512, 148) is None else time.monotonic() - t0)
            assert None in rtts  # some requests or answers lost
            assert min(r for r in rtts if r is not None) > 0.28  # 150 ms each way
            gcs.drain()
            t0 = time.monotonic()
            assert gcs.command(512, 148) == 0
            assert time.monotonic() - t0 < 0.2
        finally:
            api.close()
            gcs.close()


async def test_api_link_drop_is_silent_both_ways_in_vehicle_time(tmp_path):
    async with running_sim(flavour="px4", speedup=10, trace=tmp_path / "t.jsonl",
                           link_drops=[(6.0, 10.0)]) as sim:
        api = GCS(sim.api_port)
        try:
            stamps = []
            end = time.monotonic() + 2.6
            while time.monotonic() < end:
                msg = api.recv("GLOBAL_POSITION_INT", 0.1)
                if msg is not None:
                    stamps.append(msg.time_boot_ms / 1000.0)
            assert stamps and min(stamps) < 6.0 and max(stamps) > 16.0
            assert not [t for t in stamps if 6.1 < t < 15.9]
        finally:
            api.close()
    assert sim.events("link_faults")[0]["drops"] == [[6.0, 10.0]]


async def test_ardupilot_in_place_rewrite_keeps_the_running_item_and_jumps_to_the_new_next(tmp_path):
    """AP_Mission::replace_cmd: "replacing the current active command will have no effect until the
    command is restarted"; on its completion advance_current_nav_cmd goes on at its index + 1 of what
    storage holds then. So across an in-place upload MISSION_CURRENT keeps naming the running item's
    number (now another item's), its MISSION_ITEM_REACHED comes where the *old* item was, and the next
    current item is the new mission's, whose predecessor was never flown: a jump no index can be
    trusted across (issue 18: the agent counted T2 done from such a jump, 73 m from it)."""
    async with running_sim(flavour="ardupilot", speedup=10, trace=tmp_path / "t.jsonl",
                           extra_args=("--ekf-delay", "0.3", "--arm-refusals", "0")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            gcs.mav.request_data_stream_send(1, 1, 0, 10, 1)
            old = [gcs.item(0, 0, 0, alt=488.0, frame=0), gcs.item(1, 0, 0, command=22),
                   gcs.item(2, 120, 0), gcs.item(3, 240, 0), gcs.item(4, 360, 0)]
            ack, _ = gcs.upload(old)
            assert ack.type == 0
            fly(gcs, "ardupilot")
            assert gcs.recv("MISSION_CURRENT", 20, lambda m: m.seq == 2) is not None
            new = [gcs.item(0, 0, 0, alt=488.0, frame=0), gcs.item(1, 0, 0, command=22),
                   gcs.item(2, 0, 150), gcs.item(3, 0, 300), gcs.item(4, 0, 450)]
            ack, _ = gcs.upload(new)
            assert ack.type == 0
            assert gcs.recv("MISSION_CURRENT", 3).seq == 2  # still the old item 2 running
            reached = gcs.recv("MISSION_ITEM_REACHED", 30, lambda m: m.seq == 2)
            assert reached is not None
            at = gcs.recv("GLOBAL_POSITION_INT", 3)
            from .mavsdk_util import offset
            north_120 = offset(120, 0)
            assert abs(at.lat / 1e7 - north_120[0]) < 5e-5 and abs(at.lon / 1e7 - north_120[1]) < 5e-5, \
                "reached where the old item was"
            assert gcs.recv("MISSION_CURRENT", 3, lambda m: m.seq == 3) is not None
        finally:
            gcs.close()
    # The vehicle then flew to the new item 3 (east 300): never to the new item 2 (east 150).
    track = sim.events("track")
    assert not any(abs(e["x"] - 150) < 10 and abs(e["y"]) < 10 for e in track)
