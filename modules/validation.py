"""The independent check of a mission before anyone may use it.

Deliberately shares nothing with the planner's geometry: it reads the items as an autopilot
would (lat/lon back to local metres with its own conversion), takes the keep-outs straight from
the mission, and measures every flown leg's exact distance to every original polygon. A planner
bug therefore cannot hide behind its own assumptions.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from umca.modules.geodesy import geodetic_to_enu
from umca.modules.mavlink_commands import (
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_MISSION,
    MAV_CMD,
    MISSION_TYPE_FENCE,
    NAVIGATION,
    POSITIONAL,
)
from umca.modules.mission import MissionSpec, Point
from umca.modules.trajectory import ItemRole, MissionItem

GEO_ROUNDING_M = 0.02  # 1e-7 deg of latitude is 1.1 cm: positions may move this much on the wire


class ValidationError(ValueError):
    """A mission that must not be flown. ``problems`` lists every finding; the message is the first."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(f"{problems[0]}{more}")


@dataclass(frozen=True, slots=True)
class LegClearance:
    from_seq: int | None  # None: the vehicle's position
    to_seq: int
    keepout: str
    distance_m: float


def _to_local(spec: MissionSpec, items: Sequence[MissionItem]) -> np.ndarray:
    lat = np.array([i.x / 1e7 for i in items])
    lon = np.array([i.y / 1e7 for i in items])
    o = spec.origin
    east, north, _ = geodetic_to_enu(lat, lon, np.full(len(items), o.alt_m), o.lat_deg, o.lon_deg, o.alt_m)
    return np.column_stack([east, north])


def flown_legs(spec: MissionSpec, items: Sequence[MissionItem],
               start: Point) -> list[tuple[int | None, int, Point, Point]]:
    """Straight segments the vehicle flies: from ``start`` through every navigation position.

    Return-to-launch carries no position but is flown too: straight back to the mission's home.
    """
    rtl = MAV_CMD["MAV_CMD_NAV_RETURN_TO_LAUNCH"]
    nav = [i for i in items if i.command in NAVIGATION and (i.command in POSITIONAL or i.command == rtl)]
    if not nav:
        return []
    local = _to_local(spec, nav)
    legs: list[tuple[int | None, int, Point, Point]] = []
    prev_seq: int | None = None
    prev = start
    for item, xy in zip(nav, local, strict=True):
        here = spec.home if item.command == rtl else (float(xy[0]), float(xy[1]))
        if item.command == MAV_CMD["MAV_CMD_NAV_TAKEOFF"] and math.dist(prev, here) < 1.0:
            prev_seq = item.seq
            continue  # vertical climb
        legs.append((prev_seq, item.seq, prev, here))
        prev_seq, prev = item.seq, here
    return legs


def leg_clearances(spec: MissionSpec, items: Sequence[MissionItem], start: Point) -> list[LegClearance]:
    """Each flown leg's distance to each keep-out (blocking obstacles and no-fly zones)."""
    keepouts = [(o.id, o.polygon) for o in spec.blocking_obstacles()] + [(z.id, z.polygon) for z in spec.no_fly_zones]
    legs = flown_legs(spec, items, start)
    if not keepouts or not legs:
        return []
    polygons = shapely.polygons([shapely.linearrings(p) for _, p in keepouts])  # vertex counts differ
    lines = shapely.linestrings([[a, b] if a != b else [a, (a[0] + 1e-9, a[1])] for _, _, a, b in legs])
    dist = shapely.distance(lines[:, None], polygons[None, :])
    out = []
    for li, (from_seq, to_seq, _, _) in enumerate(legs):
        for ki, (kid, _) in enumerate(keepouts):
            out.append(LegClearance(from_seq, to_seq, kid, float(dist[li, ki])))
    return out


def validate_items(spec: MissionSpec, items: Sequence[MissionItem], *, start: Point, on_ground: bool,
                   pending_targets: Iterable[str] | None = None,
                   escaping: Iterable[str] = (),
                   pending_passes: Mapping[str, Sequence[str]] | None = None) -> None:
    """Raise :class:`ValidationError` unless ``items`` are safe and complete for ``spec``.

    ``escaping``: keep-outs the vehicle is already inside; only the first leg (the way out) may
    be closer to them than the margin. ``pending_passes``: area -> the ids of the passes still
    to fly, each flown once from its start to its end with the camera on between (areas with a
    camera), off after.
    """
    problems: list[str] = []
    v = spec.vehicle
    if not items:
        raise ValidationError(["mission: no items"])
    if len(items) > v.max_mission_items:
        problems.append(f"mission: {len(items)} items, more than the vehicle's {v.max_mission_items}")
    for k, item in enumerate(items):
        problems.extend(_check_item(spec, item, k))
    nav = [i for i in items if i.command in NAVIGATION]
    if on_ground and (not nav or nav[0].command != MAV_CMD["MAV_CMD_NAV_TAKEOFF"]):
        problems.append("mission: starts on the ground without a take-off")
    if not nav or nav[-1].command not in (MAV_CMD["MAV_CMD_NAV_RETURN_TO_LAUNCH"], MAV_CMD["MAV_CMD_NAV_LAND"]):
        problems.append("mission: does not end with return-to-launch or land")
    escaping = set(escaping)
    for c in leg_clearances(spec, items, start):
        if c.from_seq is None and c.keepout in escaping:
            continue
        if c.distance_m < spec.safety_margin_m - GEO_ROUNDING_M:
            leg = f"{'vehicle' if c.from_seq is None else f'item {c.from_seq}'} -> item {c.to_seq}"
            problems.append(f"leg {leg}: {c.distance_m:.2f} m from {c.keepout}, "
                            f"less than the {spec.safety_margin_m:g} m safety margin")
    pending = set(pending_targets) if pending_targets is not None else {t.id for t in spec.targets}
    for target in spec.targets:
        if target.id not in pending:
            continue
        arrivals = sum(1 for i in items if i.role is ItemRole.STOP and i.subject == target.id)
        actions = sum(1 for i in items if i.role is ItemRole.TASK and i.subject == target.id)
        if arrivals != 1:
            problems.append(f"target {target.id}: visited {arrivals} times, expected once")
        elif actions == 0:
            problems.append(f"target {target.id}: no {target.task} command")
    problems.extend(_check_passes(items, pending_passes or {}))
    if problems:
        raise ValidationError(problems)


