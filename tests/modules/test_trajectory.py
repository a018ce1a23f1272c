"""TGM: mission items with the real MAV_CMD ids, params and frames; WGS84 at the boundary; geofence."""

from __future__ import annotations

import math

import pytest
from chain_helpers import spec_of, square
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m

from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint
from umca.modules.planning import VehicleSituation, plan_mission
from umca.modules.trajectory import CORNER_ACCEPTANCE_M

TARGETS = [
    {"id": "T1", "at": [0, 100], "task": "photo"},
    {"id": "T2", "at": [-50, 50], "task": "video", "duration": 7},
    {"id": "T3", "at": [50, 150], "task": "inspect", "duration": 4},
    {"id": "T4", "at": [150, 50], "task": "drop"},
]


def items_of(domain, **overrides):
    spec = spec_of(targets=TARGETS, acceptance_radius=3, **overrides)
    plan = plan_mission(spec, domain)
    return spec, plan, list(plan.flight.items)


def tagged(items, tag):
    return [i for i in items if i.tag == tag]


def after_stop(items, stop):
    """The items from a stop's arrival waypoint up to the next navigation to elsewhere."""
    k = next(i for i, item in enumerate(items) if item.tag == f"stop:{stop}")
    return [items[k], *tagged(items[k + 1:], f"task:{stop}")]


def test_start_takeoff_then_speed(domain) -> None:
    spec, _, items = items_of(domain)
    takeoff, speed = items[0], items[1]
    assert [i.seq for i in items] == list(range(len(items)))
    assert takeoff.command == m.MAV_CMD_NAV_TAKEOFF == 22 and takeoff.tag == "takeoff"
    assert takeoff.frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and takeoff.z == spec.cruise_altitude_m
    assert math.isnan(takeoff.param4)  # keep the current yaw
    assert (speed.command, speed.frame) == (m.MAV_CMD_DO_CHANGE_SPEED, m.MAV_FRAME_MISSION)
    assert (speed.param1, speed.param2, speed.param3) == (1.0, spec.cruise_speed_m_s, -1.0)


def test_waypoints_carry_acceptance_radius_and_cruise_altitude(domain) -> None:
    spec, plan, items = items_of(domain, obstacles=[{"id": "O1", "polygon": square(50, 0, 15)}])
    stops = [i for i in items if i.tag.startswith("stop:")]
    assert {i.tag[5:] for i in stops} == set(spec.stop_ids())
    for item in stops:
        assert item.command == m.MAV_CMD_NAV_WAYPOINT == 16
        assert item.param2 == 3.0 and item.z == spec.cruise_altitude_m
        assert item.frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and item.mission_type == 0
    corners = [i for i in items if i.tag.startswith("corner:")]
    assert corners, "the obstacle between home and W1 must be flown around"
    assert all(c.command == 16 and c.param1 == 0 and c.param2 == CORNER_ACCEPTANCE_M for c in corners)
    assert plan.flight.stop_items == {i.tag[5:]: i.seq for i in stops}


def test_photo(domain) -> None:
    _, _, items = items_of(domain)
    arrive, shot = after_stop(items, "T1")
    assert arrive.param1 >= 1.0  # settle before the shot
    assert shot.command == m.MAV_CMD_IMAGE_START_CAPTURE == 2000 and shot.frame == m.MAV_FRAME_MISSION
    assert shot.param3 == 1  # one image


def test_video_start_and_stop_around_a_timed_loiter(domain) -> None:
    _, _, items = items_of(domain)
    arrive, start, loiter, stop = after_stop(items, "T2")
    assert [start.command, loiter.command, stop.command] == [2500, 19, 2501]
    assert [start.command, loiter.command, stop.command] == [
        m.MAV_CMD_VIDEO_START_CAPTURE, m.MAV_CMD_NAV_LOITER_TIME, m.MAV_CMD_VIDEO_STOP_CAPTURE]
    assert loiter.param1 == 7.0
    assert (loiter.x, loiter.y) == (arrive.x, arrive.y) and loiter.frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def test_inspect_points_the_camera_at_the_target_and_holds(domain) -> None:
    _spec, _, items = items_of(domain)
    arrive, roi, loiter, roi_none = after_stop(items, "T3")
    assert [roi.command, loiter.command, roi_none.command] == [195, 19, 197]
    assert roi.command == m.MAV_CMD_DO_SET_ROI_LOCATION and roi_none.command == m.MAV_CMD_DO_SET_ROI_NONE
    assert (roi.x, roi.y) == (arrive.x, arrive.y) and roi.z == 0.0  # the target, on the ground
    assert loiter.param1 == 4.0 and roi_none.frame == m.MAV_FRAME_MISSION


def test_drop_with_gripper(domain) -> None:
    _, _, items = items_of(domain)
    _, release = after_stop(items, "T4")
    assert release.command == m.MAV_CMD_DO_GRIPPER == 211
    assert (release.param1, release.param2) == (1.0, m.GRIPPER_ACTION_RELEASE)


