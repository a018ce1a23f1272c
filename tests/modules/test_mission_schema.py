"""The mission-file schema: every problem is one line naming the field and the problem."""

from __future__ import annotations

import math
from typing import Any

import pytest
from chain_helpers import ORIGIN, example, mission_data, spec_of, square

from umca.modules.geodesy import LocalFrame
from umca.modules.mission import Finish, GeoPoint, TaskKind
from umca.modules.mission_schema import MissionError, mission_to_dict, parse_mission, precedence, zones_from_geojson

FRAME = LocalFrame(GeoPoint(ORIGIN["lat"], ORIGIN["lon"], ORIGIN["alt"]))
W = [{"id": "W1", "at": [100, 0]}, {"id": "W2", "at": [100, 100]}]


def error_of(data: Any) -> MissionError:
    with pytest.raises(MissionError) as info:
        parse_mission(data)
    message = str(info.value)
    assert "\n" not in message and "Traceback" not in message
    assert message == f"{info.value.field}: {info.value.problem}"
    return info.value


@pytest.mark.parametrize("name", ["basic", "complex", "dynamic"])
def test_example_missions_parse_and_round_trip(name: str) -> None:
    spec = parse_mission(example(name))
    assert spec.stop_ids()
    assert parse_mission(mission_to_dict(spec)) == spec


def test_defaults() -> None:
    spec = parse_mission({"origin": ORIGIN, "waypoints": [{"id": "A", "at": [1, 2]}]})
    assert spec.home == (0.0, 0.0)
    assert spec.finish is Finish.RETURN_HOME
    assert spec.cruise_altitude_m == 30.0 and spec.safety_margin_m == 5.0
    assert spec.origin == GeoPoint(ORIGIN["lat"], ORIGIN["lon"], ORIGIN["alt"])


def test_targets_are_parsed_with_all_fields() -> None:
    spec = spec_of(targets=[
        {"id": "T1", "at": [0, 100], "task": "video", "duration": 12, "priority": 2, "after": ["W2"]},
        {"id": "T2", "at": [50, 50], "task": "drop", "after": "T1"},
    ])
    t1, t2 = spec.targets
    assert (t1.task, t1.duration_s, t1.priority, t1.after) == (TaskKind.VIDEO, 12.0, 2, ("W2",))
    assert t2.after == ("T1",)  # a single id may be given as a string


