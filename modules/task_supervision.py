"""TSM: progress per item and per target, task completion, stalls — and what to do about it.

The autopilot reports only its current mission item. Which stops are done follows from the
plan: a stop is done once the vehicle has moved past its last item (arrival waypoint plus task
commands: the photo was triggered, the loiter ended), or the mission has finished. A stall is an
item that stays current far longer than its leg and task should take. ``decide`` turns the
situation (SAM) and the progress into one action with its reason, in a fixed order of severity.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from modules.mavlink_commands import NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT
from modules.situation import Finding, Situation
from modules.trajectory import MissionItem

STALL_FACTOR = 3.0
STALL_MARGIN_S = 30.0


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


def done_stops(items: Sequence[MissionItem], current_index: int | None, finished: bool) -> frozenset[str]:
    """Stops whose items the vehicle has moved past (all of them once the mission finished)."""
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
