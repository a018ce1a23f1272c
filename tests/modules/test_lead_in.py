"""A plan made in flight from a moving vehicle begins with a lead-in straight ahead, so that the
turn onto the new route comes at an item, where the autopilot slows for it, and not at cruise
speed wherever the upload finds the vehicle (dynamic-0148 at 30x: a 65-degree turn at 8 m/s swung
~15 m wide into a zone; issue 9)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import Finish, GeoPoint, MissionSpec, NoFlyZone, VehicleLimits, Waypoint
from umca.modules.mission_schema import mission_to_dict, parse_mission
from umca.modules.planning import (
    LEAD_IN_MAX_M,
    LEAD_IN_STRAIGHT_DEG,
    PlanningFailure,
    VehicleSituation,
    lead_in_distance,
    lead_in_point,
    plan_mission,
)
from umca.modules.trajectory import ItemRole
from umca.modules.validation import GEO_ROUNDING_M, leg_clearances

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
SPEC = MissionSpec(origin=ORIGIN, waypoints=(Waypoint("W1", (-150.0, 100.0)),))


def moving(at=(0.0, 100.0), velocity=(0.0, 8.0), travel=0.0) -> VehicleSituation:
    return VehicleSituation(position=at, airborne=True, velocity=velocity, upload_travel_m=travel)


def first_nav(plan):
    return next(i for i in plan.flight.items if i.is_navigation)


def local(spec: MissionSpec, item) -> tuple[float, float]:
    return LocalFrame(spec.origin).to_local(item.x / 1e7, item.y / 1e7)


def test_the_lead_in_is_the_braking_distance_and_the_way_covered_before_the_upload() -> None:
    # 8 m/s, 2.5 m/s^2: 12.8 m to brake, plus 1 s of reaction (8 m) or 1.5x the last upload's travel.
    assert lead_in_distance(SPEC, moving()) == pytest.approx(12.8 + 8.0)
    assert lead_in_distance(SPEC, moving(travel=20.0)) == pytest.approx(12.8 + 30.0)
    assert lead_in_distance(SPEC, moving(travel=500.0)) == LEAD_IN_MAX_M
    slow = replace(SPEC, vehicle=VehicleLimits(accel_m_s2=1.0))
    assert lead_in_distance(slow, moving()) == pytest.approx(32.0 + 8.0)


@pytest.mark.parametrize("situation", [
    VehicleSituation(),  # on the ground
    VehicleSituation(position=(0.0, 100.0), airborne=True),  # hovering
    moving(velocity=(1.0, 1.0)),  # 1.4 m/s: turns on the spot
], ids=["ground", "hover", "slow"])
def test_no_lead_in_where_the_vehicle_can_turn_where_it_is(domain, situation) -> None:
    assert lead_in_distance(SPEC, situation) == 0.0
    plan = plan_mission(SPEC, domain, situation)
    assert plan.route.lead_in is None
    assert all(i.role is not ItemRole.LEAD_IN for i in plan.flight.items)


def test_a_plan_made_from_a_moving_vehicle_starts_straight_ahead(domain) -> None:
    plan = plan_mission(SPEC, domain, moving())
    assert plan.route.lead_in == pytest.approx((0.0, 120.8))
    lead = first_nav(plan)
    assert lead.role is ItemRole.LEAD_IN and lead.subject == "W1"
    assert local(SPEC, lead) == pytest.approx((0.0, 120.8), abs=0.02)
    assert plan.route.legs[0].path[:2] == ((0.0, 100.0), plan.route.lead_in)
    # the way there and back is flown, and counted
    assert plan.route.length_m == pytest.approx(20.8 + math.dist((0.0, 120.8), (-150.0, 100.0)) + math.hypot(150, 100))


def test_no_lead_in_when_its_straight_way_cuts_a_margin(domain) -> None:
    wall = NoFlyZone("Z1", ((-50.0, 118.0), (50.0, 118.0), (50.0, 130.0), (-50.0, 130.0)))
    spec = replace(SPEC, no_fly_zones=(wall,))
    plan = plan_mission(spec, domain, moving())
    assert plan.route.lead_in is None
    assert all(c.distance_m >= spec.safety_margin_m - GEO_ROUNDING_M
               for c in leg_clearances(spec, plan.flight.items, (0.0, 100.0)))


def test_a_lead_in_cut_short_by_a_margin_ahead_keeps_to_the_clear_way(domain) -> None:
    # A wall 25 m ahead: the full lead-in (20.8 m) would end 4.2 m from it; the braking distance
    # (12.8 m) still fits. The vehicle turns at the farthest point whose way keeps the clearance.
    wall = NoFlyZone("Z1", ((-50.0, 125.0), (50.0, 125.0), (50.0, 135.0), (-50.0, 135.0)))
    spec = replace(SPEC, no_fly_zones=(wall,))
    plan = plan_mission(spec, domain, moving())
    assert plan.route.lead_in is not None
    lx, ly = plan.route.lead_in
    assert lx == pytest.approx(0.0) and 100.0 + 12.8 <= ly < 100.0 + 20.8
    assert 125.0 - ly >= spec.safety_margin_m + spec.vehicle.tracking_error_m
    assert first_nav(plan).role is ItemRole.LEAD_IN


def test_a_vehicle_inside_a_margin_leaves_by_the_shortest_way_not_the_lead_in(domain) -> None:
    zone = NoFlyZone("Z1", ((2.0, 90.0), (30.0, 90.0), (30.0, 130.0), (2.0, 130.0)))
    plan = plan_mission(replace(SPEC, no_fly_zones=(zone,)), domain, moving())
    assert plan.route.escape is not None and plan.route.lead_in is None


def test_the_mission_file_carries_the_acceleration() -> None:
    spec = replace(SPEC, vehicle=VehicleLimits(accel_m_s2=4.0))
    assert parse_mission(mission_to_dict(spec)).vehicle.accel_m_s2 == 4.0
    assert parse_mission({**mission_to_dict(spec), "vehicle": {}}).vehicle.accel_m_s2 == 2.5
    with pytest.raises(ValueError, match=r"vehicle\.accel"):
        parse_mission({**mission_to_dict(spec), "vehicle": {"accel": 0}})


@settings(max_examples=60, deadline=None)
@given(st.floats(-150, 150), st.floats(-150, 150), st.floats(0, 2 * math.pi), st.floats(2.5, 14.0),
       st.lists(st.tuples(st.floats(-150, 150), st.floats(-150, 150), st.floats(5, 40)), max_size=4))
def test_lead_ins_are_straight_ahead_and_clear(domain, x, y, heading, speed, boxes) -> None:
    zones = tuple(NoFlyZone(f"Z{k}", ((cx, cy), (cx + s, cy), (cx + s, cy + s), (cx, cy + s)))
                  for k, (cx, cy, s) in enumerate(boxes))
    spec = replace(SPEC, no_fly_zones=zones, waypoints=(Waypoint("W1", (200.0, 200.0)),))
    situation = moving(at=(x, y), velocity=(speed * math.sin(heading), speed * math.cos(heading)))
    try:
        plan = plan_mission(spec, domain, situation)
    except PlanningFailure:
        assume(False)
        return
    expected = lead_in_point(spec, plan.space, situation)
    if expected is not None and plan.route.lead_in is None:
        # left out: the route goes on straight ahead from the vehicle anyway
        (ax, ay), (bx, by) = plan.route.legs[0].path[:2]
        turn = math.degrees(math.atan2(by - ay, bx - ax) - math.atan2(situation.velocity[1], situation.velocity[0]))
        assert abs((turn + 180.0) % 360.0 - 180.0) < LEAD_IN_STRAIGHT_DEG + 1e-6
        event("lead-in left out: straight on")
        return
    assert plan.route.lead_in == expected
    event("lead-in" if plan.route.lead_in else "escape" if plan.route.escape else "no lead-in")
    if plan.route.lead_in is None:
        return
    lx, ly = plan.route.lead_in
    d = math.dist((x, y), (lx, ly))  # straight ahead, from the braking distance to the full lead-in
    assert speed * speed / 5.0 - 1e-6 <= d <= lead_in_distance(spec, situation) + 1e-6
    assert (lx - x, ly - y) == pytest.approx((d * math.sin(heading), d * math.cos(heading)), abs=1e-6)
    first = [c for c in leg_clearances(spec, plan.flight.items, (x, y)) if c.from_seq is None]
    assert all(c.distance_m >= spec.safety_margin_m - GEO_ROUNDING_M for c in first)
    assert first_nav(plan).role is ItemRole.LEAD_IN


def test_no_lead_in_past_a_stop_nearer_than_it(domain) -> None:
    # W1 10 m ahead: a lead-in 20.8 m ahead would fly past it, turn back, and turn again.
    spec = replace(SPEC, waypoints=(Waypoint("W1", (0.0, 110.0)), Waypoint("W2", (0.0, 300.0))))
    plan = plan_mission(spec, domain, moving())
    assert plan.route.lead_in is None
    assert plan.route.length_m == pytest.approx(10.0 + 190.0 + 300.0)


def test_a_route_that_goes_on_straight_ahead_needs_no_lead_in(domain) -> None:
    spec = replace(SPEC, waypoints=(Waypoint("W1", (5.0, 300.0)),))  # 1.4 degrees off the heading
    plan = plan_mission(spec, domain, moving())
    assert plan.route.lead_in is None and plan.route.legs[0].path == ((0.0, 100.0), (5.0, 300.0))
    assert all(i.role is not ItemRole.LEAD_IN for i in plan.flight.items)
    assert plan.route.length_m == pytest.approx(math.hypot(5.0, 200.0) + math.hypot(5.0, 300.0))


def test_landing_where_it_is_needs_no_lead_in(domain) -> None:
    spec = replace(SPEC, finish=Finish.LAND)
    situation = replace(moving(), done_stops=frozenset({"W1"}))
    plan = plan_mission(spec, domain, situation)
    assert plan.route.lead_in is None and not plan.route.legs
