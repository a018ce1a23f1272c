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

    def stop_ids(self) -> tuple[str, ...]:
        """Waypoint then target ids: every place the route must visit."""
        return tuple(w.id for w in self.waypoints) + tuple(t.id for t in self.targets)

    def target(self, target_id: str) -> Target:
        for t in self.targets:
            if t.id == target_id:
                return t
        raise KeyError(target_id)

    def blocking_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles the route must go around: unknown height, or not cleared with the margin."""
        ceiling = self.cruise_altitude_m - self.safety_margin_m
        return tuple(o for o in self.obstacles if o.height_m is None or o.height_m > ceiling)
