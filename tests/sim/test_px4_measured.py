"""The PX4 flavour does what a real PX4 SITL did (issue 18), each behaviour against a plain pymavlink
ground station over real UDP. Sources: the measurements in the issue and in this file's tests'
docstrings (PX4 SITL, SIH quadrotor, upstream main of 2026-03-02), and PX4's source where named.
"""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil

from umca.sitl_scripts.sim.harness import running_sim

from .gcs_util import GCS
from .test_faithful import raw_item

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
NAN = float("nan")
LOITER = (4 << 16) | (3 << 24)
MISSION = (4 << 16) | (4 << 24)
NO_MISSION, NOT_STARTED, ACTIVE = 1, 2, 3


def mission(gcs: GCS, *, east: float = 40.0) -> list:
    """What an agent uploads to PX4 on the ground: take-off, two waypoints, a photo, return."""
    return [raw_item(gcs, 0, 6, 22, (0, 0, 0, NAN), alt=20.0, current=1),
            raw_item(gcs, 1, 6, 16, (0, 2.0, 0, NAN), north=40),
            raw_item(gcs, 2, 2, 2000, (0, 0, 1, 0), alt=0.0),
            raw_item(gcs, 3, 6, 16, (0, 2.0, 0, NAN), north=40, east=east),
            raw_item(gcs, 4, 2, 20, (0, 0, 0, 0), alt=0.0)]


def mode(gcs: GCS, timeout: float = 3.0) -> int:
    beat = gcs.recv("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1)
    assert beat is not None
    return beat.custom_mode


def mission_state(gcs: GCS, timeout: float = 3.0) -> int:
    current = gcs.recv("MISSION_CURRENT", timeout)
    assert current is not None
    return current.mission_state


async def test_mission_refused_after_arming_until_checked_then_preflight_disarm():
    """Measured: right after arming, a switch to Mission was acknowledged, the heartbeat stayed in
    AUTO.LOITER and "Switching to Mission is currently not available" came (critical); 10 s of
    vehicle time later "Disarmed by auto preflight disarming" (COM_DISARM_PRFLT + COM_SPOOLUP_TIME).
    PX4 checks the mission again at every home change, and sets home on arming; until the check has
    run MISSION_CURRENT says NO_MISSION and MISSION_START is denied (Commander.cpp)."""
    async with running_sim(flavour="px4", speedup=10, extra_args=("--px4-mission-check", "15")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            ack, _ = gcs.upload(mission(gcs))
            assert ack.type == 0
            gcs.arm_when_ready()
            gcs.drain()
            assert gcs.command(176, 1, 4, 4) == 0  # acknowledged ...
            assert gcs.text("Switching to Mission is currently not available")
            assert mode(gcs) == LOITER  # ... and not made
            assert mission_state(gcs) == NO_MISSION
            assert gcs.command(300, 0, 0) == 2  # MAV_RESULT_DENIED
            assert gcs.text("Mission start denied! No valid mission")
            assert gcs.text("Disarmed by auto preflight disarming", 5)
            armed = gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
            assert not armed.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            # Once checked (15 s after the home change of arming), Mission runs.
            deadline = time.monotonic() + 5.0
            while mission_state(gcs) == NO_MISSION and time.monotonic() < deadline:
                pass
            assert mission_state(gcs) == NOT_STARTED
            assert gcs.command(176, 1, 4, 4) == 0
            assert gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1 and m.custom_mode == MISSION)
        finally:
            gcs.close()


async def test_statustext_only_to_a_link_that_hears_a_ground_station():
    """PX4 sends STATUSTEXT only where a MAV_TYPE_GCS heartbeat came within 2.5 s (STATUSTEXT.hpp,
    is_gcs_connected). Measured: a MAVSDK companion on 14540 heard none of "Armed by external
    command" / "Disarmed by auto preflight disarming" (PX4 logged both); it hears events instead."""
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)  # heartbeats as a ground station does
        onboard = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sim.api_port}", source_system=1,
                                             source_component=191)
        try:
            assert onboard.wait_heartbeat(timeout=10) is not None
            onboard.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0)
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                onboard.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                ack = onboard.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                gcs.beat()
                if ack is not None and ack.result == 0:
                    break
            assert gcs.text("Armed by external command")
            assert gcs.text("Disarmed by auto preflight disarming", 5)
            heard = []
            while (msg := onboard.recv_match(type="STATUSTEXT", blocking=False)) is not None:
                heard.append(msg.text)
            assert heard == []
        finally:
            onboard.close()
            gcs.close()


