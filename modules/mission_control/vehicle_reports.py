"""Handlers of what the vehicle reports: link, status and mode, progress, items reached, the track,
and the outcomes of mode, take-off and fence commands.
"""

from __future__ import annotations

import math
from dataclasses import replace

from umca.modules.contract import Result
from umca.modules.mission import Point
from umca.modules.mission_control.messages import (
    CancelReplan,
    FenceRestored,
    ItemReached,
    LinkDown,
    LinkUp,
    Log,
    ModeName,
    ModeSet,
    Out,
    Persist,
    PositionFix,
    Progress,
    Reply,
    Status,
    TakeOffEnded,
)
from umca.modules.mission_control.state import Flight, MissionState
from umca.modules.mission_control.torn import done_by_every, missions_held
from umca.modules.pilot_authority import HOLD, MISSION
from umca.modules.task_supervision import (
    REACHED_LATENCY_S,
    arrival_tolerance_m,
    reached_stops,
    stop_positions,
    visited_stops,
)


def on_link_up(state: MissionState, e: LinkUp, now: float) -> tuple[MissionState, Out]:
    return replace(state, linked=True, atomic_upload=e.atomic_upload), []


def on_link_down(state: MissionState, e: LinkDown, now: float) -> tuple[MissionState, Out]:
    return replace(state, linked=False), []


def on_status(state: MissionState, s: Status, now: float) -> tuple[MissionState, Out]:
    out: Out = []
    new = replace(state, armed=s.armed, in_air=s.in_air)
    if s.mode_reported:
        new, out = _observe_control(new, s, now)
    if s.in_air and new.flight is Flight.PLANNED:
        new = replace(new, flight=Flight.AIRBORNE)
        out.append(Persist())
    elif s.was_in_air and not s.in_air and new.returning and new.flight is Flight.AIRBORNE:
        # Home: the return is done even if its last upload raced the landing. (MAVSDK reports
        # in-air and armed separately: the landing is the in-air flag going down, the disarm follows.)
        new = replace(new, flight=Flight.FINISHED)
        out += [Log("info", "returned home and landed"), Persist()]
    elif s.was_in_air and not s.in_air and new.flight is Flight.AIRBORNE and _nothing_left(new):
        # Every stop flown and the vehicle down: the mission is over even if no MISSION_CURRENT
        # with MISSION_STATE_COMPLETE came. PX4 shows "complete" only from the landing to the
        # disarm (COM_DISARM_LAND, 2 s), then starts its mission over (navigator: a disarmed
        # vehicle's mission resets); on a lossy link those few reports can all be lost (a CI run
        # waited 150 s for a finish the vehicle had flown).
        new = replace(new, flight=Flight.FINISHED)
        out += [Log("info", f"mission {new.world.spec.name!r} finished: every stop flown and the vehicle "
                            f"landed (no completion report came)"), Persist()]
    return new, out


def _nothing_left(state: MissionState) -> bool:
    world = state.world
    if world is None:
        return False
    return not {*stop_positions(world.spec), *world.spec.area_ids()} - world.done - set(world.dropped)


def _observe_control(state: MissionState, s: Status, now: float) -> tuple[MissionState, Out]:
    before = state.authority
    authority = before.observe(now, s.mode, in_air=s.in_air, taking_off=state.taking_off,
                               finishing=state.finishing, mode_name=s.mode_name)
    new = replace(state, authority=authority)
    out: Out = []
    if new.paused and before.commanded == HOLD and authority.commanded == MISSION:
        new = replace(new, paused=False)  # someone put the vehicle back into the mission: the pause is over
        out.append(Log("warning", "pause ended: the vehicle was put back into the mission by someone else"))
    if authority.control is not before.control:
        if authority.pilot_has_control:
            # A pilot's or a failsafe's mode: no replan of ours may land on top of it.
            out.append(Log("warning", f"pilot has control (mode {s.mode}): the agent stops commanding modes "
                                      f"(it keeps planning)"))
            if not new.returning:  # the way home is still uploaded, for a pilot who hands back
                out.append(CancelReplan(authority.describe(), restore=True))
        else:
            out.append(Log("info", f"control back with the agent (mode {s.mode})"))
    return new, out


def on_mode_name(state: MissionState, m: ModeName, now: float) -> tuple[MissionState, Out]:
    if m.name == state.authority.mode_name or not m.name:
        return state, []
    return replace(state, authority=replace(state.authority, mode_name=m.name)), []


def on_progress(state: MissionState, p: Progress, now: float) -> tuple[MissionState, Out]:
    # The autopilot's item numbers are those of the confirmed plan, unless an upload is under way;
    # then only a report that names the confirmed plan still counts (PX4: the old mission runs
    # until the new one is in, and stops it passes meanwhile are done).
    confirmed = not state.uploading or (p.mission_id != 0 and p.mission_id == state.mission_id)
    new = replace(state, current_index=p.index, reported=state.reported or not state.uploading)
    if new.world is None or not new.items or not (confirmed or state.unconfirmed):
        return new, []
    out: Out = []
    # Past a stop by every numbering the vehicle may hold, and its track was there: done. The
    # index alone is no proof (a jump across an in-place rewrite names items never flown).
    claimed = done_by_every(new.items, state.unconfirmed, p.index, p.complete) - new.world.done
    new, out = _mark_done(new, claimed & _visited_now(new), "progress")
    unseen = claimed - _visited_now(new)
    if p.complete and new.flight is not Flight.FINISHED:
        new = replace(new, flight=Flight.FINISHED)
        out += [Log("info", f"mission {new.world.spec.name!r} finished"), Persist()]
        if unseen:
            out.append(Log("warning", f"mission finished, but {', '.join(sorted(unseen))} not counted done: "
                                      f"no MISSION_ITEM_REACHED and no position within reach of it"))
    if not confirmed:
        return new, out
    return replace(new, supervisor=new.supervisor.observe(p.t_vehicle, p.index)), out


