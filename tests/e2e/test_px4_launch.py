"""The real agent against what a real PX4 SITL did (issue 18), on the simulator's PX4 flavour:

- Mission refused for a while after arming, acknowledged with no mode change, then the vehicle's own
  preflight disarm: the agent believes the heartbeat, retries with back-off, re-arms, and flies.
- Refused for longer than the agent's patience: the start's reply and the status say why.
- A mission PX4 takes (MISSION_ACK accepted) and then finds not valid, in flight: the event fails
  with that reason, the previous mission is put back, PX4's own hold is left alone.
- PX4 SITL's battery: a realistic one flies the mission; PX4's 60-second default is called out early
  in the flight ("the battery cannot finish the mission") and the vehicle comes home.

Each fails on the agent of a6ce180 (believed the start's ack; answered "replanned" at once;
called an upload confirmed at its ack; extrapolated the drain of the first seconds after take-off).
"""

from __future__ import annotations

import asyncio
import math
import os
import time

import pytest

from .checks import assert_completed_at_home, assert_no_breach
from .harness import AGENT_CONFIG, done, flight, local, of, progress

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

T = {
    "T1": {"id": "T1", "at": [0, 150], "task": "photo"},
    "T2": {"id": "T2", "at": [150, 150], "task": "photo", "after": ["T1"]},
    "T3": {"id": "T3", "at": [150, 0], "task": "photo", "after": ["T2"]},
}
MISSION = {
    "version": 1, "name": "e2e-px4-launch",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
    "cruise_altitude": 25, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": list(T.values()),
}


async def test_a_mission_refused_after_arming_is_started_patiently_and_flown(tmp_path, flights) -> None:
    # PX4 checks the mission again on the home change of arming; 4 s of vehicle time without
    # Mission, the preflight disarm at 11 s: the agent's first start after arming is refused.
    async with flight(tmp_path, "px4", MISSION, registry=flights, sim_args=("--px4-mission-check", "4")) as f:
        await f.wait_airborne(timeout=60)
        final = await f.wait_finished(timeout=120)
        assert sorted(done(final)) == ["T1", "T2", "T3"], final["progress"]
    assert of(f.trace, "mode_refused"), "the simulator never refused Mission: the test proves nothing"
    assert "mission start refused (accepted, but the vehicle stays in AUTO.LOITER" in f.log_text()
    assert_completed_at_home(f, list(T.values()))


async def test_refused_beyond_the_agents_patience_the_start_is_answered_with_why(tmp_path, flights) -> None:
    # Longer than the preflight disarm: each re-arm opens the window again (PX4 sets home on
    # arming); the agent gives up after vehicle.arm_deadline_s and says so.
    config = AGENT_CONFIG.replace("vehicle:\n", "vehicle:\n  arm_deadline_s: 4\n")
    async with flight(tmp_path, "px4", None, registry=flights, sim_args=("--px4-mission-check", "60"),
                      agent_config=config) as f:
        await f.wait_status(lambda s: s["link"]["vehicle"]["connected"], 30, "vehicle connected")
        sent = asyncio.ensure_future(f.send({"type": "start_mission", "mission": MISSION}, timeout=60))
        waiting = await f.wait_status(lambda s: "stays in AUTO.LOITER" in (s["link"]["vehicle"].get("waiting") or ""),
                                      30, "the status saying why the vehicle keeps the agent waiting")
        assert waiting["link"]["vehicle"]["waiting"].startswith("waiting for the vehicle: ")
        reply = await sent
        assert reply["result"] == "failed", reply
        assert "did not take off" in reply["reason"] and "AUTO.LOITER" in reply["reason"], reply
        status = await f.wait_status(lambda s: "take-off failed" in (progress(s).get("supervision") or ""), 10,
                                     "the status saying the take-off failed")
        assert "AUTO.LOITER" in progress(status)["supervision"]
    assert not of(f.trace, "takeoff_started")


