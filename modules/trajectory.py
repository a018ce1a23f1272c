"""TGM: route + task plan -> flyable MAVLink mission items, and the geofence.

Items are autopilot-neutral ``MISSION_ITEM_INT`` values: seq 0 is the first real item (the
vehicle adapter adds ArduPilot's home placeholder), positions in ``GLOBAL_RELATIVE_ALT_INT``
(lat/lon as degrees x 1e7, altitude above home), non-positional commands in ``MAV_FRAME_MISSION``.
Local ENU metres become WGS84 here, at the boundary, and nowhere earlier.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from umca.modules.coverage import Coverage
from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import (
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_MISSION,
    MAV_CMD,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    NAVIGATION,
    POSITIONAL,
)
from umca.modules.mission import MissionSpec, Point
from umca.modules.routing import HOME, Leg, Route
from umca.modules.task_planning import Command, TaskPlan

CLIMB_RATE_M_S = 2.5
DESCENT_RATE_M_S = 1.5
CORNER_ACCEPTANCE_M = 0.5
PHOTO_SETTLE_S = 1.0


class ItemRole(enum.StrEnum):
    """What a mission item is for (never sent to the vehicle). TSM marks a stop done once the
    vehicle is past its ``STOP`` item and the ``TASK`` items after it; the agent withholds a zone's
    ``ZONE`` fence items while the vehicle is still inside it."""

    COMMAND = "command"  # anything else
    TAKEOFF = "takeoff"
    SPEED = "speed"
    ESCAPE = "escape"  # the way out of a zone the vehicle is in
    LEAD_IN = "lead-in"  # straight ahead of a vehicle planned for in flight: the turn comes at an item
    CORNER = "corner"  # a corner on the way to ``subject``
    STOP = "stop"  # the arrival at stop ``subject`` (a pass ``S1#3``: its end)
    PASS = "pass"  # the start of pass ``subject`` of an area
    TASK = "task"  # a task command of stop ``subject`` (``finish``: the mission's own end)
    HOME = "home"
    ZONE = "zone"  # a fence vertex of zone ``subject``


FINISH_SUBJECT = "finish"  # the subject of the mission's own end (a reserved stop id)


@dataclass(frozen=True, slots=True)
class MissionItem:
    """A MAVLink ``MISSION_ITEM_INT``, plus ``role`` and ``subject``: what the item is for (not sent)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = MISSION_TYPE_MISSION
    role: ItemRole = ItemRole.COMMAND
    subject: str = ""  # the stop, zone or leg the role is about

    @property
    def tag(self) -> str:
        """``role:subject`` (``stop:T1``), for people and the plan report; code reads the fields."""
        return f"{self.role}:{self.subject}" if self.subject else str(self.role)

    @property
    def is_navigation(self) -> bool:
        """The vehicle moves to (or holds at) it: the one definition TGM, TSM and the agent share."""
        return self.command in NAVIGATION

    @property
    def stop(self) -> str | None:
        """The stop this item belongs to (its arrival or one of its tasks), if any."""
        if self.role in (ItemRole.STOP, ItemRole.TASK) and self.subject and self.subject != FINISH_SUBJECT:
            return self.subject
        return None

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    def to_dict(self) -> dict[str, object]:
        return {
            "seq": self.seq, "frame": self.frame, "command": self.command,
            "params": [_json_float(p) for p in (self.param1, self.param2, self.param3, self.param4)],
            "x": self.x, "y": self.y, "z": round(self.z, 3), "autocontinue": self.autocontinue,
            "mission_type": self.mission_type, "tag": self.tag,
        }


def _json_float(value: float) -> float | None:
    return None if math.isnan(value) else value


@dataclass(frozen=True, slots=True)
class FlightPlan:
    items: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    distance_m: float
    flight_time_s: float
    stop_items: dict[str, int]  # stop id -> seq of its arrival waypoint (an area: its last pass's end)
    # pass id -> (start, end) in local metres: where the track must have been for it to count
    pass_positions: Mapping[str, tuple[Point, Point]] = field(default_factory=dict)


