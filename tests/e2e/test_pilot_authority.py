"""A pilot's Hold is never overridden, both flavours.

Mid-mission a pilot switches the vehicle to Hold (PX4 AUTO.LOITER) / LOITER (ArduPilot) from the
ground-station link, as QGroundControl or an RC switch would. The agent must record that the pilot
has control and stop commanding modes: an ``add_target`` sent while holding is planned and
uploaded ("plan uploaded, not started"), and the vehicle stays in its hold (before, within 12 s it
was back in the mission). When the pilot hands back (mission mode), the agent commands again: the
new target is flown, the mission completes at home, one take-off.
"""

from __future__ import annotations

import asyncio
import math
import os

import pytest

from .checks import assert_completed_at_home
from .harness import flight

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

TARGETS = [{"id": "T1", "at": [0, 400], "task": "photo"}, {"id": "T2", "at": [300, 400], "task": "photo"}]
MISSION = {
    "version": 1, "name": "e2e-pilot", "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
    "home": [0, 0], "cruise_altitude": 30, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": TARGETS,
}
NEW = {"id": "TN", "at": [150, 250], "task": "photo"}
# custom_mode of the hold and the mission, as each autopilot encodes it
HOLD_MODE = {"ardupilot": 5, "px4": (4 << 16) | (3 << 24)}  # LOITER; AUTO.LOITER
MISSION_MODE = {"ardupilot": 3, "px4": (4 << 16) | (4 << 24)}  # AUTO; AUTO.MISSION
HOLD_NAME = {"ardupilot": "LOITER", "px4": "AUTO.LOITER"}


def pilot_switch(gcs_port: int, custom_mode: int) -> None:
    """A ground station on the simulator's GCS port selects a mode (SET_MODE), and goes away."""
    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    try:
        assert link.wait_heartbeat(timeout=10) is not None
        link.mav.set_mode_send(1, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
    finally:
        link.close()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_a_pilots_hold_is_never_overridden(flavour, tmp_path, flights) -> None:
    async with flight(tmp_path, flavour, MISSION, registry=flights) as f:
        await f.wait_status(lambda s: (s.get("position") or {}).get("y_m", 0) > 120, 60, "120 m along the way")
        await asyncio.to_thread(pilot_switch, f.sim.gcs_port, HOLD_MODE[flavour])
        held = await f.wait_status(lambda s: (s.get("control") or {}).get("by") == "pilot", 10, "pilot has control")
        assert held["control"]["mode"] == HOLD_NAME[flavour], held["control"]

        reply = await f.send({"type": "add_target", "target": NEW})
        assert reply["result"] == "accepted", reply
        assert f"pilot has control ({HOLD_NAME[flavour]}): plan uploaded, not started" in reply["reason"], reply
        assert "TN" in f.current_plan()["route"]["order"]

        reply = await f.send({"type": "pause"})
        assert reply["result"] == "rejected" and "pilot has control" in reply["reason"], reply

        # 2 s wall = 40 s of vehicle time: still held, where the pilot stopped it.
        start = f.position()
        await asyncio.sleep(2.0)
        status = f.status()
        assert status["mode"] == "hold" and status["control"]["by"] == "pilot", status["control"]
        assert math.dist(start, f.position()) < 10.0, (start, f.position())

        await asyncio.to_thread(pilot_switch, f.sim.gcs_port, MISSION_MODE[flavour])
        await f.wait_status(lambda s: (s.get("control") or {}).get("by") == "agent", 10, "control back")
        await f.wait_finished(timeout=120)
    assert_completed_at_home(f, [*TARGETS, NEW])
    pilot_modes = [e for e in f.trace if e["ev"] == "mode" and e.get("reason") == "SET_MODE"]
    assert len(pilot_modes) == 2, pilot_modes  # the pilot's two switches; the agent changed nothing between
    held_at = next(k for k, e in enumerate(f.trace) if e is pilot_modes[0])
    back_at = next(k for k, e in enumerate(f.trace) if e is pilot_modes[1])
    between = [e for e in f.trace[held_at + 1:back_at] if e["ev"] == "mode"]
    assert not between, f"the mode changed while the pilot held: {between}"
