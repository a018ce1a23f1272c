"""start_mission over MQTT, pause/resume and return_home end to end, both flavours.

The agent starts without a mission: events that need one are rejected, the vehicle stays on the
ground. ``start_mission`` plans, uploads and flies. On the way to T1 the test pauses: the trace
must show the vehicle holding in the air (the position still for many simulated seconds) until
the resume, then flying on and servicing T1. After T1 it orders ``return_home``: the vehicle
lands at home and T2, T3 are never serviced.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from .checks import HOME, assert_no_breach, service_events
from .harness import SPEEDUP, flight, local, of, track

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

T = {
    "T1": {"id": "T1", "at": [0, 420], "task": "photo"},
    "T2": {"id": "T2", "at": [400, 420], "task": "photo", "after": ["T1"]},
    "T3": {"id": "T3", "at": [400, 0], "task": "inspect", "duration": 3, "after": ["T2"]},
}
MISSION = {
    "version": 1, "name": "e2e-commands",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
    "cruise_altitude": 30, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": list(T.values()),
}
PAUSE_WALL_S = 1.5


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_start_pause_resume_return_home(flavour, tmp_path, flights) -> None:
    async with flight(tmp_path, flavour, None, registry=flights) as f:
        status = await f.wait_status(lambda s: s["link"]["vehicle"]["connected"], 30, "vehicle connected")
        assert status.get("progress") is None and status["armed"] is False
        reply = await f.send({"type": "add_target", "target": T["T1"]})
        assert reply["result"] == "rejected" and "no mission" in reply["reason"], reply
        reply = await f.send({"type": "set_priority", "priorities": {"T1": 2}})
        assert reply["result"] == "rejected", reply

        reply = await f.send({"type": "start_mission", "mission": MISSION}, timeout=60)
        assert reply["result"] == "replanned", reply
        assert f.current_plan()["route"]["order"] == ["T1", "T2", "T3"]
        await f.wait_status(lambda s: (s.get("position") or {}).get("y_m", 0) > 100, 30, "100 m north")

        reply = await f.send({"type": "pause"})
        assert reply["result"] == "accepted", reply
        await asyncio.sleep(PAUSE_WALL_S)
        assert "T1" not in f.status()["progress"]["done"]
        reply = await f.send({"type": "resume"})
        assert reply["result"] in ("accepted", "replanned"), reply

        await f.wait_done("T1")
        reply = await f.send({"type": "return_home"})
        assert reply["result"] == "accepted", reply
        await f.wait_status(lambda s: s.get("armed") is False and (s.get("position") or {}).get("rel_alt_m", 99) < 1,
                            60, "landed and disarmed")
        await asyncio.sleep(1.2)  # the vehicle flushes its trace about once a wall second

    trace = f.trace
    assert_no_breach(f)
    assert len(of(trace, "takeoff_started")) == 1
    # The pause: a hold in the air, between the pause and the resume.
    holds = hold_windows(trace, min_s=0.6 * PAUSE_WALL_S * SPEEDUP)
    assert holds, "no hold of the vehicle in the trace"
    start, end, where = holds[0]
    assert end - start >= 0.6 * PAUSE_WALL_S * SPEEDUP
    assert 100 < where[1] < 400 and abs(where[0]) < 10, f"held at {where}, not on the way to T1"
    t1 = service_events(trace, tuple(T["T1"]["at"]), "photo")
    assert len(t1) == 1 and t1[0]["t"] > end, (t1, end)
    # Return home: landed at home after T1, T2/T3 never serviced.
    landed = of(trace, "landed")
    assert landed and math.dist(local(landed[-1]), HOME) < 3.0, landed
    assert landed[-1]["t"] > t1[0]["t"]
    for stop in ("T2", "T3"):
        assert not service_events(trace, tuple(T[stop]["at"]), T[stop]["task"], radius_m=10), stop
    far = max(math.dist(local(e), (0, 420)) for e in track(trace) if e["t"] > t1[0]["t"])
    assert far < 450, "the vehicle went on towards T2 instead of home"
    assert f.agent_exits == [0]


def hold_windows(trace, min_s: float, radius_m: float = 1.5):  # type: ignore[no-untyped-def]
    """(start t, end t, position) of every stretch of at least ``min_s`` simulated seconds in which
    the airborne vehicle stayed within ``radius_m`` of one point."""
    out = []
    points = [(e["t"], local(e)) for e in track(trace) if e.get("alt", 0) > 20]
    k = 0
    while k < len(points):
        t0, p0 = points[k]
        j = k
        while j + 1 < len(points) and math.dist(points[j + 1][1], p0) <= radius_m:
            j += 1
        if points[j][0] - t0 >= min_s:
            out.append((t0, points[j][0], p0))
        k = j + 1
    return out