async def test_a_mission_that_uploads_but_is_not_valid():
    """Measured: PX4 answered MISSION_ACK accepted, then MISSION_CURRENT said NO_MISSION (mission_state
    1), its navigator logged "Mission rejected: takeoff not first waypoint item" and, in flight in
    Mission, "No valid mission available, loitering" with the heartbeat in AUTO.LOITER."""
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            good = mission(gcs)
            ack, _ = gcs.upload(good)
            assert ack.type == 0
            gcs.arm_when_ready()
            assert gcs.command(176, 1, 4, 4) == 0
            assert gcs.recv("GLOBAL_POSITION_INT", 10, lambda m: m.relative_alt > 15_000)
            gcs.drain()
            bad = [raw_item(gcs, 0, 6, 16, (0, 2.0, 0, NAN), north=60, current=1),
                   raw_item(gcs, 1, 6, 22, (0, 0, 0, NAN), alt=20.0),
                   raw_item(gcs, 2, 6, 16, (0, 2.0, 0, NAN), north=100)]
            ack, _ = gcs.upload(bad)
            assert ack.type == 0  # accepted: the transfer is fine
            assert gcs.text("Mission rejected: takeoff not first waypoint item")
            assert gcs.text("No valid mission available, loitering")
            assert mission_state(gcs) == NO_MISSION
            assert gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1 and m.custom_mode == LOITER)
        finally:
            gcs.close()


async def test_commands_its_parser_does_not_know_are_refused_at_upload():
    """Measured: a mission with DO_SET_SERVO (183) is answered MISSION_ACK UNSUPPORTED (3)
    (parse_mavlink_mission_item, mavlink_mission.cpp)."""
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            items = mission(gcs)
            items[2] = raw_item(gcs, 2, 2, 183, (9, 1900, 0, 0), alt=0.0)
            ack, _ = gcs.upload(items)
            assert ack.type == 3
        finally:
            gcs.close()


async def test_item_reached_is_sent_again_ten_times_once_a_second():
    """Measured: each MISSION_ITEM_REACHED came once, then 10 more times at 1 Hz of vehicle time
    ("send the reached message another 10 times", mavlink_mission.cpp), numbered by the last DO item
    after the waypoint (the photo, 2), not the waypoint (1)."""
    async with running_sim(flavour="px4", speedup=10) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            ack, _ = gcs.upload(mission(gcs, east=200.0))
            assert ack.type == 0
            gcs.arm_when_ready()
            assert gcs.command(176, 1, 4, 4) == 0
            first = gcs.recv("MISSION_ITEM_REACHED", 20, lambda m: m.seq >= 1)
            assert first is not None and first.seq == 2
            stamps = [time.monotonic()]
            while gcs.recv("MISSION_ITEM_REACHED", 1.0, lambda m: m.seq == 2) is not None:
                stamps.append(time.monotonic())
            assert len(stamps) == 11, len(stamps)  # the first and 10 repeats, then no more
            # once a second of vehicle time: 1 s of wall at 10x for the ten, 5 s with a loaded machine's margin
            assert stamps[-1] - stamps[0] < 5.0, stamps
        finally:
            gcs.close()


async def test_px4_sitl_battery_model():
    """PX4 SITL's battery_simulator: 100 % per SIM_BAT_DRAIN s while armed, floor SIM_BAT_MIN_PCT,
    full again disarmed. Measured with SIM_BAT_DRAIN 60: 100 % to 50 % in about 30 s after arming."""
    async with running_sim(flavour="px4", speedup=10, extra_args=("--battery", "px4-sitl")) as sim:
        gcs = GCS(sim.gcs_port)
        try:
            ack, _ = gcs.upload(mission(gcs, east=2000.0))  # airborne: no preflight disarm
            assert ack.type == 0
            gcs.arm_when_ready()
            assert gcs.command(176, 1, 4, 4) == 0
            start = gcs.recv("SYSTEM_TIME", 3)
            assert start is not None
            half = gcs.recv("BATTERY_STATUS", 10, lambda m: m.battery_remaining <= 50)
            now = gcs.recv("SYSTEM_TIME", 3)
            assert half is not None and now is not None
            elapsed = (now.time_boot_ms - start.time_boot_ms) / 1e3
            assert 25.0 < elapsed < 40.0, elapsed
            later = gcs.recv("BATTERY_STATUS", 3, lambda m: m.battery_remaining < 50)
            assert later is None, "below SIM_BAT_MIN_PCT"
        finally:
            gcs.close()
