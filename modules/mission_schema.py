"""The mission-file schema: a plain mapping (parsed YAML or JSON) -> a validated MissionSpec.

Every problem is a :class:`MissionError` whose message is one line naming the field and the
problem, e.g. ``targets[2].after: unknown id 'W9'``. The same entry parsers serve the MQTT
events (``add_target``, ``add_no_fly_zone``), so an event is held to the file's rules.
"""

from __future__ import annotations

import graphlib
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import shapely

from umca.modules.geodesy import LocalFrame
from umca.modules.limits import (
    MAX_ID_CHARS,
    MAX_NAME_CHARS,
    MAX_POLYGON_VERTICES,
    LimitExceeded,
    check_document,
    one_line,
    shown,
)
from umca.modules.mission import (
    SEARCH_PATTERNS,
    Area,
    Camera,
    CorridorArea,
    Finish,
    GeoPoint,
    MissionSpec,
    NoFlyZone,
    Obstacle,
    Point,
    Polygon,
    SearchArea,
    SurveyArea,
    Target,
    TaskKind,
    VehicleLimits,
    Waypoint,
)

SCHEMA_VERSION = 1
KNOWN_TASKS = frozenset(k.value for k in TaskKind)
TASKS_NEEDING_DURATION = frozenset({TaskKind.VIDEO.value, TaskKind.INSPECT.value})
MAX_ENTRIES = 2000  # per list; protects the planner from absurd inputs
RESERVED_STOP_IDS = frozenset({"home", "finish"})  # the route's own names (leg to home, finish items)


class MissionError(ValueError):
    """A mission (file or event payload) that cannot be flown as written. One line, field first."""

    def __init__(self, field: str, problem: str) -> None:
        # Fields and problems quote user input: kept to one printable line whatever it held.
        self.field = one_line(field, 120)
        self.problem = one_line(problem)
        super().__init__(f"{self.field}: {self.problem}" if self.field else self.problem)


_TOP_KEYS = {
    "version", "name", "description", "origin", "home", "cruise_altitude", "cruise_speed",
    "safety_margin", "acceptance_radius", "waypoints", "targets", "obstacles", "no_fly_zones",
    "finish", "vehicle", "zones_file", "areas",
}
_VEHICLE_KEYS = {
    "max_speed", "min_altitude", "max_altitude", "max_items", "camera", "gripper",
    "drop_servo", "drop_servo_pwm", "endurance", "max_range", "tracking_error", "accel",
}


def _check_keys(data: Mapping[str, Any], allowed: set[str], where: str) -> None:
    for key in data:
        if not isinstance(key, str):
            raise MissionError(where or "mission", f"key {shown(key)} is not a string")
        if key not in allowed and not key.startswith(("x-", "x_")):
            raise MissionError(f"{where}.{key}" if where else key, "unknown key")