def test_drop_with_servo(domain) -> None:
    _, _, items = items_of(domain, vehicle={"gripper": False, "drop_servo": 7, "drop_servo_pwm": 1000})
    _, release = after_stop(items, "T4")
    assert release.command == m.MAV_CMD_DO_SET_SERVO == 183
    assert (release.param1, release.param2) == (7.0, 1000.0)


def test_return_to_launch(domain) -> None:
    _spec, _, items = items_of(domain)
    home, rtl = items[-2], items[-1]
    assert home.tag == "home" and home.command == 16
    assert rtl.command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH == 20 and rtl.frame == m.MAV_FRAME_MISSION


def test_land_at_the_last_stop(domain) -> None:
    _spec, plan, items = items_of(domain, finish="land")
    land = items[-1]
    last = plan.route.order[-1]
    assert land.command == m.MAV_CMD_NAV_LAND == 21
    assert (land.x, land.y) == (tagged(items, f"stop:{last}")[0].x, tagged(items, f"stop:{last}")[0].y)
    assert not tagged(items, "home") and all(i.command != 20 for i in items)


def test_items_convert_back_to_the_local_route(domain) -> None:
    spec, _plan, items = items_of(domain)
    frame = LocalFrame(spec.origin)
    positions = {w.id: w.at for w in spec.waypoints} | {t.id: t.at for t in spec.targets}
    for item in items:
        if item.tag.startswith("stop:"):
            back = frame.to_local(item.lat_deg, item.lon_deg)
            assert math.dist(back, positions[item.tag[5:]]) < 0.02


def test_distance_and_flight_time(domain) -> None:
    spec, plan, _items = items_of(domain)
    assert plan.flight.distance_m == pytest.approx(plan.route.length_m)
    cruise = plan.route.length_m / spec.cruise_speed_m_s
    hover = 7 + 4 + 1  # video, inspect, photo settle
    assert plan.flight.flight_time_s >= cruise + hover
    assert plan.flight.flight_time_s <= cruise + hover + 2 * spec.cruise_altitude_m  # plus climb and descent


def test_geofence_exclusion_polygons(domain) -> None:
    zones = [{"id": "Z1", "polygon": square(300, 300, 10)},
             {"id": "Z2", "polygon": [[400, 0], [450, 0], [425, 40]]}]
    spec, plan, items = items_of(domain, no_fly_zones=zones)
    fence = plan.flight.fence
    assert len(fence) == 7 and [f.seq for f in fence] == list(range(7))
    frame = LocalFrame(spec.origin)
    for item in fence:
        assert item.command == m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION == 5002
        assert item.mission_type == m.MAV_MISSION_TYPE_FENCE == 1
    assert [f.param1 for f in fence] == [4.0] * 4 + [3.0] * 3
    assert [f.tag for f in fence] == ["zone:Z1"] * 4 + ["zone:Z2"] * 3
    for item, vertex in zip(fence, [*spec.no_fly_zones[0].polygon, *spec.no_fly_zones[1].polygon], strict=True):
        assert math.dist(frame.to_local(item.lat_deg, item.lon_deg), vertex) < 0.02
    assert all(i.mission_type == 0 for i in items)


def test_airborne_replan_has_no_takeoff(domain) -> None:
    spec = spec_of(targets=TARGETS)
    plan = plan_mission(spec, domain, VehicleSituation(position=(20.0, 20.0), airborne=True,
                                                       done_stops=frozenset({"W1"})))
    items = plan.flight.items
    assert items[0].command == m.MAV_CMD_DO_CHANGE_SPEED
    assert all(i.command != m.MAV_CMD_NAV_TAKEOFF for i in items)
    assert not tagged(items, "stop:W1")


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-20_000, 20_000), y=st.floats(-20_000, 20_000),
       lat=st.floats(-70, 70), lon=st.floats(-179, 179))
def test_local_wgs84_round_trip(x: float, y: float, lat: float, lon: float) -> None:
    frame = LocalFrame(GeoPoint(lat, lon, 300.0))
    glat, glon = frame.to_geodetic((x, y))
    assert math.dist(frame.to_local(glat, glon), (x, y)) < 1e-3
    many = frame.to_local_many(frame.to_geodetic_many([(x, y), (y, x)]))
    assert many[0] == pytest.approx([x, y], abs=1e-3) and many[1] == pytest.approx([y, x], abs=1e-3)
    # one degree-e7 step on the wire is at most ~1.1 cm
    wire = (round(glat * 1e7) / 1e7, round(glon * 1e7) / 1e7)
    assert math.dist(frame.to_local(*wire), (x, y)) < 0.02


def test_geodesy_directions() -> None:
    frame = LocalFrame(GeoPoint(47.0, 8.0, 0.0))
    north = frame.to_geodetic((0.0, 1000.0))
    east = frame.to_geodetic((1000.0, 0.0))
    assert north[0] > 47.0 and north[1] == pytest.approx(8.0, abs=1e-9)
    assert east[1] > 8.0 and east[0] == pytest.approx(47.0, abs=1e-3)
    assert (north[0] - 47.0) * 111_200 == pytest.approx(1000.0, rel=0.01)
