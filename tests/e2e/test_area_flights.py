"""Areas flown end to end, both simulator flavours, through the real agent and broker: a survey with
two holes and an expanding-square search, the camera triggering by distance along each pass; a
zone announced over the part of the survey not yet flown. Judged from the simulator's trace: the
union of the photos' ground footprints covers the surveyable area, no track inside the zone, the
passes flown before it never flown again, the reply names what of the area the zone took."""

from __future__ import annotations

import math

import pytest
import shapely

from umca.experiments.judge import AREA_COVERED
from umca.modules.coverage import covered_fraction, plan_area, surveyable
from umca.modules.mission_schema import parse_mission
from umca.modules.routing import world_of

from .checks import assert_completed_at_home, assert_no_breach
from .harness import flight, of, progress, track_points_inside

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

# The simulator's default camera (73.7 x 53.1 degrees): a 1" sensor behind an 8.8 mm lens.
CAMERA = {"sensor_width": 13.2, "sensor_height": 8.8, "focal_length": 8.8, "image_width": 5472, "image_height": 3648}
SURVEY = {"id": "S1", "type": "survey", "polygon": [[100, 100], [340, 100], [340, 300], [100, 300]],
          "holes": [[[150, 170], [190, 170], [190, 210], [150, 210]], [[260, 220], [290, 220], [290, 250],
                                                                        [260, 250]]],
          "camera": CAMERA, "altitude": 40, "side_overlap": 0.6, "front_overlap": 0.7, "angle": 0}
SEARCH = {"id": "R1", "type": "search", "datum": [-150, 200], "pattern": "expanding_square", "spacing": 40,
          "extent": 100, "altitude": 40}
MISSION = {"version": 1, "name": "e2e-areas", "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
           "home": [0, 0], "cruise_altitude": 30, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
           "areas": [SURVEY, SEARCH]}


def zone_over_the_last_passes(spec) -> dict:  # type: ignore[no-untyped-def]
    """A zone over the middle of the survey's last passes (the part flown last), 50 x 60 m."""
    last = plan_area(spec.areas[0], world_of(spec), altitude_m=30).passes[-1]
    mx, my = (last.a[0] + last.b[0]) / 2, (last.a[1] + last.b[1]) / 2
    return {"id": "Z9", "polygon": [[mx - 25, my - 30], [mx + 25, my - 30], [mx + 25, my + 30], [mx - 25, my + 30]]}


def footprints(trace: list[dict]) -> list[list[list[float]]]:
    return [e["footprint"] for e in of(trace, "photo") if "footprint" in e]


def visits(trace: list[dict], at: tuple[float, float], radius_m: float = 3.0) -> int:
    """How many separate times the airborne track came within ``radius_m`` of ``at``."""
    n, inside = 0, False
    for e in of(trace, "track"):
        near = e.get("alt", 0) > 5 and math.dist((e["x"], e["y"]), at) <= radius_m
        n += near and not inside
        inside = near
    return n


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_a_survey_with_two_holes_and_a_search_are_flown_and_covered(flavour, tmp_path, flights) -> None:
    spec = parse_mission(MISSION)
    async with flight(tmp_path, flavour, MISSION, registry=flights) as f:
        await f.wait_airborne()
        areas = (await f.wait_status(lambda s: progress(s).get("areas"), 30, "area progress"))["progress"]["areas"]
        assert areas["S1"]["kind"] == "survey" and areas["S1"]["passes"] > 4 and areas["S1"]["passes_done"] == 0
        status = await f.wait_finished(timeout=200)
    assert_completed_at_home(f, [])
    assert_no_breach(f)
    final = progress(status)["areas"]
    assert final["S1"]["state"] == final["R1"]["state"] == "done"
    assert final["S1"]["passes_done"] == final["S1"]["passes"]
    region = surveyable(plan_area(spec.areas[0], world_of(spec), altitude_m=30), world_of(spec))
    covered = covered_fraction(footprints(f.trace), region)
    assert covered >= 0.99, f"the photos cover {covered:.1%} of the surveyable area"
    # the search flies its pattern: every turning point visited (no camera: no photos of its own)
    legs = plan_area(spec.areas[1], world_of(spec), altitude_m=30).passes
    assert all(visits(f.trace, p.b, 4.0) >= 1 for p in legs)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_a_zone_announced_mid_survey_is_flown_around_without_reflying_a_pass(flavour, tmp_path,
                                                                                    flights) -> None:
    mission = {**MISSION, "areas": [SURVEY]}
    zone = zone_over_the_last_passes(parse_mission(mission))
    async with flight(tmp_path, flavour, mission, registry=flights) as f:
        await f.wait_airborne()
        await f.wait_status(lambda s: (progress(s).get("areas") or {}).get("S1", {}).get("passes_done", 0) >= 2,
                            120, "two passes of S1 flown")
        reply = await f.send({"type": "add_no_fly_zone", "zone": zone}, timeout=60)
        assert reply["result"] == "replanned", reply
        assert "survey S1:" in (reply["reason"] or "") and "% of the area lost to Z9" in reply["reason"], reply
        status = await f.wait_finished(timeout=200)
    assert_completed_at_home(f, [])
    assert not track_points_inside(f.trace, zone["polygon"]), "the track entered the zone"
    spec = parse_mission({**mission, "no_fly_zones": [zone]})
    areas = progress(status)["areas"]
    assert areas["S1"]["state"] == "done"
    done = [s for s in progress(status)["done"] if s.startswith("S1#")]
    assert len(done) == len(set(done)) == areas["S1"]["passes_done"]
    # the first two passes' middles were flown over once: never again after the replan
    first = plan_area(spec.areas[0], world_of(parse_mission(mission)), altitude_m=30).passes[:2]
    for p in first:
        middle = ((p.a[0] + p.b[0]) / 2, (p.a[1] + p.b[1]) / 2)
        assert visits(f.trace, middle) == 1, (p, visits(f.trace, middle))
    # 98 %, the worst case: strips between the new zone's margin and a hole or the area's edge
    # narrower than the stopping distance kept at pass ends are not reached (measured 98.8 % here).
    region = surveyable(plan_area(spec.areas[0], world_of(spec), altitude_m=30), world_of(spec))
    assert covered_fraction(footprints(f.trace), region) >= AREA_COVERED
    assert not [e for e in of(f.trace, "photo") if shapely.Polygon(zone["polygon"]).contains(
        shapely.Point(e["x"], e["y"]))]


async def test_an_area_added_in_flight_is_flown_in_the_tour(tmp_path, flights) -> None:
    """add_area while the vehicle flies to a target: replanned, the survey flown and covered, home."""
    targets = [{"id": "T1", "at": [0, 250], "task": "photo"}, {"id": "T2", "at": [200, 380], "task": "photo"}]
    mission = {**MISSION, "areas": [], "targets": targets}
    survey = {**SURVEY, "id": "S2", "holes": []}
    async with flight(tmp_path, "px4", mission, registry=flights) as f:
        await f.wait_airborne()
        reply = await f.send({"type": "add_area", "area": survey}, timeout=60)
        assert reply["result"] == "replanned", reply
        assert "S2" in f.current_plan()["route"]["order"]
        status = await f.wait_finished(timeout=200)
    assert_completed_at_home(f, targets)
    assert progress(status)["areas"]["S2"]["state"] == "done"
    spec = parse_mission({**mission, "areas": [survey]})
    region = surveyable(plan_area(spec.areas[0], world_of(spec), altitude_m=30), world_of(spec))
    assert covered_fraction(footprints(f.trace), region) >= 0.99
