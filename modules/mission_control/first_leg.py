"""The first leg and the lead-in: where the vehicle flies from when a plan made in flight is in.

A plan made in flight starts ahead of the vehicle (the lead-in); by the time its upload is
confirmed the vehicle has flown on, so its first leg is judged again from where the vehicle is
then: resumed ahead along the lead-in, flown, or planned again.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import replace

from umca.modules.mission import Point
from umca.modules.mission_control.messages import GoHome, Log, Out, Replan, SetCurrent, UnderLock, Uploaded
from umca.modules.mission_control.state import MissionState
from umca.modules.planning import Plan, VehicleSituation
from umca.modules.state_estimation import VehicleState
from umca.modules.trajectory import ItemRole
from umca.modules.validation import GEO_ROUNDING_M, LegClearance, flown_legs, leg_clearances


def flying_from(state: MissionState, vehicle: VehicleState) -> VehicleSituation:
    """Planning in flight starts from the vehicle's position, ahead of it when it is moving
    (see :func:`umca.modules.planning.lead_in_distance`)."""
    # A pilot's plan is uploaded, not started: it must not lead in along where the pilot flew.
    moving = vehicle.position is not None and not vehicle.position_stale and not state.authority.pilot_has_control
    return VehicleSituation(position=vehicle.position, airborne=True,
                            velocity=vehicle.velocity if moving else (0.0, 0.0),
                            upload_travel_m=state.upload_travel_m,
                            path_ahead=_path_ahead(state, vehicle) if moving else (),
                            areas_in_force=state.plan.areas if state.plan is not None else {})


PATH_AHEAD_OFFSET_M = 10.0  # farther off the confirmed plan's legs, the vehicle is not following them


PATH_AHEAD_ON = 2  # the legs the vehicle may be on: to the current item, and the next (MISSION_CURRENT lags)


PATH_AHEAD_POINTS = 6  # enough for any lead-in (at most LEAD_IN_MAX_M) but round the tightest corners


def _path_ahead(state: MissionState, vehicle: VehicleState) -> tuple[Point, ...]:
    """Where the confirmed plan takes the vehicle next if nothing changes: the end of the leg it
    is on (the one to the autopilot's current item, or the next if it is already flying that),
    then the following legs' ends. Nothing while an upload is under way (the current item may then
    number the new plan, or a torn one any plan) or when the vehicle is off those legs."""
    plan, current = state.plan, state.current_index
    if state.uploading or state.unconfirmed or plan is None or not state.items or current is None \
            or vehicle.position is None:
        return ()
    legs = [leg for leg in flown_legs(plan.spec, state.items, plan.route.start) if leg[1] >= current]
    offsets = [_segment_offset(vehicle.position, a, b) for _, _, a, b in legs[:PATH_AHEAD_ON]]
    if not offsets or min(offsets) > PATH_AHEAD_OFFSET_M:
        return ()
    on = offsets.index(min(offsets))  # the earlier of equals: at a corner, the leg that ends there
    return tuple(b for _, _, _, b in legs[on:on + PATH_AHEAD_POINTS])


def _segment_offset(p: Point, a: Point, b: Point) -> float:
    return math.dist(p, _segment_point(p, a, b, 0.0, 1.0))


def _segment_point(p: Point, a: Point, b: Point, lo: float, hi: float) -> Point:
    """The point of the line a-b nearest ``p``, its parameter held to [lo, hi] (0 at a, 1 at b)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    span = dx * dx + dy * dy
    t = 0.0 if span == 0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / span
    t = min(max(t, lo), hi)
    return (a[0] + t * dx, a[1] + t * dy)


def judge_first_leg(before: MissionState, new: MissionState, u: Uploaded, escaping: set[str], in_flight: bool,
                    again: GoHome | Replan, what: str) -> tuple[MissionState, Out, Out]:
    """The new plan's first leg, judged from where the vehicle is when the upload is confirmed: the
    state, the commands that go before the vehicle commands (resume ahead on the lead-in) and those
    that go after them (plan ``again`` from here).

    The plan's first leg was checked from where the vehicle was when it was planned; the autopilot
    flies it from where the vehicle is when the mission is in (PX4 and ArduPilot both go straight to
    the current item). Moved on meanwhile (a slow upload, a fast vehicle), that leg may cut into a
    zone's margin, or lie behind the vehicle: then it goes on along the lead-in if it can, else it
    plans again from here at once -- the way home as much as any plan."""
    if not in_flight or new.authority.pilot_has_control:
        return replace(new, first_leg_replans=0), [], []
    plan = u.plan
    ahead = _lead_in_item_ahead(plan, u.vehicle, escaping)
    if ahead is not None:
        # Passed the lead-in's first item along the way the old plan flew: go on to the next one
        # rather than turn back (its way is the lead-in's own, checked when planned).
        return replace(new, first_leg_replans=0, current_index=ahead), [
            Log("info", f"the vehicle moved on along the lead-in of {what} during the upload: "
                        f"resuming at item {ahead}, ahead of it"),
            SetCurrent(ahead, new.generation)], []
    problem = _first_leg_problem(plan, u.vehicle, escaping)
    if problem is None:
        return replace(new, first_leg_replans=0), [], []
    if before.first_leg_replans >= FIRST_LEG_REPLANS:
        return replace(new, first_leg_replans=0), [], [
            Log("error", f"{problem} after {FIRST_LEG_REPLANS} replans: flying it (the geofence stays armed)")]
    return replace(new, first_leg_replans=before.first_leg_replans + 1), [], [
        Log("warning", f"the vehicle moved on during the upload: {problem}; replanning {what} from where it is"),
        UnderLock(again)]


