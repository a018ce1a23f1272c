"""The planning chain, end to end: MissionSpec -> DMM -> TPM -> PPM -> TGM -> validated items.

``plan_mission`` runs the stages in the paper's order. It is pure; the caller may pass ``stage``,
a context-manager factory called with each stage's name, to measure the stages (the agent times
them with a clock; this module has none). For in-flight replanning the caller passes the
vehicle's state and a cached world (``space``), so the obstacle graph is not rebuilt when only
targets or priorities changed.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Callable, Iterable, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from umca.modules.coverage import SHUT_IN, Coverage, CoverageFailure, plan_area, remaining
from umca.modules.decision import DecisionContext, GoalTree, build_goal_tree
from umca.modules.domain import Domain
from umca.modules.mission import Area, Finish, MissionSpec, Point, area_kind
from umca.modules.path_planning import FreeSpace, StopGraph
from umca.modules.routing import (
    Leg,
    Reachability,
    Route,
    RoutingError,
    crowded_keepouts,
    plan_route,
    reachability,
    world_of,
)
from umca.modules.task_planning import TaskPlan, plan_tasks
from umca.modules.trajectory import FlightPlan, generate_items
from umca.modules.validation import validate_items

StageTimer = Callable[[str], AbstractContextManager[object]]


def _no_timer(_: str) -> AbstractContextManager[object]:
    return contextlib.nullcontext()


@dataclass(frozen=True, slots=True)
class VehicleSituation:
    """Where planning starts from: home on the ground, or the vehicle's current state in flight."""

    position: Point | None = None  # None: home
    airborne: bool = False
    done_stops: frozenset[str] = frozenset()
    velocity: Point = (0.0, 0.0)  # east, north m/s
    # How far the vehicle moved between the last in-flight plan and its upload's confirmation.
    upload_travel_m: float = 0.0
    # Where the plan being flown takes the vehicle next if nothing changes (the autopilot keeps
    # flying it until a new upload is in): the points after the vehicle's position, in order.
    path_ahead: tuple[Point, ...] = ()
    # The areas of the plan in force, as it flies them: a replan goes on with the passes it has not
    # flown (their ids in ``done_stops``: ``S1#0``, ``S1#1`` ...), never flies one again.
    areas_in_force: Mapping[str, AreaPlan] = field(default_factory=dict)


PASS_SEPARATOR = "#"


def pass_id(area_id: str, k: int) -> str:
    """The id of an area's ``k``-th pass in flying order, counted over the whole flight."""
    return f"{area_id}{PASS_SEPARATOR}{k}"


def passes_flown(area_id: str, done: frozenset[str]) -> int:
    """How many of the area's passes are flown: the first not done (passes are flown in order; a
    later one counted done before an earlier, e.g. a report that outran the track, does not skip it)."""
    k = 0
    while pass_id(area_id, k) in done:
        k += 1
    return k


def is_pass_of(stop_id: str, area_ids: Iterable[str]) -> bool:
    """Whether ``stop_id`` names a pass (``S1#3``) of one of ``area_ids``."""
    area, sep, k = stop_id.rpartition(PASS_SEPARATOR)
    return bool(sep) and k.isdigit() and area in set(area_ids)


@dataclass(frozen=True, slots=True)
class AreaPlan:
    """An area's coverage as this plan flies it: its passes are ``pass_id(area, first + k)``."""

    area: Area
    coverage: Coverage
    first: int = 0  # passes flown before this plan
    newly_lost_m2: float = 0.0  # of the area, not yet photographed, lost to a keep-out new since the last plan
    newly_lost_by: Mapping[str, float] = field(default_factory=dict)
    # The ground the passes flown before this plan saw (their swaths): for "covered so far".
    seen_before: shapely.Geometry = field(default_factory=shapely.Polygon)

    def covered(self, flown: int) -> float:
        """The share of the area (holes left out) the first ``flown`` passes of the flight saw, by
        their planned swaths (the agent has no camera feedback: the trace's photos are the judge's)."""
        c = self.coverage
        if c.area_m2 <= 0 or c.trigger_m <= 0:
            return 0.0
        seen = shapely.union_all([self.seen_before, c.footprints(0, max(0, flown - self.first))])
        return float(shapely.intersection(seen, c.outline).area / c.area_m2)

    @property
    def pass_ids(self) -> tuple[str, ...]:
        return tuple(pass_id(self.area.id, self.first + k) for k in range(len(self.coverage.passes)))

    def losses(self) -> list[str]:
        """What of the area cannot be covered, by keep-out, in the operator's words."""
        total = self.coverage.area_m2
        who = f"{area_kind(self.area)} {self.area.id}"
        out = []
        for keepout, m2 in sorted(self.coverage.lost.items()):
            share = 100.0 * m2 / total if total > 0 else 0.0
            if share >= 0.05:
                where = "is shut in by keep-outs" if keepout == SHUT_IN else f"lies inside {keepout}"
                out.append(f"{who}: {share:.1f} % of the area {where} and cannot be covered")
        return out