class _Builder:
    """Collects items with local positions; converts them all to WGS84 in one vectorised call."""

    def __init__(self, frame: LocalFrame, altitude_m: float) -> None:
        self.frame = frame
        self.altitude_m = altitude_m
        self.items: list[MissionItem] = []
        self.local: list[tuple[int, Point]] = []

    def add(self, command: int, params: tuple[float, float, float, float], *, at: Point | None = None,
            altitude_m: float | None = None, role: ItemRole = ItemRole.COMMAND, subject: str = "") -> int:
        seq = len(self.items)
        if at is None:
            self.items.append(MissionItem(seq, FRAME_MISSION, command, *params, role=role, subject=subject))
        else:
            z = self.altitude_m if altitude_m is None else altitude_m
            self.items.append(MissionItem(seq, FRAME_GLOBAL_RELATIVE_ALT_INT, command, *params, z=z, role=role,
                                          subject=subject))
            self.local.append((seq, at))
        return seq

    def waypoint(self, at: Point, *, hold_s: float, acceptance_m: float, role: ItemRole, subject: str = "") -> int:
        return self.add(MAV_CMD["MAV_CMD_NAV_WAYPOINT"], (hold_s, acceptance_m, 0.0, math.nan), at=at, role=role,
                        subject=subject)

    def waypoint_at(self, at: Point, altitude_m: float, *, acceptance_m: float, role: ItemRole,
                    subject: str = "") -> int:
        """A pass-through waypoint at an altitude of its own (an area's)."""
        return self.add(MAV_CMD["MAV_CMD_NAV_WAYPOINT"], (0.0, acceptance_m, 0.0, math.nan), at=at,
                        altitude_m=altitude_m, role=role, subject=subject)

    def build(self) -> tuple[MissionItem, ...]:
        geo = self.frame.to_geodetic_many([p for _, p in self.local])
        for (seq, _), (lat, lon) in zip(self.local, geo, strict=True):
            self.items[seq] = replace(self.items[seq], x=round(float(lat) * 1e7), y=round(float(lon) * 1e7))
        return tuple(self.items)


AreaPasses = Mapping[str, tuple[Coverage, tuple[str, ...]]]  # area id -> its coverage and its passes' ids


def generate_items(spec: MissionSpec, plan: TaskPlan, route: Route, areas: AreaPasses | None = None) -> FlightPlan:
    """The mission items for ``route``, with each stop's task commands after its arrival and each
    area's passes (the camera triggering by distance along each, off between them)."""
    areas = areas or {}
    b = _Builder(LocalFrame(spec.origin), spec.cruise_altitude_m)
    positions = {w.id: w.at for w in spec.waypoints} | {t.id: t.at for t in spec.targets}
    positions |= {a: coverage.exit for a, (coverage, _) in areas.items()}  # landing after an area: at its end
    targets = {t.id: t for t in spec.targets}
    time_s = 0.0
    if plan.start is not None:
        for cmd in plan.start.commands:
            b.add(cmd.command, cmd.params, at=route.start, altitude_m=spec.cruise_altitude_m, role=ItemRole.TAKEOFF)
        time_s += spec.cruise_altitude_m / CLIMB_RATE_M_S
    b.add(MAV_CMD["MAV_CMD_DO_CHANGE_SPEED"], (1.0, spec.cruise_speed_m_s, -1.0, 0.0), role=ItemRole.SPEED)
    stop_items: dict[str, int] = {}
    pass_positions: dict[str, tuple[Point, Point]] = {}
    legs = list(route.legs)
    for leg in legs:
        if leg.to == HOME:
            break
        _corners(b, route, leg, leg.to)
        if leg.to in areas:
            coverage, ids = areas[leg.to]
            stop_items[leg.to] = _passes(b, spec, coverage, ids, leg.to)
            pass_positions.update({pid: (p.a, p.b) for pid, p in zip(ids, coverage.passes, strict=True)})
            continue
        target = targets.get(leg.to)
        hold = target.duration_s if target is not None and target.task in ("photo", "drop") else 0.0
        if target is not None and target.task == "photo":
            hold = max(hold, PHOTO_SETTLE_S)
        stop_items[leg.to] = b.waypoint(positions[leg.to], hold_s=hold, acceptance_m=spec.acceptance_radius_m,
                                        role=ItemRole.STOP, subject=leg.to)
        time_s += hold
        for task in plan.service.get(leg.to, ()):
            for cmd in task.commands:
                _add_command(b, cmd, positions[leg.to], target.at if target else positions[leg.to], leg.to)
                if cmd.command == MAV_CMD["MAV_CMD_NAV_LOITER_TIME"]:
                    time_s += cmd.params[0]
    time_s += route.length_m / spec.cruise_speed_m_s
    if plan.finish is not None:
        last_stop = route.order[-1] if route.order else None
        if legs and legs[-1].to == HOME:
            _corners(b, route, legs[-1], "home")
            b.waypoint(spec.home, hold_s=0.0, acceptance_m=spec.acceptance_radius_m, role=ItemRole.HOME)
        for cmd in plan.finish.commands:
            where = positions[last_stop] if last_stop else route.start
            _add_command(b, cmd, where, where, FINISH_SUBJECT)
        time_s += spec.cruise_altitude_m / DESCENT_RATE_M_S
    fence = geofence_items(spec)
    return FlightPlan(b.build(), fence, route.length_m, time_s, stop_items, pass_positions)


TRIGGER_ONCE = 1.0  # DO_SET_CAM_TRIGG_DIST param3: one photo at once, then every distance


