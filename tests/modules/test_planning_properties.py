"""Property-based tests of the whole chain over thousands of random missions.

Every check here is computed independently of the planner: leg clearances from the items
(lat/lon back to local with pymap3d directly, exact shapely distances to the original polygons),
visits from the items' tags, order constraints from the brief, optimality by enumeration.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pymap3d
import pytest
import shapely
from chain_helpers import load_domain
from chain_oracles import brute_force, order_violations
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from umca.modules.mission import Finish, NoFlyZone
from umca.modules.planning import PlanningFailure, VehicleSituation, plan_dropping_unreachable, plan_mission
from umca.modules.scenarios import KINDS, random_mission, zone_across

DOMAIN = load_domain()
TASK_COMMANDS = {"photo": {2000}, "video": {2500, 19, 2501}, "inspect": {195, 19, 197}, "drop": {211, 183}}
NAV_POSITIONAL = {16, 19, 21, 22}
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def flown_path(spec, items, start):
    """The polyline the vehicle flies: start, every positional navigation item, and home on RTL."""
    o = spec.origin
    path = [start]
    for item in items:
        if item.command in NAV_POSITIONAL:
            e, n, _ = pymap3d.geodetic2enu(item.x / 1e7, item.y / 1e7, o.alt_m, o.lat_deg, o.lon_deg, o.alt_m)
            path.append((float(e), float(n)))
        elif item.command == 20:
            path.append(spec.home)
    return path


def min_clearance(spec, items, start) -> tuple[float, str]:
    keepouts = [(o.id, o.polygon) for o in spec.obstacles
                if o.height_m is None or o.height_m > spec.cruise_altitude_m - spec.safety_margin_m]
    keepouts += [(z.id, z.polygon) for z in spec.no_fly_zones]
    path = flown_path(spec, items, start)
    path = [p for k, p in enumerate(path) if k == 0 or math.dist(p, path[k - 1]) > 1e-6]
    if not keepouts:
        return math.inf, ""
    line = shapely.LineString(path) if len(path) > 1 else shapely.Point(path[0])
    best = min((line.distance(shapely.Polygon(poly)), kid) for kid, poly in keepouts)
    return best


def check_plan(spec, plan, start=None, done=frozenset()) -> None:
    start = spec.home if start is None else start
    items = plan.flight.items
    # 1. no leg closer than the margin to any blocking obstacle or zone (1.1 cm wire rounding)
    dist, kid = min_clearance(spec, items, start)
    assert dist >= spec.safety_margin_m - 0.02, f"a leg passes {dist:.2f} m from {kid}"
    # 2. every pending target visited exactly once, with its task's commands right after
    tags = [i.tag for i in items]
    for t in spec.targets:
        if t.id in done or t.id in plan.dropped:
            assert f"stop:{t.id}" not in tags
            continue
        assert tags.count(f"stop:{t.id}") == 1
        commands = {i.command for i in items if i.tag == f"task:{t.id}"}
        assert commands and commands <= TASK_COMMANDS[t.task]
        first = tags.index(f"task:{t.id}")
        assert tags[first - 1] == f"stop:{t.id}"
    for w in spec.waypoints:
        assert tags.count(f"stop:{w.id}") == (0 if w.id in done else 1)
    # 3. waypoint order, `after`, priority tiers; the items follow the route's order
    assert order_violations(plan.spec, plan.route.order, done) == []
    assert [t[5:] for t in tags if t.startswith("stop:")] == list(plan.route.order)
    # 4. start and end
    assert (items[0].command == 22) == (not plan.situation.airborne)
    assert items[-1].command == (20 if spec.finish is Finish.RETURN_HOME else 21)


def check_optimal(plan) -> None:
    reach = plan.reach
    visits = [reach.index(s) for s in plan.route.order]
    before = {reach.index(s): {reach.index(p) for p in plan.tasks.precedence[s]} for s in plan.route.order}
    end = reach.index("home") if plan.spec.finish is Finish.RETURN_HOME else None
    optimum = brute_force(reach.graph.distance, 0, visits, end, before)
    assert plan.route.length_m == pytest.approx(optimum, rel=1e-6)


@settings(SETTINGS, max_examples=700)
@given(kind=st.sampled_from(["basic", "complex", "dynamic"]), seed=st.integers(0, 10**6),
       finish=st.sampled_from(list(Finish)), constraints=st.booleans())
def test_random_missions_plan_safely_completely_and_in_order(kind, seed, finish, constraints) -> None:
    spec = random_mission(KINDS[kind], seed, finish=finish, constraints=constraints)
    plan = plan_mission(spec, DOMAIN)  # feasible by construction: must not fail
    check_plan(spec, plan)
    assert plan.route.exact


@settings(SETTINGS, max_examples=250)
@given(kind=st.sampled_from(["basic", "complex"]), seed=st.integers(0, 10**6), finish=st.sampled_from(list(Finish)))
def test_exact_order_equals_brute_force(kind, seed, finish) -> None:
    spec = random_mission(KINDS[kind], seed, finish=finish, targets=2 if kind == "complex" else None,
                          waypoints=5 if kind == "complex" else None)
    plan = plan_mission(spec, DOMAIN)
    assert len(plan.route.order) <= 9
    check_optimal(plan)


@settings(SETTINGS, max_examples=500)
@given(kind=st.sampled_from(["basic", "complex", "dynamic"]), seed=st.integers(0, 10**6), data=st.data())
def test_zones_across_legs_are_avoided_or_reported(kind, seed, data) -> None:
    spec = random_mission(KINDS[kind], seed)
    first = plan_mission(spec, DOMAIN)
    points = [spec.home, *[{**{w.id: w.at for w in spec.waypoints}, **{t.id: t.at for t in spec.targets}}[s]
                           for s in first.route.order]]
    zones = []
    for k in range(data.draw(st.integers(1, 3), label="zones")):
        a = data.draw(st.integers(0, len(points) - 2), label="leg")
        zones.append(zone_across(spec, points[a], points[a + 1], f"Z{k + 1}",
                                 half_width_m=data.draw(st.floats(5, 60), label="half width"),
                                 half_length_m=data.draw(st.floats(3, 30), label="half length")))
    blocked = replace(spec, no_fly_zones=tuple(zones))
    try:
        plan = plan_mission(blocked, DOMAIN)
    except PlanningFailure as failure:
        # only stops (or home) the zones really cut off, named; never an unsafe route caught late
        assert failure.stage == "decision", failure.reason
        assert failure.unreachable or "home unreachable" in failure.reason
        for stop in failure.unreachable:
            assert f"{stop} unreachable" in failure.reason
        return
    check_plan(blocked, plan)


@settings(SETTINGS, max_examples=300)
@given(kind=st.sampled_from(["basic", "complex", "dynamic"]), seed=st.integers(0, 10**6), data=st.data(),
       ring=st.booleans())
def test_a_target_shut_in_or_covered_is_reported_and_never_flown(kind, seed, data, ring) -> None:
    spec = random_mission(KINDS[kind], seed)
    victim = spec.targets[data.draw(st.integers(0, len(spec.targets) - 1), label="target")]
    x, y = victim.at
    if ring:  # four bars around the target; 4 m gaps, closed by the 5 m margin
        r, t = data.draw(st.floats(8, 20), label="ring radius"), 3.0
        bars = [((x - r, y - r - t), (x + r - 2, y - r - t), (x + r - 2, y - r), (x - r, y - r)),
                ((x + r, y - r - t), (x + r + t, y - r - t), (x + r + t, y + r - 2), (x + r, y + r - 2)),
                ((x - r + 2, y + r), (x + r + t, y + r), (x + r + t, y + r + t), (x - r + 2, y + r + t)),
                ((x - r - t, y - r + 2), (x - r, y - r + 2), (x - r, y + r + t), (x - r - t, y + r + t))]
        zones = tuple(NoFlyZone(f"Z{k + 1}", bar) for k, bar in enumerate(bars))
        expected = "enclosed by"
    else:
        h = data.draw(st.floats(1, 6), label="half size")
        zones = (NoFlyZone("Z1", ((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h))),)
        expected = "inside no-fly zone Z1"
    # home must stay outside (a start inside the ring would escape into it, next to the target)
    assume(shapely.Point(spec.home).distance(shapely.MultiPolygon([shapely.Polygon(z.polygon) for z in zones]))
           > 2 * spec.safety_margin_m)
    bad = replace(spec, no_fly_zones=zones)
    with pytest.raises(PlanningFailure) as info:
        plan_mission(bad, DOMAIN)
    assert info.value.stage == "decision"
    assert f"{victim.id} unreachable" in info.value.reason
    assert victim.id in info.value.unreachable
    if set(info.value.unreachable) == {victim.id}:
        assert expected in info.value.unreachable[victim.id]
        # in flight the target is dropped, said so, and the rest is flown around the zones
        plan = plan_dropping_unreachable(bad, DOMAIN)
        assert set(plan.dropped) == {victim.id}
        assert victim.id not in plan.spec.stop_ids()
        check_plan(bad, plan)


@settings(SETTINGS, max_examples=150)
@given(kind=st.sampled_from(["basic", "complex", "dynamic"]), seed=st.integers(0, 10**6), data=st.data())
def test_in_flight_replans_from_the_vehicle(kind, seed, data) -> None:
    spec = random_mission(KINDS[kind], seed)
    first = plan_mission(spec, DOMAIN)
    k = data.draw(st.integers(1, len(first.route.order)), label="progress")
    done = frozenset(first.route.order[:k])
    here = first.route.legs[k - 1].path[-1]
    situation = VehicleSituation(position=here, airborne=True, done_stops=done)
    if k == len(first.route.order) and spec.finish is Finish.LAND:
        return
    plan = plan_mission(spec, DOMAIN, situation, space=first.space)
    check_plan(spec, plan, start=here, done=done)


@pytest.mark.parametrize("seed", [0, 1])
def test_large_missions(seed) -> None:
    spec = random_mission(KINDS["large"], seed)
    plan = plan_mission(spec, DOMAIN, seed=seed)
    assert not plan.route.exact and len(plan.route.order) == 100
    check_plan(spec, plan)


def test_the_checks_catch_a_route_through_an_obstacle() -> None:
    """The property checks are real: a plan whose leg is replaced by a straight cut fails them."""
    spec = random_mission(KINDS["complex"], 4)
    plan = plan_mission(spec, DOMAIN)
    corners = [i for i in plan.flight.items if i.tag.startswith("corner:")]
    assert corners
    cut = tuple(i for i in plan.flight.items if not i.tag.startswith("corner:"))
    with pytest.raises(AssertionError, match="a leg passes"):
        check_plan(spec, replace(plan, flight=replace(plan.flight, items=cut)))
