"""Handlers of the operator's events (and of the agent's start): start, change, pause, resume, home.
"""

from __future__ import annotations

from dataclasses import replace

from umca.modules.contract import Result
from umca.modules.mission_control.messages import (
    CancelReplan,
    ChangeGoals,
    GoHome,
    Log,
    Out,
    Pause,
    Persist,
    Ready,
    Replan,
    Reply,
    Restore,
    Resume,
    ReturnHome,
    SelectMode,
    StartMission,
    UnderLock,
)
from umca.modules.mission_control.replanning import begin_replan, go_home, select_mode
from umca.modules.mission_control.state import RETURNING_NOTE, Flight, MissionState
from umca.modules.mission_schema import MissionError, parse_mission
from umca.modules.perception import World, apply_change
from umca.modules.pilot_authority import HOLD, MISSION, Authority
from umca.modules.planning import is_pass_of


def on_restore(state: MissionState, r: Restore, now: float) -> tuple[MissionState, Out]:
    """``--mission`` (as in a systemd unit) names the mission to fly once: if the saved state came
    from the same file content, the state wins (resume it, or nothing if it was finished); a
    different file is a new mission."""
    fresh = replace(state, pending_start=r.mission, source=r.digest)
    saved = r.saved
    if saved is None:
        return fresh, []
    same_source = r.digest is not None and saved.get("source") == r.digest
    if r.mission is not None and not same_source:
        return fresh, []  # a different mission was asked for: it replaces the saved one
    if saved.get("phase") in ("idle", "finished"):
        if same_source:
            name = (saved.get("mission") or {}).get("name")
            return replace(fresh, pending_start=None), [
                Log("info", f"state: mission {name!r} was already flown; send start_mission to fly it again")]
        return fresh, []
    try:
        spec = parse_mission(saved["mission"])
        flight = Flight(saved["phase"])
    except (MissionError, KeyError, ValueError, TypeError) as exc:
        return fresh, [Log("error", f"state: saved mission unusable ({exc}); ignored")]
    known = {*spec.stop_ids(), *spec.area_ids()}
    done = frozenset(s for s in saved.get("done", []) if s in known or is_pass_of(s, spec.area_ids()))
    paused = bool(saved.get("paused", False))
    restored = replace(fresh, world=World(spec, done, dict(saved.get("dropped", {}))), flight=flight,
                       returning=bool(saved.get("returning_home", False)), paused=paused,
                       # the hold it finds is the operator's pause, so ours
                       authority=Authority(commanded=HOLD) if paused else state.authority,
                       source=saved.get("source"), pending_start=None)
    return restored, [Log("info", f"state: resuming mission {spec.name!r} ({flight}), {len(done)} stops done")]


def on_ready(state: MissionState, r: Ready, now: float) -> tuple[MissionState, Out]:
    if state.pending_start is not None:
        return on_start(replace(state, pending_start=None),
                         StartMission(None, state.pending_start, now, r.vehicle), now)
    if state.world is None:
        return state, []
    if state.flight is Flight.AIRBORNE and not r.vehicle.in_air:
        return state, [Log("warning", "resume: the mission was airborne but the vehicle is on the ground; "
                                      "waiting for a resume or start_mission event (no automatic second take-off)")]
    return begin_replan(state, None, reason="restart", event_id=None, event_type=None, received=now,
                        vehicle=r.vehicle, geometry_changed=True)


def on_start(state: MissionState, e: StartMission, now: float) -> tuple[MissionState, Out]:
    new = replace(state, returning=False, source=state.source if e.event_id is None else None)
    return begin_replan(new, World(e.spec), reason="start_mission", event_id=e.event_id, event_type="start_mission",
                        received=e.received, vehicle=e.vehicle, geometry_changed=True, new_mission=True)


