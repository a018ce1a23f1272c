"""Replanning: a plan begun, planned, uploaded, confirmed or failed, and the modes it selects.

Every flight decision that follows a plan is made here: what is flown, what is answered, the
way home when no safe plan exists, the previous mission put back after a failed upload.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from umca.modules.contract import Result
from umca.modules.mission import MissionSpec, area_kind
from umca.modules.mission_control.assessment import beyond_reach, check_before_upload, current_plan_blocked
from umca.modules.mission_control.first_leg import flying_from, judge_first_leg, travel
from umca.modules.mission_control.messages import (
    CameraOff,
    GoHome,
    Log,
    MakePlan,
    Out,
    Persist,
    PlanJob,
    Planned,
    PublishPlan,
    Record,
    Replan,
    Reply,
    Restored,
    SelectMode,
    SetCurrentFailed,
    SetSpeed,
    TakeOff,
    UnderLock,
    Upload,
    Uploaded,
)
from umca.modules.mission_control.state import LAUNCHING_REASONS, RETURNING_NOTE, Flight, MissionState, home_only
from umca.modules.mission_control.torn import done_in_force, resume_item
from umca.modules.mission_schema import MissionError
from umca.modules.perception import Change, World, apply_change
from umca.modules.pilot_authority import HOLD, MISSION, RETURN
from umca.modules.planning import Plan, VehicleSituation
from umca.modules.state_estimation import VehicleState
from umca.modules.task_supervision import TaskSupervisor
from umca.modules.trajectory import renumber
from umca.modules.validation import ValidationError, validate_items


def go_home(state: MissionState, reason: str, event_id: str | None, vehicle: VehicleState, now: float,
            reply: tuple[str, str] | None) -> tuple[MissionState, Out]:
    """Home by a planned, zone-free route when one exists; hold otherwise (never a blind RTL
    through a known zone)."""
    if state.world is None:
        # No mission, no known zones: the autopilot's own return to launch.
        then = _home_reply(state, event_id, reply, "returning to launch") \
            if event_id is not None and reply is not None else None
        return select_mode(state, RETURN, event_id=event_id, then=then)
    world = state.world.with_dropped({**state.world.dropped,
                                      **{s: f"returned home: {reason}"
                                         for s in (*state.world.pending_targets(), *state.world.pending_areas())}})
    new = replace(state, returning=True, world=world)
    job = PlanJob(reason=f"return home: {reason}", event_id=event_id, event_type="return_home", received=now,
                  world=world, spec=home_only(world.spec),
                  situation=flying_from(state, vehicle), vehicle=vehicle, home=True, home_reply=reply)
    return new, [Persist(), MakePlan(job)]


def _home_reply(state: MissionState, event_id: str, reply: tuple[str, str], outcome: str) -> Reply:
    result, prefix = reply
    if result == Result.ACCEPTED and state.authority.pilot_has_control:
        outcome = f"{state.authority.describe()}: the way home is uploaded, not started"
    return Reply(event_id, Result(result), f"{prefix}; {outcome}" if prefix else outcome)


def _home_failed(state: MissionState, job: PlanJob, why: str) -> tuple[MissionState, Out]:
    then = _home_reply(state, job.event_id, job.home_reply, "holding position: no zone-free way home") \
        if job.event_id is not None and job.home_reply is not None else None
    new, out = select_mode(state, HOLD, event_id=job.event_id if then is not None else None, then=then)
    return new, [Log("warning", f"return home: no planned route ({why}); holding instead of a straight RTL"), *out]


def begin_replan(state: MissionState, target: World | Change | None, *, reason: str, event_id: str | None,
                 event_type: str | None, received: float, vehicle: VehicleState, geometry_changed: bool = False,
                 new_mission: bool = False) -> tuple[MissionState, Out]:
    """Plan: ``target`` is a new world, a change to the current one (EPM), or None (the current
    world). It is applied here, when the replan's turn has come, to the world as it is now."""
    if not state.linked:
        if event_id is not None:
            return state, [Reply(event_id, Result.FAILED, "no vehicle connected: cannot upload a plan")]
        return state, [Log("warning", f"{reason}: no vehicle connected: cannot upload a plan")]
    if isinstance(target, World):
        world = target
    elif state.world is None:
        return state, []
    elif target is None:
        world = state.world
    else:
        try:
            world, geometry = apply_change(state.world, target)
        except MissionError as exc:
            return state, [Reply(event_id, Result.REJECTED, str(exc))] if event_id is not None else []
        geometry_changed = geometry_changed or geometry
    # Stops the old plan has passed while this waited its turn are done.
    world = replace(world, done=world.done | done_in_force(state, new_mission))
    situation = replace(flying_from(state, vehicle), done_stops=world.done) if vehicle.in_air \
        else VehicleSituation(done_stops=world.done)
    # Returning home, every replan (a new zone, supervision, a restart) replans the way home.
    spec = home_only(world.spec) if state.returning else world.spec
    job = PlanJob(reason=reason, event_id=event_id, event_type=event_type, received=received, world=world,
                  spec=spec, situation=situation, vehicle=vehicle, geometry_changed=geometry_changed,
                  new_mission=new_mission)
    return state, [MakePlan(job)]