LEAD_IN_MIN_SPEED_M_S = 2.0  # slower, a turn on the spot overshoots less than the tracking error
LEAD_IN_REACTION_S = 1.0  # the link and the autopilot taking up a new current item
LEAD_IN_MAX_M = 80.0


def lead_in_distance(spec: MissionSpec, situation: VehicleSituation) -> float:
    """How far straight ahead a plan made in flight starts (0: from the vehicle's position).

    Given a new current item mid-leg, PX4 and ArduPilot both turn towards it at once, at cruise
    speed: at 8 m/s a 65-degree turn swings ~15 m wide, far beyond any tracking error, and a leg
    planned 8.6 m from a zone then crosses it (dynamic-0148 at 30x). A lead-in item first makes
    the turn come at an item, where the autopilot slows for it like at any other: its braking
    distance, plus the way covered before the upload is in (the last one measured, with a half
    to spare).
    """
    speed = math.hypot(*situation.velocity)
    if not situation.airborne or situation.position is None or speed < LEAD_IN_MIN_SPEED_M_S:
        return 0.0
    travel = max(speed * LEAD_IN_REACTION_S, 1.5 * situation.upload_travel_m)
    return min(_braking_m(spec, speed) + travel, LEAD_IN_MAX_M)


def _braking_m(spec: MissionSpec, speed_m_s: float) -> float:
    return speed_m_s * speed_m_s / (2.0 * spec.vehicle.accel_m_s2)


LEAD_IN_TRIES = 8  # lengths tried between the braking distance and the full lead-in


def lead_in_point(spec: MissionSpec, space: FreeSpace, situation: VehicleSituation) -> Point | None:
    """The lead-in for ``situation`` in ``space``: the farthest point straight ahead, up to
    :func:`lead_in_distance` and no nearer than the braking distance, whose straight way is clear
    and which no stop (or home) is nearer than (the vehicle would fly past that stop and back).
    A stop near makes the lead-in shorter, not none: the longer the last upload took, the longer
    the full lead-in, and with none the new plan's first leg runs from where the vehicle was
    (dynamic-0130 at 100x: its first leg, flown from 36 m on, crossed a zone's margin)."""
    distance = lead_in_distance(spec, situation)
    if distance <= 0 or situation.position is None:
        return None
    (x, y), (vx, vy) = situation.position, situation.velocity
    speed = math.hypot(vx, vy)
    braking = min(_braking_m(spec, speed), distance)
    lengths = np.linspace(distance, braking, LEAD_IN_TRIES) if distance > braking else np.array([distance])
    ends = np.column_stack([x + vx / speed * lengths, y + vy / speed * lengths])
    starts = np.broadcast_to(np.array([x, y]), ends.shape)
    usable = space.points_clear(ends) & ~space.blocked(np.stack([starts, ends], axis=1))
    usable &= np.array([not _stop_nearer(spec, situation, float(length)) for length in lengths])
    if not space.points_clear(np.array([(x, y)]))[0] or not usable.any():
        return None
    k = int(np.argmax(usable))  # the longest usable one
    return (float(ends[k, 0]), float(ends[k, 1]))


