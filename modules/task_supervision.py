"""TSM: progress per item and per target, task completion, stalls — and what to do about it.

A stop is done only when the vehicle was there. Two reports say so, and each needs the track:

- MISSION_ITEM_REACHED for one of the stop's items at or after its last navigation item (its
  arrival waypoint, or its loiter), in one of the missions the vehicle may hold at that moment,
  with the vehicle within reach of the stop (:func:`reached_stops`); the task commands after it
  run at once (both autopilots execute DO_ items the moment the navigation item before them
  completes).
- MISSION_CURRENT past the stop's last item by the numbering of every mission the vehicle may
  hold (:func:`done_stops`), for a stop the track came within reach of (:func:`visited_stops`):
  the fallback when the one-shot REACHED is lost (ArduPilot sends it once).

A jump of MISSION_CURRENT alone never marks a stop done: across an in-place rewrite (ArduPilot
writes uploads over the running mission, notes 7.4) an index can name an item the vehicle never
flew. A stall is an item that stays current far longer than its leg and task should take.
``decide`` turns the situation (SAM) and the progress into one action with its reason, in a
fixed order of severity.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from umca.modules.mavlink_commands import NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT
from umca.modules.mission import MissionSpec, Point
from umca.modules.situation import Finding, Situation
from umca.modules.trajectory import MissionItem

STALL_FACTOR = 3.0
STALL_MARGIN_S = 30.0
# Beyond the acceptance radius: the position's noise and the fix's age (a fix is a few metres old
# at cruise speed). Far below any distance that means "not there" (the lost target of issue 18
# was never within 73 m).
ARRIVAL_SLACK_M = 3.0
# A REACHED report is judged against the position estimate at its receipt, which has moved on by
# the report's latency in vehicle time (a simulator at 20x: 50 ms of wall time is 1 s).
REACHED_LATENCY_S = 1.0


class Action(enum.StrEnum):
    CONTINUE = "continue"
    REPLAN = "replan"
    HOLD = "hold"
    RETURN = "return_home"


@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    reason: str = ""


def last_item_of_stops(items: Sequence[MissionItem]) -> dict[str, int]:
    """For each stop, the index of the last item that belongs to it."""
    last: dict[str, int] = {}
    for k, item in enumerate(items):
        stop = item.stop
        if stop is not None:
            last[stop] = k
    return last


def last_nav_item_of_stops(items: Sequence[MissionItem]) -> dict[str, int]:
    """For each stop, the index of its last navigation item: the one whose MISSION_ITEM_REACHED
    says the vehicle was there and did the stop's work (arrival with its hold, or its loiter)."""
    last: dict[str, int] = {}
    for k, item in enumerate(items):
        stop = item.stop
        if stop is not None and item.is_navigation:
            last[stop] = k
    return last


def arrival_tolerance_m(spec: MissionSpec) -> float:
    """How near a stop the track must come for the vehicle to have been there."""
    return spec.acceptance_radius_m + ARRIVAL_SLACK_M


def stop_positions(spec: MissionSpec) -> dict[str, Point]:
    return {w.id: w.at for w in spec.waypoints} | {t.id: t.at for t in spec.targets}


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    span = dx * dx + dy * dy
    t = 0.0 if span == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / span))
    return math.hypot(p[0] - (a[0] + t * dx), p[1] - (a[1] + t * dy))


def visited_stops(positions: dict[str, Point], track_from: Point | None, track_to: Point,
                  tolerance_m: float) -> frozenset[str]:
    """Stops within ``tolerance_m`` of the track between two fixes (a straight segment: fixes are
    metres apart at cruise speed, and at a speed-up far more)."""
    a = track_from if track_from is not None else track_to
    return frozenset(s for s, at in positions.items() if _segment_distance(at, a, track_to) <= tolerance_m)