FIRST_LEG_REPLANS = 3  # at most this many in a row: each one starts from where the vehicle is then


LEAD_IN_OVERRUN_M = 2.0  # past its lead-in by more, the vehicle would turn back for it


def travel(before: VehicleState, after: VehicleState | None) -> float:
    if after is None or before.position is None or after.position is None or before.position_stale \
            or after.position_stale:
        return 0.0
    return math.dist(before.position, after.position)


def _first_leg_problem(plan: Plan, vehicle: VehicleState | None, escaping: set[str]) -> str | None:
    """What is wrong with the plan's first leg flown from where the vehicle is now, if anything."""
    blocked = _first_leg_blocked(plan, vehicle, escaping)
    if blocked is not None:
        return (f"its first leg from here passes {blocked.distance_m:.1f} m from {blocked.keepout} "
                f"(margin {plan.spec.safety_margin_m:g} m)")
    overrun = _lead_in_overrun(plan, vehicle)
    if overrun is not None:
        return f"it is {overrun:.0f} m past the plan's lead-in (it would turn back for it)"
    return None


def _lead_in_overrun(plan: Plan, vehicle: VehicleState | None) -> float | None:
    """How far the vehicle has flown past the plan's first lead-in item, if by more than
    LEAD_IN_OVERRUN_M: the autopilot would turn back for it."""
    lead, start = plan.route.lead_in, plan.route.start
    if lead is None or vehicle is None or vehicle.position is None or vehicle.position_stale:
        return None
    path = [start, *plan.route.lead_in_via, lead]
    first = math.dist(path[0], path[1])
    if first <= 0:
        return None
    past = _distance_along(path, vehicle.position) - first
    return past if past > LEAD_IN_OVERRUN_M else None


def _lead_in_item_ahead(plan: Plan, vehicle: VehicleState | None, escaping: set[str]) -> int | None:
    """The lead-in item to resume at when the vehicle has passed the first one (by more than
    LEAD_IN_OVERRUN_M) along the lead-in's way: the first one still ahead of it (the last up to
    LEAD_IN_OVERRUN_M behind: the autopilot takes it as reached), if the way there keeps the margin."""
    if not plan.route.lead_in_via or _lead_in_overrun(plan, vehicle) is None:
        return None
    assert vehicle is not None and vehicle.position is not None
    path = [plan.route.start, *plan.route.lead_in_via, plan.route.lead_in]
    along, offset = _along_and_offset(path, vehicle.position)
    items = [k for k, item in enumerate(plan.flight.items) if item.role is ItemRole.LEAD_IN]
    if offset > PATH_AHEAD_OFFSET_M or len(items) != len(path) - 1:
        return None  # off its way, or not the items this lead-in made: the first-leg check decides
    reach = math.dist(path[0], path[1])
    for n, k in enumerate(items[1:], start=1):
        reach += math.dist(path[n], path[n + 1])
        last = n == len(items) - 1
        if reach - along > (-LEAD_IN_OVERRUN_M if last else 0.0):
            return None if _first_leg_blocked(plan, vehicle, escaping, first=k) is not None else k
    return None


def _distance_along(path: Sequence[Point], p: Point) -> float:
    """How far along ``path`` the point of it nearest ``p`` lies (the path extended at both ends)."""
    return _along_and_offset(path, p)[0]


def _along_and_offset(path: Sequence[Point], p: Point) -> tuple[float, float]:
    """:func:`_distance_along`, and how far ``p`` is from that point."""
    best: tuple[float, float] | None = None  # (offset, along)
    done = 0.0
    last = len(path) - 2
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        length = math.dist(a, b)
        q = _segment_point(p, a, b, -math.inf if k == 0 else 0.0, math.inf if k == last else 1.0)
        offset = math.dist(p, q)
        toward = (q[0] - a[0]) * (b[0] - a[0]) + (q[1] - a[1]) * (b[1] - a[1])
        along = done + math.copysign(math.dist(a, q), toward)
        if best is None or offset < best[0] - 1e-9:
            best = (offset, along)
        done += length
    return (best[1], best[0]) if best is not None else (0.0, math.inf)


def _first_leg_blocked(plan: Plan, vehicle: VehicleState | None, escaping: set[str],
                       first: int = 0) -> LegClearance | None:
    """The keep-out whose margin the leg from the vehicle's position now to the plan's first item
    (from item ``first`` on) cuts, if any (keep-outs the plan leaves by the shortest way excepted)."""
    if vehicle is None or vehicle.position is None or vehicle.position_stale:
        return None
    first_leg = [c for c in leg_clearances(plan.spec, plan.flight.items[first:], vehicle.position)
                 if c.from_seq is None and c.keepout not in escaping]
    worst = min(first_leg, key=lambda c: c.distance_m, default=None)
    if worst is None or worst.distance_m >= plan.spec.safety_margin_m - GEO_ROUNDING_M:
        return None
    return worst
