"""No-fly-zone events end to end, both flavours: add across the current leg, remove, unsolvable.

One flight per flavour over four targets in a fixed order (``after``), with a zone Z1 across the
leg T2 -> T3 from the start. When T1 is done the test adds ZA across the leg being flown (T1 ->
T2), removes Z1 and shuts T4 in with a ring. The trace must never enter ZA, the ring or the
inflated pocket around T4, must fly straight through where Z1 was (the removal reached the
vehicle, fence included), never breach a fence, service T1-T3 once and complete at home.
"""

from __future__ import annotations

import pytest
from shapely.geometry import LineString, Polygon, box

from umca.modules.mission_schema import parse_mission
from umca.modules.scenarios import zone_across

from .checks import assert_completed_at_home
from .harness import done, flight, track_points_inside

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

T = {
    "T1": {"id": "T1", "at": [0, 380], "task": "photo"},
    "T2": {"id": "T2", "at": [420, 380], "task": "photo", "after": ["T1"]},
    "T3": {"id": "T3", "at": [420, 0], "task": "photo", "after": ["T2"]},
    "T4": {"id": "T4", "at": [200, 150], "task": "photo", "after": ["T3"]},
}
Z1 = {"id": "Z1", "polygon": [[390, 170], [450, 170], [450, 210], [390, 210]]}
MISSION = {
    "version": 1, "name": "e2e-zones",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
    "cruise_altitude": 30, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": list(T.values()), "no_fly_zones": [Z1],
}


def ring_around(x: float, y: float, outer: float = 25.0, inner: float = 15.0, slit: float = 2.0) -> list[list[float]]:
    """One C-shaped polygon around (x, y): a square wall with a 4 m slit, closed by the 5 m margin."""
    pts = [(-outer, -outer), (-slit, -outer), (-slit, -inner), (-inner, -inner), (-inner, inner),
           (inner, inner), (inner, -inner), (slit, -inner), (slit, -outer), (outer, -outer),
           (outer, outer), (-outer, outer)]
    return [[x + dx, y + dy] for dx, dy in pts]


def leg_path(plan: dict, to: str) -> list[list[float]]:
    return next(leg["path"] for leg in plan["route"]["legs"] if leg["to"] == to)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_zone_events(flavour, tmp_path, flights) -> None:
    spec = parse_mission(MISSION)
    async with flight(tmp_path, flavour, MISSION, registry=flights) as f:
        await f.wait_airborne()
        assert not LineString(leg_path(f.current_plan(), "T3")).intersects(Polygon(Z1["polygon"]))

        # ZA across the leg being flown, ahead of the vehicle.
        status = await f.wait_done("T1")
        here = (status["position"]["x_m"], status["position"]["y_m"])
        zone = zone_across(spec, here, tuple(T["T2"]["at"]), "ZA", half_width_m=40, half_length_m=20)
        za = [list(p) for p in zone.polygon]
        old_leg = leg_path(f.current_plan(), "T2")
        assert LineString(old_leg).intersects(Polygon(za)), "ZA is not across the current leg"
        reply = await f.send({"type": "add_no_fly_zone", "zone": {"id": "ZA", "polygon": za}})
        assert reply["result"] == "replanned", reply
        assert "T2" not in done(f.status()), "T2 done before the zone was in: the test is too slow"
        plan = f.current_plan()
        assert {z["id"] for z in plan["zones"]} == {"Z1", "ZA"}
        assert not LineString(leg_path(plan, "T2")).intersects(Polygon(za))

        # Remove Z1: the leg to T3 becomes straight through where it was.
        reply = await f.send({"type": "remove_no_fly_zone", "zone_id": "Z1"})
        assert reply["result"] == "replanned", reply
        plan = f.current_plan()
        assert {z["id"] for z in plan["zones"]} == {"ZA"}
        assert LineString(leg_path(plan, "T3")).intersects(Polygon(Z1["polygon"]))
        reply = await f.send({"type": "remove_no_fly_zone", "zone_id": "Z1"})
        assert reply["result"] == "rejected" and reply["reason"], reply

        # Shut T4 in: unsolvable for T4, reported and dropped; the rest flies on.
        ring = ring_around(*T["T4"]["at"])
        reply = await f.send({"type": "add_no_fly_zone", "zone": {"id": "ZR", "polygon": ring}})
        assert reply["result"] == "replanned_with_drops", reply
        assert list(reply["dropped"]) == ["T4"] and "ZR" in reply["dropped"]["T4"], reply
        assert "T4" not in f.current_plan()["route"]["order"]

        final = await f.wait_finished()
        assert "T4" in final["progress"]["dropped"], final["progress"]
        assert "T4" not in final["progress"]["done"]

    trace = f.trace
    assert_completed_at_home(f, serviced=[T["T1"], T["T2"], T["T3"]], not_serviced=[T["T4"]])
    assert not track_points_inside(trace, za), "the vehicle flew into ZA"
    assert not track_points_inside(trace, ring), "the vehicle flew into the ring"
    x, y = T["T4"]["at"]
    pocket = box(x - 25, y - 25, x + 25, y + 25).exterior.coords
    assert not track_points_inside(trace, pocket), "the vehicle got inside the ring's square"
    assert track_points_inside(trace, Z1["polygon"]), "the vehicle did not fly through the removed Z1"
    assert f.agent_exits == [0]