def _stop_nearer(spec: MissionSpec, situation: VehicleSituation, length_m: float) -> bool:
    """Whether home or a pending stop is nearer the vehicle than a lead-in ``length_m`` long."""
    assert situation.position is not None
    near = length_m + spec.acceptance_radius_m
    return any(math.dist(situation.position, p) <= near
               for p in [spec.home, *_pending_stops(spec, situation.done_stops)])


LEAD_IN_PATH_HEADING_DEG = 45.0  # heading farther off the flown path's next point: not following it


def lead_in_path(spec: MissionSpec, space: FreeSpace, situation: VehicleSituation) -> tuple[Point, ...] | None:
    """The lead-in's items (its end last), or none.

    Along the path being flown when the vehicle follows one (:attr:`VehicleSituation.path_ahead`),
    else straight ahead (:func:`lead_in_point`). Until the upload is in, the autopilot goes on
    flying the old plan, corners and all: a lead-in straight ahead of a vehicle about to turn at a
    corner beside a zone is cut short there, the vehicle passes it during a slow upload and turns
    back for it across the zone's corner (dynamic-0136 at 30x: 2.1 m from a zone with a 5 m
    margin). Along the old path, the new plan begins where the vehicle is anyway.
    """
    along = _lead_in_along_path(spec, space, situation)
    if along is not None:
        return along
    point = lead_in_point(spec, space, situation)
    return None if point is None else (point,)


def _lead_in_along_path(spec: MissionSpec, space: FreeSpace, situation: VehicleSituation) -> tuple[Point, ...] | None:
    """The farthest way along the flown path, up to :func:`lead_in_distance` and no shorter than the
    braking distance, whose legs are clear in ``space`` and which no stop (or home) is nearer than;
    none if the vehicle is not following the path or no such way exists."""
    distance = lead_in_distance(spec, situation)
    if distance <= 0 or situation.position is None or not situation.path_ahead:
        return None
    here = situation.position
    ahead = [p for p in situation.path_ahead]
    while ahead and math.dist(here, ahead[0]) < 1e-6:
        ahead.pop(0)
    if not ahead or _heading_off_deg(situation.velocity, here, ahead[0]) > LEAD_IN_PATH_HEADING_DEG:
        return None
    path = [here, *ahead]
    total = sum(math.dist(a, b) for a, b in itertools.pairwise(path))
    braking = _braking_m(spec, math.hypot(*situation.velocity))
    top = min(distance, total)
    if top < braking or not space.points_clear(np.array([here]))[0]:
        return None
    for length in np.linspace(top, braking, LEAD_IN_TRIES) if top > braking else [top]:
        points = _points_along(path, float(length))
        legs = np.array(list(itertools.pairwise([here, *points])))
        if _stop_nearer(spec, situation, float(length)):
            continue
        if space.points_clear(np.array([points[-1]]))[0] and not space.blocked(legs).any():
            return points
    return None


def _heading_off_deg(velocity: Point, here: Point, towards: Point) -> float:
    heading = math.atan2(velocity[1], velocity[0])
    bearing = math.atan2(towards[1] - here[1], towards[0] - here[0])
    return abs((math.degrees(bearing - heading) + 180.0) % 360.0 - 180.0)


LEAD_IN_CORNER_SNAP_M = 1.0  # an end this close past a corner ends at the corner (no twin items)


def _points_along(path: list[Point], length: float) -> tuple[Point, ...]:
    """The points after ``path[0]`` of the way ``length`` metres along ``path``: its corners on
    the way, then the point where it ends."""
    points: list[Point] = []
    left = length
    for a, b in itertools.pairwise(path):
        step = math.dist(a, b)
        if left <= step:
            if left < LEAD_IN_CORNER_SNAP_M and points:
                return tuple(points)
            f = left / step if step > 0 else 0.0
            return (*points, (a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f))
        points.append(b)
        left -= step
    return tuple(points)


