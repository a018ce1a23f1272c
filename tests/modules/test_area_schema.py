"""``areas:`` in the mission file: surveys, searches and corridors parsed, round-tripped, and every
problem one line naming the field."""

from __future__ import annotations

from typing import Any

import pytest
from chain_helpers import ORIGIN, mission_data, square

from umca.modules.coverage import plan_area
from umca.modules.mission import Camera, CorridorArea, SearchArea, SurveyArea
from umca.modules.mission_schema import MissionError, mission_to_dict, parse_mission
from umca.modules.routing import world_of

CAMERA = {"sensor_width": 13.2, "sensor_height": 8.8, "focal_length": 8.8, "image_width": 5472, "image_height": 3648}
SURVEY = {"id": "S1", "type": "survey", "polygon": square(300, 300, 100), "holes": [square(280, 300, 15),
          square(340, 320, 10)], "camera": CAMERA, "gsd": 2.0, "side_overlap": 0.7, "front_overlap": 0.8,
          "angle": "auto", "priority": 1}
SEARCH = {"id": "R1", "type": "search", "datum": {"lat": ORIGIN["lat"] + 0.004, "lon": ORIGIN["lon"]},
          "pattern": "expanding_square", "spacing": 40, "extent": 200, "bearing": 90, "altitude": 40}
CORRIDOR = {"id": "C1", "type": "corridor", "line": [[0, 500], [200, 600], [400, 600]], "width": 60,
            "footprint": [40, 30], "side_overlap": 0.6, "altitude": 50}


def spec_with(*areas: dict[str, Any], **overrides: Any) -> Any:
    return parse_mission(mission_data(areas=list(areas), **overrides))


def error_of(*areas: dict[str, Any], **overrides: Any) -> MissionError:
    with pytest.raises(MissionError) as info:
        spec_with(*areas, **overrides)
    message = str(info.value)
    assert "\n" not in message and message == f"{info.value.field}: {info.value.problem}"
    return info.value


def test_the_three_kinds_parse_with_their_fields_and_round_trip() -> None:
    spec = spec_with(SURVEY, SEARCH, CORRIDOR)
    survey, search, corridor = spec.areas
    assert isinstance(survey, SurveyArea) and isinstance(search, SearchArea) and isinstance(corridor, CorridorArea)
    assert len(survey.holes) == 2 and survey.angle_deg is None and survey.priority == 1
    assert survey.camera == Camera(13.2, 8.8, 8.8, 5472, 3648) and survey.gsd_cm == 2.0
    assert survey.flight_altitude(30.0) == pytest.approx(2.0 / 100 * 8.8 * 5472 / 13.2)  # GSD -> altitude
    assert search.datum[1] == pytest.approx(444.8, abs=1.0) and search.pattern == "expanding_square"
    assert corridor.line == ((0.0, 500.0), (200.0, 600.0), (400.0, 600.0)) and corridor.footprint_m == (40.0, 30.0)
    back = parse_mission(mission_to_dict(spec))
    assert back.areas[0] == survey and back.areas[2] == corridor
    assert back.areas[1].datum == pytest.approx(search.datum, abs=1e-3)  # lat/lon in, metres (mm) out
    assert parse_mission(mission_to_dict(back)) == back


def test_a_mission_of_areas_only_is_something_to_fly() -> None:
    spec = spec_with(SURVEY, waypoints=[], targets=[])
    assert spec.areas and not spec.stop_ids()


def test_the_parsed_areas_are_what_the_coverage_planner_plans() -> None:
    spec = spec_with(SURVEY, SEARCH, CORRIDOR)
    space = world_of(spec)
    for area in spec.areas:
        coverage = plan_area(area, space, altitude_m=spec.cruise_altitude_m)
        assert coverage.passes, area.id


@pytest.mark.parametrize(("area", "field", "problem"), [
    ({**SURVEY, "type": "mow"}, "areas[0].type", "unknown area type 'mow'"),
    ({**SURVEY, "datum": [0, 0]}, "areas[0].datum", "unknown key"),
    ({**SURVEY, "id": "W1"}, "areas[0].id", "duplicate id 'W1'"),
    ({**SURVEY, "id": "home"}, "areas[0].id", "reserved"),
    ({**SURVEY, "holes": [square(600, 600, 10)]}, "areas[0].holes[0]", "not inside the survey's polygon"),
    ({**SURVEY, "holes": [square(280, 300, 15), square(290, 300, 15)]}, "areas[0].holes", "overlap"),
    ({k: v for k, v in SURVEY.items() if k not in ("camera", "gsd")}, "areas[0]",
     "needs a camera, a footprint or a line spacing"),
    ({**SURVEY, "footprint": [40, 30]}, "areas[0].footprint", "not both"),
    ({**SURVEY, "altitude": 50}, "areas[0].gsd", "an altitude or a ground sample distance, not both"),
    ({**SURVEY, "gsd": 10}, "areas[0].gsd", "outside the vehicle's 2-120 m"),
    ({**{k: v for k, v in SURVEY.items() if k != "camera"}, "footprint": [40, 30]}, "areas[0].gsd", "needs a camera"),
    ({**SURVEY, "side_overlap": 1.0}, "areas[0].side_overlap", "must be <= 0.95"),
    ({**SURVEY, "angle": "steep"}, "areas[0].angle", "unknown sweep angle 'steep'"),
    ({**SURVEY, "camera": {**CAMERA, "focal_length": 0}}, "areas[0].camera.focal_length", "must be > 0"),
    ({**SURVEY, "camera": {"sensor_width": 13.2}}, "areas[0].camera.focal_length", "missing"),
    ({**SEARCH, "pattern": "spiral"}, "areas[0].pattern", "unknown search pattern 'spiral'"),
    ({**SEARCH, "spacing": 0}, "areas[0].spacing", "must be > 0"),
    ({**SEARCH, "extent": 10}, "areas[0].extent", "less than half the track spacing"),
    ({**SEARCH, "spacing": 0.01, "extent": 1000}, "areas[0].spacing", "tracks across the extent"),
    ({k: v for k, v in SEARCH.items() if k != "datum"}, "areas[0].datum", "missing"),
    ({**SEARCH, "altitude": 500}, "areas[0].altitude", "must be <= 120"),
    ({**CORRIDOR, "line": [[0, 0], [0, 0]]}, "areas[0].line", "at least 2 distinct points"),
    ({k: v for k, v in CORRIDOR.items() if k != "width"}, "areas[0].width", "missing"),
    ({**CORRIDOR, "width": -5}, "areas[0].width", "must be > 0"),
])
def test_each_area_problem_is_one_line_naming_the_field(area: dict[str, Any], field: str, problem: str) -> None:
    err = error_of(area)
    assert err.field == field, err
    assert problem in err.problem, err


def test_a_camera_on_a_vehicle_without_one_is_named() -> None:
    err = error_of(CORRIDOR, vehicle={"camera": False})
    assert err.field == "areas[0].footprint" and "no camera" in err.problem
