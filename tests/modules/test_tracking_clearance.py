"""Routes keep the vehicle's tracking error as clearance beyond the safety margin where that costs
no stop (campaign runs grazed no-fly zones by the overshoot of a turn: issue 9), and fall back to
the margin alone where it would."""

from __future__ import annotations

from dataclasses import replace

import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, Target, VehicleLimits
from umca.modules.mission_schema import mission_to_dict, parse_mission
from umca.modules.planning import VehicleSituation, plan_mission
from umca.modules.routing import crowded_keepouts
from umca.modules.validation import leg_clearances

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)


def corridor(gap_m: float, tracking_m: float = 3.0, target_x: float = 0.0) -> MissionSpec:
    """Home to a target 200 m north, a zone whose west edge is ``gap_m`` east of the straight line."""
    zone = NoFlyZone("Z1", ((gap_m, 90.0), (gap_m + 20.0, 90.0), (gap_m + 20.0, 110.0), (gap_m, 110.0)))
    return MissionSpec(origin=ORIGIN, safety_margin_m=5.0, targets=(Target("T1", (target_x, 200.0), "photo"),),
                       no_fly_zones=(zone,), vehicle=VehicleLimits(tracking_error_m=tracking_m))


def clearance(spec: MissionSpec, plan) -> float:
    return min(c.distance_m for c in leg_clearances(spec, plan.flight.items, spec.home))


def test_a_leg_that_would_pass_within_margin_plus_tracking_error_bends_away(domain) -> None:
    spec = corridor(gap_m=6.0)
    plan = plan_mission(spec, domain)
    assert clearance(spec, plan) >= 5.0 + 3.0 - 0.05
    straight = plan_mission(replace(spec, vehicle=VehicleLimits(tracking_error_m=0.0)), domain)
    assert clearance(spec, straight) == pytest.approx(6.0, abs=0.01)  # without it: the line, 6 m off
    assert straight.route.length_m < plan.route.length_m < straight.route.length_m + 5.0


def test_a_target_inside_the_extra_band_is_still_planned_with_the_margin_alone(domain) -> None:
    # T1 6.5 m from the zone: reachable with the 5 m margin, not with 8 m.
    spec = replace(corridor(gap_m=6.0), targets=(Target("T1", (-0.5, 100.0), "photo"),))
    plan = plan_mission(spec, domain)
    assert plan.tasks.stops and not plan.dropped
    assert clearance(spec, plan) >= 5.0 - 0.05


def test_a_vehicle_in_the_extra_band_is_not_sent_on_an_escape(domain) -> None:
    spec = corridor(gap_m=30.0)
    plan = plan_mission(spec, domain, VehicleSituation(position=(23.5, 100.0), airborne=True))  # 6.5 m off
    assert plan.route.escape is None


def test_unreachable_reasons_name_the_operators_margin(domain) -> None:
    ring = tuple(NoFlyZone(f"Z{i}", p) for i, p in enumerate([
        ((-20.0, 180.0), (20.0, 180.0), (20.0, 186.0), (-20.0, 186.0)),
        ((-20.0, 214.0), (20.0, 214.0), (20.0, 220.0), (-20.0, 220.0)),
        ((-20.0, 180.0), (-14.0, 180.0), (-14.0, 220.0), (-20.0, 220.0)),
        ((14.0, 180.0), (20.0, 180.0), (20.0, 220.0), (14.0, 220.0))]))
    spec = replace(corridor(gap_m=60.0), no_fly_zones=ring)
    with pytest.raises(Exception, match=r"5 m safety margin|enclosed") as info:
        plan_mission(spec, domain)
    assert "8.5 m" not in str(info.value)


def test_tracking_error_is_read_and_written_in_the_mission_file() -> None:
    spec = corridor(gap_m=6.0, tracking_m=1.5)
    again = parse_mission(mission_to_dict(spec))
    assert again.vehicle.tracking_error_m == 1.5
    assert parse_mission({**mission_to_dict(spec), "vehicle": {}}).vehicle.tracking_error_m == 3.0
    with pytest.raises(ValueError, match="tracking_error"):
        parse_mission({**mission_to_dict(spec), "vehicle": {"tracking_error": -1}})


@settings(max_examples=40, deadline=None)
@given(gap=st.floats(0.0, 20.0), x=st.floats(-40.0, 40.0))
def test_the_margin_always_holds_and_the_extra_clearance_wherever_the_stops_allow(domain, gap, x) -> None:
    spec = corridor(gap_m=gap, target_x=x)
    zone = shapely.Polygon(spec.no_fly_zones[0].polygon)
    try:
        plan = plan_mission(spec, domain)
    except ValueError:
        return  # a target inside the zone's margin: refused, as before
    c = clearance(spec, plan)
    assert c >= spec.safety_margin_m - 0.05
    stops_clear = min(zone.distance(shapely.Point(p)) for p in (spec.home, (x, 200.0)))
    if stops_clear >= 5.0 + 3.0 + 0.6:
        assert c >= 5.0 + 3.0 - 0.05


def test_a_stop_in_one_keepouts_band_costs_the_clearance_around_that_one_only(domain) -> None:
    # T2 6.5 m from Z2: reachable with the margin, not with margin + 3 m. Z1 6 m from the way to T1
    # keeps its full clearance all the same (complex-0037: a stop by one obstacle took the
    # clearance from every keep-out, and the route passed 1.3 m inside the margin of another).
    z2 = NoFlyZone("Z2", ((-100.0, 150.0), (-80.0, 150.0), (-80.0, 170.0), (-100.0, 170.0)))
    base = corridor(gap_m=6.0)
    spec = replace(base, no_fly_zones=(*base.no_fly_zones, z2),
                   targets=(*base.targets, Target("T2", (-73.5, 160.0), "photo")))
    assert crowded_keepouts(spec, [spec.home, (0.0, 200.0), (-73.5, 160.0)]) == {"Z2"}
    plan = plan_mission(spec, domain)
    assert not plan.dropped and set(plan.route.order) == {"T1", "T2"}
    near = {c.keepout: c.distance_m for c in leg_clearances(spec, plan.flight.items, spec.home)}
    for c in leg_clearances(spec, plan.flight.items, spec.home):
        near[c.keepout] = min(near[c.keepout], c.distance_m)
    assert near["Z1"] >= 5.0 + 3.0 - 0.05
    assert 5.0 - 0.05 <= near["Z2"] < 8.0


def test_the_crowded_keepouts_are_those_with_a_point_in_the_band() -> None:
    spec = corridor(gap_m=6.0)  # Z1: x 6..26, y 90..110; band 5 + 0.5 + 3 (+ slack)
    assert crowded_keepouts(spec, [(-2.0, 100.0)]) == {"Z1"}  # 8 m off
    assert crowded_keepouts(spec, [(-4.5, 100.0)]) == frozenset()  # 10.5 m off
    assert crowded_keepouts(replace(spec, vehicle=VehicleLimits(tracking_error_m=0.0)), [(-2.0, 100.0)]) == frozenset()