def _passes(b: _Builder, spec: MissionSpec, coverage: Coverage, ids: tuple[str, ...], area_id: str) -> int:
    """An area's passes: each a waypoint at its start (PASS), the camera on, a waypoint at its end
    (STOP: the pass is done there), the camera off and one last photo there; the ways between them
    as corners. A pass shorter than the trigger distance takes one photo (IMAGE_START_CAPTURE, one
    image) instead.
    MAV_CMD_DO_SET_CAM_TRIGG_DIST (MAVLink common.xml): param1 the distance (0 stops it), param3 1
    a photo at once; ArduPilot's AP_Camera and PX4's camera_trigger both run it from a mission.
    Returns the seq of the last pass's end."""
    altitude = coverage.altitude_m if coverage.altitude_m is not None else spec.cruise_altitude_m
    trigger = coverage.trigger_m
    last = -1
    for k, (pid, p) in enumerate(zip(ids, coverage.passes, strict=True)):
        if k > 0:
            for corner in coverage.ways[k - 1][1:-1]:
                b.waypoint_at(corner, altitude, acceptance_m=CORNER_ACCEPTANCE_M, role=ItemRole.CORNER,
                              subject=area_id)
        b.waypoint_at(p.a, altitude, acceptance_m=CORNER_ACCEPTANCE_M, role=ItemRole.PASS, subject=pid)
        short = trigger > 0 and p.length_m < trigger
        if trigger > 0 and not short:
            b.add(MAV_CMD["MAV_CMD_DO_SET_CAM_TRIGG_DIST"], (trigger, 0.0, TRIGGER_ONCE, 0.0),
                  role=ItemRole.COMMAND, subject=pid)
        elif short:
            b.add(MAV_CMD["MAV_CMD_IMAGE_START_CAPTURE"], (0.0, 0.0, 1.0, 0.0), role=ItemRole.COMMAND, subject=pid)
        last = b.waypoint_at(p.b, altitude, acceptance_m=CORNER_ACCEPTANCE_M, role=ItemRole.STOP, subject=pid)
        if trigger > 0 and not short:
            b.add(MAV_CMD["MAV_CMD_DO_SET_CAM_TRIGG_DIST"], (0.0, 0.0, 0.0, 0.0), role=ItemRole.TASK, subject=pid)
            # One photo at the very end: the last by distance may be up to a trigger distance short of
            # it, and a pass cut where a keep-out's band begins ends where the ground still counts.
            b.add(MAV_CMD["MAV_CMD_IMAGE_START_CAPTURE"], (0.0, 0.0, 1.0, 0.0), role=ItemRole.TASK, subject=pid)
    return last


def _corners(b: _Builder, route: Route, leg: Leg, subject: str) -> None:
    """The waypoints between a leg's ends; the first leg's first may be the way out of a zone, or
    the first ones the lead-in ahead of the vehicle."""
    for k, corner in enumerate(leg.path[1:-1]):
        first_leg = bool(route.legs) and leg is route.legs[0]
        if first_leg and k == 0 and route.escape is not None:
            role, about = ItemRole.ESCAPE, ""
        elif first_leg and k <= len(route.lead_in_via) and route.lead_in is not None:
            role, about = ItemRole.LEAD_IN, subject
        else:
            role, about = ItemRole.CORNER, subject
        b.waypoint(corner, hold_s=0.0, acceptance_m=CORNER_ACCEPTANCE_M, role=role, subject=about)


def _add_command(b: _Builder, cmd: Command, stop: Point, target: Point, subject: str) -> None:
    if cmd.at is None or cmd.command not in POSITIONAL:
        b.add(cmd.command, cmd.params, role=ItemRole.TASK, subject=subject)
    else:
        b.add(cmd.command, cmd.params, at=stop if cmd.at == "stop" else target, altitude_m=cmd.altitude_m,
              role=ItemRole.TASK, subject=subject)


def geofence_items(spec: MissionSpec) -> tuple[MissionItem, ...]:
    """Each no-fly zone as an exclusion polygon (one item per vertex, param1 = vertex count)."""
    frame = LocalFrame(spec.origin)
    items: list[MissionItem] = []
    for zone in spec.no_fly_zones:
        geo = frame.to_geodetic_many(zone.polygon)
        for lat, lon in geo:
            items.append(MissionItem(len(items), FRAME_GLOBAL_INT,
                                     MAV_CMD["MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION"],
                                     float(len(zone.polygon)), x=round(lat * 1e7), y=round(lon * 1e7),
                                     mission_type=MISSION_TYPE_FENCE, role=ItemRole.ZONE,
                                     subject=zone.id))
    return tuple(items)


def renumber(items: tuple[MissionItem, ...], first_seq: int = 0) -> tuple[MissionItem, ...]:
    return tuple(replace(item, seq=first_seq + k) for k, item in enumerate(items))
