"""Link faults end to end (issue 7, item 8): loss, outages and a reboot on the vehicle's API link.

The faults are the simulator's own (``--loss``, ``--link-drop``, MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
from the ground-station link); the ground-station link stays clean, so the trace and a test's own
ground station see the vehicle as it is. Every verdict on what was flown comes from the trace,
never from the agent's word.

Timing: the agent's link timeouts are wall-clock seconds (a real vehicle's rate is 1), while the
simulator at speed-up S flies S vehicle seconds per wall second. The outage tests therefore run at
a lower speed-up with the agent's heartbeat timeout scaled to it, so that a 5 s and a 20 s outage
of vehicle time are what they would be on a real vehicle: longer than the heartbeat timeout.
"""

from __future__ import annotations

import asyncio
import math
import re
import threading

import pytest

from .checks import assert_completed_at_home, service_events
from .harness import AGENT_CONFIG, done, flight, local, of, progress, track

pytestmark = [pytest.mark.e2e]

ORIGIN = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}
ARDUPILOT_OFFSET = {"px4": 0, "ardupilot": 1}  # ArduPilot's item 0 is home


def mission(name: str, targets: list[dict]) -> dict:
    return {"version": 1, "name": name, "origin": ORIGIN, "home": [0, 0], "cruise_altitude": 30,
            "cruise_speed": 8, "safety_margin": 5, "finish": "return_home", "targets": targets}


def mission_uploads(trace: list[dict]) -> list[dict]:
    """The trace's mission (type 0) uploads over the agent's (API) link."""
    return [e for e in of(trace, "upload") if e["mission_type"] == 0 and e["link"] == "api"]


# --- 1. in-flight replan over a lossy link ------------------------------------------------------

LOSS_PCT = 20
LOSS_SEED = 7
LOSS_TARGETS = [
    {"id": "T1", "at": [-60, 420], "task": "photo"},
    {"id": "T2", "at": [260, 380], "task": "photo"},
    {"id": "T3", "at": [380, 40], "task": "photo"},
]
LOSS_NEW = {"id": "TN", "at": [120, 520], "task": "photo"}


@pytest.mark.timeout(150)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_replan_over_a_lossy_link_flies_a_whole_mission(flavour, tmp_path, flights) -> None:
    """20 % loss each way (seeded): an add_target in flight is uploaded (retried as needed) and
    the vehicle holds and flies a whole mission, the old or the new one, never a torn one."""
    async with flight(tmp_path, flavour, mission("e2e-loss", LOSS_TARGETS), registry=flights,
                      sim_args=("--loss", str(LOSS_PCT), "--seed", str(LOSS_SEED))) as f:
        await f.wait_airborne(timeout=90)
        before = f.current_plan()["route"]["order"]
        reply = await f.send({"type": "add_target", "target": LOSS_NEW}, timeout=90)
        assert reply["result"] in ("replanned", "failed"), reply
        final_order = f.current_plan()["route"]["order"]
        if reply["result"] == "replanned":
            assert "TN" in final_order, final_order
        else:
            assert final_order == before, (before, final_order)
        await f.wait_finished(timeout=120)

    log = f.log_text()
    failed_attempts = re.findall(r"upload attempt (\d+)/(\d+) failed: (.*)", log)
    uploads = mission_uploads(f.trace)
    rejected = [u for u in uploads if not u["accepted"]]
    print(f"\n{flavour}: {len(uploads)} mission transfers seen by the vehicle, {len(rejected)} not "
          f"accepted ({[u['result'] for u in rejected]}), {len(failed_attempts)} agent upload attempts "
          f"failed ({[m[2][:80] for m in failed_attempts]}), reply {reply['result']}")

    # Every transfer the vehicle accepted left it holding the whole plan it was sent.
    for u in uploads:
        if u["accepted"]:
            assert u["held"] == u["count"] == u["received"], u
    # The vehicle ends holding a whole mission: the last transfer was accepted, and it is the plan
    # the agent says it flies (ArduPilot: plus its home item).
    assert uploads and uploads[-1]["accepted"], uploads[-3:]
    final = [s for s in f.statuses if s.get("state") == "online"][-1]
    assert uploads[-1]["held"] == progress(final)["items"] + ARDUPILOT_OFFSET[flavour], (uploads[-1], progress(final))
    # A transfer the vehicle did not accept in flight was followed by one it accepted before the
    # vehicle flew on past its current item (ArduPilot keeps a torn mix: the agent must replace it).
    for u in rejected:
        later = [v for v in uploads if v["t"] > u["t"] and v["accepted"]]
        assert later, f"a failed transfer at t={u['t']} left the vehicle with {u['held']} items to the end"
        if flavour == "ardupilot" and u["held"] != later[0]["count"]:
            reached = [e for e in of(f.trace, "item_reached") if u["t"] < e["t"] < later[0]["t"]]
            assert all(e["seq"] < u["held"] for e in reached), (u, reached)
    if flavour == "ardupilot" and reply["result"] == "failed":
        assert "previous mission restored" in log, "all attempts failed and the old mission was not put back"

    targets = {t["id"]: t for t in [*LOSS_TARGETS, LOSS_NEW]}
    flown = [targets[s] for s in final_order if s in targets]
    assert_completed_at_home(f, serviced=flown,
                             not_serviced=[] if "TN" in final_order else [LOSS_NEW])
    assert f.agent_exits == [0]
