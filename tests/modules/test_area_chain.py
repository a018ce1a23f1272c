"""Areas through the whole planning chain: the goal tree's area goals and pass sub-goals, the
areas ordered with the point stops in one tour, each pass flown once with the camera triggering
along it and off between, what keep-outs take named, and a replan in flight that goes on with
the passes not flown (never one again)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest
import shapely
from chain_helpers import load_domain, mission_data, square
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umca.modules.mission_schema import parse_mission
from umca.modules.planning import (
    PlanningFailure,
    VehicleSituation,
    pass_id,
    plan_dropping_unreachable,
    plan_mission,
)
from umca.modules.trajectory import ItemRole
from umca.modules.validation import _to_local

DOMAIN = load_domain()
SURVEY = {"id": "S1", "type": "survey", "polygon": square(300, 300, 100),
          "holes": [square(270, 300, 15), square(340, 330, 10)], "footprint": [60, 40], "altitude": 60}
SEARCH = {"id": "R1", "type": "search", "datum": [-200, 300], "pattern": "expanding_square", "spacing": 40,
          "extent": 120, "altitude": 40}
CORRIDOR = {"id": "C1", "type": "corridor", "line": [[0, 550], [300, 600]], "width": 60, "footprint": [40, 30],
            "altitude": 50}
TRIGG = 206


def spec(*areas: dict[str, Any], **overrides: Any) -> Any:
    return parse_mission(mission_data(areas=list(areas), **overrides))


def passes_of(plan: Any, area: str) -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
    """(id, start, end) of each pass of ``area`` in the items, in flying order (read back from lat/lon)."""
    items = plan.flight.items
    local = _to_local(plan.spec, items)
    starts = {i.subject: tuple(local[k]) for k, i in enumerate(items) if i.role is ItemRole.PASS}
    return [(i.subject, starts[i.subject], tuple(local[k])) for k, i in enumerate(items)
            if i.role is ItemRole.STOP and i.subject.startswith(area + "#")]


def test_a_survey_with_two_holes_a_search_and_a_corridor_are_planned_in_one_tour() -> None:
    plan = plan_mission(spec(SURVEY, SEARCH, CORRIDOR), DOMAIN)
    assert set(plan.route.order) == {"W1", "W2", "T1", "S1", "R1", "C1"}
    assert plan.route.order.index("W1") < plan.route.order.index("W2")
    # the goal tree: an area goal per area, one pass sub-goal per pass
    nodes = plan.tree.root.walk()
    for area in ("S1", "R1", "C1"):
        covered = next(n for n in nodes if n.goal == "area_covered" and n.subject == area)
        assert [c.subject for c in covered.children[0].children] == list(plan.areas[area].pass_ids) or \
            [c.subject for c in covered.children] == list(plan.areas[area].pass_ids)
        assert passes_of(plan, area) and [p for p, _, _ in passes_of(plan, area)] == list(plan.areas[area].pass_ids)
    # the route's length counts the areas' passes and the ways between them
    assert plan.route.length_m > sum(p.coverage.length_m for p in plan.areas.values())


def test_each_pass_has_the_camera_on_along_it_and_off_after() -> None:
    plan = plan_mission(spec(SURVEY), DOMAIN)
    items = plan.flight.items
    coverage = plan.areas["S1"].coverage
    assert coverage.trigger_m == pytest.approx(40 * (1 - 0.8))
    for pid in plan.areas["S1"].pass_ids:
        start = next(k for k, i in enumerate(items) if i.role is ItemRole.PASS and i.subject == pid)
        end = next(k for k, i in enumerate(items) if i.role is ItemRole.STOP and i.subject == pid)
        on = [i for i in items[start:end] if i.command == TRIGG]
        assert len(on) == 1 and on[0].param1 == pytest.approx(coverage.trigger_m) and on[0].param3 == 1
        assert items[end + 1].command == TRIGG and items[end + 1].param1 == 0
        assert all(i.z == pytest.approx(60.0) for i in items[start:end + 1] if i.command == 16)


def test_a_search_without_a_camera_flies_its_pattern_without_triggering() -> None:
    plan = plan_mission(spec(SEARCH), DOMAIN)
    assert not [i for i in plan.flight.items if i.command == TRIGG]
    legs = passes_of(plan, "R1")
    assert len(legs) == len(plan.areas["R1"].coverage.passes) >= 6


def test_what_a_zone_takes_of_a_survey_is_named_and_the_rest_keeps_the_margin() -> None:
    plan = plan_mission(spec(SURVEY, no_fly_zones=[{"id": "Z9", "polygon": square(370, 240, 30)}]), DOMAIN)
    (loss,) = plan.areas["S1"].losses()
    assert loss.startswith("survey S1: ") and "% of the area lies inside Z9 and cannot be covered" in loss
    zone = shapely.Polygon(square(370, 240, 30))
    for _, a, b in passes_of(plan, "S1"):
        assert shapely.LineString([a, b]).distance(zone) >= 5.0 - 0.05


def test_a_survey_all_inside_a_zone_is_a_named_failure_and_dropped_in_flight() -> None:
    zoned = spec(SURVEY, no_fly_zones=[{"id": "Z9", "polygon": square(300, 300, 120)}])
    with pytest.raises(PlanningFailure) as info:
        plan_mission(zoned, DOMAIN)
    assert "survey S1: all of it lies within the safety margin of Z9" in info.value.reason
    flying = VehicleSituation(position=(100.0, 0.0), airborne=True)
    plan = plan_dropping_unreachable(zoned, DOMAIN, flying)
    assert "S1" in plan.dropped and "S1" not in plan.route.order and "Z9" in plan.dropped["S1"]


def test_priority_orders_areas_and_targets_alike() -> None:
    first = plan_mission(spec({**SURVEY, "priority": 5}, SEARCH), DOMAIN)
    assert first.route.order.index("S1") < min(first.route.order.index(s) for s in ("T1", "R1"))
    last = plan_mission(spec({**SURVEY, "priority": -5}, SEARCH), DOMAIN)
    assert last.route.order.index("S1") > max(last.route.order.index(s) for s in ("T1", "R1"))


def test_a_replan_mid_survey_goes_on_with_the_passes_not_flown() -> None:
    mission = spec(SURVEY, SEARCH)
    plan = plan_mission(mission, DOMAIN)
    ids = plan.areas["S1"].pass_ids
    flown = frozenset({"W1", "W2", *ids[:4]})
    first_left = plan.areas["S1"].coverage.passes[4]
    here = first_left.a
    again = plan_mission(mission, DOMAIN, VehicleSituation(position=here, airborne=True, done_stops=flown,
                                                           areas_in_force=plan.areas))
    assert again.areas["S1"].pass_ids == ids[4:]
    assert [p for p, _, _ in passes_of(again, "S1")] == list(ids[4:])
    assert again.areas["S1"].coverage.passes == plan.areas["S1"].coverage.passes[4:]


def test_a_zone_announced_mid_survey_cuts_only_the_passes_not_flown() -> None:
    mission = spec(SURVEY)
    plan = plan_mission(mission, DOMAIN)
    ids = plan.areas["S1"].pass_ids
    flown = frozenset({"W1", "W2", "T1", *ids[:3]})
    zoned = spec(SURVEY, no_fly_zones=[{"id": "Z9", "polygon": square(330, 300, 25)}])
    here = plan.areas["S1"].coverage.passes[3].a
    again = plan_dropping_unreachable(zoned, DOMAIN, VehicleSituation(position=here, airborne=True,
                                                                      done_stops=flown, areas_in_force=plan.areas))
    rest = again.areas["S1"]
    assert rest.first == 3 and rest.pass_ids[0] == pass_id("S1", 3)
    assert rest.newly_lost_m2 > 0 and set(rest.newly_lost_by) == {"Z9"}
    flown_lines = [shapely.LineString([p.a, p.b]) for p in plan.areas["S1"].coverage.passes[:3]]
    for _, a, b in passes_of(again, "S1"):
        line = shapely.LineString([a, b])
        assert line.distance(shapely.Polygon(square(330, 300, 25))) >= 5.0 - 0.05
        assert all(line.intersection(f).length < 0.5 for f in flown_lines)  # never flown again


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cx=st.floats(150, 450), cy=st.floats(150, 450), half=st.floats(40, 120), done=st.integers(0, 6),
       zx=st.floats(-60, 60), zy=st.floats(-60, 60), zr=st.floats(5, 30))
def test_passes_stay_in_the_area_out_of_every_margin_and_a_replan_never_reflies_one(
        cx: float, cy: float, half: float, done: int, zx: float, zy: float, zr: float) -> None:
    survey = {"id": "S1", "type": "survey", "polygon": square(cx, cy, half), "footprint": [30, 20], "altitude": 50}
    zone = {"id": "Z9", "polygon": square(cx + zx, cy + zy, zr)}
    try:
        plan = plan_mission(spec(survey), DOMAIN)
    except PlanningFailure:
        return  # e.g. the area over a waypoint's way: not this property's concern
    area = shapely.Polygon(square(cx, cy, half)).buffer(0.05)
    for _, a, b in passes_of(plan, "S1"):
        assert area.contains(shapely.LineString([a, b]))
    ids = plan.areas["S1"].pass_ids
    done = min(done, len(ids) - 1)
    flown = frozenset({*ids[:done]})
    here = plan.areas["S1"].coverage.passes[done].a
    try:
        again = plan_dropping_unreachable(spec(survey, no_fly_zones=[zone]), DOMAIN,
                                          VehicleSituation(position=here, airborne=True, done_stops=flown,
                                                           areas_in_force=plan.areas))
    except PlanningFailure:
        return  # the vehicle inside the new zone with nowhere to go, and so on
    if "S1" not in again.areas:
        return  # all the rest lost to the zone: dropped, and named
    assert set(again.areas["S1"].pass_ids).isdisjoint(flown)
    keepout = shapely.Polygon(zone["polygon"])
    flown_lines = [shapely.LineString([p.a, p.b]) for p in plan.areas["S1"].coverage.passes[:done]]
    for _, a, b in passes_of(again, "S1"):
        line = shapely.LineString([a, b])
        assert area.contains(line) and line.distance(keepout) >= 5.0 - 0.05
        assert all(line.intersection(f).length < 0.5 for f in flown_lines)
    assert math.isfinite(again.route.length_m)


def test_the_validator_refuses_a_camera_left_on_between_passes_or_after_them() -> None:

    from umca.modules.validation import ValidationError, validate_items

    plan = plan_mission(spec(SURVEY), DOMAIN)
    items = plan.flight.items
    passes = {a: p.pass_ids for a, p in plan.areas.items()}
    validate_items(plan.spec, items, start=plan.spec.home, on_ground=True, pending_passes=passes)
    offs = [k for k, i in enumerate(items) if i.command == TRIGG and i.param1 == 0]
    for k in (offs[0], offs[-1]):  # the camera not turned off after a pass (the first, the last)
        broken = tuple(dataclasses.replace(i, seq=n) for n, i in enumerate(j for m, j in enumerate(items) if m != k))
        with pytest.raises(ValidationError) as info:
            validate_items(plan.spec, broken, start=plan.spec.home, on_ground=True, pending_passes=passes)
        assert "camera" in str(info.value)
    end = next(k for k, i in enumerate(items) if i.role is ItemRole.STOP and i.subject == passes["S1"][2])
    skipped = tuple(dataclasses.replace(i, seq=n) for n, i in enumerate(j for m, j in enumerate(items) if m != end))
    with pytest.raises(ValidationError) as info:
        validate_items(plan.spec, skipped, start=plan.spec.home, on_ground=True, pending_passes=passes)
    assert f"pass {passes['S1'][2]} flown 0 times" in str(info.value)


def test_an_area_added_and_a_priority_set_in_flight_change_the_world() -> None:
    from umca.modules.geodesy import LocalFrame
    from umca.modules.mission_schema import parse_area
    from umca.modules.perception import AddArea, SetPriorities, World, apply_change

    mission = spec(SEARCH)
    area = parse_area(SURVEY, "area", LocalFrame(mission.origin))
    world, geometry = apply_change(World(mission), AddArea(area))
    assert [a.id for a in world.spec.areas] == ["R1", "S1"] and not geometry
    world, _ = apply_change(world, SetPriorities({"S1": 7, "T1": 2}))
    assert world.spec.area("S1").priority == 7 and world.spec.target("T1").priority == 2
    order = plan_mission(world.spec, DOMAIN).route.order
    assert order.index("S1") < order.index("T1") < order.index("R1")
    with pytest.raises(Exception, match="duplicate id 'S1'"):
        apply_change(world, AddArea(area))


def test_the_status_counts_each_pass_once_before_during_and_after_a_replan() -> None:
    from umca.modules.planning import area_progress

    mission = spec(SURVEY)
    plan = plan_mission(mission, DOMAIN)
    ids = plan.areas["S1"].pass_ids
    n = len(ids)
    start = area_progress(mission, frozenset(), {}, plan.areas)["S1"]
    assert (start["passes"], start["covered"]) == (n, 0.0)
    flown = frozenset(ids[:3])
    mid = area_progress(mission, flown, {}, plan.areas)["S1"]
    assert {k: mid[k] for k in ("kind", "state", "passes_done", "passes", "lost")} == {
        "kind": "survey", "state": "pending", "passes_done": 3, "passes": n, "lost": []}
    assert 0.0 < mid["covered"] < 1.0
    here = plan.areas["S1"].coverage.passes[3].a
    again = plan_mission(mission, DOMAIN, VehicleSituation(position=here, airborne=True, done_stops=flown,
                                                           areas_in_force=plan.areas))
    after = area_progress(mission, flown, {}, again.areas)["S1"]
    assert after["passes"] == n and after["covered"] == pytest.approx(mid["covered"])  # what was seen is kept
    finished = area_progress(mission, frozenset({*ids, "S1"}), {}, again.areas)["S1"]
    assert (finished["state"], finished["passes_done"], finished["passes"]) == ("done", n, n)
    assert finished["covered"] > 0.99


# -- from review: restart, camera, ids, order of passes, drops, low areas ------------------------------


def test_a_restart_keeps_the_areas_and_passes_done() -> None:
    from umca.modules import mission_control as mc
    from umca.modules.mission_schema import mission_to_dict

    mission = spec(SURVEY, SEARCH)
    saved = {"phase": "airborne", "mission": mission_to_dict(mission), "done": ["W1", "R1", "S1#0", "S1#1", "X#0"],
             "dropped": {}, "generation": 4, "source": None, "returning_home": False, "paused": False}
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved, None, None), 0.0)
    assert new.world is not None and new.world.done == {"W1", "R1", "S1#0", "S1#1"}  # X is no area of it


def test_an_upload_in_flight_after_a_plan_with_a_camera_turns_the_camera_off_before_it() -> None:
    from umca.modules import mission_control as mc
    from umca.modules.mission_control.state import MissionState
    from umca.modules.perception import World
    from umca.modules.pilot_authority import MISSION, Authority
    from umca.modules.state_estimation import VehicleState

    def upload_after(before_spec, after_spec):  # type: ignore[no-untyped-def]
        before = plan_mission(before_spec, DOMAIN)
        here = (-50.0, 150.0)
        flying = VehicleSituation(position=here, airborne=True, areas_in_force=before.areas)
        after = plan_mission(after_spec, DOMAIN, flying)
        vehicle = VehicleState(t_s=0.0, position=here, altitude_m=30.0, velocity=(0.0, 0.0), climb_m_s=0.0,
                               position_sigma_m=1.0, battery_fraction=0.9, battery_drain_per_s=0.0, armed=True,
                               in_air=True, mode=MISSION, mission_seq=None, position_stale=False,
                               battery_stale=False, link_stale=False)
        state = MissionState(world=World(before_spec), flight=mc.Flight.AIRBORNE, linked=True, in_air=True,
                             armed=True, plan=before, items=before.flight.items, reported=True, current_index=5,
                             authority=Authority(commanded=MISSION, mode=MISSION), generation=3)
        job = mc.PlanJob("supervision", None, None, 0.0, World(after_spec), after_spec, flying, vehicle)
        _, out = mc.step(state, mc.Planned(job, after), 0.0)
        return [type(c).__name__ for c in out if isinstance(c, mc.CameraOff | mc.Upload)]

    assert upload_after(spec(SURVEY), spec(SURVEY)) == ["CameraOff", "Upload"]  # off first, then the upload
    assert upload_after(spec(SEARCH), spec(SEARCH)) == ["Upload"]  # no camera in force: no command


def test_an_id_with_the_pass_separator_is_refused() -> None:
    from umca.modules.mission_schema import MissionError

    with pytest.raises(MissionError, match=r"waypoints\[0\].id: 'S1#0': '#' is reserved"):
        spec(SURVEY, waypoints=[{"id": "S1#0", "at": [0, 50]}])


def test_a_pass_counted_done_out_of_order_does_not_skip_the_one_before() -> None:
    from umca.modules.planning import passes_flown

    assert passes_flown("S1", frozenset({"S1#0", "S1#2"})) == 1
    assert passes_flown("S1", frozenset({"S10#0"})) == 0


def test_going_home_keeps_why_an_area_was_dropped_and_leaves_the_rest_waiting() -> None:
    from umca.modules.perception import World

    world = World(spec(SURVEY, SEARCH), dropped={"R1": "all of it inside Z9"})
    waiting = world.waiting_home("returning home")
    assert waiting == {"R1": "all of it inside Z9", "T1": "returning home", "S1": "returning home"}


def test_an_area_flown_below_the_cruise_altitude_goes_round_obstacles_overflown_at_cruise() -> None:
    low = {**SURVEY, "holes": [], "altitude": 15}
    obstacle = {"id": "O1", "polygon": square(300, 300, 12), "height": 20}  # below 30 - 5, above 15 - 5
    mission = spec(low, cruise_altitude=30, obstacles=[obstacle])
    assert [o.id for o in mission.blocking_obstacles()] == ["O1"]
    plan = plan_mission(mission, DOMAIN)
    block = shapely.Polygon(square(300, 300, 12))
    for _, a, b in passes_of(plan, "S1"):
        assert shapely.LineString([a, b]).distance(block) >= 5.0 - 0.05
    assert not spec(SURVEY, obstacles=[obstacle]).blocking_obstacles()  # at 60 m it is overflown