def on_planned(state: MissionState, p: Planned, now: float) -> tuple[MissionState, Out]:
    job = p.job
    if job.attempts_before and not job.home:
        return _on_planned_for_retry(state, p)
    if job.home:
        if p.plan is None:
            return _home_failed(state, job, p.failure or "no plan")
        try:
            check_before_upload(job.world.spec, p.plan)
        except ValidationError as exc:
            return _home_failed(state, job, f"pre-upload check: {exc}")
        return _upload(state, job, p.plan)
    if p.plan is None:
        return _no_safe_plan(state, job, p.failure or "no plan", [Record(job, "failed")], now)
    plan = p.plan
    beyond = None if state.returning else beyond_reach(state.settings, plan, job.world.spec, job.vehicle)
    out: Out = []
    if beyond is not None:
        out.append(Record(job, "beyond reach"))
        if job.event_id is None and job.situation.airborne:
            # Supervision's own replan: fly it; SAM sends the vehicle home when the pack demands.
            out.append(Log("warning", f"plan {job.reason}: {beyond} (flown: supervision returns home when needed)"))
        elif job.event_id is None:
            return state, [*out, Log("error", f"{job.reason}: {beyond}; not flown")]
        elif job.event_type == "add_no_fly_zone":
            return _no_safe_plan(state, job, beyond, out, now)  # the zone is real all the same
        else:
            return state, [*out, Reply(job.event_id, Result.REJECTED, f"{beyond}; nothing changed")]
    try:
        check_before_upload(job.world.spec, plan)
    except ValidationError as exc:
        # The independent check caught what the planner missed: never upload it.
        rejected = Record(job, "rejected by pre-upload check")
        return _no_safe_plan(state, job, f"pre-upload check: {exc}", [*out, rejected], now)
    new, upload = _upload(state, job, plan)
    return new, [*out, *upload]


def _on_planned_for_retry(state: MissionState, p: Planned) -> tuple[MissionState, Out]:
    """The plan for a retried upload: the event was judged (and within reach) at its first attempt;
    if no plan comes now, the upload has failed, and the previous mission is put back."""
    job = p.job
    why = f"planning it again from where the vehicle is: {p.failure or 'no plan'}"
    if p.plan is not None:
        try:
            check_before_upload(job.world.spec, p.plan)
        except ValidationError as exc:
            why = f"planning it again from where the vehicle is: pre-upload check: {exc}"
        else:
            return _upload(state, job, p.plan)
    assert state.plan is not None  # a retry follows an attempt in flight, with a plan in force
    return _upload_failed(state, Uploaded(job, state.plan, job.attempts_before, error=why, vehicle=job.vehicle))


def _upload(state: MissionState, job: PlanJob, plan: Plan) -> tuple[MissionState, Out]:
    items = plan.flight.items
    in_flight = job.situation.airborne
    resume = resume_item(items)
    # A zone the vehicle is inside stays out of the geofence until it has left: the autopilot's
    # breach action (hold) would otherwise pin it inside, fighting the way out.
    escaping = _escaping(plan)
    fence = tuple(i for i in plan.flight.fence if i.subject not in escaping)
    unconfirmed = (*state.unconfirmed, items) if in_flight and not state.atomic_upload else state.unconfirmed
    # The plan in force may be triggering the camera along a pass: off before the new one goes up.
    # Its passes turn it on where they start (the pass being flown is not done: flown again whole);
    # off after the upload would race the new plan's own trigger-on.
    camera: Out = [CameraOff()] if in_flight and _triggers_camera(state.plan) else []
    return replace(state, uploading=True, unconfirmed=unconfirmed, sending=items), [
        *camera, Upload(job, plan, items, fence, resume if in_flight else None, in_flight)]


def _triggers_camera(plan: Plan | None) -> bool:
    return plan is not None and any(p.coverage.trigger_m > 0 for p in plan.areas.values())


