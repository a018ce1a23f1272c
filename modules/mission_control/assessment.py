"""SAM and TSM over the plan in force: the situation, the reach and the pre-upload check.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

from umca.modules.feasibility import EnergyBudget, infeasibility
from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import GLOBAL_INT_FRAMES, LEG_ENDS, NAV_RETURN_TO_LAUNCH
from umca.modules.mission import MissionSpec, Point
from umca.modules.mission_control.state import MissionState, Settings
from umca.modules.planning import Plan
from umca.modules.situation import Finding, Situation, assess
from umca.modules.state_estimation import VehicleState
from umca.modules.task_supervision import expected_item_time_s
from umca.modules.trajectory import MissionItem
from umca.modules.validation import validate_items


def check_before_upload(spec: MissionSpec, plan: Plan) -> None:
    """Independent of the planner: every leg from where the vehicle is, against the world. Raises
    ValidationError. Every plan passes here before an :class:`Upload` is made of it."""
    start = plan.route.start
    pending = [t.id for t in plan.spec.targets if t.id not in plan.situation.done_stops]
    escaping = plan.reach.escape.inside if plan.reach.escape else ()
    passes = {a: p.pass_ids for a, p in plan.areas.items()}
    validate_items(spec if not plan.dropped else plan.spec, plan.flight.items, start=start,
                   on_ground=not plan.situation.airborne, pending_targets=pending, escaping=escaping,
                   pending_passes=passes)
    if plan.dropped:
        # Also against the full world: dropped targets and areas change no keep-outs.
        validate_items(dataclasses.replace(spec, targets=plan.spec.targets, areas=plan.spec.areas), plan.flight.items,
                       start=start, on_ground=not plan.situation.airborne, pending_targets=pending,
                       escaping=escaping, pending_passes=passes)


def beyond_reach(settings: Settings, plan: Plan, spec: MissionSpec, vehicle: VehicleState) -> str | None:
    """Why the vehicle cannot fly ``plan`` (range cap, battery above the reserve), or None."""
    caps = [c for c in (settings.max_range_m, spec.vehicle.max_range_m) if c is not None]
    budget = EnergyBudget(battery_fraction=vehicle.battery_fraction, drain_per_s=vehicle.battery_drain_per_s,
                          endurance_s=settings.endurance_s or spec.vehicle.endurance_s,
                          max_range_m=min(caps) if caps else None)
    return infeasibility(plan.flight.distance_m, plan.flight.flight_time_s, budget)


def current_plan_blocked(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> bool:
    situation = situation_of(state, spec, vehicle)
    return situation is not None and (situation.has(Finding.LEG_BLOCKED) or situation.has(Finding.INSIDE_ZONE))


def situation_of(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> Situation | None:
    """SAM: the vehicle and the rest of the plan in force, against ``spec``'s world."""
    if not state.items or state.plan is None:
        return None
    index = max(0, min(state.current_index or 0, len(state.items) - 1))
    points = nav_points(state.plan, state.items)
    path = [p for k, p in points if k >= index]
    remaining = 0.0
    if vehicle.position is not None and path:
        remaining = sum(math.dist(a, b) for a, b in itertools.pairwise([vehicle.position, *path]))
    before = [p for k, p in points if k < index]
    escaping = state.plan.reach.escape.inside if state.plan.reach.escape else ()
    known = {k.id for k in state.plan.space.keepouts}
    # The autopilot's current item is only ours once the upload is confirmed and reported anew.
    fresh = not state.uploading and state.reported
    endurance = state.settings.endurance_s or spec.vehicle.endurance_s
    return assess(spec, position=vehicle.position if vehicle.in_air else None, remaining_path=path,
                  remaining_m=remaining,
                  battery_fraction=None if vehicle.battery_stale else vehicle.battery_fraction,
                  drain_per_s=vehicle.drain_per_s(endurance), drain_source=vehicle.drain_source(endurance),
                  telemetry_stale=vehicle.link_stale,
                  leg_from=(before[-1] if before else None) if fresh else None, escaping=escaping,
                  planned_around=known)


def nav_points(plan: Plan, items: Sequence[MissionItem]) -> list[tuple[int, Point]]:
    """The items that end a leg, with their local positions."""
    frame = LocalFrame(plan.spec.origin)
    nav = [(k, i) for k, i in enumerate(items) if i.command in LEG_ENDS and i.frame in GLOBAL_INT_FRAMES]
    if not nav:
        return []
    local = frame.to_local_many([(i.x / 1e7, i.y / 1e7) for _, i in nav])
    return [(k, (float(x), float(y))) for (k, _), (x, y) in zip(nav, local, strict=True)]


def _leg_length(plan: Plan, items: Sequence[MissionItem], index: int) -> float:
    """Length of the leg that ends at item ``index`` (0 for commands that do not move)."""
    points = nav_points(plan, items)
    if points and points[0][0] == index:
        # The first leg starts where the plan does (home, or the vehicle in flight), not at 0 m.
        return math.dist(plan.route.start, points[0][1])
    for (_, p0), (k1, p1) in itertools.pairwise(points):
        if k1 == index:
            return math.dist(p0, p1)
    return 0.0


def expected_item_s(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> float:
    """TSM: how long the current item should take (its leg and its task)."""
    index = state.supervisor.current_index
    if state.plan is None or index is None or not 0 <= index < len(state.items):
        return 60.0
    leg = _leg_length(state.plan, state.items, index)
    if state.items[index].command == NAV_RETURN_TO_LAUNCH and vehicle.position is not None:
        leg = math.dist(vehicle.position, spec.home)
    return expected_item_time_s(state.items, index, leg, spec.cruise_speed_m_s, spec.cruise_altitude_m)


def clear_of(spec: MissionSpec, zone_ids: frozenset[str], position: Point | None) -> bool:
    if position is None:
        return False
    import shapely
    p = shapely.Point(position)
    return all(shapely.Polygon(z.polygon).distance(p) > spec.safety_margin_m
               for z in spec.no_fly_zones if z.id in zone_ids)