TRIGGER_DIST = MAV_CMD["MAV_CMD_DO_SET_CAM_TRIGG_DIST"]


def _check_passes(items: Sequence[MissionItem], passes: Mapping[str, Sequence[str]]) -> list[str]:
    """Every pass flown once, start before end; the distance trigger on only along a pass (on
    after its start, off at its end) and off when the mission ends."""
    out: list[str] = []
    starts = {i.subject: k for k, i in enumerate(items) if i.role is ItemRole.PASS}
    stops: dict[str, list[int]] = {}
    for k, i in enumerate(items):
        if i.role is ItemRole.STOP:
            stops.setdefault(i.subject, []).append(k)
    for area, ids in passes.items():
        for pid in ids:
            ends = stops.get(pid, [])
            if pid not in starts or len(ends) != 1:
                out.append(f"area {area}: pass {pid} flown {len(ends)} times, expected once from its start")
            elif ends[0] < starts[pid]:
                out.append(f"area {area}: pass {pid} ends before it starts")
    on_since: int | None = None
    for k, item in enumerate(items):
        if item.command == TRIGGER_DIST:
            on_since = k if item.param1 > 0 else None
        elif on_since is not None and item.command in NAVIGATION and item.role is not ItemRole.STOP:
            # On only along a pass: from its start (the item before the trigger) to its end (a STOP).
            out.append(f"item {k}: the camera triggers (since item {on_since}) on a way off the passes")
            on_since = None
    if on_since is not None:
        out.append(f"item {on_since}: the camera is left triggering when the mission ends")
    return out


def _check_item(spec: MissionSpec, item: MissionItem, k: int) -> list[str]:
    where = f"item {k} ({item.command})"
    out: list[str] = []
    v = spec.vehicle
    if item.seq != k:
        out.append(f"{where}: seq {item.seq}, expected {k}")
    params = (item.param1, item.param2, item.param3, item.param4)
    if any(math.isinf(p) for p in params) or math.isnan(item.z) or any(math.isnan(p) for p in params[:3]):
        out.append(f"{where}: parameter not a finite number")
        return out
    if item.command in POSITIONAL:
        if item.frame not in (FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_GLOBAL_INT):
            out.append(f"{where}: positional command in frame {item.frame}")
        if not (-90e7 <= item.x <= 90e7 and -180e7 <= item.y <= 180e7) or (item.x == 0 and item.y == 0):
            out.append(f"{where}: invalid latitude/longitude")
        flown_at_altitude = item.command in NAVIGATION and item.command != MAV_CMD["MAV_CMD_NAV_LAND"]
        if flown_at_altitude and not v.min_altitude_m <= item.z <= v.max_altitude_m:
            out.append(f"{where}: altitude {item.z:g} m outside {v.min_altitude_m:g}..{v.max_altitude_m:g} m")
    elif item.frame != FRAME_MISSION and item.mission_type != MISSION_TYPE_FENCE:
        out.append(f"{where}: non-positional command in frame {item.frame}")
    cmd = item.command
    if cmd == MAV_CMD["MAV_CMD_NAV_WAYPOINT"]:
        if not 0 <= item.param1 <= 3600:
            out.append(f"{where}: hold time {item.param1:g} s outside 0..3600")
        if not 0 < item.param2 <= 100:
            out.append(f"{where}: acceptance radius {item.param2:g} m outside (0, 100]")
    elif cmd == MAV_CMD["MAV_CMD_NAV_LOITER_TIME"]:
        if not 0 <= item.param1 <= 3600:
            out.append(f"{where}: loiter time {item.param1:g} s outside 0..3600")
    elif cmd == MAV_CMD["MAV_CMD_DO_CHANGE_SPEED"]:
        if not 0 < item.param2 <= v.max_speed_m_s:
            out.append(f"{where}: speed {item.param2:g} m/s outside (0, {v.max_speed_m_s:g}]")
    elif cmd == MAV_CMD["MAV_CMD_DO_SET_SERVO"]:
        if not 1 <= item.param1 <= 16 or not 800 <= item.param2 <= 2200:
            out.append(f"{where}: servo {item.param1:g} / PWM {item.param2:g} out of range")
    elif cmd == TRIGGER_DIST and not 0 <= item.param1 <= 1000:
        out.append(f"{where}: trigger distance {item.param1:g} m outside 0..1000")
    elif cmd == MAV_CMD["MAV_CMD_DO_GRIPPER"] and item.param2 not in (0.0, 1.0):
        out.append(f"{where}: gripper action {item.param2:g} is neither release (0) nor grab (1)")
    return out