def on_uploaded(state: MissionState, u: Uploaded, now: float) -> tuple[MissionState, Out]:
    """The new plan is in force. The commands that cannot suspend (state, plan, reply) come first,
    those that wait on the vehicle (speed, mode, a follow-up replan) after the reply: a safety
    event that cancels them then finds the event answered, and the answer true."""
    if u.retry and u.cancelled_by is None and u.error is not None:
        return _plan_again_for_retry(state, u)
    if u.cancelled_by is not None or u.error is not None:
        return _upload_failed(state, u)
    new, skipped = _confirmed(state, u)
    new, vehicle_commands = _fly_the_new_plan(new, u.plan, u.job.situation.airborne)
    if u.job.home:
        return _home_uploaded(state, new, u, vehicle_commands)
    return _mission_uploaded(state, new, u, skipped, vehicle_commands, now)


def _escaping(plan: Plan) -> set[str]:
    """The zones the plan leaves by the shortest way (the vehicle is inside them)."""
    return set(plan.reach.escape.inside) if plan.reach.escape else set()


def _confirmed(state: MissionState, u: Uploaded) -> tuple[MissionState, bool]:
    """The state with ``u``'s plan in force, and whether the vehicle was resumed past the stops it
    did since planning (ArduPilot, at the transfer's end: :func:`resume_after_transfer`)."""
    job, plan = u.job, u.plan
    items = plan.flight.items
    new = replace(state, items=items, uploading=False, reported=False, plan=plan, unconfirmed=(),
                  sending=(), reached_pending=frozenset(), restore_failures=0,
                  visited=frozenset() if job.new_mission else state.visited,
                  mission_id=u.mission_id, generation=state.generation + u.attempts,
                  supervisor=TaskSupervisor(stalls=state.supervisor.stalls),
                  withheld_fence=frozenset(_escaping(plan) & {i.subject for i in plan.flight.fence}),
                  upload_travel_m=0.0)
    if not job.situation.airborne:
        return new, False
    skipped = u.resumed_at is not None and u.resumed_at != resume_item(items)
    # Confirmed in flight at its resume item (the agent waits for MISSION_CURRENT to name it):
    # the old plan's current item must not number the new plan's items.
    return replace(new, upload_travel_m=travel(job.vehicle, u.vehicle),
                   current_index=u.resumed_at if skipped else resume_item(items)), skipped


def _home_uploaded(state: MissionState, new: MissionState, u: Uploaded,
                   vehicle_commands: Out) -> tuple[MissionState, Out]:
    """The way home is in: answer whoever asked, and judge its first leg from where the vehicle is."""
    job = u.job
    out: Out = [PublishPlan()]
    if job.event_id is not None and job.home_reply is not None:
        out.append(_home_reply(new, job.event_id, job.home_reply, "returning home by a zone-free route"))
    again = GoHome(None, job.reason.removeprefix("return home: "), u.vehicle or job.vehicle)
    new, resume, replan = judge_first_leg(state, new, u, _escaping(u.plan), job.situation.airborne, again,
                                          "the way home")
    return new, [*out, *resume, *vehicle_commands, *replan]


def _mission_uploaded(state: MissionState, new: MissionState, u: Uploaded, skipped: bool, vehicle_commands: Out,
                      now: float) -> tuple[MissionState, Out]:
    """The mission's new plan is in: its world, the launch or the flight, the record, the answer, and
    its first leg (or a replan without the stops passed during the upload)."""
    job, plan = u.job, u.plan
    in_flight = job.situation.airborne
    new, passed, dropped = _world_after_upload(state, new, job, plan)
    new, launching, out = _flight_after_upload(state, new, job, in_flight)
    new = replace(new, last_replan_t=now)
    out += [Record(job, "replanned_with_drops" if dropped else "replanned"),
            Log("info", f"plan {new.generation} ({job.reason}): {len(plan.route.order)} stops "
                        f"{' '.join(plan.route.order)}, {plan.route.length_m:.0f} m"),
            PublishPlan()]  # the plan first: whoever gets the reply finds the retained plan current
    new, answer = _answer_upload(state, new, job, in_flight, launching, dropped)
    out += answer
    if skipped:
        # Resumed past the passed stops: the plan's first leg is no longer the one flown.
        judged, resume, replan = replace(new, first_leg_replans=0), [], []
    else:
        from_here = Replan("first leg from the vehicle's position", None, now, u.vehicle or job.vehicle)
        judged, resume, replan = judge_first_leg(state, new, u, _escaping(plan), in_flight, from_here, "the mission")
    out += [*resume, *vehicle_commands]
    if (passed or skipped) and in_flight:
        # Replanned without them from where the vehicle is: that plan's first leg is judged then.
        out += [Log("warning", f"{', '.join(passed) or 'stops'} passed during the upload: replanning without them"
                               + (f" (resumed at item {u.resumed_at}, past them)" if skipped else "")),
                UnderLock(Replan("stops passed during the upload", None, now, u.vehicle or job.vehicle))]
        return replace(judged, first_leg_replans=state.first_leg_replans), out
    return judged, [*out, *replan]