def reached_stops(missions: Sequence[Sequence[MissionItem]], index: int) -> frozenset[str]:
    """The stops MISSION_ITEM_REACHED ``index`` says are done, in any of the ``missions`` the vehicle
    may hold (it names an item by number, never by mission): the stop item ``index`` belongs to,
    if none of that stop's navigation items comes after it. Both numberings are measured: ArduPilot
    reports the navigation item (T1's waypoint), PX4 the last DO item run after it (T1's photo)."""
    found: set[str] = set()
    for items in missions:
        if 0 <= index < len(items) and (stop := items[index].stop) is not None \
                and last_nav_item_of_stops(items).get(stop, -1) <= index:
            found.add(stop)
    return frozenset(found)


def done_stops(items: Sequence[MissionItem], current_index: int | None, finished: bool) -> frozenset[str]:
    """Stops whose items the vehicle has moved past (all of them once the mission finished), by
    the numbering of ``items``: a claim to check against the track, never proof on its own."""
    last = last_item_of_stops(items)
    if finished:
        return frozenset(last)
    if current_index is None:
        return frozenset()
    return frozenset(s for s, k in last.items() if k < current_index)


DESCENT_RATE_M_S = 1.0  # a slow landing, so that a normal one is never taken for a stall
CLIMB_RATE_M_S = 1.0


def expected_item_time_s(items: Sequence[MissionItem], index: int, leg_length_m: float, speed_m_s: float,
                         altitude_m: float = 0.0) -> float:
    """How long item ``index`` should stay current: its leg plus its hold, loiter, climb or descent."""
    item = items[index]
    hold = item.param1 if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) and math.isfinite(item.param1) else 0.0
    vertical = 0.0
    if item.command in (NAV_RETURN_TO_LAUNCH, NAV_LAND):  # return to launch, land: fly back, then descend
        vertical = altitude_m / DESCENT_RATE_M_S
    elif item.command == NAV_TAKEOFF:
        vertical = altitude_m / CLIMB_RATE_M_S
    return leg_length_m / max(speed_m_s, 0.1) + hold + vertical


@dataclass(frozen=True, slots=True)
class TaskSupervisor:
    current_index: int | None = None
    since_s: float | None = None
    stalls: int = 0

    def observe(self, t_s: float, current_index: int | None) -> TaskSupervisor:
        if current_index != self.current_index:
            return replace(self, current_index=current_index, since_s=t_s)
        return self

    def stalled(self, t_s: float, expected_s: float) -> bool:
        if self.since_s is None or self.current_index is None:
            return False
        return t_s - self.since_s > STALL_FACTOR * expected_s + STALL_MARGIN_S

    def after_stall(self, t_s: float) -> TaskSupervisor:
        return replace(self, since_s=t_s, stalls=self.stalls + 1)


def decide(situation: Situation, *, stalled: bool, stalls_so_far: int, finished: bool) -> Decision:
    """One action for the agent, most severe first."""
    if finished:
        return Decision(Action.CONTINUE, "mission finished")
    obs = {o.finding: o for o in situation.observations}
    if Finding.STALE in obs:
        return Decision(Action.CONTINUE, obs[Finding.STALE].message + "; the autopilot keeps its mission")
    if Finding.BATTERY_LOW in obs:
        return Decision(Action.RETURN, obs[Finding.BATTERY_LOW].message)
    if Finding.INSIDE_ZONE in obs:
        return Decision(Action.REPLAN, obs[Finding.INSIDE_ZONE].message)
    if Finding.LEG_BLOCKED in obs:
        return Decision(Action.REPLAN, obs[Finding.LEG_BLOCKED].message)
    if stalled:
        if stalls_so_far >= 2:
            return Decision(Action.HOLD, "the vehicle keeps stalling on its current item")
        return Decision(Action.REPLAN, "the vehicle stalled on its current item")
    if Finding.OFF_ROUTE in obs:
        return Decision(Action.REPLAN, obs[Finding.OFF_ROUTE].message)
    return Decision(Action.CONTINUE)