def _visited_now(state: MissionState) -> frozenset[str]:
    """The stops of the world in force whose position the track came within reach of."""
    if state.world is None:
        return frozenset()
    positions = positions_in_force(state)
    return frozenset(s for s, at in positions.items() if (s, at) in state.visited)


def positions_in_force(state: MissionState) -> dict[str, Point]:
    """Where each stop is, the passes of the plan in force's areas by their ends: where the track
    must have been for a stop to be done."""
    assert state.world is not None
    positions = stop_positions(state.world.spec)
    if state.plan is not None:
        positions |= {pid: end for pid, (_, end) in state.plan.flight.pass_positions.items()}
    return positions


def _mark_done(state: MissionState, stops: frozenset[str], how: str) -> tuple[MissionState, Out]:
    if state.world is None or not stops - state.world.done:
        return state, []
    # An area is done with the last pass of it the plan in force flies.
    areas = state.plan.areas if state.plan is not None else {}
    stops |= frozenset(a for a, p in areas.items() if set(p.pass_ids) <= state.world.done | stops)
    world = state.world.with_done(stops)
    return replace(state, world=world, reached_pending=state.reached_pending - stops), [
        Log("info", f"{how}: done " + ", ".join(sorted(world.done - state.world.done))), Persist()]


def on_item_reached(state: MissionState, r: ItemReached, now: float) -> tuple[MissionState, Out]:
    """MISSION_ITEM_REACHED: the stops whose last navigation item has that number in a mission the
    vehicle may hold, and which the track shows it at (now, or before). A report the track does
    not back yet waits for it (the report can outrun the position stream)."""
    world = state.world
    if world is None:
        return state, []
    named = reached_stops(missions_held(state), r.index) - world.done
    if not named:
        return state, []
    positions = positions_in_force(state)
    reach = arrival_tolerance_m(world.spec) + r.speed_m_s * REACHED_LATENCY_S
    here = frozenset() if r.position is None else \
        frozenset(s for s in named if s in positions and math.dist(positions[s], r.position) <= reach)
    backed = here | (named & _visited_now(state))
    new = replace(state, visited=state.visited | {(s, positions[s]) for s in here},
                  reached_pending=state.reached_pending | (named - backed))
    return _mark_done(new, backed, "reached")


def on_position_fix(state: MissionState, f: PositionFix, now: float) -> tuple[MissionState, Out]:
    """A piece of track: the stops it passes within reach of are visited (and done, if a
    MISSION_ITEM_REACHED named them already)."""
    world = state.world
    new = replace(state, last_fix=f.position)
    if world is None or not state.in_air:
        return new, []
    positions = {s: at for s, at in positions_in_force(state).items()
                 if s not in world.done and (s, at) not in state.visited}
    if not positions:
        return new, []
    near = visited_stops(positions, state.last_fix, f.position, arrival_tolerance_m(world.spec))
    if not near:
        return new, []
    new = replace(new, visited=state.visited | {(s, positions[s]) for s in near})
    return _mark_done(new, near & state.reached_pending, "reached")


def on_take_off_ended(state: MissionState, e: TakeOffEnded, now: float) -> tuple[MissionState, Out]:
    new = replace(state, taking_off=False, launch_reply=None)
    answer = state.launch_reply
    if e.error is None:
        return new, [answer] if answer is not None else []
    out: Out = [Log("error", f"take-off failed: {e.error} (the mission stays uploaded; send resume or start_mission)")]
    if answer is not None:
        out.append(Reply(answer.event_id, Result.FAILED,
                         f"the plan is uploaded, but the vehicle did not take off: {e.error}", answer.dropped))
    return replace(new, last_decision=f"take-off failed: {e.error}"), out


def on_mode_set(state: MissionState, m: ModeSet, now: float) -> tuple[MissionState, Out]:
    if m.error is None:
        out: Out = [Persist()] if m.mode == HOLD and state.paused else []
        return state, [*out, m.then] if m.then is not None else out
    new = state
    if m.undo_pause and state.paused:
        new = replace(state, paused=False)  # the pause did not take: the vehicle flies on
    return new, [Reply(m.event_id, Result.FAILED, m.error)] if m.event_id is not None else [
        Log("warning", f"{m.mode}: {m.error}")]


def on_fence_restored(state: MissionState, f: FenceRestored, now: float) -> tuple[MissionState, Out]:
    if f.error is not None:
        return state, [Log("warning", f"fence: could not add the zones back ({f.error}); trying again")]
    zones = ", ".join(sorted(state.withheld_fence))
    return replace(state, withheld_fence=frozenset()), [Log("info", f"fence: {zones} added back now that the "
                                                                    f"vehicle is clear")]