def _world_after_upload(state: MissionState, new: MissionState, job: PlanJob,
                        plan: Plan) -> tuple[MissionState, list[str], dict[str, str]]:
    """The job's world in force, the stops the old mission passed while this one was uploaded done
    (they must not be flown again): the state, those of them the plan flies, the targets left out."""
    during = done_in_force(state, job.new_mission) - job.world.done
    world = replace(job.world, done=job.world.done | during) if during else job.world
    flown_by_plan = set(plan.route.order) | {pid for p in plan.areas.values() for pid in p.pass_ids}
    passed = sorted(during & flown_by_plan)
    dropped = {k: v for k, v in plan.dropped.items() if k not in world.done}
    if new.returning:
        # The way home is flown; every target waits (the reply must not claim them kept).
        dropped = world.waiting_home(RETURNING_NOTE)
    world = world.with_dropped(dropped) if dropped != dict(world.dropped) else world
    return replace(new, world=world), passed, dropped


def _flight_after_upload(state: MissionState, new: MissionState, job: PlanJob,
                         in_flight: bool) -> tuple[MissionState, bool, Out]:
    """On the ground a start (or a resume, a restart, a mission not flown yet) takes off; a vehicle
    landed after flying stays down; in flight the mission flies on. The state, whether it launches,
    and the commands."""
    launching = not in_flight and (job.new_mission or job.reason in LAUNCHING_REASONS
                                   or state.flight in (Flight.IDLE, Flight.PLANNED))
    if launching:
        new, launch = _launch(replace(new, flight=Flight.PLANNED), job.world.spec.cruise_altitude_m)
        return new, True, [Persist(), *launch]
    if not in_flight:
        # Landed after flying: only start_mission or resume may take off again.
        return new, False, [Log("warning", f"plan {job.reason}: the vehicle has landed; uploaded, not launched"),
                            Persist()]
    return replace(new, flight=Flight.AIRBORNE), False, [Persist()]


def _answer_upload(state: MissionState, new: MissionState, job: PlanJob, in_flight: bool, launching: bool,
                   dropped: Mapping[str, str]) -> tuple[MissionState, Out]:
    """The event's answer: now, or for a launch once the vehicle has taken the mission (or has not)."""
    if job.event_id is None:
        return new, []
    lost = area_losses(new.plan) if new.plan is not None else ""
    replanned = Reply(job.event_id, Result.REPLANNED_WITH_DROPS if dropped else Result.REPLANNED,
                      reason=lost or None, dropped=dropped)
    if in_flight and new.authority.pilot_has_control:
        # Uploaded, so a pilot who hands back finds it current; not started: not our mode to choose.
        left_out = f"; left out: {', '.join(sorted(dropped))}" if dropped else ""
        return new, [Reply(job.event_id, Result.ACCEPTED,
                           f"{new.authority.describe()}: plan uploaded, not started{left_out}")]
    if launching:
        # An operator must not read "replanned" for a vehicle that never leaves the ground (issue 18);
        # an earlier start's answer goes now: its plan was uploaded, then replaced.
        earlier: Out = [state.launch_reply] if state.launch_reply is not None else []
        return replace(new, launch_reply=replanned), earlier
    return new, [replanned]


def area_losses(plan: Plan) -> str:
    """What of its areas this plan newly gives up (a zone over the part not yet flown), for the reply."""
    parts = []
    for p in plan.areas.values():
        if p.newly_lost_m2 > 0 and p.coverage.area_m2 > 0:
            share = 100.0 * p.newly_lost_m2 / p.coverage.area_m2
            parts.append(f"{area_kind(p.area)} {p.area.id}: {share:.1f} % of the area lost to "
                         f"{', '.join(sorted(p.newly_lost_by))}")
    return "; ".join(parts)