def on_change(state: MissionState, e: ChangeGoals, now: float) -> tuple[MissionState, Out]:
    world = state.world
    if world is None:
        return state, [Reply(e.event_id, Result.REJECTED, "no mission loaded (send start_mission first)")]
    if state.flight is Flight.FINISHED and not e.vehicle.in_air:
        # Changing a flown mission must not launch the vehicle again by surprise.
        return state, [Reply(e.event_id, Result.REJECTED,
                             f"mission {world.spec.name!r} is finished; send start_mission for a new flight")]
    if state.flight is Flight.AIRBORNE and not e.vehicle.in_air:
        # Landed mid-mission (returned home, a pilot landed it): a change must not take off again.
        return state, [Reply(e.event_id, Result.REJECTED,
                             "the vehicle has landed; send resume to fly the rest of the mission, "
                             "or start_mission for a new one")]
    if state.returning and not e.zone_change:
        return _record_while_returning(state, e)
    if not state.settings.replanning:
        return state, [Reply(e.event_id, Result.REJECTED,
                             f"fixed plan: agent.replanning is false, {e.event_type} is not replanned")]
    return begin_replan(state, e.change, reason=e.event_type, event_id=e.event_id, event_type=e.event_type,
                        received=e.received, vehicle=e.vehicle)


def _record_while_returning(state: MissionState, e: ChangeGoals) -> tuple[MissionState, Out]:
    """Returning home, a change of goals does not alter the way home: it is kept in the world (a
    later resume flies it) without a replan or an upload."""
    assert state.world is not None
    try:
        world, _ = apply_change(state.world, e.change)
    except MissionError as exc:
        return state, [Reply(e.event_id, Result.REJECTED, str(exc))]
    waiting = world.waiting_home(RETURNING_NOTE)
    return replace(state, world=world.with_dropped(waiting)), [
        Persist(), Reply(e.event_id, Result.ACCEPTED, "returning home: recorded, not flown; send resume to fly it")]


def on_pause(state: MissionState, e: Pause, now: float) -> tuple[MissionState, Out]:
    out: Out = [CancelReplan("pause")]
    if not state.linked:
        return state, [*out, Reply(e.event_id, Result.FAILED, "no vehicle connected")]
    if state.authority.pilot_has_control:
        return state, [*out, Reply(e.event_id, Result.REJECTED,
                                   f"{state.authority.describe()}: the agent does not command modes; "
                                   f"send resume to take control back")]
    # Paused first: an upload finishing meanwhile must not resume the mission.
    new = replace(state, paused=True, authority=state.authority.commanding(HOLD))
    return new, [*out, SelectMode(HOLD, e.event_id, then=Reply(e.event_id, Result.ACCEPTED),
                                  undo_pause=not state.paused)]


def on_resume(state: MissionState, e: Resume, now: float) -> tuple[MissionState, Out]:
    if not state.linked:
        return state, [Reply(e.event_id, Result.FAILED, "no vehicle connected")]
    out: Out = []
    if state.authority.pilot_has_control:
        out.append(Log("warning", f"resume: the operator takes control back from the pilot "
                                  f"({state.authority.shown_mode})"))
    new = replace(state, paused=False, authority=state.authority.take_back(now))
    out.append(Persist())
    if new.returning and new.world is not None:
        # Resume after a return home: back to the remaining goals.
        new = replace(new, returning=False, world=new.world.with_dropped({}))
        return new, [*out, UnderLock(Replan("resume", e.event_id, now, e.vehicle))]
    if new.world is not None and new.flight is Flight.AIRBORNE and not e.vehicle.in_air:
        return new, [*out, UnderLock(Replan("resume", e.event_id, now, e.vehicle))]
    new, select = select_mode(new, MISSION, event_id=e.event_id, then=Reply(e.event_id, Result.ACCEPTED))
    return new, [*out, *select]


def on_return_home(state: MissionState, e: ReturnHome, now: float) -> tuple[MissionState, Out]:
    out: Out = [CancelReplan("return_home")]
    if not state.linked:
        return state, [*out, Reply(e.event_id, Result.FAILED, "no vehicle connected")]
    if not e.vehicle.in_air:
        return state, [*out, Reply(e.event_id, Result.REJECTED, "the vehicle is on the ground")]
    return state, [*out, UnderLock(GoHome(e.event_id, "operator request", e.vehicle))]


def on_go_home(state: MissionState, e: GoHome, now: float) -> tuple[MissionState, Out]:
    reply = (str(Result.ACCEPTED), "") if e.event_id is not None else None
    return go_home(state, e.reason, e.event_id, e.vehicle, now, reply)


def on_replan(state: MissionState, e: Replan, now: float) -> tuple[MissionState, Out]:
    return begin_replan(state, None, reason=e.reason, event_id=e.event_id, event_type=e.event_id and "resume",
                        received=e.received, vehicle=e.vehicle)
