"""The mission model shared by every module: frozen, self-describing values.

Local geometry is planar ENU metres about the mission origin (``x`` east, ``y`` north).
Geodetic coordinates appear only in :class:`GeoPoint` (the origin) and are converted at the
boundaries (:mod:`umca.modules.geodesy`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

Point = tuple[float, float]
"""A local position: ``(x_east_m, y_north_m)`` about the mission origin."""

Polygon = tuple[Point, ...]
"""A simple polygon as its vertices (not closed: the last vertex is not repeated)."""


class TaskKind(enum.StrEnum):
    """What the vehicle does at a target. New kinds are domain entries (``config/domain.yaml``)."""

    PHOTO = "photo"
    VIDEO = "video"
    INSPECT = "inspect"
    DROP = "drop"


class Finish(enum.StrEnum):
    """How a mission ends."""

    RETURN_HOME = "return_home"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS84 position; ``alt_m`` is metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A point the route must pass, in the order the mission lists them."""

    id: str
    at: Point


@dataclass(frozen=True, slots=True)
class Target:
    """A location with a task to perform there.

    ``priority``: higher first; every target of a higher priority is serviced before any target
    of a lower one. ``after``: ids of waypoints or targets that must be visited first.
    ``duration_s``: the video length or inspection hover; for photo and drop an optional hover.
    """

    id: str
    at: Point
    task: str
    duration_s: float = 0.0
    priority: int = 0
    after: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A physical obstacle; ``height_m`` above home, ``None`` when unknown (treated as blocking)."""

    id: str
    polygon: Polygon
    height_m: float | None = None


@dataclass(frozen=True, slots=True)
class NoFlyZone:
    """Airspace the vehicle must never enter, at any altitude."""

    id: str
    polygon: Polygon


@dataclass(frozen=True, slots=True)
class Camera:
    """A survey camera: the sensor and lens (photogrammetry's usual figures), image width across
    the track. The ground sample distance at ``h`` metres is ``sensor_width * h / (focal * width_px)``."""

    sensor_width_mm: float
    sensor_height_mm: float
    focal_length_mm: float
    image_width_px: int
    image_height_px: int

    def footprint_at(self, altitude_m: float) -> tuple[float, float]:
        """(across, along) the track, metres on flat ground."""
        return (self.sensor_width_mm * altitude_m / self.focal_length_mm,
                self.sensor_height_mm * altitude_m / self.focal_length_mm)

    def altitude_for_gsd(self, gsd_cm: float) -> float:
        return gsd_cm / 100.0 * self.focal_length_mm * self.image_width_px / self.sensor_width_mm


@dataclass(frozen=True, slots=True)
class _Imaging:
    """What survey and corridor share: a camera or a fixed footprint, overlaps, altitude or GSD."""

    camera: Camera | None = None
    footprint_m: tuple[float, float] | None = None  # (across, along) at the area's altitude, instead of a camera
    side_overlap: float = 0.7
    front_overlap: float = 0.8
    altitude_m: float | None = None
    gsd_cm: float | None = None
    spacing_m: float | None = None  # lines this far apart, whatever the camera (search, or set by hand)

    def flight_altitude(self, default_m: float) -> float:
        if self.gsd_cm is not None and self.camera is not None:
            return self.camera.altitude_for_gsd(self.gsd_cm)
        return self.altitude_m if self.altitude_m is not None else default_m

    def footprint_at(self, altitude_m: float) -> tuple[float, float]:
        if self.camera is not None:
            return self.camera.footprint_at(altitude_m)
        return self.footprint_m if self.footprint_m is not None else (0.0, 0.0)

    def line_spacing(self, altitude_m: float) -> float:
        if self.spacing_m is not None:
            return self.spacing_m
        return self.footprint_at(altitude_m)[0] * (1.0 - self.side_overlap)

    def trigger_distance(self, altitude_m: float) -> float:
        """Between photos along a pass (0: no camera)."""
        return self.footprint_at(altitude_m)[1] * (1.0 - self.front_overlap)


@dataclass(frozen=True, slots=True)
class SurveyArea(_Imaging):
    """A polygon to photograph completely (mapping, photogrammetry, crop survey); ``holes`` are
    parts of it not to cover; ``angle_deg`` the sweep bearing, None: chosen (fewest turns)."""

    id: str = ""
    polygon: Polygon = ()
    holes: tuple[Polygon, ...] = ()
    angle_deg: float | None = None
    priority: int = 0


SEARCH_PATTERNS = ("expanding_square", "sector", "parallel")


@dataclass(frozen=True, slots=True)
class SearchArea:
    """A search about a datum (IAMSAR patterns): ``extent_m`` is the square's half-width (expanding
    square, parallel track) or the radius (sector); ``bearing_deg`` the first leg's or the tracks'."""

    id: str
    datum: Point
    pattern: str
    spacing_m: float
    extent_m: float
    bearing_deg: float = 0.0
    altitude_m: float | None = None
    priority: int = 0


@dataclass(frozen=True, slots=True)
class CorridorArea(_Imaging):
    """A strip along a polyline (power line, pipeline, road): ``width_m`` across it to cover."""

    id: str = ""
    line: tuple[Point, ...] = ()
    width_m: float = 0.0
    priority: int = 0


Area = SurveyArea | SearchArea | CorridorArea


def area_kind(area: Area) -> str:
    """``survey``, ``search`` or ``corridor``: the mission file's word, and the operator's."""
    if isinstance(area, SurveyArea):
        return "survey"
    return "search" if isinstance(area, SearchArea) else "corridor"


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """What the vehicle can do; the task planner validates commands against it."""

    max_speed_m_s: float = 15.0
    min_altitude_m: float = 2.0
    max_altitude_m: float = 120.0
    max_mission_items: int = 500
    has_camera: bool = True
    has_gripper: bool = True
    drop_servo: int | None = None
    drop_servo_pwm: int = 1900
    endurance_s: float = 1500.0  # flight time on a full pack (25 min: a typical mini-UAV)
    max_range_m: float | None = None  # a hard cap on one plan's distance, if the operator sets one
    # How far off its planned line the autopilot may fly: the overshoot of a turn (PX4 pursues the
    # next item once within 10 degrees of it, so the overshoot decays only along the leg), wind and
    # GPS. Routes keep this much clearance beyond the safety margin wherever that costs no stop.
    tracking_error_m: float = 3.0
    # The horizontal acceleration it brakes and turns with (ArduPilot WPNAV_ACCEL 2.5 m/s², PX4
    # MPC_ACC_HOR 3 m/s²): how far ahead a plan made in flight starts (its lead-in).
    accel_m_s2: float = 2.5


@dataclass(frozen=True, slots=True)
class MissionSpec:
    """A mission goal as the operator states it, already validated."""

    origin: GeoPoint
    name: str = "mission"
    home: Point = (0.0, 0.0)
    cruise_altitude_m: float = 30.0
    cruise_speed_m_s: float = 8.0
    safety_margin_m: float = 5.0
    acceptance_radius_m: float = 2.0
    waypoints: tuple[Waypoint, ...] = ()
    targets: tuple[Target, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    no_fly_zones: tuple[NoFlyZone, ...] = ()
    finish: Finish = Finish.RETURN_HOME
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    areas: tuple[Area, ...] = ()  # surveys, searches, corridors: flown as their coverage's passes

    def stop_ids(self) -> tuple[str, ...]:
        """Waypoint then target ids: every place the route must visit."""
        return tuple(w.id for w in self.waypoints) + tuple(t.id for t in self.targets)

    def area_ids(self) -> tuple[str, ...]:
        return tuple(a.id for a in self.areas)

    def area(self, area_id: str) -> Area:
        for a in self.areas:
            if a.id == area_id:
                return a
        raise KeyError(area_id)

    def target(self, target_id: str) -> Target:
        for t in self.targets:
            if t.id == target_id:
                return t
        raise KeyError(target_id)

    def lowest_altitude_m(self) -> float:
        """The lowest the mission flies: the cruise altitude, or an area's own if lower."""
        own = [a.altitude_m if isinstance(a, SearchArea) else a.flight_altitude(self.cruise_altitude_m)
               for a in self.areas]
        return min([self.cruise_altitude_m, *(h for h in own if h is not None)])

    def blocking_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles the route must go around: unknown height, or not cleared with the margin at the
        lowest altitude the mission flies (an area flown below the cruise altitude lowers it for all:
        routing and the validator judge every leg against the same obstacles)."""
        ceiling = self.lowest_altitude_m() - self.safety_margin_m
        return tuple(o for o in self.obstacles if o.height_m is None or o.height_m > ceiling)