def _plan_again_for_retry(state: MissionState, u: Uploaded) -> tuple[MissionState, Out]:
    """An attempt in flight failed and another is due: planned again from where the vehicle is now,
    without the stops it has done meanwhile. The plan of the failed attempt was made from where the
    vehicle was seconds ago; flown now, it would turn back (and service stops twice)."""
    job = u.job
    vehicle = u.vehicle or job.vehicle
    done = job.world.done | done_in_force(state, job.new_mission)
    world = replace(job.world, done=done)
    situation = replace(flying_from(state, vehicle), done_stops=done)
    again = replace(job, world=world, situation=situation, vehicle=vehicle, attempts_before=u.attempts)
    return replace(state, uploading=False, sending=()), [
        Log("info", f"plan {job.reason}: planned again from where the vehicle is for upload attempt "
                    f"{u.attempts + 1}"), MakePlan(again)]


RESTORE_REPLANS = 2  # failed restores in a row answered by a fresh plan; after that the vehicle holds


def on_restored(state: MissionState, r: Restored, now: float) -> tuple[MissionState, Out]:
    """Confirmed: the vehicle holds the previous mission again, whole, numbered as it was. Failed: it
    may hold a torn mix that nobody planned (ArduPilot writes uploads in place), so it must not fly
    on in it: hold where the agent has control, and plan again from there (a whole new upload; its
    confirmation selects the mission again), at most ``RESTORE_REPLANS`` times in a row, then hold
    for the operator. A pilot's mode is left alone; on the ground nothing flies."""
    if r.error is None:
        return replace(state, unconfirmed=(), reached_pending=frozenset(), restore_failures=0), []
    failures = state.restore_failures + 1
    new = replace(state, restore_failures=failures)
    what = f"the previous mission could not be put back ({r.error}): the vehicle may hold a torn mission"
    if state.authority.pilot_has_control or not state.in_air:
        why = state.authority.describe() if state.authority.pilot_has_control else "on the ground"
        return replace(new, last_decision=f"restore failed: {r.error}"), [Log("error", f"{what}; {why}")]
    new, hold = select_mode(replace(new, last_decision=f"hold: restore failed: {r.error}"), HOLD)
    if failures > RESTORE_REPLANS or r.vehicle is None or state.world is None:
        return new, [Log("error", f"{what}; holding for the operator ({failures} restores failed)"), *hold]
    return new, [Log("error", f"{what}; holding and planning again from where it is"), *hold,
                 UnderLock(Replan("restore failed", None, now, r.vehicle))]


def on_set_current_failed(state: MissionState, e: SetCurrentFailed, now: float) -> tuple[MissionState, Out]:
    """The autopilot turns back for the lead-in's first item: plan again from where the vehicle is."""
    if e.generation != state.generation or not state.in_air or state.authority.pilot_has_control:
        return state, []  # another plan (or the pilot) flies by now
    return state, [Log("warning", f"the autopilot did not resume at the lead-in item ahead ({e.error}); "
                                  f"replanning from where the vehicle is"),
                   UnderLock(Replan("first leg from the vehicle's position", None, now, e.vehicle))]


def _fly_the_new_plan(state: MissionState, plan: Plan, in_flight: bool) -> tuple[MissionState, Out]:
    """In flight: the plan's speed (the DO_CHANGE_SPEED the in-flight upload skips), and the
    mission mode again if the agent itself held for want of a safe plan."""
    if not in_flight or state.authority.pilot_has_control:
        return state, []
    # ArduPilot refuses the speed command outside AUTO/GUIDED: not fatal, the mission has its own.
    out: Out = [SetSpeed(plan.spec.cruise_speed_m_s)]
    if not state.paused and state.authority.commanded == HOLD:
        # A hold the agent did not select is the pilot's or a failsafe's: never overridden.
        state, select = select_mode(state, MISSION)
        out += select
    return state, out