async def test_a_mission_px4_finds_not_valid_in_flight_fails_the_event_and_the_old_one_is_put_back(
        tmp_path, flights) -> None:
    async with flight(tmp_path, "px4", MISSION, registry=flights) as f:
        await f.wait_done("T1", timeout=60)
        await f.wait_status(lambda s: (s.get("position") or {}).get("y_m", 0) > 140, 30, "near T1")
        # PX4's first-waypoint check (MIS_DIST_1WP): 100 m from home, where the vehicle is 150 m out.
        await asyncio.to_thread(_set_param, f.sim.gcs_port, "MIS_DIST_1WP", 100.0)
        reply = await f.send({"type": "add_target", "target": {"id": "T4", "at": [60, 150], "task": "photo"}})
        assert reply["result"] == "failed", reply
        assert "not valid" in reply["reason"], reply
        status = await f.wait_status(lambda s: (s.get("control") or {}).get("mode") == "AUTO.LOITER", 20,
                                     "PX4 in its own hold")
        assert status["control"]["by"] == "pilot", status["control"]  # PX4's hold: never overridden
        await asyncio.sleep(1.0)
        assert f.status()["control"]["mode"] == "AUTO.LOITER"
    assert "previous mission restored" in f.log_text()
    checks = of(f.trace, "mission_check")
    assert [c["valid"] for c in checks][-2:] == [False, True], checks  # refused, then the old one back


# Seven minutes of flight: a quarter of a 25-minute pack, far more than PX4 SITL's default gives.
LONG = {**MISSION, "name": "e2e-px4-battery",
        "targets": [{"id": "T1", "at": [0, 1200], "task": "photo"},
                    {"id": "T2", "at": [1200, 1200], "task": "photo", "after": ["T1"]},
                    {"id": "T3", "at": [1200, 0], "task": "photo", "after": ["T2"]}]}


async def test_px4_sitls_battery_realistic_flies_and_its_default_is_called_out_early(tmp_path, flights) -> None:
    # A 25-minute pack whose reading sags 15 % under the take-off load and recovers in 10 s.
    realistic = ("--battery", "px4-sitl", "--param", "SIM_BAT_DRAIN=1500", "--battery-sag", "15")
    async with flight(tmp_path / "realistic", "px4", LONG, registry=flights, sim_args=realistic) as f:
        final = await f.wait_finished(timeout=120)
        assert sorted(done(final)) == ["T1", "T2", "T3"], final["progress"]
        assert final["battery"]["drain_source"].startswith(("measured", "rated"))
    assert "return_home" not in f.log_text()
    assert_completed_at_home(f, LONG["targets"])

    async with flight(tmp_path / "default", "px4", LONG, registry=flights, sim_args=("--battery", "px4-sitl")) as f:
        await f.wait_airborne(timeout=60)
        took_off = time.monotonic()
        home = await f.wait_status(lambda s: progress(s).get("state") == "returning home", 60, "the way home")
        assert time.monotonic() - took_off < 30.0  # early: within the first minute at 20x
        assert "the battery cannot finish the mission" in (progress(home).get("supervision") or ""), home["progress"]
        assert home["battery"]["drain_source"].startswith("measured over"), home["battery"]
        await f.wait_status(lambda s: s.get("armed") is False and (s.get("position") or {}).get("rel_alt_m", 9) < 1,
                            90, "landed")
    landed = of(f.trace, "landed")
    assert landed and math.dist(local(landed[-1]), (0.0, 0.0)) < 3.0, landed[-1:]
    assert_no_breach(f)


def _set_param(port: int, name: str, value: float) -> None:
    """What a pilot's ground station does: PARAM_SET, until PARAM_VALUE echoes it."""
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        assert gcs.wait_heartbeat(timeout=10) is not None
        for _ in range(20):
            gcs.mav.param_set_send(1, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            echo = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if echo is not None and echo.param_id == name and abs(echo.param_value - value) < 1e-3:
                return
        raise AssertionError(f"{name} not set")
    finally:
        gcs.close()