class PlanningFailure(ValueError):
    """No safe plan exists. ``reason`` is one line naming the goal and why; ``tree`` if built."""

    def __init__(self, reason: str, *, stage: str, tree: GoalTree | None = None,
                 unreachable: dict[str, str] | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.stage = stage
        self.tree = tree
        self.unreachable = unreachable or {}


@dataclass(frozen=True, eq=False)
class Plan:
    spec: MissionSpec
    situation: VehicleSituation
    space: FreeSpace
    reach: Reachability
    tree: GoalTree
    tasks: TaskPlan
    route: Route
    flight: FlightPlan
    dropped: dict[str, str] = field(default_factory=dict)  # targets and areas left out as unreachable
    areas: Mapping[str, AreaPlan] = field(default_factory=dict)  # the areas this plan covers


def plan_mission(spec: MissionSpec, domain: Domain, situation: VehicleSituation = VehicleSituation(), *,
                 space: FreeSpace | None = None, stage: StageTimer = _no_timer, seed: int = 0,
                 ordering: str = "optimal", previous: StopGraph | None = None) -> Plan:
    """Plan ``spec`` from ``situation``; raise :class:`PlanningFailure` with the reason if impossible.

    ``ordering`` is PPM phase 1 (:data:`umca.modules.ordering.ORDERINGS`): the evaluation flies the
    paper's distance sorting as a baseline with the very same chain. ``previous``: the last plan's
    stop graph (``plan.reach.graph``); where ``space`` is its world, its rows are kept (a replan).
    """
    start = situation.position if situation.position is not None else spec.home
    with stage("coverage"):
        areas, area_failures = cover_areas(spec, situation)
    with stage("world"):
        space, reach = _world_and_reach(spec, space, start, situation, previous, areas)
    with stage("decision"):
        ctx = DecisionContext(spec, reach.unreachable,
                              reach.home_unreachable if spec.finish is Finish.RETURN_HOME else None,
                              situation.airborne, situation.done_stops,
                              {a: p.pass_ids for a, p in areas.items()}, area_failures)
        tree = build_goal_tree(domain, ctx)
        if not tree.ok:
            raise PlanningFailure("; ".join(tree.failures()), stage="decision", tree=tree,
                                  unreachable={**reach.unreachable, **area_failures})
    with stage("task_planning"):
        tasks = plan_tasks(tree, domain, spec, situation.done_stops)
    with stage("path_planning"):
        try:
            route = plan_route(reach, tasks.stops, tasks.precedence, spec.finish is Finish.RETURN_HOME, seed=seed,
                               ordering=ordering)
        except (RoutingError, ValueError) as exc:
            raise PlanningFailure(str(exc), stage="path_planning", tree=tree) from exc
        route = _without_needless_lead_in(route, space)
    with stage("trajectory"):
        flight = generate_items(spec, tasks, route, {a: (p.coverage, p.pass_ids) for a, p in areas.items()})
    with stage("validation"):
        pending = [t.id for t in spec.targets if t.id not in situation.done_stops]
        escaping = reach.escape.inside if reach.escape else ()
        try:
            validate_items(spec, flight.items, start=start, on_ground=not situation.airborne,
                           pending_targets=pending, escaping=escaping,
                           pending_passes={a: p.pass_ids for a, p in areas.items()})
        except ValueError as exc:
            raise PlanningFailure(f"plan failed validation: {exc}", stage="validation", tree=tree) from exc
    return Plan(spec, situation, space, reach, tree, tasks, route, flight, areas=areas)


def area_progress(spec: MissionSpec, done: frozenset[str], dropped: Mapping[str, str],
                  areas: Mapping[str, AreaPlan]) -> dict[str, dict[str, object]]:
    """Each area's progress for the status: passes flown of how many, and what cannot be covered."""
    out: dict[str, dict[str, object]] = {}
    for area in spec.areas:
        flown = passes_flown(area.id, done)
        plan = areas.get(area.id)
        # The plan in force flies passes first.. of the flight's count (those before it were flown).
        total = plan.first + len(plan.coverage.passes) if plan is not None and area.id not in done else flown
        state = "done" if area.id in done else "dropped" if area.id in dropped else "pending"
        out[area.id] = {"kind": area_kind(area), "state": state, "passes_done": flown, "passes": max(total, flown),
                        "covered": round(plan.covered(flown), 4) if plan is not None else None,
                        "lost": plan.losses() if plan is not None else []}
    return out


def coverage_world(spec: MissionSpec) -> FreeSpace:
    """The keep-outs grown, for passes and the turns between them, by the margin and the vehicle's
    stopping distance at cruise speed: a pass ends in a U-turn, which the autopilot overshoots
    (the simulator's 8 m/s turn went 6 m past a pass's end, into a new zone's margin, before this);
    the last photos' footprints still reach over the band to the margin."""
    stopping = _braking_m(spec, spec.cruise_speed_m_s)
    return world_of(replace(spec, safety_margin_m=spec.safety_margin_m + stopping))


def cover_areas(spec: MissionSpec, situation: VehicleSituation) -> tuple[dict[str, AreaPlan], dict[str, str]]:
    """Each area still to cover, as passes in the world of :func:`coverage_world`: the rest of the
    plan in force's coverage when it has one (passes flown never flown again, passes cut where a
    new zone's margin crosses them), else planned afresh (after a restart: the passes counted
    done are the first of it). And why an area yields nothing to fly."""
    pending = [a for a in spec.areas if a.id not in situation.done_stops]
    if not pending:
        return {}, {}
    space = coverage_world(spec)
    plans: dict[str, AreaPlan] = {}
    failures: dict[str, str] = {}
    for area in pending:
        flown = passes_flown(area.id, situation.done_stops)
        in_force = situation.areas_in_force.get(area.id)
        try:
            if in_force is not None and in_force.first <= flown:
                coverage, first = in_force.coverage, in_force.first
            else:
                coverage, first = plan_area(area, space, altitude_m=spec.cruise_altitude_m), 0
            rest = remaining(coverage, flown - first, space) if flown > first or in_force is not None else None
        except CoverageFailure as exc:
            failures[area.id] = str(exc).replace(f"area {area.id}:", f"{area_kind(area)} {area.id}:", 1)
            continue
        if rest is None:
            plans[area.id] = AreaPlan(area, coverage, first)
        elif rest.coverage is None:
            failures[area.id] = f"{area_kind(area)} {area.id}: nothing left to fly (the rest lies inside " \
                                f"{', '.join(sorted(rest.lost_by)) or 'flown passes'})"
        else:
            seen = in_force.seen_before if in_force is not None and coverage is in_force.coverage else shapely.Polygon()
            seen = shapely.union_all([seen, coverage.footprints(0, flown - first)])
            plans[area.id] = AreaPlan(area, rest.coverage, flown, rest.newly_lost_m2, rest.lost_by, seen)
    return plans, failures


def _world_and_reach(spec: MissionSpec, space: FreeSpace | None, start: Point, situation: VehicleSituation,
                     previous: StopGraph | None = None,
                     areas: Mapping[str, AreaPlan] | None = None) -> tuple[FreeSpace, Reachability]:
    """The keep-outs grown by the margin and the vehicle's tracking error (``space``, if given, is
    that world), unless that costs something: a stop or home out of reach, or the vehicle inside
    the extra band. Then the margin alone around the keep-outs with a stop, home or the vehicle in
    their band, the clearance around the others; and if even that costs a stop (the band shut a
    passage), the margin alone everywhere. The tracking error is clearance to spare, not a rule.
    In each world, routes begin at the lead-in when its way is clear there."""
    done = situation.done_stops
    ends = {a: (p.coverage.entry, p.coverage.exit, p.coverage.length_m) for a, p in (areas or {}).items()}
    padded = space if space is not None else world_of(spec, tracking=True)
    reach = reachability(spec, padded, start, done, lead_in_path(spec, padded, situation), previous, ends)
    if spec.vehicle.tracking_error_m <= 0 or not (reach.unreachable or reach.home_unreachable or reach.escape):
        return padded, reach
    plain = world_of(spec)
    plain_reach = reachability(spec, plain, start, done, lead_in_path(spec, plain, situation), areas=ends)
    if _same_misses(reach, plain_reach) and reach.escape is None:
        # The same stops out of reach either way: route with the clearance, but say why each is
        # missed in terms of the margin the operator set.
        return padded, _reasons_of(reach, plain_reach)
    crowded = crowded_keepouts(spec, [start, spec.home, *_pending_stops(spec, done)])
    if crowded:
        mixed = world_of(spec, tracking=True, unpadded=crowded)
        mixed_reach = reachability(spec, mixed, start, done, lead_in_path(spec, mixed, situation), areas=ends)
        # An escape here is out of a keep-out with the margin alone (the vehicle crowds it): the
        # same way out as in the plain world.
        if _same_misses(mixed_reach, plain_reach):
            return mixed, _reasons_of(mixed_reach, plain_reach)
    # Fewer misses, or out of a keep-out by the shortest way (to the margin, not the band beyond).
    if _misses(plain_reach) <= _misses(reach):
        return plain, plain_reach
    return padded, reach


def _same_misses(a: Reachability, b: Reachability) -> bool:
    return set(a.unreachable) == set(b.unreachable) and (a.home_unreachable is None) == (b.home_unreachable is None)


def _reasons_of(reach: Reachability, plain: Reachability) -> Reachability:
    return replace(reach, unreachable=plain.unreachable, home_unreachable=plain.home_unreachable)


LEAD_IN_STRAIGHT_DEG = 20.0  # a route that turns less than this at its lead-in does not need one


def _without_needless_lead_in(route: Route, space: FreeSpace) -> Route:
    """The route without its lead-in if nothing turns there (the route goes on straight ahead) and
    the straight way past it is clear, or if there is no leg to lead into (landing where it is)."""
    if route.lead_in is None:
        return route
    if not route.legs:
        return replace(route, lead_in=None, lead_in_via=())
    if route.lead_in_via:
        return route  # along the flown path: the way the vehicle goes anyway
    first = route.legs[0]
    start, lead, after = first.path[0], first.path[1], first.path[2]
    heading = math.atan2(lead[1] - start[1], lead[0] - start[0])
    onwards = math.atan2(after[1] - lead[1], after[0] - lead[0])
    turn = abs((math.degrees(onwards - heading) + 180.0) % 360.0 - 180.0)
    if turn >= LEAD_IN_STRAIGHT_DEG or space.blocked(np.array([[start, after]]))[0]:
        return route
    path = (start, *first.path[2:])
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(path))
    saved = first.length_m - length
    legs = (Leg(first.to, path, length), *route.legs[1:])
    return replace(route, legs=legs, length_m=route.length_m - saved, lead_in=None,
                   distances={k: v - saved for k, v in route.distances.items()})