@pytest.mark.parametrize(("overrides", "field", "problem"), [
    ({"waypoints": [*W, {"id": "W1", "at": [5, 5]}]}, "waypoints[2].id", "duplicate id 'W1'"),
    ({"targets": [{"id": "W2", "at": [0, 100], "task": "photo"}]}, "targets[0].id", "duplicate id 'W2'"),
    ({"no_fly_zones": [{"id": "T1", "polygon": square(300, 300, 10)}]}, "no_fly_zones[0].id", "duplicate id 'T1'"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "paint"}]}, "targets[0].task", "unknown task 'paint'"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "video"}]}, "targets[0].duration", "required for a video task"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "inspect"}]},
     "targets[0].duration", "required for a inspect task"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "inspect", "duration": 0}]},
     "targets[0].duration", "duration > 0"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "photo", "after": ["W9"]}]},
     "targets[0].after", "unknown waypoint or target id 'W9'"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "photo", "after": ["T1"]}]},
     "targets[0].after", "cannot come after itself"),
    ({"obstacles": [{"id": "O1", "polygon": [[0, 0], [10, 10], [10, 0], [0, 10]]}]},
     "obstacles[0].polygon", "self-intersecting polygon"),
    ({"no_fly_zones": [{"id": "Z1", "polygon": [[0, 0], [10, 10], [10, 0], [0, 10]]}]},
     "no_fly_zones[0].polygon", "self-intersecting polygon"),
    ({"obstacles": [{"id": "O1", "polygon": [[0, 0], [10, 10]]}]}, "obstacles[0].polygon", "at least 3 vertices"),
    ({"obstacles": [{"id": "O1", "polygon": [[0, 0], [5, 5], [10, 10]]}]}, "obstacles[0].polygon", "no area"),
    ({"obstacles": [{"id": "O1", "polygon": square(0, 100, 10)}]}, "targets[0]", "T1 is inside obstacle O1"),
    ({"obstacles": [{"id": "O1", "polygon": square(100, 0, 10), "height": 60}]},
     "waypoints[0]", "W1 is inside obstacle O1"),
    ({"obstacles": [{"id": "O1", "polygon": square(0, 0, 10)}]}, "home", "home is inside obstacle O1"),
    ({"cruise_altitude": "high"}, "cruise_altitude", "expected a number, got str"),
    ({"cruise_altitude": True}, "cruise_altitude", "expected a number, got bool"),
    ({"cruise_altitude": 500}, "cruise_altitude", "must be <= 120"),
    ({"cruise_speed": 0}, "cruise_speed", "must be > 0"),
    ({"safety_margin": -1}, "safety_margin", "must be >= 0"),
    ({"waypoints": {"id": "W1"}}, "waypoints", "expected a list, got dict"),
    ({"waypoints": ["W1"]}, "waypoints[0]", "expected a mapping, got str"),
    ({"waypoints": [{"id": 7, "at": [1, 1]}]}, "waypoints[0].id", "non-empty string id"),
    ({"waypoints": [{"id": "W1"}]}, "waypoints[0].at", "missing"),
    ({"waypoints": [{"id": "W1", "at": [1, 2, 3]}]}, "waypoints[0].at", "expected [x_east, y_north], got 3 values"),
    ({"waypoints": [{"id": "W1", "at": "here"}]}, "waypoints[0].at", "expected [x_east, y_north] or {lat, lon}"),
    ({"waypoints": [{"id": "W1", "at": {"lat": 47.4}}]}, "waypoints[0].at", "needs both 'lat' and 'lon'"),
    ({"waypoints": [{"id": "W1", "at": {"lat": 95, "lon": 8.5}}]}, "waypoints[0].at.lat", "must be <= 90"),
    ({"waypoints": [{"id": "W1", "at": [math.nan, 1]}]}, "waypoints[0].at[0]", "must be finite"),
    ({"waypoints": [{"id": "W1", "at": [1, 1], "speed": 3}]}, "waypoints[0].speed", "unknown key"),
    ({"targets": [{"id": "T1", "at": [0, 100], "task": "photo", "priority": 1.5}]},
     "targets[0].priority", "expected an integer"),
    ({"finish": "crash"}, "finish", "unknown finish"),
    ({"version": 2}, "version", "unsupported mission schema version"),
    ({"colour": "red"}, "colour", "unknown key"),
    ({"vehicle": {"camera": "yes"}}, "vehicle.camera", "expected true or false"),
    ({"vehicle": {"drop_servo": 40}}, "vehicle.drop_servo", "must be <= 16"),
    ({"waypoints": [], "targets": []}, "mission", "nothing to fly"),
])
def test_each_problem_is_one_line_naming_field_and_problem(overrides: dict, field: str, problem: str) -> None:
    err = error_of(mission_data(**overrides))
    assert err.field == field
    assert problem in err.problem


def test_missing_origin_and_non_mapping() -> None:
    data = mission_data()
    del data["origin"]
    assert error_of(data).field == "origin"
    assert error_of(["not", "a", "mission"]).field == "mission"