def _number(value: Any, field: str, *, low: float | None = None, high: float | None = None,
            low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionError(field, f"expected a number, got {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:
        raise MissionError(field, f"number out of range ({shown(value)})") from None
    if not math.isfinite(number):
        raise MissionError(field, "must be finite")
    if low is not None and (number < low or (low_open and number <= low)):
        raise MissionError(field, f"must be {'>' if low_open else '>='} {low:g}, got {number:g}")
    if high is not None and number > high:
        raise MissionError(field, f"must be <= {high:g}, got {number:g}")
    return number


def _integer(value: Any, field: str, *, low: int | None = None, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MissionError(field, f"expected an integer, got {type(value).__name__}")
    if low is not None and value < low:
        raise MissionError(field, f"must be >= {low}, got {shown(value)}")
    if high is not None and value > high:
        raise MissionError(field, f"must be <= {high}, got {shown(value)}")
    return value


def _choice(value: Any, field: str, options: Iterable[str], what: str) -> str:
    """One of ``options``; anything else (a list, a number, an unknown word) named in the error."""
    allowed = sorted(options)
    if not isinstance(value, str) or value not in allowed:
        raise MissionError(field, f"unknown {what} {shown(value)} (expected one of {', '.join(allowed)})")
    return value


def _mapping(value: Any, field: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise MissionError(field, f"expected a mapping, got {type(value).__name__}")
    return value


def _list(value: Any, field: str) -> Sequence[Any]:
    if not isinstance(value, list | tuple):
        raise MissionError(field, f"expected a list, got {type(value).__name__}")
    if len(value) > MAX_ENTRIES:
        raise MissionError(field, f"too many entries ({len(value)} > {MAX_ENTRIES})")
    return value


def _identifier(value: Any, field: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise MissionError(field, "expected a non-empty string id")
    if len(value) > MAX_ID_CHARS:
        raise MissionError(field, f"id longer than {MAX_ID_CHARS} characters")
    return value


def parse_origin(value: Any, field: str = "origin") -> GeoPoint:
    data = _mapping(value, field)
    _check_keys(data, {"lat", "lon", "alt"}, field)
    for key in ("lat", "lon"):
        if key not in data:
            raise MissionError(f"{field}.{key}", "missing")
    return GeoPoint(
        lat_deg=_number(data["lat"], f"{field}.lat", low=-90, high=90),
        lon_deg=_number(data["lon"], f"{field}.lon", low=-180, high=180),
        alt_m=_number(data.get("alt", 0.0), f"{field}.alt", low=-500, high=10000),
    )


def parse_position(value: Any, field: str, frame: LocalFrame) -> Point:
    """``[x_east, y_north]`` metres, or ``{lat, lon}`` degrees converted into the local frame."""
    if isinstance(value, Mapping):
        _check_keys(value, {"lat", "lon"}, field)
        if "lat" not in value or "lon" not in value:
            raise MissionError(field, "a geodetic position needs both 'lat' and 'lon'")
        lat = _number(value["lat"], f"{field}.lat", low=-90, high=90)
        lon = _number(value["lon"], f"{field}.lon", low=-180, high=180)
        point = frame.to_local(lat, lon)
    elif isinstance(value, list | tuple):
        if len(value) != 2:
            raise MissionError(field, f"expected [x_east, y_north], got {len(value)} values")
        point = (_number(value[0], f"{field}[0]"), _number(value[1], f"{field}[1]"))
    else:
        raise MissionError(field, "expected [x_east, y_north] or {lat, lon}")
    if max(abs(point[0]), abs(point[1])) > 200_000:
        raise MissionError(field, "more than 200 km from the origin")
    return point


def parse_polygon(value: Any, field: str, frame: LocalFrame) -> Polygon:
    raw = _list(value, field)
    if len(raw) > MAX_POLYGON_VERTICES:
        raise MissionError(field, f"too many vertices ({len(raw)} > {MAX_POLYGON_VERTICES})")
    vertices = [parse_position(v, f"{field}[{i}]", frame) for i, v in enumerate(raw)]
    if len(vertices) >= 2 and vertices[0] == vertices[-1]:
        vertices.pop()  # a closed ring: drop the repeated first vertex
    if len(vertices) < 3:
        raise MissionError(field, f"a polygon needs at least 3 vertices, got {len(vertices)}")
    if shapely.MultiPoint(vertices).convex_hull.area < 1e-6:  # collinear: shapely calls it invalid too
        raise MissionError(field, "polygon has no area")
    shape = shapely.Polygon(vertices)
    if not shape.is_valid:
        raise MissionError(field, "self-intersecting polygon")
    if shape.area < 1e-6:
        raise MissionError(field, "polygon has no area")
    return tuple(vertices)


def _stop_identifier(value: Any, field: str) -> str:
    stop_id = _identifier(value, field)
    if stop_id in RESERVED_STOP_IDS:
        raise MissionError(field, f"{stop_id!r} is reserved (the planner's own name for a route part)")
    if "#" in stop_id:
        raise MissionError(field, f"{stop_id!r}: '#' is reserved (it names an area's passes: S1#0, S1#1 ...)")
    return stop_id


def parse_waypoint(value: Any, field: str, frame: LocalFrame) -> Waypoint:
    data = _mapping(value, field)
    _check_keys(data, {"id", "at"}, field)
    if "at" not in data:
        raise MissionError(f"{field}.at", "missing")
    return Waypoint(id=_stop_identifier(data.get("id"), f"{field}.id"),
                    at=parse_position(data["at"], f"{field}.at", frame))


def parse_target(value: Any, field: str, frame: LocalFrame) -> Target:
    data = _mapping(value, field)
    _check_keys(data, {"id", "at", "task", "duration", "priority", "after"}, field)
    target_id = _stop_identifier(data.get("id"), f"{field}.id")
    if "at" not in data:
        raise MissionError(f"{field}.at", "missing")
    task = _choice(data.get("task"), f"{field}.task", KNOWN_TASKS, "task")
    if task in TASKS_NEEDING_DURATION and "duration" not in data:
        raise MissionError(f"{field}.duration", f"required for a {task} task")
    duration = _number(data.get("duration", 0.0), f"{field}.duration", low=0, high=3600)
    if task in TASKS_NEEDING_DURATION and duration <= 0:
        raise MissionError(f"{field}.duration", f"a {task} task needs a duration > 0")
    after_raw = data.get("after", [])
    if isinstance(after_raw, str):
        after_raw = [after_raw]
    after = tuple(_identifier(a, f"{field}.after[{i}]") for i, a in enumerate(_list(after_raw, f"{field}.after")))
    if target_id in after:
        raise MissionError(f"{field}.after", f"target {target_id} cannot come after itself")
    return Target(
        id=target_id,
        at=parse_position(data["at"], f"{field}.at", frame),
        task=task,
        duration_s=duration,
        priority=_integer(data.get("priority", 0), f"{field}.priority", low=-1000, high=1000),
        after=after,
    )


def parse_obstacle(value: Any, field: str, frame: LocalFrame) -> Obstacle:
    data = _mapping(value, field)
    _check_keys(data, {"id", "polygon", "height"}, field)
    height = data.get("height")
    return Obstacle(
        id=_identifier(data.get("id"), f"{field}.id"),
        polygon=parse_polygon(data.get("polygon"), f"{field}.polygon", frame),
        height_m=None if height is None else _number(height, f"{field}.height", low=0, high=10000),
    )


def parse_zone(value: Any, field: str, frame: LocalFrame) -> NoFlyZone:
    data = _mapping(value, field)
    _check_keys(data, {"id", "polygon"}, field)
    return NoFlyZone(id=_identifier(data.get("id"), f"{field}.id"),
                     polygon=parse_polygon(data.get("polygon"), f"{field}.polygon", frame))


def zones_from_geojson(geojson: Any, frame: LocalFrame, field: str = "zones_file") -> list[NoFlyZone]:
    """No-fly zones from a GeoJSON FeatureCollection / Feature / Polygon (lon, lat order)."""
    data = _mapping(geojson, field)
    try:
        check_document(data, field)
    except LimitExceeded as exc:
        raise MissionError(exc.field, exc.problem) from None
    kind = data.get("type")
    if kind == "FeatureCollection":
        features = _list(data.get("features"), f"{field}.features")
    elif kind == "Feature":
        features = [data]
    elif kind in ("Polygon", "MultiPolygon"):
        features = [{"type": "Feature", "geometry": data, "properties": {}}]
    else:
        raise MissionError(f"{field}.type",
                           f"expected a GeoJSON FeatureCollection, Feature or Polygon, got {shown(kind)}")
    zones: list[NoFlyZone] = []
    for i, feature in enumerate(features):
        where = f"{field}.features[{i}]"
        feature = _mapping(feature, where)
        geometry = _mapping(feature.get("geometry"), f"{where}.geometry")
        props = _mapping(feature.get("properties") or {}, f"{where}.properties")
        base_id = feature.get("id", props.get("id", props.get("name", f"geojson-{i}")))
        base_id = _identifier(str(base_id), f"{where}.id")
        if geometry.get("type") == "Polygon":
            polygons = [geometry.get("coordinates")]
        elif geometry.get("type") == "MultiPolygon":
            polygons = list(_list(geometry.get("coordinates"), f"{where}.geometry.coordinates"))
        else:
            raise MissionError(f"{where}.geometry.type",
                               f"expected Polygon or MultiPolygon, got {shown(geometry.get('type'))}")
        for j, rings in enumerate(polygons):
            rings = _list(rings, f"{where}.geometry.coordinates")
            if not rings:
                raise MissionError(f"{where}.geometry.coordinates", "empty polygon")
            outer = _list(rings[0], f"{where}.geometry.coordinates[0]")
            lat_lon = []
            for k, coord in enumerate(outer):
                coord = _list(coord, f"{where}.geometry.coordinates[0][{k}]")
                if len(coord) < 2:
                    raise MissionError(f"{where}.geometry.coordinates[0][{k}]", "expected [lon, lat]")
                lat_lon.append({"lat": coord[1], "lon": coord[0]})
            zone_id = base_id if len(polygons) == 1 else f"{base_id}-{j + 1}"
            zones.append(NoFlyZone(zone_id, parse_polygon(lat_lon, f"{where}.geometry", frame)))
    return zones


AREA_TYPES = ("survey", "search", "corridor")
_AREA_KEYS = {"id", "type", "priority", "altitude"}
_IMAGING_KEYS = {"camera", "footprint", "side_overlap", "front_overlap", "gsd", "spacing"}
_AREA_TYPE_KEYS = {
    "survey": _AREA_KEYS | _IMAGING_KEYS | {"polygon", "holes", "angle"},
    "search": _AREA_KEYS | {"datum", "pattern", "spacing", "extent", "bearing"},
    "corridor": _AREA_KEYS | _IMAGING_KEYS | {"line", "width"},
}
_CAMERA_KEYS = {"sensor_width", "sensor_height", "focal_length", "image_width", "image_height"}
MAX_OVERLAP = 0.95  # more overlap than this: lines or photos closer than 5 % of the footprint
MAX_AREA_LINES = 5000  # a search's legs (extent / spacing): beyond this no vehicle holds the mission
MAX_LINE_VERTICES = MAX_POLYGON_VERTICES


def parse_camera(value: Any, field: str) -> Camera:
    data = _mapping(value, field)
    _check_keys(data, _CAMERA_KEYS, field)
    for key in sorted(_CAMERA_KEYS):
        if key not in data:
            raise MissionError(f"{field}.{key}", "missing")
    return Camera(
        sensor_width_mm=_number(data["sensor_width"], f"{field}.sensor_width", low=0, low_open=True, high=200),
        sensor_height_mm=_number(data["sensor_height"], f"{field}.sensor_height", low=0, low_open=True, high=200),
        focal_length_mm=_number(data["focal_length"], f"{field}.focal_length", low=0, low_open=True, high=2000),
        image_width_px=_integer(data["image_width"], f"{field}.image_width", low=1, high=200_000),
        image_height_px=_integer(data["image_height"], f"{field}.image_height", low=1, high=200_000),
    )


def _imaging(data: Mapping[str, Any], field: str, vehicle: VehicleLimits) -> dict[str, Any]:
    """The camera, footprint, overlaps, altitude or GSD shared by surveys and corridors, checked
    together: the flight altitude they give must be within the vehicle's limits."""
    camera = parse_camera(data["camera"], f"{field}.camera") if "camera" in data else None
    footprint = None
    if "footprint" in data:
        if camera is not None:
            raise MissionError(f"{field}.footprint", "give a camera or a footprint, not both")
        raw = _list(data["footprint"], f"{field}.footprint")
        if len(raw) != 2:
            raise MissionError(f"{field}.footprint", f"expected [across, along] metres, got {len(raw)} values")
        footprint = (_number(raw[0], f"{field}.footprint[0]", low=0, low_open=True, high=10_000),
                     _number(raw[1], f"{field}.footprint[1]", low=0, low_open=True, high=10_000))
    spacing = None if "spacing" not in data else _number(data["spacing"], f"{field}.spacing", low=0, low_open=True,
                                                         high=10_000)
    if camera is None and footprint is None and spacing is None:
        raise MissionError(field, "needs a camera, a footprint or a line spacing")
    if (camera is not None or footprint is not None) and not vehicle.has_camera:
        raise MissionError(f"{field}.{'camera' if camera else 'footprint'}", "the vehicle has no camera "
                                                                             "(vehicle.camera: false)")
    side = _number(data.get("side_overlap", 0.7), f"{field}.side_overlap", low=0, high=MAX_OVERLAP)
    front = _number(data.get("front_overlap", 0.8), f"{field}.front_overlap", low=0, high=MAX_OVERLAP)
    if "gsd" in data and "altitude" in data:
        raise MissionError(f"{field}.gsd", "give an altitude or a ground sample distance, not both")
    gsd = None
    if "gsd" in data:
        if camera is None:
            raise MissionError(f"{field}.gsd", "a ground sample distance needs a camera (a footprint has no pixels)")
        gsd = _number(data["gsd"], f"{field}.gsd", low=0, low_open=True, high=1000)
    altitude = _area_altitude(data, field, vehicle)
    fields = {"camera": camera, "footprint_m": footprint, "side_overlap": side, "front_overlap": front,
              "altitude_m": altitude, "gsd_cm": gsd, "spacing_m": spacing}
    if gsd is not None:
        assert camera is not None
        flown = camera.altitude_for_gsd(gsd)
        if not vehicle.min_altitude_m <= flown <= vehicle.max_altitude_m:
            raise MissionError(f"{field}.gsd", f"{gsd:g} cm/px is {flown:.1f} m above ground with this camera, "
                                               f"outside the vehicle's {vehicle.min_altitude_m:g}-"
                                               f"{vehicle.max_altitude_m:g} m")
    return fields


def _area_altitude(data: Mapping[str, Any], field: str, vehicle: VehicleLimits) -> float | None:
    if "altitude" not in data:
        return None
    return _number(data["altitude"], f"{field}.altitude", low=vehicle.min_altitude_m, high=vehicle.max_altitude_m)


def parse_area(value: Any, field: str, frame: LocalFrame, vehicle: VehicleLimits | None = None) -> Area:
    """A survey, search or corridor entry of ``areas:`` (``vehicle``: the limits its altitude is held to)."""
    vehicle = vehicle or VehicleLimits()
    data = _mapping(value, field)
    kind = _choice(data.get("type"), f"{field}.type", AREA_TYPES, "area type")
    _check_keys(data, _AREA_TYPE_KEYS[kind], field)
    area_id = _stop_identifier(data.get("id"), f"{field}.id")
    priority = _integer(data.get("priority", 0), f"{field}.priority", low=-1000, high=1000)
    if kind == "survey":
        return _parse_survey(data, field, frame, vehicle, area_id, priority)
    if kind == "search":
        return _parse_search(data, field, frame, vehicle, area_id, priority)
    return _parse_corridor(data, field, frame, vehicle, area_id, priority)


def _parse_survey(data: Mapping[str, Any], field: str, frame: LocalFrame, vehicle: VehicleLimits,
                  area_id: str, priority: int) -> SurveyArea:
    polygon = parse_polygon(data.get("polygon"), f"{field}.polygon", frame)
    holes = tuple(parse_polygon(h, f"{field}.holes[{i}]", frame)
                  for i, h in enumerate(_list(data.get("holes", []), f"{field}.holes")))
    shell = shapely.Polygon(polygon)
    for i, hole in enumerate(holes):
        if not shell.contains(shapely.Polygon(hole)):
            raise MissionError(f"{field}.holes[{i}]", "not inside the survey's polygon")
    if holes and not shapely.Polygon(polygon, holes).is_valid:
        raise MissionError(f"{field}.holes", "holes overlap or touch each other")
    angle_raw = data.get("angle", "auto")
    angle = None
    if isinstance(angle_raw, str):
        _choice(angle_raw, f"{field}.angle", ("auto",), "sweep angle")
    else:
        angle = _number(angle_raw, f"{field}.angle", low=-360, high=360)
    return SurveyArea(id=area_id, polygon=polygon, holes=holes, angle_deg=angle, priority=priority,
                      **_imaging(data, field, vehicle))


def _parse_search(data: Mapping[str, Any], field: str, frame: LocalFrame, vehicle: VehicleLimits,
                  area_id: str, priority: int) -> SearchArea:
    for key in ("datum", "pattern", "spacing", "extent"):
        if key not in data:
            raise MissionError(f"{field}.{key}", "missing")
    pattern = _choice(data["pattern"], f"{field}.pattern", SEARCH_PATTERNS, "search pattern")
    spacing = _number(data["spacing"], f"{field}.spacing", low=0, low_open=True, high=10_000)
    extent = _number(data["extent"], f"{field}.extent", low=0, low_open=True, high=50_000)
    if extent < spacing / 2:
        raise MissionError(f"{field}.extent", f"{extent:g} m is less than half the track spacing ({spacing:g} m)")
    if extent / spacing > MAX_AREA_LINES:
        raise MissionError(f"{field}.spacing", f"{extent / spacing:.0f} tracks across the extent "
                                               f"(more than {MAX_AREA_LINES})")
    return SearchArea(id=area_id, datum=parse_position(data["datum"], f"{field}.datum", frame), pattern=pattern,
                      spacing_m=spacing, extent_m=extent,
                      bearing_deg=_number(data.get("bearing", 0.0), f"{field}.bearing", low=-360, high=360),
                      altitude_m=_area_altitude(data, field, vehicle), priority=priority)


def _parse_corridor(data: Mapping[str, Any], field: str, frame: LocalFrame, vehicle: VehicleLimits,
                    area_id: str, priority: int) -> CorridorArea:
    raw = _list(data.get("line"), f"{field}.line")
    if len(raw) > MAX_LINE_VERTICES:
        raise MissionError(f"{field}.line", f"too many vertices ({len(raw)} > {MAX_LINE_VERTICES})")
    line = [parse_position(v, f"{field}.line[{i}]", frame) for i, v in enumerate(raw)]
    line = [p for k, p in enumerate(line) if k == 0 or math.dist(p, line[k - 1]) > 1e-6]  # repeated vertices
    if len(line) < 2:
        raise MissionError(f"{field}.line", "a corridor needs a line of at least 2 distinct points")
    if "width" not in data:
        raise MissionError(f"{field}.width", "missing")
    width = _number(data["width"], f"{field}.width", low=0, low_open=True, high=10_000)
    return CorridorArea(id=area_id, line=tuple(line), width_m=width, priority=priority,
                        **_imaging(data, field, vehicle))


def area_to_dict(area: Area) -> dict[str, Any]:
    """The inverse of :func:`parse_area` (local metres)."""
    out: dict[str, Any] = {"id": area.id}
    if isinstance(area, SearchArea):
        out |= {"type": "search", "datum": _position_out(area.datum), "pattern": area.pattern,
                "spacing": area.spacing_m, "extent": area.extent_m, "bearing": area.bearing_deg}
        if area.altitude_m is not None:
            out["altitude"] = area.altitude_m
        return {**out, "priority": area.priority}
    if isinstance(area, SurveyArea):
        out |= {"type": "survey", "polygon": [_position_out(p) for p in area.polygon],
                "holes": [[_position_out(p) for p in h] for h in area.holes],
                "angle": "auto" if area.angle_deg is None else area.angle_deg}
    else:
        out |= {"type": "corridor", "line": [_position_out(p) for p in area.line], "width": area.width_m}
    if area.camera is not None:
        c = area.camera
        out["camera"] = {"sensor_width": c.sensor_width_mm, "sensor_height": c.sensor_height_mm,
                         "focal_length": c.focal_length_mm, "image_width": c.image_width_px,
                         "image_height": c.image_height_px}
    if area.footprint_m is not None:
        out["footprint"] = list(area.footprint_m)
    out |= {"side_overlap": area.side_overlap, "front_overlap": area.front_overlap}
    for key, value in (("altitude", area.altitude_m), ("gsd", area.gsd_cm), ("spacing", area.spacing_m)):
        if value is not None:
            out[key] = value
    return {**out, "priority": area.priority}


def parse_vehicle(value: Any, field: str = "vehicle") -> VehicleLimits:
    data = _mapping(value, field)
    _check_keys(data, _VEHICLE_KEYS, field)
    defaults = VehicleLimits()
    min_alt = _number(data.get("min_altitude", defaults.min_altitude_m), f"{field}.min_altitude", low=0)
    max_alt = _number(data.get("max_altitude", defaults.max_altitude_m), f"{field}.max_altitude",
                      low=min_alt, low_open=True)
    servo = data.get("drop_servo")
    max_range = data.get("max_range")
    for key in ("camera", "gripper"):
        if key in data and not isinstance(data[key], bool):
            raise MissionError(f"{field}.{key}", "expected true or false")
    return VehicleLimits(
        max_speed_m_s=_number(data.get("max_speed", defaults.max_speed_m_s), f"{field}.max_speed",
                              low=0, low_open=True, high=100),
        min_altitude_m=min_alt,
        max_altitude_m=max_alt,
        max_mission_items=_integer(data.get("max_items", defaults.max_mission_items), f"{field}.max_items",
                                   low=3, high=65535),
        has_camera=data.get("camera", defaults.has_camera),
        has_gripper=data.get("gripper", defaults.has_gripper),
        drop_servo=None if servo is None else _integer(servo, f"{field}.drop_servo", low=1, high=16),
        drop_servo_pwm=_integer(data.get("drop_servo_pwm", defaults.drop_servo_pwm), f"{field}.drop_servo_pwm",
                                low=800, high=2200),
        endurance_s=_number(data.get("endurance", defaults.endurance_s), f"{field}.endurance", low=0, low_open=True,
                            high=86400),
        max_range_m=None if max_range is None else _number(max_range, f"{field}.max_range", low=0, low_open=True,
                                                           high=10_000_000),
        tracking_error_m=_number(data.get("tracking_error", defaults.tracking_error_m), f"{field}.tracking_error",
                                 low=0, high=100),
        accel_m_s2=_number(data.get("accel", defaults.accel_m_s2), f"{field}.accel", low=0, low_open=True, high=50),
    )


def parse_mission(data: Any, *, extra_zones: Iterable[NoFlyZone] = ()) -> MissionSpec:
    """Validate a mission mapping and build the MissionSpec, or raise one MissionError."""
    data = _mapping(data, "mission")
    try:
        check_document(data)
    except LimitExceeded as exc:
        raise MissionError(exc.field, exc.problem) from None
    _check_keys(data, _TOP_KEYS, "")
    if "version" in data and (isinstance(data["version"], bool) or data["version"] != SCHEMA_VERSION):
        raise MissionError("version", f"unsupported mission schema version {shown(data['version'])} "
                                      f"(this is {SCHEMA_VERSION})")
    if "origin" not in data:
        raise MissionError("origin", "missing (needs {lat, lon, alt})")
    origin = parse_origin(data["origin"])
    frame = LocalFrame(origin)
    vehicle = parse_vehicle(data.get("vehicle", {}))
    name = data.get("name", "mission")
    if not isinstance(name, str):
        raise MissionError("name", "expected a string")
    if len(name) > MAX_NAME_CHARS:
        raise MissionError("name", f"longer than {MAX_NAME_CHARS} characters ({len(name)})")
    cruise_alt = _number(data.get("cruise_altitude", 30.0), "cruise_altitude",
                         low=vehicle.min_altitude_m, high=vehicle.max_altitude_m)
    cruise_speed = _number(data.get("cruise_speed", 8.0), "cruise_speed", low=0, low_open=True,
                           high=vehicle.max_speed_m_s)
    margin = _number(data.get("safety_margin", 5.0), "safety_margin", low=0, high=1000)
    acceptance = _number(data.get("acceptance_radius", 2.0), "acceptance_radius", low=0.1, high=100)
    home = parse_position(data.get("home", [0.0, 0.0]), "home", frame)

    waypoints = tuple(parse_waypoint(v, f"waypoints[{i}]", frame)
                      for i, v in enumerate(_list(data.get("waypoints", []), "waypoints")))
    targets = tuple(parse_target(v, f"targets[{i}]", frame)
                    for i, v in enumerate(_list(data.get("targets", []), "targets")))
    obstacles = tuple(parse_obstacle(v, f"obstacles[{i}]", frame)
                      for i, v in enumerate(_list(data.get("obstacles", []), "obstacles")))
    zones = tuple(parse_zone(v, f"no_fly_zones[{i}]", frame)
                  for i, v in enumerate(_list(data.get("no_fly_zones", []), "no_fly_zones")))
    zones += tuple(extra_zones)
    areas = tuple(parse_area(v, f"areas[{i}]", frame, vehicle)
                  for i, v in enumerate(_list(data.get("areas", []), "areas")))
    finish = _choice(data.get("finish", Finish.RETURN_HOME.value), "finish", (f.value for f in Finish),
                     "finish")
    if not waypoints and not targets and not areas:
        raise MissionError("mission", "no waypoints, targets or areas: nothing to fly")

    spec = MissionSpec(
        origin=origin, name=name, home=home, cruise_altitude_m=cruise_alt,
        cruise_speed_m_s=cruise_speed, safety_margin_m=margin, acceptance_radius_m=acceptance,
        waypoints=waypoints, targets=targets, obstacles=obstacles, no_fly_zones=zones,
        finish=Finish(finish), vehicle=vehicle, areas=areas,
    )
    check_consistency(spec)
    return spec


def check_consistency(spec: MissionSpec) -> None:
    """Cross-entry rules: unique ids, known `after` ids, no ordering cycle, nothing inside an obstacle."""
    seen: dict[str, str] = {}
    groups = (("waypoints", spec.waypoints), ("targets", spec.targets), ("areas", spec.areas),
              ("obstacles", spec.obstacles), ("no_fly_zones", spec.no_fly_zones))
    for group, entries in groups:
        for i, entry in enumerate(entries):
            if entry.id in seen:
                raise MissionError(f"{group}[{i}].id", f"duplicate id {entry.id!r} (also in {seen[entry.id]})")
            seen[entry.id] = group
    stop_ids = {w.id for w in spec.waypoints} | {t.id for t in spec.targets}
    for i, target in enumerate(spec.targets):
        for ref in target.after:
            if ref not in stop_ids:
                raise MissionError(f"targets[{i}].after", f"unknown waypoint or target id {ref!r}")
    cycle = find_order_cycle(spec)
    if cycle:
        raise MissionError("targets", "ordering cycle (after / priority / waypoint order): " + " -> ".join(cycle))
    _check_not_inside_obstacles(spec)


def precedence(spec: MissionSpec) -> dict[str, set[str]]:
    """For every stop and area, the ones that must be visited before it (waypoint order, after,
    priority: targets and areas share the priority tiers)."""
    before: dict[str, set[str]] = {sid: set() for sid in (*spec.stop_ids(), *spec.area_ids())}
    for prev, nxt in zip(spec.waypoints, spec.waypoints[1:], strict=False):
        before[nxt.id].add(prev.id)
    ranked = [(t.id, t.priority) for t in spec.targets] + [(a.id, a.priority) for a in spec.areas]
    for target in spec.targets:
        before[target.id].update(target.after)
    for sid, priority in ranked:
        before[sid].update(other for other, p in ranked if p > priority)
    return before


def find_order_cycle(spec: MissionSpec) -> list[str]:
    try:
        tuple(graphlib.TopologicalSorter(precedence(spec)).static_order())
    except graphlib.CycleError as exc:
        return [str(n) for n in exc.args[1]]
    return []


def _check_not_inside_obstacles(spec: MissionSpec) -> None:
    blocking = spec.blocking_obstacles()
    if not blocking:
        return
    polygons = shapely.polygons([shapely.linearrings(o.polygon) for o in blocking])  # rings: vertex counts differ
    places = [("home", "home", spec.home)]
    places += [(f"waypoints[{i}]", w.id, w.at) for i, w in enumerate(spec.waypoints)]
    places += [(f"targets[{i}]", t.id, t.at) for i, t in enumerate(spec.targets)]
    xs = [p[2][0] for p in places]
    ys = [p[2][1] for p in places]
    for k, obstacle in enumerate(blocking):
        inside = shapely.contains_xy(polygons[k], xs, ys)
        for (field, place_id, _), hit in zip(places, inside, strict=True):
            if hit:
                what = "home" if place_id == "home" else f"{place_id}"
                raise MissionError(field, f"{what} is inside obstacle {obstacle.id}")


def _position_out(point: Point) -> list[float]:
    return [round(point[0], 3), round(point[1], 3)]


def mission_to_dict(spec: MissionSpec) -> dict[str, Any]:
    """The inverse of :func:`parse_mission` (local metres), for persistence and events."""
    v = spec.vehicle
    vehicle: dict[str, Any] = {
        "max_speed": v.max_speed_m_s, "min_altitude": v.min_altitude_m, "max_altitude": v.max_altitude_m,
        "max_items": v.max_mission_items, "camera": v.has_camera, "gripper": v.has_gripper,
        "drop_servo_pwm": v.drop_servo_pwm,
    }
    if v.drop_servo is not None:
        vehicle["drop_servo"] = v.drop_servo
    vehicle["endurance"] = v.endurance_s
    vehicle["tracking_error"] = v.tracking_error_m
    vehicle["accel"] = v.accel_m_s2
    if v.max_range_m is not None:
        vehicle["max_range"] = v.max_range_m
    return {
        "version": SCHEMA_VERSION,
        "name": spec.name,
        "origin": {"lat": spec.origin.lat_deg, "lon": spec.origin.lon_deg, "alt": spec.origin.alt_m},
        "home": _position_out(spec.home),
        "cruise_altitude": spec.cruise_altitude_m,
        "cruise_speed": spec.cruise_speed_m_s,
        "safety_margin": spec.safety_margin_m,
        "acceptance_radius": spec.acceptance_radius_m,
        "waypoints": [{"id": w.id, "at": _position_out(w.at)} for w in spec.waypoints],
        "targets": [target_to_dict(t) for t in spec.targets],
        "obstacles": [
            {"id": o.id, "polygon": [_position_out(p) for p in o.polygon],
             **({} if o.height_m is None else {"height": o.height_m})}
            for o in spec.obstacles
        ],
        "no_fly_zones": [zone_to_dict(z) for z in spec.no_fly_zones],
        "finish": spec.finish.value,
        "vehicle": vehicle,
        **({"areas": [area_to_dict(a) for a in spec.areas]} if spec.areas else {}),
    }


def target_to_dict(t: Target) -> dict[str, Any]:
    out: dict[str, Any] = {"id": t.id, "at": _position_out(t.at), "task": t.task, "priority": t.priority}
    if t.duration_s:
        out["duration"] = t.duration_s
    if t.after:
        out["after"] = list(t.after)
    return out


def zone_to_dict(z: NoFlyZone) -> dict[str, Any]:
    return {"id": z.id, "polygon": [_position_out(p) for p in z.polygon]}
