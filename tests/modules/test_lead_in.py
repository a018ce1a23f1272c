"""A plan made in flight from a moving vehicle begins with a lead-in straight ahead, so that the
turn onto the new route comes at an item, where the autopilot slows for it, and not at cruise
speed wherever the upload finds the vehicle (dynamic-0148 at 30x: a 65-degree turn at 8 m/s swung
~15 m wide into a zone; issue 9)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from umca.modules.geodesy import LocalFrame
from umca.modules.mission import Finish, GeoPoint, MissionSpec, NoFlyZone, VehicleLimits, Waypoint
from umca.modules.mission_schema import mission_to_dict, parse_mission
from umca.modules.plan_export import plan_report
from umca.modules.planning import (
    LEAD_IN_MAX_M,
    LEAD_IN_STRAIGHT_DEG,
    PlanningFailure,
    VehicleSituation,
    lead_in_distance,
    lead_in_path,
    lead_in_point,
    plan_mission,
)
from umca.modules.routing import world_of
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


# --- along the flown path: the autopilot flies the old plan until the new one is in ---------------

# The vehicle at (0, 100) flies north towards a corner of its plan at (0, 108), then east; straight
# ahead of the corner lies a zone (y >= 118): no lead-in straight ahead fits before it.
NORTH_WALL = NoFlyZone("Z1", ((-50.0, 118.0), (50.0, 118.0), (50.0, 130.0), (-50.0, 130.0)))
EAST_PATH = ((0.0, 108.0), (100.0, 108.0), (100.0, 0.0))


def flying_path(path=EAST_PATH, **kw) -> VehicleSituation:
    return replace(moving(**kw), path_ahead=path)


def test_a_lead_in_follows_the_flown_path_round_its_corner(domain) -> None:
    spec = replace(SPEC, no_fly_zones=(NORTH_WALL,))
    plan = plan_mission(spec, domain, flying_path())
    # 20.8 m along the way the vehicle goes anyway: 8 m to the corner, 12.8 m on east of it
    assert plan.route.lead_in_via == ((0.0, 108.0),)
    assert plan.route.lead_in == pytest.approx((12.8, 108.0))
    assert plan.route.legs[0].path[:3] == ((0.0, 100.0), (0.0, 108.0), plan.route.lead_in)
    nav = [i for i in plan.flight.items if i.is_navigation]
    assert [i.role for i in nav[:3]] == [ItemRole.LEAD_IN, ItemRole.LEAD_IN, ItemRole.STOP]
    assert local(spec, nav[0]) == pytest.approx((0.0, 108.0), abs=0.02)
    assert all(c.distance_m >= spec.safety_margin_m - GEO_ROUNDING_M
               for c in leg_clearances(spec, plan.flight.items, (0.0, 100.0)))
    route = plan_report(plan)["route"]  # the plan as published (umca/VID/plan)
    assert route["lead_in"] == [12.8, 108.0] and route["lead_in_via"] == [[0.0, 108.0]]
    # ...where straight ahead, the same situation without the path has no room before the zone
    assert plan_mission(spec, domain, moving()).route.lead_in is None


def test_off_the_flown_path_the_lead_in_is_straight_ahead(domain) -> None:
    # Heading 90 degrees off the path's next point: the vehicle is not following it.
    away = flying_path(path=((100.0, 100.0), (100.0, 0.0)))
    plan = plan_mission(SPEC, domain, away)
    assert plan.route.lead_in_via == () and plan.route.lead_in == pytest.approx((0.0, 120.8))


def test_a_path_ahead_with_a_new_zone_across_it_is_cut_short_before_the_zone(domain) -> None:
    # The zone just east of the corner: the way along the path keeps clear of it only to the corner.
    zone = NoFlyZone("Z2", ((18.0, 95.0), (40.0, 95.0), (40.0, 140.0), (18.0, 140.0)))
    spec = replace(SPEC, no_fly_zones=(zone,))
    situation = flying_path()
    points = lead_in_path(spec, world_of(spec, tracking=True), situation)
    assert points is not None
    walk = [(0.0, 100.0), *points]
    along = sum(math.dist(a, b) for a, b in itertools.pairwise(walk))
    assert points[0] == (0.0, 108.0) and 12.8 - 1.0 <= along < 20.8  # no shorter than the braking distance
    assert points[-1][1] == pytest.approx(108.0) and 18.0 - points[-1][0] >= 8.0  # clear of the zone


def test_no_lead_in_along_the_path_past_a_stop_nearer_than_it(domain) -> None:
    spec = replace(SPEC, waypoints=(Waypoint("W1", (5.0, 112.0)), Waypoint("W2", (0.0, 300.0))))
    assert lead_in_path(spec, world_of(spec, tracking=True), flying_path()) is None


@settings(max_examples=60, deadline=None)
@given(st.floats(2.5, 14.0), st.floats(0.0, 60.0),
       st.lists(st.tuples(st.floats(-30, 30), st.floats(0, 60)), min_size=1, max_size=4),
       st.lists(st.tuples(st.floats(-150, 150), st.floats(-150, 250), st.floats(5, 40)), max_size=3))
def test_lead_ins_along_the_flown_path_keep_to_it_and_are_clear(domain, speed, travel, turns, boxes) -> None:
    zones = tuple(NoFlyZone(f"Z{k}", ((cx, cy), (cx + s, cy), (cx + s, cy + s), (cx, cy + s)))
                  for k, (cx, cy, s) in enumerate(boxes))
    spec = replace(SPEC, no_fly_zones=zones, waypoints=(Waypoint("W1", (200.0, 200.0)),))
    path, (x, y) = [], (0.0, 100.0)
    for dx, dy in turns:  # onwards, roughly north first: the vehicle follows it
        x, y = x + dx, y + dy + 1.0
        path.append((x, y))
    situation = replace(moving(velocity=(0.0, speed), travel=travel), path_ahead=tuple(path))
    space = world_of(spec, tracking=True)
    points = lead_in_path(spec, space, situation)
    if points is None:
        event("none")
        return
    walk = [(0.0, 100.0), *points]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(walk))
    assert length <= lead_in_distance(spec, situation) + 1e-6
    assert length >= min(speed * speed / 5.0, lead_in_distance(spec, situation)) - 1.0 - 1e-6
    assert space.points_clear(np.array([points[-1]]))[0]
    assert not space.blocked(np.array(list(itertools.pairwise(walk)))).any()
    flown = [(0.0, 100.0), *path]
    if all(min(_off_segment(p, a, b) for a, b in itertools.pairwise(flown)) < 1e-6 for p in points):
        event("along the path")
    else:  # not followed (heading off it), or no clear way along it: straight ahead, as without a path
        assert points == (lead_in_point(spec, space, situation),)
        event("straight ahead")


def _off_segment(p, a, b) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    span = dx * dx + dy * dy
    t = 0.0 if span == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / span))
    return math.dist(p, (a[0] + t * dx, a[1] + t * dy))


def test_a_stop_nearer_than_the_full_lead_in_makes_it_shorter_not_none(domain) -> None:
    # A long last upload (40 m of travel: 72.8 m of lead-in) and W1 30 m ahead: the lead-in stops
    # short of W1 rather than vanish (with none, the first leg runs from where the vehicle was).
    spec = replace(SPEC, waypoints=(Waypoint("W1", (0.0, 130.0)), Waypoint("W2", (0.0, 300.0))))
    situation = moving(travel=40.0)
    point = lead_in_point(spec, world_of(spec, tracking=True), situation)
    assert point is not None and point[0] == pytest.approx(0.0)
    assert 100.0 + 12.8 <= point[1] < 130.0 - spec.acceptance_radius_m
    along = lead_in_path(spec, world_of(spec, tracking=True), replace(situation, path_ahead=((0.0, 400.0),)))
    assert along is not None and 100.0 + 12.8 <= along[-1][1] < 130.0 - spec.acceptance_radius_m
