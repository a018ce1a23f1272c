"""The real agent process flying the real ArduCopter SITL (speed-up 5), two flights.

Mission: three photo targets in a fixed order (T1 north, T2 north-east, T3 east) and an obstacle
on the way home. Ground truth is the SITL's own GLOBAL_POSITION_INT and HEARTBEAT, recorded on a
second MAVLink link (its serial1, a pilot's ground station), not the agent's view.

1. ``test_zone_and_target_in_flight``: when T1 is done, a no-fly zone across the leg being flown
   (T1 -> T2) and then, at cruise speed, a new target T4: both replanned, the second with a lead-in
   straight ahead, which the SITL flies; the vehicle never enters the zone, passes within 5 m of T4
   (the agent reports it done) and of T1-T3, one take-off, lands at home.
2. ``test_pilot_hold_keeps_control``: when T1 is done the pilot switches to LOITER from the ground
   station; a new target sent meanwhile is answered "pilot has control" and the vehicle STAYS in
   LOITER (the agent never puts it back into AUTO); the status says who has control. The pilot
   switches back to AUTO: the mission continues with T4 and completes at home.

Each prints one ``SITL timings`` line (boot to armed, uploads, replan to accepted).
"""

from __future__ import annotations

import asyncio
import json
import math
import time

import pytest
from e2e.harness import done, flight
from shapely.geometry import LineString, Point, Polygon

from umca.modules.mission_schema import parse_mission
from umca.modules.scenarios import zone_across

from .conftest import require
from .flights import CONFIG, MISSION, T4, T, assert_flown_home, timings
from .ground_station import AUTO, LOITER, MODE_NAMES

require("ardupilot")

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

async def test_zone_and_target_in_flight(ardupilot_sitl, ardupilot_gcs, tmp_path, flights) -> None:
    gcs = ardupilot_gcs
    spec = parse_mission(MISSION)
    async with flight(tmp_path, "ardupilot", MISSION, registry=flights, vehicle=ardupilot_sitl,
                      agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=90)
        status = await f.wait_done("T1", timeout=60)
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

        # (b) a new target, sent at cruise speed: the plan begins with a lead-in, unless it goes on straight.
        await f.wait_status(lambda s: (s.get("position") or {}).get("ground_speed_m_s", 0) > 5.0, timeout=30,
                            what="cruising again")
        reply = await f.send({"type": "add_target", "target": T4})
        assert reply["result"] == "replanned", reply
        assert "T4" in f.current_plan()["route"]["order"]
        route = f.current_plan()["route"]
        lead_in = route["lead_in"]
        if lead_in is None:
            # Left out only where the route goes on within 20 degrees of the vehicle's course
            # (planning._without_needless_lead_in): no turn, so nothing to lead into.
            (x0, y0), (x1, y1) = route["legs"][0]["path"][:2]
            course = (f.status().get("position") or {}).get("course_deg", 0.0)
            turn = abs((math.degrees(math.atan2(x1 - x0, y1 - y0)) - course + 180.0) % 360.0 - 180.0)
            assert turn < 25.0, f"planned at cruise speed without a lead-in, turning {turn:.0f} degrees"
        lead_sent = time.monotonic()

        final = await f.wait_finished(timeout=150)
        assert sorted(final["progress"]["done"]) == ["T1", "T2", "T3", "T4"], final["progress"]
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}, lead-in {lead_in}")

    inside = [fix for fix in gcs.fixes if fix.t >= sent and Polygon(za).contains(Point(fix.x, fix.y))]
    assert not inside, f"the SITL's own position entered ZA: {inside[:3]}"
    assert gcs.first_within(tuple(T4["at"]), 5.0, since=sent) is not None, "never within 5 m of T4"
    # ArduPilot flies the lead-in item like any waypoint, and turns there
    if lead_in is not None:
        assert gcs.first_within(tuple(lead_in), 3.0, since=lead_sent) is not None, f"never within 3 m of {lead_in}"
    assert_flown_home(f, gcs, [*T.values(), T4])


async def test_pilot_hold_keeps_control(ardupilot_sitl, ardupilot_gcs, tmp_path, flights) -> None:
    gcs = ardupilot_gcs
    async with flight(tmp_path, "ardupilot", MISSION, registry=flights, vehicle=ardupilot_sitl,
                      agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=90)
        await f.wait_done("T1", timeout=60)

        # The pilot takes the vehicle: LOITER from the ground station.
        gcs.centre_sticks(True)  # in LOITER the sticks fly it: centred, it stays put
        held = await asyncio.to_thread(gcs.set_mode, LOITER)
        await f.wait_status(lambda s: s.get("mode") == "hold", timeout=10, what="the agent seeing LOITER")

        reply = await f.send({"type": "add_target", "target": T4})
        await asyncio.sleep(3.0)  # 15 s of vehicle time: the agent must leave the mode alone
        modes = [MODE_NAMES.get(m, m) for m in gcs.modes_since(held)]
        assert modes and set(modes) == {"LOITER"}, \
            f"the mode left LOITER under the pilot: {list(dict.fromkeys(modes))}; reply {reply}"
        assert "T2" not in done(f.status())
        loitered = [fix for fix in gcs.fixes if fix.t >= held]
        assert min(fix.rel_alt for fix in loitered) > 20, "the vehicle sank in LOITER"
        assert reply["result"] == "accepted" and "pilot has control" in (reply.get("reason") or ""), reply
        control = f.status().get("control") or {}
        assert (control.get("by"), control.get("mode")) == ("pilot", "LOITER"), control

        # The pilot hands back: AUTO; the mission continues with T4.
        handed = await asyncio.to_thread(gcs.set_mode, AUTO)
        gcs.centre_sticks(False)
        await f.wait_status(lambda s: (s.get("control") or {}).get("by") == "agent", timeout=10,
                            what="status control.by agent")
        final = await f.wait_finished(timeout=150)
        assert sorted(final["progress"]["done"]) == ["T1", "T2", "T3", "T4"], final["progress"]
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}")

    assert gcs.first_within(tuple(T4["at"]), 5.0, since=handed) is not None, "never within 5 m of T4"
    assert_flown_home(f, gcs, [*T.values(), T4])