def _upload_failed(state: MissionState, u: Uploaded) -> tuple[MissionState, Out]:
    """Nothing new was confirmed: progress keeps following the previous mission's items."""
    job = u.job
    new = replace(state, uploading=False, sending=())
    out: Out = []
    if u.cancelled_by is not None and job.event_id is not None:
        out.append(Reply(job.event_id, Result.FAILED,
                         f"superseded by {u.cancelled_by}: the replan was cancelled, nothing changed"))
    if u.cancelled_by is not None and not u.restore_after_cancel:
        # The safety command that cancelled it sets what the vehicle flies now (a hold, the way
        # home); restoring the old mission here would race it.
        return new, out
    # PX4 swapped to the new mission at its ack: what it holds is no longer the plan in force.
    in_flight = job.situation.airborne
    if new.items and new.plan is not None and (not new.atomic_upload or (u.replaced and in_flight)):
        # ArduPilot may now hold a torn mission, PX4 one it found not valid (it loiters): put the
        # previous one back, if still safe, checked from where the vehicle is now.
        new, restore = _restore_previous(new, job.world.spec, u.vehicle or job.vehicle)
        out += restore
    if u.cancelled_by is not None:
        return new, out
    error = f"upload failed after {u.attempts} attempts: {u.error}"
    if job.home:
        new, held = _home_failed(new, job, error)
        return new, [*out, *held]
    if job.event_id is not None:
        out.append(Reply(job.event_id, Result.FAILED, error))
    else:
        out.append(Log("warning", f"{job.reason}: {error}"))
    return new, out


def _restore_previous(state: MissionState, world_spec: MissionSpec, vehicle: VehicleState) -> tuple[MissionState, Out]:
    """Continue the previous mission where the vehicle was, checked from its position onwards."""
    assert state.plan is not None
    items = state.items
    resume = state.supervisor.current_index or 0
    resume = next((k for k in range(resume, len(items)) if items[k].is_navigation), resume)
    ahead = renumber(items[resume:])
    escaping = state.plan.reach.escape.inside if state.plan.reach.escape else ()
    try:
        if vehicle.position is None or not ahead:
            raise ValidationError(["the vehicle's position is unknown"])
        validate_items(world_spec, ahead, start=vehicle.position, on_ground=False, pending_targets=[],
                       escaping=escaping)
    except ValidationError as exc:
        new, out = select_mode(state, HOLD)
        return new, [Log("error", f"upload failed and the previous mission is no longer safe ({exc}): holding"),
                     *out]
    fence = tuple(i for i in state.plan.flight.fence if i.subject not in state.withheld_fence)
    return state, [Upload(None, state.plan, items, fence, resume, True, restore=True)]


def _no_safe_plan(state: MissionState, job: PlanJob, reason: str, out: Out, now: float) -> tuple[MissionState, Out]:
    """No safe plan: keep the old one only if it is still safe; otherwise hold or go home."""
    out = [*out, Log("error", f"no safe plan: {reason}")]
    if job.new_mission:
        # A new mission that cannot be flown changes nothing: the current one stays in force.
        return state, [*out, Reply(job.event_id, Result.FAILED, reason)] if job.event_id is not None else out
    # A change takes effect even so (a zone is real even if we cannot route around it), so that
    # supervision and any way home see it.
    new = replace(state, world=job.world)
    current_unsafe = new.plan is not None and current_plan_blocked(new, job.world.spec, job.vehicle)
    if current_unsafe and new.linked and job.vehicle.in_air:
        if new.settings.no_safe_plan == "return_home":
            answer = (str(Result.FAILED), reason) if job.event_id is not None else None
            new, home = go_home(new, reason, job.event_id, job.vehicle, now, answer)
            return new, [*out, *home]
        suffix = "holding position" if not new.authority.pilot_has_control \
            else f"{new.authority.describe()}: not commanding a hold"
        reply = Reply(job.event_id, Result.FAILED, f"{reason}; {suffix}") if job.event_id is not None else None
        new, select = select_mode(new, HOLD, event_id=job.event_id, then=reply)
        return new, [*out, Persist(), *select]
    out.append(Persist())
    if job.event_id is not None:
        suffix = "; the current mission is still safe and continues" if new.plan is not None else ""
        out.append(Reply(job.event_id, Result.FAILED, reason + suffix))
    return new, out


def _launch(state: MissionState, altitude_m: float) -> tuple[MissionState, Out]:
    """Take off in the background (a climb may take a while; a pause meanwhile is handled at once)."""
    if state.taking_off:
        return state, []  # already climbing: it starts whatever mission is uploaded by then
    return replace(state, taking_off=True, authority=state.authority.commanding(MISSION)), [TakeOff(altitude_m)]


def select_mode(state: MissionState, mode: str, *, event_id: str | None = None,
                then: Reply | None = None) -> tuple[MissionState, Out]:
    """Select ``mode`` only while the agent has control: a mode somebody else chose is never overridden."""
    if state.authority.pilot_has_control:
        out: Out = [Log("info", f"not selecting {mode}: {state.authority.describe()}")]
        if then is not None:
            out.append(then)
        return state, out
    return replace(state, authority=state.authority.commanding(mode)), [SelectMode(mode, event_id, then)]
