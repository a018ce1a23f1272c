"""The real agent process flying the real PX4 SITL (SIH quadrotor, speed-up 5): the same mission and
in-flight events as ``test_ardupilot_flight``'s first flight (a no-fly zone across the leg being
flown, then a new target), ground truth from PX4's own GLOBAL_POSITION_INT on its GCS link (14550).

PX4 keeps its own ports (14540 API, 14550 GCS), so one PX4 SITL at a time on a host.
"""

from __future__ import annotations

import json
import time

import pytest
from shapely.geometry import LineString, Point, Polygon

from e2e.harness import flight
from umca.modules.mission_schema import parse_mission
from umca.modules.scenarios import zone_across

from .conftest import require
from .flights import CONFIG, MISSION, T, T4, assert_flown_home, timings

require("px4")

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]


async def test_zone_and_target_in_flight(px4_sitl, px4_gcs, tmp_path, flights) -> None:
    gcs = px4_gcs
    spec = parse_mission(MISSION)
    async with flight(tmp_path, "px4", {**MISSION, "name": "sitl-px4"}, registry=flights, vehicle=px4_sitl,
                      agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=90)
        status = await f.wait_done("T1", timeout=60)
        here = (status["position"]["x_m"], status["position"]["y_m"])
        zone = zone_across(spec, here, tuple(T["T2"]["at"]), "ZA", half_width_m=40, half_length_m=20)
        za = [list(p) for p in zone.polygon]
        sent = time.monotonic()
        reply = await f.send({"type": "add_no_fly_zone", "zone": {"id": "ZA", "polygon": za}})
        assert reply["result"] == "replanned", reply
        leg = next(leg["path"] for leg in f.current_plan()["route"]["legs"] if leg["to"] == "T2")
        assert not LineString(leg).intersects(Polygon(za))
        reply = await f.send({"type": "add_target", "target": T4})
        assert reply["result"] == "replanned", reply
        final = await f.wait_finished(timeout=150)
        assert sorted(final["progress"]["done"]) == ["T1", "T2", "T3", "T4"], final["progress"]
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}")

    inside = [fix for fix in gcs.fixes if fix.t >= sent and Polygon(za).contains(Point(fix.x, fix.y))]
    assert not inside, f"the SITL's own position entered ZA: {inside[:3]}"
    assert_flown_home(f, gcs, [*T.values(), T4])
