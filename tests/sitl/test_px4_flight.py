"""The real agent process flying the real PX4 SITL (SIH quadrotor, speed-up 5), two flights, ground
truth from PX4's own GLOBAL_POSITION_INT and HEARTBEAT on its ground-station link (14550), which
heartbeats as a ground station does (PX4 sends its STATUSTEXT only then).

1. ``test_zone_target_and_priority_in_flight``: when T1 is done, a no-fly zone across the leg being
   flown (T1 -> T2), then a new target T4 at cruise speed, then a priority change that puts T4
   first: each replanned and uploaded in flight; the vehicle never enters the zone, passes within
   5 m of every target, the agent counts each done, one take-off, lands at home.
2. ``test_pilot_hold_keeps_control``: when T1 is done the pilot selects PX4's Hold (AUTO.LOITER)
   from the ground station; a new target sent meanwhile is answered "pilot has control" and the
   vehicle stays in Hold (the agent never puts it back into Mission); the status says who has
   control. The pilot selects Mission again: the mission continues with T4 and completes at home.

PX4 keeps its own ports (14540 API, 14550 GCS), so one PX4 SITL at a time on a host (run these
without pytest-xdist's parallel workers). Each prints one ``SITL timings`` line.
"""

from __future__ import annotations

import asyncio
import json
import time

import pytest
from e2e.harness import done, flight
from shapely.geometry import LineString, Point, Polygon

from umca.modules.mission_schema import parse_mission
from umca.modules.scenarios import zone_across

from .conftest import require
from .flights import CONFIG, MISSION, T4, T, assert_flown_home, timings
from .ground_station import MODE_NAMES, PX4_HOLD, PX4_MISSION

require("px4")

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]
PX4_MISSION_NAME = {**MISSION, "name": "sitl-px4"}


async def test_zone_target_and_priority_in_flight(px4_sitl, px4_gcs, tmp_path, flights) -> None:
    gcs = px4_gcs
    spec = parse_mission(MISSION)
    async with flight(tmp_path, "px4", PX4_MISSION_NAME, registry=flights, vehicle=px4_sitl,
                      agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=90)
        status = await f.wait_done("T1", timeout=90)
        here = (status["position"]["x_m"], status["position"]["y_m"])

        # (a) a zone across the leg being flown, ahead of the vehicle.
        zone = zone_across(spec, here, tuple(T["T2"]["at"]), "ZA", half_width_m=40, half_length_m=20)
        za = [list(p) for p in zone.polygon]
        sent = time.monotonic()
        reply = await f.send({"type": "add_no_fly_zone", "zone": {"id": "ZA", "polygon": za}})
        assert reply["result"] == "replanned", reply
        assert "T2" not in done(f.status()), "T2 done before the zone was in: the test is too slow"
        leg = next(leg["path"] for leg in f.current_plan()["route"]["legs"] if leg["to"] == "T2")
        assert not LineString(leg).intersects(Polygon(za))

        # (b) a new target, sent at cruise speed; (c) then a priority change that puts it first.
        await f.wait_status(lambda s: (s.get("position") or {}).get("ground_speed_m_s", 0) > 5.0, timeout=30,
                            what="cruising again")
        reply = await f.send({"type": "add_target", "target": T4})
        assert reply["result"] == "replanned", reply
        assert "T4" in f.current_plan()["route"]["order"]
        if "T2" not in done(f.status()):
            reply = await f.send({"type": "set_priority", "priorities": {"T4": 5}})
            assert reply["result"] == "replanned", reply
            order = f.current_plan()["route"]["order"]
            assert order.index("T4") < order.index("T3"), order

        final = await f.wait_finished(timeout=200)
        assert sorted(final["progress"]["done"]) == ["T1", "T2", "T3", "T4"], final["progress"]
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}")

    inside = [fix for fix in gcs.fixes if fix.t >= sent and Polygon(za).contains(Point(fix.x, fix.y))]
    assert not inside, f"the SITL's own position entered ZA: {inside[:3]}"
    assert_flown_home(f, gcs, [*T.values(), T4])


async def test_pilot_hold_keeps_control(px4_sitl, px4_gcs, tmp_path, flights) -> None:
    gcs = px4_gcs
    async with flight(tmp_path, "px4", PX4_MISSION_NAME, registry=flights, vehicle=px4_sitl,
                      agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=90)
        await f.wait_done("T1", timeout=90)

        # The pilot takes the vehicle: PX4's Hold from the ground station (it holds position itself).
        held = await asyncio.to_thread(gcs.set_mode, PX4_HOLD)
        await f.wait_status(lambda s: s.get("mode") == "hold", timeout=10, what="the agent seeing Hold")

        reply = await f.send({"type": "add_target", "target": T4})
        await asyncio.sleep(3.0)  # 15 s of vehicle time: the agent must leave the mode alone
        modes = [MODE_NAMES.get(m, m) for m in gcs.modes_since(held)]
        assert modes and set(modes) == {"AUTO.LOITER"}, \
            f"the mode left Hold under the pilot: {list(dict.fromkeys(modes))}; reply {reply}"
        assert "T2" not in done(f.status())
        held_fixes = [fix for fix in gcs.fixes if fix.t >= held]
        assert min(fix.rel_alt for fix in held_fixes) > 20, "the vehicle sank in Hold"
        assert reply["result"] == "accepted" and "pilot has control" in (reply.get("reason") or ""), reply
        control = f.status().get("control") or {}
        assert (control.get("by"), control.get("mode")) == ("pilot", "AUTO.LOITER"), control

        # The pilot hands back: Mission; it continues with T4 (uploaded while the pilot held).
        handed = await asyncio.to_thread(gcs.set_mode, PX4_MISSION)
        await f.wait_status(lambda s: (s.get("control") or {}).get("by") == "agent", timeout=10,
                            what="status control.by agent")
        final = await f.wait_finished(timeout=200)
        assert sorted(final["progress"]["done"]) == ["T1", "T2", "T3", "T4"], final["progress"]
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}")

    assert gcs.first_within(tuple(T4["at"]), 5.0, since=handed) is not None, "never within 5 m of T4"
    assert_flown_home(f, gcs, [*T.values(), T4])
