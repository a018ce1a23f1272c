"""A vehicle caught inside a new no-fly zone leaves it by the shortest way, then flies on safely."""

from __future__ import annotations

import math

import pytest
import shapely

from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, Target, Waypoint
from umca.modules.planning import VehicleSituation, plan_mission
from umca.modules.validation import leg_clearances

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
ZONE = NoFlyZone("Z1", ((100.0, -50.0), (200.0, -50.0), (200.0, 50.0), (100.0, 50.0)))


def mission() -> MissionSpec:
    return MissionSpec(origin=ORIGIN, safety_margin_m=5.0,
                       waypoints=(Waypoint("W1", (300.0, 0.0)),),
                       targets=(Target("T1", (300.0, 150.0), "photo"),),
                       no_fly_zones=(ZONE,))


@pytest.mark.parametrize("position", [(190.0, 0.0), (150.0, 45.0), (105.0, -10.0), (150.0, 0.0)])
def test_the_way_out_is_the_shortest_and_the_rest_is_clear(domain, position) -> None:
    spec = mission()
    plan = plan_mission(spec, domain, VehicleSituation(position=position, airborne=True))
    escape = plan.route.escape
    assert escape is not None and escape.inside == ("Z1",)
    zone = shapely.Polygon(ZONE.polygon)
    out = shapely.Point(escape.to)
    # Outside the zone with its margin, and (nearly) as close as any such point can be.
    assert zone.distance(out) >= spec.safety_margin_m
    shortest = zone.exterior.distance(shapely.Point(position)) + spec.safety_margin_m
    assert math.dist(position, escape.to) <= shortest * 1.05 + 2.0
    # The first mission item after the speed change is the way out; no later leg comes near the zone.
    nav = [i for i in plan.flight.items if i.command == 16]
    assert nav[0].tag == "escape"
    for c in leg_clearances(spec, plan.flight.items, position):
        if c.from_seq is not None:
            assert c.distance_m >= spec.safety_margin_m - 0.02, c
    assert {s for s in plan.route.order} == {"W1", "T1"}


def test_no_escape_when_outside(domain) -> None:
    plan = plan_mission(mission(), domain, VehicleSituation(position=(50.0, 0.0), airborne=True))
    assert plan.route.escape is None
    assert all(i.tag != "escape" for i in plan.flight.items)