def _pending_stops(spec: MissionSpec, done: frozenset[str]) -> list[Point]:
    return [w.at for w in spec.waypoints if w.id not in done] + [t.at for t in spec.targets if t.id not in done]


def _misses(reach: Reachability) -> tuple[int, bool, bool]:
    return len(reach.unreachable), reach.home_unreachable is not None, reach.escape is not None


def plan_dropping_unreachable(spec: MissionSpec, domain: Domain, situation: VehicleSituation = VehicleSituation(), *,
                              space: FreeSpace | None = None, stage: StageTimer = _no_timer, seed: int = 0,
                              ordering: str = "optimal", previous: StopGraph | None = None) -> Plan:
    """As :func:`plan_mission`, but leave out targets that no path reaches, and say which.

    This is the in-flight policy: a new no-fly zone that swallows a target must not ground the
    rest of the mission. Waypoints are never dropped (the operator's route), nor are targets
    that fail for any other reason.
    """
    try:
        return plan_mission(spec, domain, situation, space=space, stage=stage, seed=seed, ordering=ordering,
                            previous=previous)
    except PlanningFailure as failure:
        droppable = {s: failure.unreachable[s] for s in (*(t.id for t in spec.targets), *spec.area_ids())
                     if s in failure.unreachable}
        if failure.stage != "decision" or not droppable or set(failure.unreachable) - set(droppable):
            raise
        kept = tuple(t for t in spec.targets if t.id not in droppable)
        kept = tuple(replace(t, after=tuple(a for a in t.after if a not in droppable)) for t in kept)
        areas = tuple(a for a in spec.areas if a.id not in droppable)
        reduced = replace(spec, targets=kept, areas=areas)
        if not reduced.waypoints and not [s for s in (*(t.id for t in kept), *(a.id for a in areas))
                                          if s not in situation.done_stops]:
            raise
        plan = plan_mission(reduced, domain, situation, space=space, stage=stage, seed=seed, ordering=ordering,
                            previous=previous)
        return replace(plan, dropped=droppable)
