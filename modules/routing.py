"""PPM stage: the world's keep-outs, stop reachability, and the optimal collision-free route.

Phase 1 (the paper: "sort task locations by distance") is done exactly: the visiting order that
minimises the obstacle-aware route length under the task plan's precedence constraints
(:mod:`umca.modules.ordering`). Phase 2 (the paper's "corner optimisation") is the shortest path
around the inflated keep-outs for each leg (:mod:`umca.modules.path_planning`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely

from umca.modules.mission import MissionSpec, NoFlyZone, Obstacle, Point, Polygon
from umca.modules.ordering import order_stops
from umca.modules.path_planning import (
    FreeSpace,
    Keepout,
    StopGraph,
    build_free_space,
    connect_stops,
    slack_for,
    why_unreachable,
    with_keepouts,
)

CORNER_ALLOWANCE_M = 0.5
"""Added to the safety margin for routing: a vehicle may turn up to this early at a corner."""

HOME = "home"


def keepouts_of(obstacles: tuple[Obstacle, ...], zones: tuple[NoFlyZone, ...]) -> tuple[Keepout, ...]:
    return tuple(Keepout(o.id, "obstacle", o.polygon) for o in obstacles) + \
        tuple(Keepout(z.id, "no-fly zone", z.polygon) for z in zones)


def world_of(spec: MissionSpec, tracking: bool = False, unpadded: frozenset[str] = frozenset()) -> FreeSpace:
    """The free space of a mission: blocking obstacles and every no-fly zone, inflated by the
    safety margin (and with ``tracking``, also by the vehicle's tracking error, except around
    the keep-outs named in ``unpadded``)."""
    keepouts = keepouts_of(spec.blocking_obstacles(), spec.no_fly_zones)
    margin = spec.safety_margin_m + CORNER_ALLOWANCE_M
    extra = spec.vehicle.tracking_error_m if tracking else 0.0
    if extra <= 0 or not unpadded & {k.id for k in keepouts}:
        return build_free_space(keepouts, margin + extra)
    # Mixed: a padded keep-out is grown by the tracking error first (bevelled where the round buffer
    # is tangent, so it holds that buffer with two vertices per corner at most, none further than
    # sqrt(2) x the tracking error: see crowded_keepouts), then every keep-out gets the margin.
    grown = tuple(k if k.id in unpadded else Keepout(k.id, k.kind, _grown(k.polygon, extra)) for k in keepouts)
    return build_free_space(grown, margin)


WorldKey = tuple[float, float, float, tuple[Obstacle, ...], tuple[NoFlyZone, ...]]


def world_key(spec: MissionSpec) -> WorldKey:
    """What the padded world of :func:`world_of` depends on."""
    return (spec.safety_margin_m, spec.vehicle.tracking_error_m, spec.cruise_altitude_m,
            tuple(spec.blocking_obstacles()), spec.no_fly_zones)


def padded_world(spec: MissionSpec, previous: tuple[WorldKey, FreeSpace] | None = None) -> tuple[WorldKey, FreeSpace]:
    """``world_of(spec, tracking=True)`` with its key: ``previous`` itself while the keep-outs are the
    same, updated from it when the only change is no-fly zones added after its own (a zone announced
    in flight: :func:`with_keepouts`, the rebuilt world by an update), else built afresh."""
    key = world_key(spec)
    if previous is not None:
        old_key, old_space = previous
        if old_key == key:
            return previous
        zones, old_zones = key[4], old_key[4]
        if old_key[:4] == key[:4] and len(zones) > len(old_zones) and zones[:len(old_zones)] == old_zones:
            return key, with_keepouts(old_space, keepouts_of((), zones[len(old_zones):]))
    return key, world_of(spec, tracking=True)


def _grown(polygon: Polygon, by_m: float) -> Polygon:
    ring = shapely.buffer(shapely.Polygon(polygon), by_m, join_style="mitre", mitre_limit=1.0).exterior
    return tuple((float(x), float(y)) for x, y in ring.coords[:-1])


def crowded_keepouts(spec: MissionSpec, points: Sequence[Point]) -> frozenset[str]:
    """The keep-outs with one of ``points`` (stops, home, the vehicle) inside the band the tracking
    error adds beyond the margin: around those, routes keep the margin alone. The band reaches as
    far as a grown keep-out's bevelled corners (sqrt(2) x the tracking error), so every other point
    is clear in the mixed world of :func:`world_of`."""
    keepouts = keepouts_of(spec.blocking_obstacles(), spec.no_fly_zones)
    if not keepouts or not points or spec.vehicle.tracking_error_m <= 0:
        return frozenset()
    band = spec.safety_margin_m + CORNER_ALLOWANCE_M + math.sqrt(2.0) * spec.vehicle.tracking_error_m
    band += slack_for(band) + CROWDED_SLACK_M
    polygons = shapely.polygons([shapely.linearrings(k.polygon) for k in keepouts])
    near = shapely.distance(polygons[:, None], shapely.points(np.asarray(points, dtype=float))[None, :]) < band
    return frozenset(k.id for k, row in zip(keepouts, near, strict=True) if row.any())


CROWDED_SLACK_M = 0.1  # beyond the graph's own slack: floating point at the band's edge


@dataclass(frozen=True, slots=True)
class Escape:
    """The shortest way out of a keep-out the vehicle finds itself in (e.g. a new no-fly zone)."""

    inside: tuple[str, ...]  # ids of the keep-outs it is in or too close to
    to: Point


@dataclass(frozen=True, eq=False)
class Reachability:
    """Shortest paths from the start to every stop (and home), with the reason for each miss."""

    stop_ids: tuple[str, ...]  # graph index k+1 is stop_ids[k]; index 0 is the start; last is home
    graph: StopGraph
    unreachable: Mapping[str, str]
    home_unreachable: str | None
    start: Point
    escape: Escape | None = None
    lead_in: Point | None = None  # where routes begin, ahead of a moving vehicle
    lead_in_via: tuple[Point, ...] = ()  # the flown path's corners on the way there
    # Areas: entered at their coverage's first pass, left at its last one's end. Graph indices
    # after the stops: an area's entry, then its exit; home last.
    area_ids: tuple[str, ...] = ()
    area_length_m: Mapping[str, float] = field(default_factory=dict)  # entry to exit, along its passes

    def index(self, stop_id: str) -> int:
        """The graph index the route arrives at (an area: its entry)."""
        if stop_id == HOME:
            return len(self.stop_ids) + 2 * len(self.area_ids) + 1
        if stop_id in self.area_ids:
            return len(self.stop_ids) + 2 * self.area_ids.index(stop_id) + 1
        return self.stop_ids.index(stop_id) + 1

    def leaving(self, stop_id: str) -> int:
        """The graph index the route leaves from (an area: its exit)."""
        k = self.index(stop_id)
        return k + 1 if stop_id in self.area_ids else k


def escape_point(space: FreeSpace, point: Point) -> Escape | None:
    """If ``point`` lacks clearance, the nearest point that has it (plus a little), else None."""
    if space.points_clear(np.array([point]))[0]:
        return None
    near = space.nearest_keepouts(point, space.clearance_m)
    region = shapely.union_all(shapely.buffer(space.originals, space.clearance_m * 1.02 + 0.2, quad_segs=16))
    parts = region.geoms if isinstance(region, shapely.MultiPolygon) else [region]
    p = shapely.Point(point)
    part = min(parts, key=lambda g: g.distance(p))
    exit_x, exit_y = shapely.shortest_line(part.boundary, p).coords[0]
    return Escape(tuple(k.id for k in near), (float(exit_x), float(exit_y)))


def reachability(spec: MissionSpec, space: FreeSpace, start: Point,
                 done_stops: frozenset[str] = frozenset(), lead_in: tuple[Point, ...] | None = None,
                 previous: StopGraph | None = None,
                 areas: Mapping[str, tuple[Point, Point, float]] | None = None) -> Reachability:
    """Connect start, pending stops and home; say which cannot be reached, and why.

    ``lead_in``: routes begin at its last point instead, by way of the others (the caller has
    checked those legs); a vehicle inside a keep-out's margin leaves by the shortest way instead.
    ``previous``: the last plan's graph; in the same ``space`` only the stops new to it are
    connected (:func:`~umca.modules.path_planning.connect_stops`). ``areas``: id -> (entry,
    exit, length between them) of the areas still to cover."""
    escape = escape_point(space, start)
    if escape is not None or not lead_in:
        lead_in = None
    end, via = (lead_in[-1], tuple(lead_in[:-1])) if lead_in else (None, ())
    origin = escape.to if escape else end or start
    stops = [(w.id, w.at) for w in spec.waypoints if w.id not in done_stops]
    stops += [(t.id, t.at) for t in spec.targets if t.id not in done_stops]
    areas = areas or {}
    ends = [p for entry, exit_, _ in areas.values() for p in (entry, exit_)]
    points = [origin] + [p for _, p in stops] + ends + [spec.home]
    graph = connect_stops(space, points, previous)
    ids = tuple(s for s, _ in stops)
    unreachable = {sid: why_unreachable(space, graph, k + 1)
                   for k, sid in enumerate(ids) if not math.isfinite(graph.distance[0, k + 1])}
    for j, area_id in enumerate(areas):
        for k in (len(ids) + 2 * j + 1, len(ids) + 2 * j + 2):  # its entry, its exit
            if area_id not in unreachable and not math.isfinite(graph.distance[0, k]):
                unreachable[area_id] = why_unreachable(space, graph, k)
    home_k = len(points) - 1
    home = None if math.isfinite(graph.distance[0, home_k]) else why_unreachable(space, graph, home_k)
    return Reachability(ids, graph, unreachable, home, start, escape, end, via, tuple(areas),
                        {a: length for a, (_, _, length) in areas.items()})


@dataclass(frozen=True, slots=True)
class Leg:
    """The flown polyline from the previous stop to ``to`` (both ends included)."""

    to: str
    path: tuple[Point, ...]
    length_m: float


@dataclass(frozen=True, slots=True)
class Route:
    start: Point
    order: tuple[str, ...]  # stop ids in visiting order
    legs: tuple[Leg, ...]  # one per stop, plus one to home when returning
    length_m: float
    exact: bool
    escape: Escape | None = None
    distances: Mapping[str, float] = field(default_factory=dict)  # stop -> along-route distance
    lead_in: Point | None = None  # where the first leg leaves the lead-in (see Reachability)
    lead_in_via: tuple[Point, ...] = ()  # the lead-in's points before it


class RoutingError(ValueError):
    """No route exists (an unreachable stop, or constraints that admit no order)."""


def plan_route(reach: Reachability, stops: tuple[str, ...], precedence: Mapping[str, frozenset[str]],
               return_home: bool, *, seed: int = 0, ordering: str = "optimal") -> Route:
    """The optimal visiting order (or the ``ordering`` baseline, see :data:`umca.modules.ordering.ORDERINGS`)
    and its collision-free legs."""
    missing = [s for s in stops if s in reach.unreachable]
    if missing:
        raise RoutingError("; ".join(f"{s} unreachable: {reach.unreachable[s]}" for s in missing))
    if return_home and reach.home_unreachable:
        raise RoutingError(f"home unreachable: {reach.home_unreachable}")
    g = reach.graph
    visits = [reach.index(s) for s in stops]
    before = {reach.index(s): {reach.index(p) for p in precedence.get(s, ())} for s in stops}
    end = reach.index(HOME) if return_home else None
    cost = g.distance
    if reach.area_ids:
        # From an area the route goes on from its exit: row entry <- row exit (not symmetric).
        leave = np.arange(len(cost))
        for a in reach.area_ids:
            leave[reach.index(a)] = reach.leaving(a)
        cost = cost[leave, :]
    chosen = order_stops(cost, 0, visits, end, before, seed=seed, method=ordering)
    names = {reach.index(s): s for s in stops}
    order = tuple(names[k] for k in chosen.order)
    legs: list[Leg] = []
    previous = 0
    along = 0.0
    distances: dict[str, float] = {}
    for k in [*chosen.order, *([end] if end is not None else [])]:
        path = tuple(g.path(previous, k))
        if previous == 0 and reach.escape is not None:
            path = (reach.start, *path)
        elif previous == 0 and reach.lead_in is not None:
            path = (reach.start, *reach.lead_in_via, *path)
        length = float(sum(math.dist(a, b) for a, b in itertools.pairwise(path)))
        name = names.get(k, HOME)
        along += length + reach.area_length_m.get(name, 0.0)
        distances[name] = along
        legs.append(Leg(name, path, length))
        previous = reach.leaving(name) if name != HOME else k
    return Route(reach.start, order, tuple(legs), along, chosen.exact, reach.escape, distances, reach.lead_in,
                 reach.lead_in_via)