@pytest.mark.parametrize(("targets", "members"), [
    ([{"id": "T1", "at": [0, 100], "task": "photo", "after": ["T2"]},
      {"id": "T2", "at": [0, 50], "task": "photo", "after": ["T1"]}], {"T1", "T2"}),
    ([{"id": "T1", "at": [0, 100], "task": "photo", "after": ["T2"]},
      {"id": "T2", "at": [0, 50], "task": "photo", "after": ["T3"]},
      {"id": "T3", "at": [50, 50], "task": "photo", "after": ["T1"]}], {"T1", "T2", "T3"}),
    # priority says T1 (2) before T2 (1); after says T2 before T1
    ([{"id": "T1", "at": [0, 100], "task": "photo", "priority": 2, "after": ["T2"]},
      {"id": "T2", "at": [0, 50], "task": "photo", "priority": 1}], {"T1", "T2"}),
])
def test_ordering_cycles_are_rejected_naming_the_cycle(targets: list, members: set) -> None:
    err = error_of(mission_data(targets=targets))
    assert err.field == "targets"
    assert "ordering cycle" in err.problem
    assert members <= set(err.problem.split(": ", 1)[1].split(" -> "))


def test_target_after_a_later_waypoint_is_not_a_cycle() -> None:
    spec = spec_of(targets=[{"id": "T1", "at": [0, 100], "task": "photo", "after": ["W2"]}])
    assert precedence(spec) == {"W1": set(), "W2": {"W1"}, "T1": {"W2"}}


def test_precedence_combines_waypoint_order_after_and_priority() -> None:
    spec = spec_of(
        waypoints=[{"id": "A", "at": [1, 0]}, {"id": "B", "at": [2, 0]}, {"id": "C", "at": [3, 0]}],
        targets=[{"id": "T1", "at": [0, 100], "task": "photo", "priority": 2},
                 {"id": "T2", "at": [0, 50], "task": "photo", "priority": 1, "after": ["C"]},
                 {"id": "T3", "at": [0, 60], "task": "photo"},
                 {"id": "T4", "at": [0, 70], "task": "photo", "priority": 2}])
    before = precedence(spec)
    assert before["A"] == set() and before["B"] == {"A"} and before["C"] == {"B"}
    assert before["T1"] == set() and before["T4"] == set()
    assert before["T2"] == {"C", "T1", "T4"}
    assert before["T3"] == {"T1", "T2", "T4"}


def test_low_obstacle_may_cover_a_target_and_high_one_may_not() -> None:
    low = {"id": "O1", "polygon": square(0, 100, 10), "height": 10}
    assert spec_of(obstacles=[low]).obstacles[0].height_m == 10
    high = dict(low, height=28)  # above cruise 30 - margin 5
    assert error_of(mission_data(obstacles=[high])).field == "targets[0]"


def test_lat_lon_positions_become_local_metres() -> None:
    lat, lon = FRAME.to_geodetic((120.0, -45.0))
    spec = spec_of(waypoints=[{"id": "W1", "at": {"lat": lat, "lon": lon}}],
                   home={"lat": ORIGIN["lat"], "lon": ORIGIN["lon"]},
                   obstacles=[{"id": "O1", "polygon": [{"lat": a, "lon": b} for a, b in
                                                       (FRAME.to_geodetic(p)
                                                        for p in [(200, 0), (220, 0), (210, 20)])]}])
    assert spec.waypoints[0].at == pytest.approx((120.0, -45.0), abs=0.01)
    assert spec.home == pytest.approx((0.0, 0.0), abs=0.01)
    assert spec.obstacles[0].polygon[2] == pytest.approx((210.0, 20.0), abs=0.01)


def test_closed_rings_drop_the_repeated_vertex() -> None:
    ring = [*square(300, 300, 10), square(300, 300, 10)[0]]
    assert len(spec_of(no_fly_zones=[{"id": "Z1", "polygon": ring}]).no_fly_zones[0].polygon) == 4


def geo_ring(points: list[tuple[float, float]]) -> list[list[float]]:
    """A closed GeoJSON ring, [lon, lat] per vertex."""
    ring = [[lon, lat] for lat, lon in (FRAME.to_geodetic(p) for p in points)]
    return [*ring, ring[0]]


def test_geojson_zones_are_read_in_lon_lat_order() -> None:
    local = [(200.0, 200.0), (260.0, 200.0), (260.0, 240.0), (200.0, 240.0)]
    collection = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "stadium"},
         "geometry": {"type": "Polygon", "coordinates": [geo_ring(local)]}},
        {"type": "Feature", "id": "airfield",
         "geometry": {"type": "MultiPolygon", "coordinates": [[geo_ring([(500, 0), (520, 0), (510, 30)])],
                                                               [geo_ring([(600, 0), (620, 0), (610, 30)])]]}},
    ]}
    zones = zones_from_geojson(collection, FRAME)
    assert [z.id for z in zones] == ["stadium", "airfield-1", "airfield-2"]
    assert len(zones[0].polygon) == 4
    for got, want in zip(zones[0].polygon, local, strict=True):
        assert got == pytest.approx(want, abs=0.01)
    assert zones[2].polygon[2] == pytest.approx((610.0, 30.0), abs=0.01)
    # the zones join the mission and take part in its checks
    spec = parse_mission(mission_data(), extra_zones=zones)
    assert [z.id for z in spec.no_fly_zones] == ["stadium", "airfield-1", "airfield-2"]


def test_geojson_swapped_order_lands_elsewhere() -> None:
    """Guards the lon/lat order: reading [lat, lon] pairs would put the zone ~4000 km away."""
    lat, lon = FRAME.to_geodetic((100.0, 100.0))
    swapped = {"type": "Polygon", "coordinates": [[[lat, lon], [lat + 1e-4, lon], [lat, lon + 1e-4], [lat, lon]]]}
    with pytest.raises(MissionError, match="200 km"):
        zones_from_geojson(swapped, FRAME)


@pytest.mark.parametrize(("geojson", "field"), [
    ({"type": "Point", "coordinates": [8.5, 47.4]}, "zones_file.type"),
    ({"type": "Feature", "geometry": {"type": "LineString", "coordinates": []}},
     "zones_file.features[0].geometry.type"),
    ({"type": "Polygon", "coordinates": []}, "zones_file.features[0].geometry.coordinates"),
    ({"type": "Polygon", "coordinates": [[[8.5]]]}, "zones_file.features[0].geometry.coordinates[0][0]"),
    ({"type": "Polygon", "coordinates": [[[8.5455, 47.3977], [8.5465, 47.3987], [8.5465, 47.3977], [8.5455, 47.3987]]]},
     "zones_file.features[0].geometry"),
])
def test_bad_geojson_is_one_line(geojson: dict, field: str) -> None:
    with pytest.raises(MissionError) as info:
        zones_from_geojson(geojson, FRAME)
    assert info.value.field == field
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("reserved", ["home", "finish"])
def test_stop_ids_that_collide_with_route_names_are_rejected(reserved: str) -> None:
    err = error_of(mission_data(waypoints=[{"id": reserved, "at": [100, 0]}]))
    assert err.field == "waypoints[0].id" and "reserved" in err.problem
    err = error_of(mission_data(targets=[{"id": reserved, "at": [0, 100], "task": "photo"}]))
    assert err.field == "targets[0].id" and "reserved" in err.problem


def test_keepouts_with_different_vertex_counts() -> None:
    """Regression: shapely.polygons over ragged coordinate lists raised a bare ValueError."""
    spec = spec_of(obstacles=[{"id": "O1", "polygon": [[10, 10], [20, 10], [15, 20]]},
                              {"id": "O2", "polygon": square(50, 50, 5)}],
                   no_fly_zones=[{"id": "Z1", "polygon": [[300, 300], [320, 300], [330, 310], [320, 320], [300, 320]]}])
    assert [len(o.polygon) for o in spec.obstacles] == [3, 4]
    err = error_of(mission_data(obstacles=[{"id": "O1", "polygon": [[10, 10], [20, 10], [15, 20]]},
                                           {"id": "O2", "polygon": square(100, 100, 5)}]))
    assert (err.field, err.problem) == ("waypoints[1]", "W2 is inside obstacle O2")
