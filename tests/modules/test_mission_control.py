"""Mission control, table-driven: every phase against the inputs that matter, without a vehicle.

Each test builds a state, feeds one input to ``step`` and checks the state after it and the
commands (values) the shell would carry out. No simulator, no broker, no clock.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import pytest
from chain_helpers import load_domain
from hypothesis import given, settings
from hypothesis import strategies as st

from umca.modules import mission_control as mc
from umca.modules.contract import Result
from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, Target, Waypoint
from umca.modules.mission_control import first_leg
from umca.modules.mission_schema import mission_to_dict
from umca.modules.perception import AddTarget, AddZone, RemoveTarget, World
from umca.modules.pilot_authority import HOLD, MISSION, RETURN, Authority, Control
from umca.modules.planning import Plan, VehicleSituation, plan_mission
from umca.modules.state_estimation import VehicleState
from umca.modules.task_supervision import TaskSupervisor, done_stops
from umca.modules.trajectory import ItemRole

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
SPEC = MissionSpec(origin=ORIGIN, waypoints=(Waypoint("W1", (100.0, 0.0)), Waypoint("W2", (100.0, 100.0))),
                   targets=(Target("T1", (0.0, 100.0), "photo"),))
DOMAIN = load_domain()
NOW = 100.0


def vehicle(*, in_air: bool = True, at: tuple[float, float] | None = (50.0, 0.0), battery: float | None = 0.9,
            mode: str = MISSION, stale: bool = False) -> VehicleState:
    return VehicleState(t_s=NOW, position=at, altitude_m=30.0 if in_air else 0.0, velocity=(0.0, 0.0), climb_m_s=0.0,
                        position_sigma_m=1.0, battery_fraction=battery, battery_drain_per_s=0.0, armed=in_air,
                        in_air=in_air, mode=mode, mission_seq=None, position_stale=stale, battery_stale=stale,
                        link_stale=stale)


def plan_of(spec: MissionSpec = SPEC, *, airborne: bool = False, at: tuple[float, float] = (50.0, 0.0),
            done: frozenset[str] = frozenset()) -> Plan:
    situation = VehicleSituation(position=at if airborne else None, airborne=airborne, done_stops=done)
    return plan_mission(spec, DOMAIN, situation)


GROUND_PLAN = plan_of()
AIR_PLAN = plan_of(airborne=True)


def flying(**kw: Any) -> mc.MissionState:
    """Airborne on the mission, upload confirmed, the agent in control."""
    base: dict[str, Any] = dict(world=World(SPEC), flight=mc.Flight.AIRBORNE, linked=True, in_air=True, armed=True,
                                plan=AIR_PLAN, items=AIR_PLAN.flight.items, reported=True, current_index=1,
                                authority=Authority(commanded=MISSION, mode=MISSION), generation=3)
    base.update(kw)
    return mc.MissionState(**base)


def been_at(state: mc.MissionState, *stops: str) -> mc.MissionState:
    """The vehicle's track came within reach of ``stops`` (what every "done" needs besides a report)."""
    assert state.world is not None
    positions = {w.id: w.at for w in state.world.spec.waypoints} | {t.id: t.at for t in state.world.spec.targets}
    return replace(state, visited=state.visited | {(s, positions[s]) for s in stops})


def on_ground(**kw: Any) -> mc.MissionState:
    base: dict[str, Any] = dict(linked=True)
    base.update(kw)
    return mc.MissionState(**base)


def pilot() -> Authority:
    return Authority(control=Control.PILOT, commanded=MISSION, mode=HOLD, mode_name="LOITER")


def kinds(commands: list[mc.Command]) -> list[str]:
    return [type(c).__name__ for c in commands]


def replies(commands: list[mc.Command]) -> list[mc.Reply]:
    out = [c for c in commands if isinstance(c, mc.Reply)]
    for c in commands:  # replies waiting on a mode command count too
        if isinstance(c, mc.SelectMode) and c.then is not None:
            out.append(c.then)
    return out


def only(commands: list[mc.Command], kind: type) -> Any:
    found = [c for c in commands if isinstance(c, kind)]
    assert len(found) == 1, kinds(commands)
    return found[0]


# -- the phase -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("state", "phase"), [
    (mc.MissionState(), mc.Phase.IDLE),
    (on_ground(world=World(SPEC), flight=mc.Flight.PLANNED), mc.Phase.PLANNED),
    (on_ground(world=World(SPEC), flight=mc.Flight.PLANNED, taking_off=True), mc.Phase.TAKING_OFF),
    (flying(), mc.Phase.FLYING),
    (flying(paused=True), mc.Phase.PAUSED),
    (flying(returning=True), mc.Phase.RETURNING),
    (flying(current_index=len(AIR_PLAN.flight.items) - 1,
            supervisor=TaskSupervisor(current_index=len(AIR_PLAN.flight.items) - 1)), mc.Phase.LANDING),
    (flying(in_air=False), mc.Phase.LANDED),
    (flying(authority=pilot()), mc.Phase.PILOT),
    (flying(flight=mc.Flight.FINISHED, in_air=False), mc.Phase.FINISHED),
])
def test_the_phase_follows_from_the_facts(state: mc.MissionState, phase: mc.Phase) -> None:
    assert state.phase is phase


# -- telemetry -------------------------------------------------------------------------------------


def test_leaving_the_ground_after_an_upload_makes_the_flight_airborne() -> None:
    state = on_ground(world=World(SPEC), flight=mc.Flight.PLANNED, taking_off=True,
                      authority=Authority(commanded=MISSION))
    new, out = mc.step(state, mc.Status(armed=True, in_air=True, mode="takeoff"), NOW)
    assert new.flight is mc.Flight.AIRBORNE and mc.Persist() in out
    assert new.authority.control is Control.AGENT  # the climb's own modes are no takeover


def test_landing_after_a_return_home_finishes_the_flight() -> None:
    new, out = mc.step(flying(returning=True), mc.Status(armed=False, in_air=False, mode="land", was_in_air=True), NOW)
    assert new.flight is mc.Flight.FINISHED and mc.Persist() in out


def test_landing_mid_mission_is_not_finishing_it() -> None:
    state = flying(authority=Authority(commanded=MISSION, mode=MISSION))
    new, _ = mc.step(state, mc.Status(armed=False, in_air=False, mode="land", was_in_air=True), NOW)
    assert new.flight is mc.Flight.AIRBORNE and new.phase is mc.Phase.LANDED


def test_landing_with_every_stop_flown_finishes_without_a_completion_report() -> None:
    """PX4 shows MISSION_STATE_COMPLETE only between the landing and the disarm, then resets its
    mission (navigator); on a lossy link those reports can all be lost: the landing with nothing
    left to fly is the end of the mission."""
    state = flying(world=World(SPEC, done=frozenset({"W1", "W2"}), dropped={"T1": "unreachable"}))
    new, out = mc.step(state, mc.Status(armed=True, in_air=False, mode="land", was_in_air=True), NOW)
    assert new.flight is mc.Flight.FINISHED and mc.Persist() in out
    assert any("no completion report" in c.message for c in out if isinstance(c, mc.Log))
    # one stop still to fly: a landing is not the end (test_landing_mid_mission_is_not_finishing_it)
    state = flying(world=World(SPEC, done=frozenset({"W1", "W2"})))
    new, _ = mc.step(state, mc.Status(armed=True, in_air=False, mode="land", was_in_air=True), NOW)
    assert new.flight is mc.Flight.AIRBORNE


@pytest.mark.parametrize("mode", [HOLD, "posctl", "altctl", "manual", RETURN, "land", "offboard"])
def test_a_mode_the_agent_did_not_select_hands_control_to_the_pilot_and_cancels_the_replan(mode: str) -> None:
    new, out = mc.step(flying(), mc.Status(armed=True, in_air=True, mode=mode, mode_name="X"), NOW)
    assert new.phase is mc.Phase.PILOT
    assert isinstance(out[-1], mc.CancelReplan)


def test_the_mission_restarted_by_someone_else_ends_the_pause() -> None:
    state = flying(paused=True, authority=Authority(commanded=HOLD, mode=HOLD))
    new, out = mc.step(state, mc.Status(armed=True, in_air=True, mode=MISSION), NOW)
    assert not new.paused and new.authority.control is Control.AGENT
    assert "Log" in kinds(out)


def test_the_agents_own_hold_is_no_takeover() -> None:
    state = flying(paused=True, authority=Authority(commanded=HOLD, mode=MISSION))
    new, out = mc.step(state, mc.Status(armed=True, in_air=True, mode=HOLD), NOW)
    assert new.authority.control is Control.AGENT and not any(isinstance(c, mc.CancelReplan) for c in out)


def test_progress_of_an_unconfirmed_upload_marks_nothing_done() -> None:
    state = flying(uploading=True, reported=False)
    new, out = mc.step(state, mc.Progress(index=len(AIR_PLAN.flight.items) - 1, complete=True, t_vehicle=1.0), NOW)
    assert new.world == state.world and out == [] and new.flight is mc.Flight.AIRBORNE
    assert not new.reported  # SAM must not judge the old plan's index against the new route


def test_progress_past_a_stop_the_track_was_at_marks_it_done_and_completion_finishes() -> None:
    items = AIR_PLAN.flight.items
    state = been_at(flying(), "W1", "W2", "T1")
    new, out = mc.step(state, mc.Progress(index=len(items) - 1, complete=False, t_vehicle=1.0), NOW)
    assert new.world is not None and {"W1", "W2"} <= new.world.done
    assert mc.Persist() in out and new.supervisor.current_index == len(items) - 1
    new, out = mc.step(new, mc.Progress(index=len(items) - 1, complete=True, t_vehicle=2.0), NOW)
    assert new.flight is mc.Flight.FINISHED and new.world is not None and set(new.world.done) == {"W1", "W2", "T1"}


# -- operator: pause / resume / return home --------------------------------------------------------


@pytest.mark.parametrize("state", [flying(), flying(returning=True),
                                   flying(taking_off=True, flight=mc.Flight.PLANNED)],
                         ids=["flying", "returning", "climbing"])
def test_pause_cancels_any_replan_and_holds(state: mc.MissionState) -> None:
    new, out = mc.step(state, mc.Pause("p1"), NOW)
    assert isinstance(out[0], mc.CancelReplan)  # first: nothing in progress may resume the mission
    select = only(out, mc.SelectMode)
    assert select.mode == HOLD and select.then == mc.Reply("p1", Result.ACCEPTED)
    assert new.paused and not new.may_start_mission()  # a climb in progress stops at altitude


def test_pause_while_a_pilot_has_control_is_refused() -> None:
    new, out = mc.step(flying(authority=pilot()), mc.Pause("p1"), NOW)
    (reply,) = replies(out)
    assert reply.result is Result.REJECTED and "pilot has control (LOITER)" in (reply.reason or "")
    assert not new.paused and not any(isinstance(c, mc.SelectMode) for c in out)


def test_pause_without_a_vehicle_fails() -> None:
    _, out = mc.step(flying(linked=False), mc.Pause("p1"), NOW)
    assert replies(out) == [mc.Reply("p1", Result.FAILED, "no vehicle connected")]


def refused(select: mc.SelectMode, error: str = "hold refused") -> mc.ModeSet:
    return mc.ModeSet(select.mode, select.event_id, error, select.then, select.undo_pause)


def test_a_hold_the_vehicle_refused_leaves_the_mission_flying() -> None:
    state, out = mc.step(flying(), mc.Pause("p1"), NOW)
    new, out = mc.step(state, refused(only(out, mc.SelectMode)), NOW)
    assert not new.paused and replies(out) == [mc.Reply("p1", Result.FAILED, "hold refused")]


def test_a_second_pause_whose_hold_is_refused_leaves_the_first_pause_standing() -> None:
    state, out = mc.step(flying(paused=True, authority=Authority(commanded=HOLD, mode=HOLD)), mc.Pause("p2"), NOW)
    new, out = mc.step(state, refused(only(out, mc.SelectMode)), NOW)
    assert new.paused and replies(out)[0].result is Result.FAILED


def test_landing_home_finishes_on_the_in_air_report_alone() -> None:
    # MAVSDK reports in-air and armed separately: the landing report still says armed.
    new, _ = mc.step(flying(returning=True), mc.Status(armed=True, in_air=False, mode="land", was_in_air=True), NOW)
    assert new.flight is mc.Flight.FINISHED
    # ... and a report that changes nothing in the air finishes nothing.
    new, _ = mc.step(flying(returning=True), mc.Status(armed=True, in_air=True, mode=MISSION, was_in_air=True), NOW)
    assert new.flight is mc.Flight.AIRBORNE


def test_return_home_without_a_mission_is_answered_by_the_rtl_commands_outcome() -> None:
    state = flying(world=None, plan=None, items=())
    _, out = mc.step(state, mc.GoHome("h1", "operator request", vehicle()), NOW)
    select = only(out, mc.SelectMode)
    assert select.mode == RETURN and select.event_id == "h1" and not replies([c for c in out if c is not select])
    _, out = mc.step(state, refused(select, "RTL refused"), NOW)
    assert replies(out) == [mc.Reply("h1", Result.FAILED, "RTL refused")]


def test_no_way_home_and_a_refused_hold_is_answered_failed() -> None:
    state, out = mc.step(flying(), mc.GoHome("h1", "operator request", vehicle()), NOW)
    state, out = mc.step(state, mc.Planned(only(out, mc.MakePlan).job, None, "home is inside zone Z"), NOW)
    _, out = mc.step(state, refused(only(out, mc.SelectMode)), NOW)
    assert replies(out) == [mc.Reply("h1", Result.FAILED, "hold refused")]


def test_a_pilot_takeover_cancels_the_replan_and_the_torn_mission_is_put_back() -> None:
    _new, out = mc.step(flying(atomic_upload=False), mc.Status(armed=True, in_air=True, mode="posctl"), NOW)
    cancel = only(out, mc.CancelReplan)
    assert cancel.restore
    state, job, plan = replan(replace(flying(atomic_upload=False), uploading=True))
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, cancelled_by="pilot", restore_after_cancel=True,
                                        vehicle=vehicle()), NOW)
    assert only(out, mc.Upload).restore and "superseded by pilot" in (replies(out)[0].reason or "")


def test_a_pilot_takeover_on_the_way_home_does_not_cancel_its_upload() -> None:
    _, out = mc.step(flying(returning=True), mc.Status(armed=True, in_air=True, mode="posctl"), NOW)
    assert not any(isinstance(c, mc.CancelReplan) for c in out)


def test_the_reply_goes_out_before_any_command_that_waits_on_the_vehicle() -> None:
    state, job, plan = replan(flying(authority=Authority(commanded=HOLD, mode=HOLD)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    reply_at = kinds(out).index("Reply")
    assert all(kinds(out).index(k) > reply_at for k in ("SetSpeed", "SelectMode"))


def test_resume_after_a_pause_selects_the_mission() -> None:
    new, out = mc.step(flying(paused=True, authority=Authority(commanded=HOLD, mode=HOLD)),
                       mc.Resume("r1", vehicle()), NOW)
    assert not new.paused and only(out, mc.SelectMode).mode == MISSION


def test_resume_takes_control_back_from_a_pilot() -> None:
    new, out = mc.step(flying(authority=pilot()), mc.Resume("r1", vehicle(mode=HOLD)), NOW)
    assert new.authority.control is Control.AGENT and only(out, mc.SelectMode).mode == MISSION


def test_resume_after_a_return_home_replans_the_remaining_goals() -> None:
    state = flying(returning=True, world=World(SPEC).with_dropped({"T1": "returned home"}))
    new, out = mc.step(state, mc.Resume("r1", vehicle()), NOW)
    assert not new.returning and new.world is not None and dict(new.world.dropped) == {}
    assert isinstance(out[-1], mc.UnderLock) and isinstance(out[-1].input, mc.Replan)


def test_resume_of_a_landed_mission_replans_and_may_take_off() -> None:
    _, out = mc.step(flying(in_air=False), mc.Resume("r1", vehicle(in_air=False)), NOW)
    assert isinstance(out[-1], mc.UnderLock) and out[-1].input.reason == "resume"


def test_return_home_on_the_ground_is_refused() -> None:
    _, out = mc.step(on_ground(world=World(SPEC), flight=mc.Flight.PLANNED), mc.ReturnHome("h1", vehicle(in_air=False)),
                     NOW)
    assert replies(out) == [mc.Reply("h1", Result.REJECTED, "the vehicle is on the ground")]


@pytest.mark.parametrize("state", [flying(), flying(taking_off=True, flight=mc.Flight.PLANNED), flying(paused=True)],
                         ids=["flying", "climbing", "paused"])
def test_return_home_cancels_the_replan_then_plans_the_way_home(state: mc.MissionState) -> None:
    _, out = mc.step(state, mc.ReturnHome("h1", vehicle()), NOW)
    assert kinds(out) == ["CancelReplan", "UnderLock"]
    new, out = mc.step(state, out[1].input, NOW)
    job = only(out, mc.MakePlan).job
    assert new.returning and job.home and job.spec.targets == () and job.spec.waypoints == ()
    assert new.world is not None and set(new.world.dropped) == {"T1"}


def test_the_way_home_uploaded_is_flown_and_answered() -> None:
    state, out = mc.step(flying(), mc.GoHome("h1", "operator request", vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    home = plan_of(job.spec, airborne=True)
    state, out = mc.step(state, mc.Planned(job, home), NOW)
    upload = only(out, mc.Upload)
    assert upload.in_flight and state.uploading
    state, out = mc.step(state, mc.Uploaded(job, home, attempts=1), NOW)
    assert not state.uploading and state.plan is home
    assert replies(out) == [mc.Reply("h1", Result.ACCEPTED, "returning home by a zone-free route")]


def test_no_way_home_holds_instead_of_a_blind_rtl() -> None:
    state, out = mc.step(flying(), mc.GoHome("h1", "operator request", vehicle()), NOW)
    state, out = mc.step(state, mc.Planned(only(out, mc.MakePlan).job, None, "home is inside zone Z"), NOW)
    assert only(out, mc.SelectMode).mode == HOLD
    assert replies(out) == [mc.Reply("h1", Result.ACCEPTED, "holding position: no zone-free way home")]


# -- operator: changes of goals --------------------------------------------------------------------


ZONE = NoFlyZone("Z1", ((200.0, 200.0), (220.0, 200.0), (220.0, 220.0), (200.0, 220.0)))


def change(event_type: str = "add_target", *, v: VehicleState | None = None, zone: bool = False,
           what: Any = None) -> mc.ChangeGoals:
    return mc.ChangeGoals("e1", event_type, what or AddTarget(Target("T9", (50.0, 50.0), "photo")), NOW,
                          v or vehicle(), zone_change=zone)


@pytest.mark.parametrize(("state", "event", "reason"), [
    (mc.MissionState(linked=True), change(), "no mission loaded"),
    (flying(flight=mc.Flight.FINISHED, in_air=False), change(v=vehicle(in_air=False)), "is finished"),
    (flying(in_air=False), change(v=vehicle(in_air=False)), "the vehicle has landed"),
    (flying(settings=mc.Settings(replanning=False)), change(), "fixed plan"),
])
def test_changes_that_must_not_replan_are_refused(state: mc.MissionState, event: mc.ChangeGoals, reason: str) -> None:
    new, out = mc.step(state, event, NOW)
    (reply,) = replies(out)
    assert reply.result is Result.REJECTED and reason in (reply.reason or "")
    assert new == state


def test_a_change_while_returning_home_is_recorded_not_flown() -> None:
    new, out = mc.step(flying(returning=True), change(), NOW)
    assert not any(isinstance(c, mc.MakePlan) for c in out)
    assert new.world is not None and "T9" in new.world.dropped
    assert replies(out)[0].result is Result.ACCEPTED


def test_a_zone_while_returning_home_replans_the_way_home() -> None:
    _, out = mc.step(flying(returning=True), change("add_no_fly_zone", zone=True, what=AddZone(ZONE)), NOW)
    job = only(out, mc.MakePlan).job
    assert job.spec.targets == () and ZONE in job.spec.no_fly_zones


def test_an_impossible_change_is_rejected_with_the_world_unchanged() -> None:
    state = flying()
    new, out = mc.step(state, change("remove_target", what=RemoveTarget("T404")), NOW)
    assert replies(out)[0].result is Result.REJECTED and new.world == state.world


def test_a_change_plans_from_where_the_vehicle_is_with_what_is_done() -> None:
    state = flying(world=World(SPEC, frozenset({"W1"})))
    _, out = mc.step(state, change(), NOW)
    job = only(out, mc.MakePlan).job
    assert job.situation.airborne and job.situation.position == (50.0, 0.0)
    assert "W1" in job.situation.done_stops and any(t.id == "T9" for t in job.world.spec.targets)


def replan(state: mc.MissionState, event: mc.ChangeGoals | None = None) -> tuple[mc.MissionState, mc.PlanJob, Plan]:
    state, out = mc.step(state, event or change(), NOW)
    job = only(out, mc.MakePlan).job
    return state, job, plan_of(job.spec, airborne=job.situation.airborne, at=job.situation.position or (0, 0),
                               done=job.situation.done_stops)


def test_a_new_plan_is_checked_and_uploaded_resuming_at_its_first_navigation_item() -> None:
    state, job, plan = replan(flying())
    new, out = mc.step(state, mc.Planned(job, plan), NOW)
    upload = only(out, mc.Upload)
    assert new.uploading and upload.in_flight and plan.flight.items[upload.resume].is_navigation
    assert new.items == state.items  # the previous mission stays in force until confirmed


def test_a_confirmed_upload_in_flight_is_flown_and_answered_replanned() -> None:
    state, job, plan = replan(flying())
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=2), NOW)
    assert new.items == plan.flight.items and not new.uploading and new.generation == 5
    assert "SetSpeed" in kinds(out) and "PublishPlan" in kinds(out)
    assert replies(out)[-1].result is Result.REPLANNED
    assert kinds(out).index("PublishPlan") < kinds(out).index("Reply")  # the plan is retained before the reply


def test_an_upload_while_a_pilot_has_control_is_accepted_not_started() -> None:
    state, job, plan = replan(flying(authority=pilot()))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    (reply,) = replies(out)
    assert reply.result is Result.ACCEPTED and "plan uploaded, not started" in (reply.reason or "")
    assert not any(isinstance(c, mc.SelectMode | mc.SetSpeed) for c in out)


def test_a_safe_plan_after_the_agents_own_hold_resumes_the_mission() -> None:
    state, job, plan = replan(flying(authority=Authority(commanded=HOLD, mode=HOLD)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    assert only(out, mc.SelectMode).mode == MISSION


def test_a_safe_plan_while_paused_stays_paused() -> None:
    state, job, plan = replan(flying(paused=True, authority=Authority(commanded=HOLD, mode=HOLD)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    assert not any(isinstance(c, mc.SelectMode) for c in out)


def test_a_failed_upload_on_a_tearing_autopilot_puts_the_previous_mission_back() -> None:
    state, job, plan = replan(flying(atomic_upload=False, supervisor=TaskSupervisor(current_index=1)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=3, error="timeout"), NOW)
    restore = only(out, mc.Upload)
    assert restore.restore and restore.items == AIR_PLAN.flight.items and restore.items[restore.resume].is_navigation
    assert new.items == AIR_PLAN.flight.items and not new.uploading and new.generation == 3
    assert replies(out)[-1] == mc.Reply("e1", Result.FAILED, "upload failed after 3 attempts: timeout")


def test_a_failed_upload_on_an_atomic_autopilot_leaves_the_old_mission_alone() -> None:
    state, job, plan = replan(flying(atomic_upload=True))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=3, error="timeout"), NOW)
    assert not any(isinstance(c, mc.Upload) for c in out) and replies(out)[-1].result is Result.FAILED


def test_a_torn_mission_no_longer_safe_is_held_not_restored() -> None:
    state, job, plan = replan(flying(atomic_upload=False, supervisor=TaskSupervisor(current_index=1)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    blocked = World(replace(SPEC, no_fly_zones=(NoFlyZone("Z", ((90.0, -20.0), (110.0, -20.0), (110.0, 20.0),
                                                                   (90.0, 20.0))),)))
    job = replace(job, world=blocked)
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=3, error="timeout"), NOW)
    assert not any(isinstance(c, mc.Upload) for c in out) and only(out, mc.SelectMode).mode == HOLD


def test_an_upload_cancelled_by_a_safety_event_is_answered_superseded_and_not_restored() -> None:
    state, job, plan = replan(flying(atomic_upload=False))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, cancelled_by="pause"), NOW)
    assert not new.uploading and not any(isinstance(c, mc.Upload) for c in out)
    assert "superseded by pause" in (replies(out)[0].reason or "")


def test_a_plan_beyond_the_battery_is_rejected_and_nothing_changes() -> None:
    state = flying(settings=mc.Settings(max_range_m=10.0))
    state, job, plan = replan(state)
    new, out = mc.step(state, mc.Planned(job, plan), NOW)
    assert replies(out)[0].result is Result.REJECTED and new.world == state.world
    assert not any(isinstance(c, mc.Upload) for c in out)


def test_no_plan_for_a_zone_keeps_the_zone_and_holds_when_the_current_route_crosses_it() -> None:
    across = NoFlyZone("Z2", ((90.0, 30.0), (110.0, 30.0), (110.0, 70.0), (90.0, 70.0)))  # on the leg W1 -> W2
    state = flying(current_index=0)
    state, out = mc.step(state, change("add_no_fly_zone", zone=True, what=AddZone(across)), NOW)
    job = only(out, mc.MakePlan).job
    new, out = mc.step(state, mc.Planned(job, None, "no path around Z2"), NOW)
    assert new.world is not None and across in new.world.spec.no_fly_zones
    select = only(out, mc.SelectMode)
    assert select.mode == HOLD and select.then is not None and "holding position" in (select.then.reason or "")


def test_no_plan_for_a_zone_clear_of_the_route_keeps_flying() -> None:
    state, out = mc.step(flying(), change("add_no_fly_zone", zone=True, what=AddZone(ZONE)), NOW)
    _new, out = mc.step(state, mc.Planned(only(out, mc.MakePlan).job, None, "no path"), NOW)
    assert not any(isinstance(c, mc.SelectMode) for c in out)
    assert "still safe and continues" in (replies(out)[0].reason or "")


def test_no_plan_with_no_safe_plan_return_home_goes_home() -> None:
    across = NoFlyZone("Z2", ((90.0, 30.0), (110.0, 30.0), (110.0, 70.0), (90.0, 70.0)))
    state = flying(current_index=0, settings=mc.Settings(no_safe_plan="return_home"))
    state, out = mc.step(state, change("add_no_fly_zone", zone=True, what=AddZone(across)), NOW)
    new, out = mc.step(state, mc.Planned(only(out, mc.MakePlan).job, None, "no path"), NOW)
    assert new.returning and only(out, mc.MakePlan).job.home


# -- start, restart, link --------------------------------------------------------------------------


def test_a_new_mission_on_the_ground_takes_off_once_uploaded() -> None:
    state, out = mc.step(on_ground(), mc.StartMission("s1", SPEC, NOW, vehicle(in_air=False)), NOW)
    job = only(out, mc.MakePlan).job
    state, out = mc.step(state, mc.Planned(job, GROUND_PLAN), NOW)
    assert only(out, mc.Upload).resume is None
    new, out = mc.step(state, mc.Uploaded(job, GROUND_PLAN, attempts=1), NOW)
    assert new.flight is mc.Flight.PLANNED and new.taking_off and only(out, mc.TakeOff).altitude_m == 30.0
    new, out = mc.step(new, mc.Uploaded(job, GROUND_PLAN, attempts=1), NOW)
    assert not any(isinstance(c, mc.TakeOff) for c in out)  # already climbing: one take-off


def test_a_start_is_answered_once_the_vehicle_took_the_mission_or_did_not() -> None:
    """Issue 18: on a real PX4 the agent answered nothing useful while the vehicle never left the
    ground. The start's reply waits for the take-off's outcome, and names the vehicle's refusal."""
    state, out = mc.step(on_ground(), mc.StartMission("s1", SPEC, NOW, vehicle(in_air=False)), NOW)
    job = only(out, mc.MakePlan).job
    state, out = mc.step(state, mc.Planned(job, GROUND_PLAN), NOW)
    launched, out = mc.step(state, mc.Uploaded(job, GROUND_PLAN, attempts=1), NOW)
    assert not replies(out) and launched.launch_reply is not None
    flying_now, out = mc.step(launched, mc.TakeOffEnded(None), NOW)
    assert [r.result for r in replies(out)] == [Result.REPLANNED] and flying_now.launch_reply is None
    refused = "mission start: still refused after 60 s: Switching to Mission is currently not available"
    grounded, out = mc.step(launched, mc.TakeOffEnded(refused), NOW)
    (reply,) = replies(out)
    assert reply.result is Result.FAILED and "did not take off" in reply.reason and "Switching to Mission" \
        in reply.reason
    assert "take-off failed" in grounded.last_decision and "Switching to Mission" in grounded.last_decision


def test_a_mission_the_vehicle_took_and_found_not_valid_in_flight_puts_the_previous_one_back() -> None:
    # PX4: MISSION_ACK accepted, then MISSION_CURRENT NO_MISSION ("No valid mission available, loitering").
    state, job, plan = replan(flying(atomic_upload=True, supervisor=TaskSupervisor(current_index=1)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, error="the vehicle took the mission but found it "
                                          "not valid: Mission rejected: item 5: unsupported cmd: 183",
                                          replaced=True), NOW)
    restore = only(out, mc.Upload)
    assert restore.restore and restore.items == AIR_PLAN.flight.items and new.items == AIR_PLAN.flight.items
    (reply,) = replies(out)
    assert reply.result is Result.FAILED and "unsupported cmd: 183" in reply.reason
    # A transfer that simply failed leaves PX4's previous mission in place: nothing to put back.
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=3, error="timeout"), NOW)
    assert not any(isinstance(c, mc.Upload) for c in out)


def test_a_new_mission_that_cannot_be_planned_changes_nothing() -> None:
    state = flying()
    mid, out = mc.step(state, mc.StartMission("s1", SPEC, NOW, vehicle()), NOW)
    new, out = mc.step(mid, mc.Planned(only(out, mc.MakePlan).job, None, "unreachable"), NOW)
    assert new.world == state.world and replies(out) == [mc.Reply("s1", Result.FAILED, "unreachable")]


def test_a_change_after_landing_uploads_but_never_launches() -> None:
    state = on_ground(world=World(SPEC), flight=mc.Flight.AIRBORNE, plan=GROUND_PLAN, items=GROUND_PLAN.flight.items)
    job = mc.PlanJob("supervision", None, None, NOW, World(SPEC), SPEC, VehicleSituation(), vehicle(in_air=False))
    new, out = mc.step(state, mc.Uploaded(job, GROUND_PLAN, attempts=1), NOW)
    assert not any(isinstance(c, mc.TakeOff) for c in out) and not new.taking_off


def saved(**kw: Any) -> dict[str, Any]:
    return {"phase": "airborne", "mission": mission_to_dict(SPEC), "done": ["W1"], "dropped": {}, "generation": 4,
            "source": None, "returning_home": False, "paused": False, **kw}


def test_restart_in_flight_resumes_the_saved_mission_with_what_was_done() -> None:
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved(), None, None), NOW)
    assert new.flight is mc.Flight.AIRBORNE and new.world is not None and new.world.done == {"W1"}
    _state, out = mc.step(replace(new, linked=True), mc.Ready(vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    assert job.reason == "restart" and job.situation.airborne and "W1" in job.situation.done_stops


def test_restart_paused_keeps_the_pause_as_the_agents_own_hold() -> None:
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved(paused=True), None, None), NOW)
    assert new.paused and new.authority.commanded == HOLD


def test_restart_finding_an_airborne_mission_on_the_ground_does_not_take_off() -> None:
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved(), None, None), NOW)
    _, out = mc.step(replace(new, linked=True), mc.Ready(vehicle(in_air=False)), NOW)
    assert kinds(out) == ["Log"]


def test_restart_with_the_same_command_line_mission_already_flown_flies_nothing() -> None:
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved(phase="finished", source="abc"), SPEC, "abc"), NOW)
    assert new.pending_start is None and new.world is None
    _, out = mc.step(replace(new, linked=True), mc.Ready(vehicle(in_air=False)), NOW)
    assert out == []


def test_restart_with_a_different_command_line_mission_flies_the_new_one() -> None:
    new, _ = mc.step(mc.MissionState(), mc.Restore(saved(source="old"), SPEC, "new"), NOW)
    assert new.pending_start == SPEC and new.world is None
    _, out = mc.step(replace(new, linked=True), mc.Ready(vehicle(in_air=False)), NOW)
    assert only(out, mc.MakePlan).job.new_mission


def test_an_unreadable_saved_state_is_ignored_with_an_error() -> None:
    new, out = mc.step(mc.MissionState(), mc.Restore(saved(mission={"version": 99}), None, None), NOW)
    assert new.world is None and kinds(out) == ["Log"] and out[0].level == "error"


def test_link_loss_then_reboot() -> None:
    state, _ = mc.step(flying(), mc.LinkDown(), NOW)
    _, out = mc.step(state, change(), NOW)
    assert replies(out)[0] == mc.Reply("e1", Result.FAILED, "no vehicle connected: cannot upload a plan")
    state, _ = mc.step(state, mc.LinkUp(atomic_upload=False), NOW)
    assert state.linked and not state.atomic_upload
    _, out = mc.step(state, change(), NOW)
    assert "MakePlan" in kinds(out)


# -- supervision -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("state", "event", "decision"), [
    (flying(), mc.Supervise(vehicle(), "no fresh telemetry for 4 s", 1.0), "continue: no fresh telemetry"),
    (flying(authority=pilot()), mc.Supervise(vehicle(mode=HOLD), None, 1.0), "continue: pilot has control"),
    (flying(), mc.Supervise(vehicle(mode=RETURN), None, 1.0), "continue: the autopilot flies return_to_launch"),
])
def test_supervision_watches_without_acting(state: mc.MissionState, event: mc.Supervise, decision: str) -> None:
    new, out = mc.step(state, event, NOW)
    assert new.last_decision.startswith(decision) and out == []


def test_supervision_replans_around_a_zone_across_the_route_ahead() -> None:
    across = NoFlyZone("Z2", ((90.0, 30.0), (110.0, 30.0), (110.0, 70.0), (90.0, 70.0)))
    state = flying(world=World(replace(SPEC, no_fly_zones=(across,))), current_index=0)
    new, out = mc.step(state, mc.Supervise(vehicle(), None, 1.0), NOW)
    assert "MakePlan" in kinds(out) and new.last_decision.startswith("replan")
    _, again = mc.step(new, mc.Supervise(vehicle(), None, 1.5), NOW + 1.0)
    assert "MakePlan" not in kinds(again)  # the cooldown


def test_supervision_sends_a_low_battery_home() -> None:
    new, out = mc.step(flying(), mc.Supervise(replace(vehicle(battery=0.05), battery_drain_per_s=0.001), None, 1.0),
                       NOW)
    assert new.returning and only(out, mc.MakePlan).job.home


def test_the_fixed_plan_baseline_never_replans() -> None:
    across = NoFlyZone("Z2", ((90.0, 30.0), (110.0, 30.0), (110.0, 70.0), (90.0, 70.0)))
    state = flying(world=World(replace(SPEC, no_fly_zones=(across,))), current_index=0,
                   settings=mc.Settings(replanning=False))
    new, out = mc.step(state, mc.Supervise(vehicle(), None, 1.0), NOW)
    assert "MakePlan" not in kinds(out) and new.last_decision.startswith("continue: fixed plan")


def test_persisted_state_reads_back_as_the_same_flight() -> None:
    state = flying(paused=True, returning=True, world=World(SPEC, frozenset({"W1"}), {"T1": "why"}))
    data = mc.persisted(state, mission_to_dict(SPEC))
    new, _ = mc.step(mc.MissionState(), mc.Restore(data, None, None), NOW)
    assert (new.flight, new.paused, new.returning) == (mc.Flight.AIRBORNE, True, True)
    assert new.world is not None and new.world.done == {"W1"} and dict(new.world.dropped) == {"T1": "why"}


def test_every_input_kind_has_a_handler() -> None:
    import typing
    for kind in typing.get_args(mc.Input):
        assert kind in mc._HANDLERS, kind


# -- every phase x every operator and supervision input: the invariants ---------------------------

PHASES = {
    "idle": on_ground(),
    "planned": on_ground(world=World(SPEC), flight=mc.Flight.PLANNED, plan=GROUND_PLAN, items=GROUND_PLAN.flight.items),
    "taking off": flying(flight=mc.Flight.PLANNED, taking_off=True),
    "flying": flying(),
    "paused": flying(paused=True, authority=Authority(commanded=HOLD, mode=HOLD)),
    "returning": flying(returning=True),
    "landing": flying(supervisor=TaskSupervisor(current_index=len(AIR_PLAN.flight.items) - 1)),
    "landed": flying(in_air=False, armed=False),
    "pilot": flying(authority=pilot()),
    "finished": flying(flight=mc.Flight.FINISHED, in_air=False, armed=False),
    "unlinked": flying(linked=False),
    "uploading": flying(uploading=True),
    # ArduPilot mid-transfer of a mission numbered otherwise: it may hold any mix of the two.
    "torn upload": flying(atomic_upload=False, uploading=True,
                          unconfirmed=(plan_of(SPEC, airborne=True, at=(0.0, 90.0)).flight.items,)),
}


def inputs_for(state: mc.MissionState) -> dict[str, mc.Input]:
    v = vehicle(in_air=state.in_air, mode=state.authority.mode)
    return {
        "pause": mc.Pause("e1"), "resume": mc.Resume("e1", v), "return_home": mc.ReturnHome("e1", v),
        "add_target": change(v=v), "add_zone": change("add_no_fly_zone", v=v, zone=True, what=AddZone(ZONE)),
        "start_mission": mc.StartMission("e1", SPEC, NOW, v), "supervise": mc.Supervise(v, None, 1.0),
    }


CONTINUATIONS = (mc.MakePlan, mc.UnderLock)


@pytest.mark.parametrize("phase", sorted(PHASES))
@pytest.mark.parametrize("kind", ["pause", "resume", "return_home", "add_target", "add_zone", "start_mission",
                                  "supervise"])
def test_invariants_of_every_phase_and_input(phase: str, kind: str) -> None:
    state = PHASES[phase]
    new, out = mc.step(state, inputs_for(state)[kind], NOW)
    # Nobody takes off on an event alone: only a confirmed upload launches.
    assert not any(isinstance(c, mc.TakeOff) for c in out)
    # A mode somebody else chose is never overridden.
    if state.authority.pilot_has_control and kind != "resume":
        assert not any(isinstance(c, mc.SelectMode) for c in out)
    # The safety events cancel whatever replan is in progress before anything else.
    if kind in ("pause", "return_home"):
        assert isinstance(out[0], mc.CancelReplan)
    # Every operator event is answered now, or carried on by a command whose outcome answers it.
    if kind != "supervise":
        answered = [r for r in replies(out) if r.event_id == "e1"]
        carried = [c for c in out if isinstance(c, CONTINUATIONS)
                   or (isinstance(c, mc.SelectMode) and c.event_id == "e1")]
        assert len(answered) + len(carried) >= 1, kinds(out)
        assert len(answered) <= 1
    # Nothing unlinked reaches the vehicle.
    if not state.linked:
        assert not any(isinstance(c, mc.SelectMode | mc.Upload | mc.MakePlan) for c in out)
    # A change never erases what was done.
    if state.world is not None and new.world is not None and kind != "start_mission":
        assert state.world.done <= new.world.done


# -- stops passed while an upload was under way -----------------------------------------------------


def test_progress_during_an_upload_counts_when_it_names_the_confirmed_plan() -> None:
    state = been_at(flying(uploading=True, mission_id=41), "W1", "W2")
    last = len(AIR_PLAN.flight.items) - 1
    new, _ = mc.step(state, mc.Progress(index=last, complete=False, t_vehicle=1.0, mission_id=41), NOW)
    assert new.world is not None and {"W1", "W2"} <= new.world.done  # the old mission's progress
    for other in (0, 42):  # unnamed, or the new plan's numbering: not ours to read against the old items
        new, _ = mc.step(state, mc.Progress(index=last, complete=False, t_vehicle=1.0, mission_id=other), NOW)
        assert new.world == state.world


def test_a_stop_passed_during_the_upload_is_done_and_replanned_away() -> None:
    state, job, plan = replan(flying(mission_id=41))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    assert "W1" in plan.route.order
    # The old mission passes W1 while the new one is still being uploaded.
    state = been_at(state, "W1")
    w1_last = max(k for k, item in enumerate(AIR_PLAN.flight.items) if item.stop == "W1")
    state, _ = mc.step(state, mc.Progress(index=w1_last + 1, complete=False, t_vehicle=1.0, mission_id=41), NOW)
    assert state.world is not None and "W1" in state.world.done
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, mission_id=42), NOW)
    assert new.world is not None and "W1" in new.world.done and new.mission_id == 42
    follow = [c for c in out if isinstance(c, mc.UnderLock)]
    assert follow and isinstance(follow[0].input, mc.Replan) and follow[0].input.event_id is None
    assert replies(out)[0].result is Result.REPLANNED  # the event's answer stands
    # ... and the follow-up plans without it.
    _, out = mc.step(new, follow[0].input, NOW)
    assert "W1" in only(out, mc.MakePlan).job.situation.done_stops


# --- the first leg, flown from where the vehicle is when the mission is in -----------------------

WALL = NoFlyZone("ZW", ((60.0, 20.0), (140.0, 20.0), (140.0, 30.0), (60.0, 30.0)))


def _uploaded_at(at: tuple[float, float],
                 state: mc.MissionState | None = None) -> tuple[mc.MissionState, list[mc.Command]]:
    """A plan made with the vehicle at (50, 0), confirmed when the vehicle is at ``at``."""
    spec = dataclasses.replace(SPEC, no_fly_zones=(WALL,))
    state = state or flying(world=World(spec))
    state, job, plan = replan(state)
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    return mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=vehicle(at=at)), NOW)


def test_a_first_leg_cut_into_a_margin_by_the_vehicle_moving_on_is_replanned_from_where_it_is() -> None:
    # Planned from (50, 0); the vehicle is at (60, 15) when the mission is in: the leg from there to
    # the first item (W1 at (100, 0) or a corner of the wall) runs within 5 m of the wall.
    new, out = _uploaded_at((62.0, 17.0))
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.Replan) and again.input.vehicle.position == (62.0, 17.0)
    assert new.first_leg_replans == 1
    assert replies(out)[-1].result is Result.REPLANNED  # the event's answer stands: its plan is in


def test_a_first_leg_still_clear_from_where_the_vehicle_is_is_flown() -> None:
    new, out = _uploaded_at((52.0, 0.0))
    assert not any(isinstance(c, mc.UnderLock) for c in out) and new.first_leg_replans == 0


def test_first_leg_replans_stop_after_a_few_in_a_row() -> None:
    spec = dataclasses.replace(SPEC, no_fly_zones=(WALL,))
    new, out = _uploaded_at((62.0, 17.0), flying(world=World(spec), first_leg_replans=mc.FIRST_LEG_REPLANS))
    assert not any(isinstance(c, mc.UnderLock) for c in out) and new.first_leg_replans == 0
    assert any(isinstance(c, mc.Log) and c.level == "error" and "first leg" in c.message for c in out)


def test_no_first_leg_replan_while_a_pilot_has_control() -> None:
    spec = dataclasses.replace(SPEC, no_fly_zones=(WALL,))
    _, out = _uploaded_at((62.0, 17.0), flying(world=World(spec), authority=pilot()))
    assert not any(isinstance(c, mc.UnderLock) for c in out)


# --- the lead-in: planning in flight from a moving vehicle ---------------------------------------

def moving_vehicle(at: tuple[float, float] = (50.0, 0.0), velocity: tuple[float, float] = (0.0, 8.0),
                   **kw: Any) -> VehicleState:
    return dataclasses.replace(vehicle(at=at, **kw), velocity=velocity)


def test_a_replan_in_flight_starts_from_the_vehicles_velocity_and_the_last_uploads_travel() -> None:
    _, out = mc.step(flying(upload_travel_m=12.0), change(v=moving_vehicle()), NOW)
    situation = only(out, mc.MakePlan).job.situation
    assert situation.velocity == (0.0, 8.0) and situation.upload_travel_m == 12.0
    _, out = mc.step(flying(), change(v=moving_vehicle(stale=True)), NOW)
    assert only(out, mc.MakePlan).job.situation.velocity == (0.0, 0.0)  # a stale fix: no lead-in from it
    _, out = mc.step(flying(), mc.GoHome("h1", "operator request", moving_vehicle()), NOW)
    assert only(out, mc.MakePlan).job.situation.velocity == (0.0, 8.0)  # the way home too
    _, out = mc.step(flying(authority=pilot()), change(v=moving_vehicle()), NOW)
    assert only(out, mc.MakePlan).job.situation.velocity == (0.0, 0.0)  # a pilot's: uploaded, not started


def _uploaded_moving(at: tuple[float, float],
                     state: mc.MissionState | None = None) -> tuple[mc.MissionState, list[mc.Command]]:
    """Planned with the vehicle at (50, 0) flying north at 8 m/s (lead-in 20.8 m ahead), confirmed at ``at``."""
    state = state or flying()
    state, out = mc.step(state, change(v=moving_vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    plan = plan_mission(job.spec, DOMAIN, job.situation)
    assert plan.route.lead_in == pytest.approx((50.0, 20.8))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    return mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=moving_vehicle(at=at)), NOW)


def test_the_travel_during_an_in_flight_upload_is_measured() -> None:
    new, out = _uploaded_moving((50.0, 8.0))
    assert new.upload_travel_m == pytest.approx(8.0)
    assert not any(isinstance(c, mc.UnderLock) for c in out)  # short of the lead-in: flown


def test_a_lead_in_passed_during_the_upload_is_replanned_from_where_the_vehicle_is() -> None:
    # The autopilot would turn back for the lead-in: plan again from here (with the lead-in now
    # sized for the 30 m the vehicle went during this upload).
    new, out = _uploaded_moving((50.0, 30.0))
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.Replan) and again.input.vehicle.position == (50.0, 30.0)
    assert any(isinstance(c, mc.Log) and "past the plan's lead-in" in c.message for c in out)
    assert new.first_leg_replans == 1 and new.upload_travel_m == pytest.approx(30.0)
    _, out = mc.step(new, again.input, NOW)
    assert only(out, mc.MakePlan).job.situation.upload_travel_m == pytest.approx(30.0)


def test_a_lead_in_of_the_way_home_passed_during_the_upload_plans_that_way_again() -> None:
    state, out = mc.step(flying(), mc.GoHome("h1", "operator request", moving_vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    plan = plan_mission(job.spec, DOMAIN, job.situation)
    assert plan.route.lead_in == pytest.approx((50.0, 20.8))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=moving_vehicle(at=(50.0, 30.0))), NOW)
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.GoHome) and again.input.reason == "operator request"
    assert again.input.event_id is None and new.first_leg_replans == 1
    assert replies(out)[-1].event_id == "h1"  # the operator's answer stands


def test_a_way_home_whose_first_leg_the_vehicle_moved_into_a_margin_is_planned_again() -> None:
    # The way home was planned from (50, 0); confirmed with the vehicle at (62, 17), 3 m below the
    # wall's margin: its first leg from there starts inside the margin. Without the check the way
    # home was flown as uploaded (only a passed lead-in was planned again).
    spec = dataclasses.replace(SPEC, no_fly_zones=(WALL,))
    state, out = mc.step(flying(world=World(spec)), mc.GoHome("h1", "operator request", vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    plan = plan_mission(job.spec, DOMAIN, job.situation)
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=vehicle(at=(62.0, 17.0))), NOW)
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.GoHome) and again.input.vehicle.position == (62.0, 17.0)
    assert any(isinstance(c, mc.Log) and "first leg from here passes" in c.message for c in out)
    assert new.first_leg_replans == 1 and new.returning
    # A few in a row, then it is flown (the geofence stays armed), said as an error.
    new, out = mc.step(dataclasses.replace(state, first_leg_replans=mc.FIRST_LEG_REPLANS),
                       mc.Uploaded(job, plan, attempts=1, vehicle=vehicle(at=(62.0, 17.0))), NOW)
    assert not any(isinstance(c, mc.UnderLock) for c in out) and new.first_leg_replans == 0
    assert any(isinstance(c, mc.Log) and c.level == "error" and "first leg" in c.message for c in out)


def test_the_upload_travel_counts_only_in_flight_and_from_a_fresh_fix() -> None:
    assert first_leg.travel(vehicle(stale=True), vehicle(at=(80.0, 0.0))) == 0.0
    assert first_leg.travel(vehicle(), vehicle(at=(80.0, 0.0))) == pytest.approx(30.0)
    state, job, plan = replan(on_ground(world=World(SPEC), flight=mc.Flight.PLANNED, upload_travel_m=40.0),
                              change(v=vehicle(in_air=False)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, _ = mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=vehicle(in_air=False)), NOW)
    assert new.upload_travel_m == 0.0  # a new flight starts from the default


# --- along the flown path: the autopilot flies the confirmed plan until the new one is in -------

def _flat(points: Sequence[tuple[float, float]]) -> list[float]:
    return [c for p in points for c in p]


def test_a_replan_in_flight_knows_where_the_confirmed_plan_goes_next() -> None:
    # AIR_PLAN: from (50, 0) east to W1 (100, 0), north to W2 (100, 100), west to T1 (0, 100), home.
    _, out = mc.step(flying(), change(v=moving_vehicle(at=(70.0, 0.5), velocity=(8.0, 0.0))), NOW)
    ahead = only(out, mc.MakePlan).job.situation.path_ahead
    assert _flat(ahead[:3]) == pytest.approx(_flat([(100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]), abs=0.05)
    # Already on the next leg (its MISSION_CURRENT not in yet): from there on.
    _, out = mc.step(flying(), change(v=moving_vehicle(at=(100.5, 50.0), velocity=(0.0, 8.0))), NOW)
    ahead = only(out, mc.MakePlan).job.situation.path_ahead
    assert _flat(ahead[:2]) == pytest.approx(_flat([(100.0, 100.0), (0.0, 100.0)]), abs=0.05)


@pytest.mark.parametrize(("state", "at"), [
    (flying(), (60.0, 40.0)),  # off the plan's legs
    (flying(uploading=True), (70.0, 0.5)),  # the current item may number the new plan
    (flying(current_index=None), (70.0, 0.5)),  # no MISSION_CURRENT yet
    (flying(plan=None, items=()), (70.0, 0.5)),  # nothing confirmed
], ids=["off", "uploading", "no-current", "no-plan"])
def test_no_path_ahead_where_the_vehicle_does_not_follow_a_confirmed_plan(state, at) -> None:
    assert first_leg._path_ahead(state, moving_vehicle(at=at, velocity=(8.0, 0.0))) == ()


def test_a_pilots_flight_has_no_path_ahead() -> None:
    _, out = mc.step(flying(authority=pilot()), change(v=moving_vehicle(at=(70.0, 0.5), velocity=(8.0, 0.0))), NOW)
    assert only(out, mc.MakePlan).job.situation.path_ahead == ()


def _uploaded_along(at: tuple[float, float], spec: MissionSpec = SPEC,
                    home: bool = False) -> tuple[mc.MissionState, list[mc.Command], Plan]:
    """A plan made at (50, 0) flying east at 8 m/s along a path turning south at (60, 0): its
    lead-in goes by way of that corner to (60, -17.8); confirmed with the vehicle at ``at``."""
    situation = VehicleSituation(position=(50.0, 0.0), airborne=True, velocity=(8.0, 0.0), upload_travel_m=10.0,
                                 path_ahead=((60.0, 0.0), (60.0, -40.0)))
    plan = plan_mission(spec, DOMAIN, situation)
    assert plan.route.lead_in_via == ((60.0, 0.0),) and plan.route.lead_in == pytest.approx((60.0, -17.8))
    if home:
        state, out = mc.step(flying(world=World(spec)), mc.GoHome("h1", "operator request", moving_vehicle()), NOW)
        job = only(out, mc.MakePlan).job
    else:
        state, job, _ = replan(flying(world=World(spec), current_index=3))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, vehicle=moving_vehicle(at=at, velocity=(0.0, -8.0))),
                       NOW)
    return new, out, plan


def test_a_vehicle_past_the_lead_ins_first_item_resumes_at_the_next_not_back() -> None:
    new, out, plan = _uploaded_along((60.3, -8.0))
    second = [k for k, i in enumerate(plan.flight.items) if i.role is ItemRole.LEAD_IN][1]
    assert [c for c in out if isinstance(c, mc.SetCurrent)] == [mc.SetCurrent(second, new.generation)]
    assert not any(isinstance(c, mc.UnderLock) for c in out) and new.current_index == second
    assert out.index(only(out, mc.SetCurrent)) < out.index(only(out, mc.SetSpeed))  # before it turns back
    assert replies(out)[-1].result is Result.REPLANNED


def test_a_vehicle_short_of_the_lead_ins_first_item_flies_it_as_uploaded() -> None:
    new, out, plan = _uploaded_along((57.0, 0.0))
    assert not any(isinstance(c, (mc.SetCurrent, mc.UnderLock)) for c in out)
    assert new.current_index == next(k for k, i in enumerate(plan.flight.items) if i.is_navigation)


def test_a_vehicle_past_the_whole_lead_in_is_replanned_from_where_it_is() -> None:
    _, out, _ = _uploaded_along((60.0, -22.0))
    assert not any(isinstance(c, mc.SetCurrent) for c in out)
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.Replan) and again.input.vehicle.position == (60.0, -22.0)


def _set_current(out: list[mc.Command]) -> list[int]:
    return [c.index for c in out if isinstance(c, mc.SetCurrent)]


def _second_lead_in(plan: Plan) -> int:
    return [k for k, i in enumerate(plan.flight.items) if i.role is ItemRole.LEAD_IN][1]


@pytest.mark.parametrize("at", [(60.0, -16.5), (60.0, -18.8)], ids=["just short of its end", "just past it"])
def test_a_vehicle_at_the_lead_ins_end_resumes_there(at) -> None:
    # Within LEAD_IN_OVERRUN_M of the last item, the autopilot takes it as reached: no replan.
    _, out, plan = _uploaded_along(at)
    assert _set_current(out) == [_second_lead_in(plan)]
    assert not any(isinstance(c, mc.UnderLock) for c in out)


def test_a_vehicle_off_the_lead_ins_way_is_left_to_the_first_leg_check() -> None:
    _, out, _ = _uploaded_along((90.0, -8.0))  # 30 m off it
    assert _set_current(out) == [] and any(isinstance(c, mc.UnderLock) for c in out)


def test_no_resuming_ahead_where_the_way_there_cuts_a_margin() -> None:
    # The vehicle 8 m east of the lead-in's way: from there to its end the leg passes 3 m from Z1.
    zone = NoFlyZone("Z1", ((71.0, -40.0), (90.0, -40.0), (90.0, -5.0), (71.0, -5.0)))
    spec = dataclasses.replace(SPEC, no_fly_zones=(zone,))
    _, out, _ = _uploaded_along((68.0, -8.0), spec)
    assert _set_current(out) == []
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.Replan)


def test_the_way_home_resumes_ahead_on_its_lead_in_too() -> None:
    _, out, plan = _uploaded_along((60.3, -8.0), home=True)
    assert _set_current(out) == [_second_lead_in(plan)]
    assert out.index(only(out, mc.SetCurrent)) < out.index(only(out, mc.SetSpeed))
    assert not any(isinstance(c, mc.UnderLock) for c in out) and replies(out)[-1].event_id == "h1"


def test_a_resume_ahead_the_autopilot_refused_is_replanned_from_where_the_vehicle_is() -> None:
    new, out, _ = _uploaded_along((60.3, -8.0))
    _, out = mc.step(new, mc.SetCurrentFailed(new.generation, "timeout", moving_vehicle(at=(60.0, -12.0))), NOW)
    (again,) = [c for c in out if isinstance(c, mc.UnderLock)]
    assert isinstance(again.input, mc.Replan) and again.input.vehicle.position == (60.0, -12.0)
    # ...unless another plan is flown by now
    _, out = mc.step(new, mc.SetCurrentFailed(new.generation - 1, "timeout", moving_vehicle()), NOW)
    assert out == []


# --- uploads retried in flight, and an autopilot that writes uploads in place ---------------------
# Seen in CI (test_link_faults, ArduPilot, 20 % loss): each retry sent the plan made before the first
# attempt and set the vehicle back to its first item, seconds later: T3, photographed meanwhile, was
# flown to and photographed again, twice over.


def _first_stop_done(state: mc.MissionState, plan: Plan) -> tuple[mc.MissionState, str]:
    """The vehicle, flying on, has done the plan's first stop (as a progress report told)."""
    first = plan.route.order[0]
    assert state.world is not None
    return replace(state, world=state.world.with_done(frozenset({first}))), first


def test_a_failed_attempt_in_flight_is_planned_again_from_where_the_vehicle_is_without_what_it_did() -> None:
    state, job, plan = replan(flying(atomic_upload=False))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    state, first = _first_stop_done(state, plan)
    moved = vehicle(at=(100.0, 0.0))
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=2, error="timeout", retry=True, vehicle=moved), NOW)
    again = only(out, mc.MakePlan).job
    assert again.attempts_before == 2 and again.event_id == job.event_id and again.vehicle == moved
    assert again.situation.position == (100.0, 0.0) and first in again.situation.done_stops
    assert not replies(out) and not any(isinstance(c, mc.Upload) for c in out)  # no answer yet, no stale plan
    # The plan made now is uploaded; once confirmed, the event is answered and the count goes on.
    fresh = plan_of(again.spec, airborne=True, at=(100.0, 0.0), done=again.situation.done_stops)
    assert first not in fresh.route.order
    new, out = mc.step(new, mc.Planned(again, fresh), NOW)
    assert only(out, mc.Upload).items == fresh.flight.items and new.uploading
    new, out = mc.step(new, mc.Uploaded(again, fresh, attempts=3, vehicle=moved), NOW)
    assert new.items == fresh.flight.items and new.generation == state.generation + 3
    assert replies(out)[-1].result is Result.REPLANNED and new.unconfirmed == ()


def test_a_retry_that_cannot_be_planned_fails_the_upload_and_puts_the_torn_mission_back() -> None:
    state, job, plan = replan(flying(atomic_upload=False, supervisor=TaskSupervisor(current_index=1)))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    state, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, error="timeout", retry=True), NOW)
    again = only(out, mc.MakePlan).job
    new, out = mc.step(state, mc.Planned(again, None, "no route"), NOW)
    restore = only(out, mc.Upload)
    assert restore.restore and restore.items == AIR_PLAN.flight.items and not new.uploading
    (reply,) = replies(out)
    assert reply.result is Result.FAILED and "planning it again from where the vehicle is: no route" in reply.reason


def test_an_upload_to_an_atomic_autopilot_is_never_taken_for_torn() -> None:
    state, job, plan = replan(flying(atomic_upload=True))
    new, _ = mc.step(state, mc.Planned(job, plan), NOW)
    assert new.unconfirmed == ()


def test_a_failed_restore_holds_plans_again_a_bounded_number_of_times_and_leaves_a_pilot_alone() -> None:
    """issue 20: the vehicle may hold a torn mission nobody planned; it must not fly on in it."""
    state = flying(atomic_upload=False, unconfirmed=(AIR_PLAN.flight.items,))
    failed = mc.Restored(error="upload: timeout (no MISSION_ACK)", vehicle=vehicle())
    for attempt in range(1, mc.RESTORE_REPLANS + 1):
        state, out = mc.step(state, failed, NOW)
        assert only(out, mc.SelectMode).mode == HOLD and state.authority.commanded == HOLD
        replan = only(out, mc.UnderLock).input
        assert isinstance(replan, mc.Replan) and replan.reason == "restore failed"
        assert state.restore_failures == attempt and "restore failed" in state.last_decision
        assert any(isinstance(c, mc.Log) and c.level == "error" and "torn" in c.message for c in out)
        state = replace(state, authority=Authority(commanded=MISSION, mode=MISSION))
    state, out = mc.step(state, failed, NOW)  # one too many: hold for the operator
    assert kinds(out) == ["Log", "SelectMode"] and "holding for the operator" in out[0].message
    # A pilot's mode is never overridden; on the ground nothing flies: said, nothing commanded.
    for other in (flying(authority=pilot()), flying(in_air=False)):
        new, out = mc.step(other, failed, NOW)
        assert kinds(out) == ["Log"] and new.restore_failures == 1
    # A confirmed restore, or a confirmed upload, starts the count again.
    back, _ = mc.step(replace(state, restore_failures=2), mc.Restored(vehicle=vehicle()), NOW)
    assert back.restore_failures == 0 and back.unconfirmed == ()


def test_progress_during_an_upload_that_may_tear_counts_what_either_mission_would_have_done() -> None:
    state, job, plan = replan(flying(atomic_upload=False))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    assert state.unconfirmed == (plan.flight.items,)
    # A mission whose numbering differs: from near T1, the other way round.
    other = plan_of(SPEC, airborne=True, at=(0.0, 90.0)).flight.items
    state = been_at(replace(state, unconfirmed=(other,)), "W1")
    old = AIR_PLAN.flight.items
    w1_old = max(k for k, item in enumerate(old) if item.stop == "W1")
    w1_other = max(k for k, item in enumerate(other) if item.stop == "W1")
    assert w1_old < w1_other
    # Past W1's items by the old numbering, not by the other's: W1 may not have been flown.
    new, _ = mc.step(state, mc.Progress(index=w1_old + 1, complete=False, t_vehicle=1.0), NOW)
    assert new.world is not None and "W1" not in new.world.done
    # Past them by both: done, whichever items the vehicle held.
    new, out = mc.step(state, mc.Progress(index=w1_other + 1, complete=False, t_vehicle=1.0), NOW)
    assert new.world is not None and "W1" in new.world.done and mc.Persist() in out
    assert new.supervisor == state.supervisor  # stalls are judged against a mission known whole
    # Once the previous mission is back, whole, its numbering alone counts.
    back, _ = mc.step(state, mc.Restored(), NOW)
    assert back.unconfirmed == ()
    new, _ = mc.step(replace(back, uploading=False), mc.Progress(index=w1_old + 1, complete=False, t_vehicle=1.0),
                     NOW)
    assert new.world is not None and "W1" in new.world.done


def test_the_resume_item_moves_past_the_head_stops_done_during_the_transfer() -> None:
    state, job, plan = replan(flying(atomic_upload=False))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    items = plan.flight.items
    resume = only(mc.step(replace(state, uploading=False), mc.Planned(job, plan), NOW)[1], mc.Upload).resume
    assert mc.resume_after_transfer(state, items, resume) == resume  # nothing done meanwhile
    first, second = plan.route.order[:2]
    assert state.world is not None
    only_second = replace(state, world=state.world.with_done(frozenset({second})))
    assert mc.resume_after_transfer(only_second, items, resume) == resume  # the head stop is still to do
    state, first = _first_stop_done(state, plan)
    at = mc.resume_after_transfer(state, items, resume)
    first_last = max(k for k, item in enumerate(items) if item.stop == first)
    assert at > first_last and items[at].is_navigation and items[at].stop == second
    # Asked at the transfer's end (step, not the shell): the same answer, logged.
    same, out = mc.step(state, mc.TransferEnded(items, resume), NOW)
    assert same is state and only(out, mc.ResumeAt).index == at
    assert f"going on at item {at}, not {resume}" in only(out, mc.Log).message
    assert mc.step(state, mc.TransferEnded(items, resume, new_mission=True), NOW)[1] == [mc.ResumeAt(resume)]
    # Confirmed there: the state numbers it so, and the plan is made again without the stop at once.
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, resumed_at=at, vehicle=vehicle(at=(100.0, 0.0))),
                       NOW)
    assert new.current_index == at and not any(isinstance(c, mc.SetCurrent) for c in out)
    follow = only(out, mc.UnderLock).input
    assert isinstance(follow, mc.Replan) and follow.reason == "stops passed during the upload"
    assert replies(out)[0].result is Result.REPLANNED


_OTHER_ITEMS = plan_of(SPEC, airborne=True, at=(0.0, 90.0)).flight.items
_STOPS = sorted({i.stop for i in AIR_PLAN.flight.items if i.stop is not None})


@settings(max_examples=300, deadline=None)
@given(index=st.integers(0, len(AIR_PLAN.flight.items) + 1), complete=st.booleans(),
       done=st.sets(st.sampled_from(_STOPS)),
       resume=st.sampled_from([k for k, i in enumerate(AIR_PLAN.flight.items) if i.is_navigation]))
def test_what_a_torn_mission_counts_done_and_where_it_resumes_never_skip_a_stop_to_do(
        index: int, complete: bool, done: set[str], resume: int) -> None:
    items = AIR_PLAN.flight.items
    alone = mc.done_by_every(items, (), index, complete)
    assert alone == done_stops(items, index, complete)  # a mission known whole: its numbering alone
    both = mc.done_by_every(items, (_OTHER_ITEMS,), index, complete)
    assert both <= alone and both <= mc.done_by_every(_OTHER_ITEMS, (), index, complete)
    assert mc.done_by_every(items, (items,), index, complete) == alone  # the same mission twice: no doubt
    state = flying(world=World(SPEC, frozenset(done)))
    at = mc.resume_after_transfer(state, items, resume)
    assert at >= resume and items[at].is_navigation
    skipped = {i.stop for i in items[resume:at] if i.stop is not None}
    assert skipped <= done  # only stops already done are passed over


def test_a_new_mission_in_flight_counts_none_of_the_old_missions_stops_done_whatever_their_ids() -> None:
    # The old mission flew W1; the new one (start_mission in flight) has a W1 of its own, to fly.
    state = flying(world=World(SPEC, frozenset({"W1"})), atomic_upload=False)
    state, out = mc.step(state, mc.StartMission("e1", SPEC, NOW, vehicle()), NOW)
    job = only(out, mc.MakePlan).job
    assert job.new_mission and "W1" not in job.situation.done_stops
    plan = plan_of(job.spec, airborne=True, at=(50.0, 0.0))
    state, out = mc.step(state, mc.Planned(job, plan), NOW)
    resume = only(out, mc.Upload).resume
    assert mc.resume_after_transfer(state, plan.flight.items, resume, new_mission=True) == resume
    # A failed attempt is planned again with the new mission's stops all to do.
    _, out = mc.step(state, mc.Uploaded(job, plan, attempts=1, error="timeout", retry=True), NOW)
    assert "W1" not in only(out, mc.MakePlan).job.situation.done_stops
    # Confirmed: its W1 is not done, and no replan drops it as "passed during the upload".
    new, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    assert new.world is not None and "W1" not in new.world.done
    assert not any(isinstance(c, mc.UnderLock) and isinstance(c.input, mc.Replan) for c in out), kinds(out)


# -- a stop is done only where the vehicle was (issue 18) -----------------------------------------------


def _last_nav(items: Sequence[Any], stop: str) -> int:
    return max(k for k, item in enumerate(items) if item.stop == stop and item.is_navigation)


T1_AT = (0.0, 100.0)


def test_item_reached_with_the_vehicle_at_the_stop_marks_it_done() -> None:
    state = flying()
    k = _last_nav(AIR_PLAN.flight.items, "T1")
    new, out = mc.step(state, mc.ItemReached(k, position=(1.0, 99.0)), NOW)
    assert new.world is not None and "T1" in new.world.done and mc.Persist() in out


def test_item_reached_numbered_by_the_stops_last_item_as_px4_numbers_it() -> None:
    # PX4 SITL: REACHED names T1's photo (the last DO item after its waypoint); ArduPilot the waypoint.
    items = AIR_PLAN.flight.items
    last = max(k for k, item in enumerate(items) if item.stop == "T1")
    assert last > _last_nav(items, "T1")
    new, _ = mc.step(flying(), mc.ItemReached(last, position=T1_AT), NOW)
    assert new.world is not None and "T1" in new.world.done
    before = next(k for k, item in enumerate(items) if item.stop == "T1") - 1  # the item before T1's
    new, _ = mc.step(flying(), mc.ItemReached(before, position=T1_AT), NOW)
    assert new.world is not None and "T1" not in new.world.done


def test_item_reached_far_from_the_stop_waits_for_the_track_to_get_there() -> None:
    state = flying()
    k = _last_nav(AIR_PLAN.flight.items, "T1")
    new, _ = mc.step(state, mc.ItemReached(k, position=(0.0, 27.0)), NOW)  # 73 m short of T1
    assert new.world is not None and "T1" not in new.world.done and new.reached_pending == {"T1"}
    # The track passes T1 between two fixes (neither fix is at it).
    new, _ = mc.step(new, mc.PositionFix((-10.0, 95.0)), NOW)
    assert new.world is not None and "T1" not in new.world.done
    new, out = mc.step(new, mc.PositionFix((10.0, 105.0)), NOW)
    assert new.world is not None and "T1" in new.world.done and mc.Persist() in out


def test_a_pending_reached_is_forgotten_once_another_mission_is_confirmed() -> None:
    state, job, plan = replan(flying(mission_id=41))
    k = _last_nav(AIR_PLAN.flight.items, "T1")
    state, _ = mc.step(state, mc.ItemReached(k, position=(50.0, 0.0)), NOW)
    assert state.reached_pending == {"T1"}
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    state, _ = mc.step(state, mc.Uploaded(job, plan, attempts=1, mission_id=42), NOW)
    assert state.reached_pending == frozenset()
    state, _ = mc.step(state, mc.PositionFix(T1_AT), NOW)  # flying there under the new plan is no REACHED
    assert state.world is not None and "T1" not in state.world.done


def test_item_reached_names_an_item_of_the_mission_being_uploaded() -> None:
    # PX4 swaps to the new mission at its ack, before the agent has confirmed it.
    state, job, plan = replan(flying(mission_id=41))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    assert state.sending == plan.flight.items
    k = _last_nav(plan.flight.items, "T1")
    new, _ = mc.step(state, mc.ItemReached(k, position=T1_AT), NOW)
    assert new.world is not None and "T1" in new.world.done


def test_a_jump_of_mission_current_across_an_in_place_rewrite_marks_nothing_done() -> None:
    """Issue 18, measured on ArduPilot SITL: 40 ms after an in-flight upload the agent counted T2
    done and flew on without it; the vehicle never came within 73 m of T2. Here: ArduPilot writes
    the new mission in place, MISSION_CURRENT then names an item past every stop by every numbering
    the vehicle may hold, and the track was nowhere near them."""
    state, job, plan = replan(flying(atomic_upload=False))
    state, _ = mc.step(state, mc.Planned(job, plan), NOW)
    assert state.unconfirmed == (plan.flight.items,)
    state, _ = mc.step(state, mc.PositionFix((50.0, 0.0)), NOW)
    last = min(len(AIR_PLAN.flight.items), len(plan.flight.items)) - 1
    for complete in (False, True):
        new, _ = mc.step(state, mc.Progress(index=last, complete=complete, t_vehicle=1.0), NOW)
        assert new.world is not None and new.world.done == frozenset(), (complete, new.world.done)
    # Confirmed, the same jump in the mission's own numbering: still nothing the track did not show.
    state, out = mc.step(state, mc.Uploaded(job, plan, attempts=1), NOW)
    assert not any(isinstance(c, mc.UnderLock) and isinstance(c.input, mc.Replan)
                   and "passed" in c.input.reason for c in out)
    new, out = mc.step(state, mc.Progress(index=len(plan.flight.items) - 1, complete=True, t_vehicle=2.0), NOW)
    assert new.world is not None and new.world.done == frozenset() and new.flight is mc.Flight.FINISHED
    assert any(isinstance(c, mc.Log) and "not counted done" in c.message for c in out)


def test_the_track_only_counts_in_the_air_and_for_stops_of_the_world_in_force() -> None:
    new, _ = mc.step(flying(in_air=False), mc.PositionFix(T1_AT), NOW)
    assert new.visited == frozenset()
    new, _ = mc.step(flying(), mc.PositionFix(T1_AT), NOW)
    assert new.visited == {("T1", T1_AT)}
    new, _ = mc.step(new, mc.PositionFix((0.0, 200.0)), NOW)
    assert new.visited == {("T1", T1_AT)}


@settings(max_examples=200, deadline=None)
@given(fixes=st.lists(st.tuples(st.floats(-50, 250), st.floats(-50, 250)), min_size=1, max_size=12),
       index=st.integers(0, len(AIR_PLAN.flight.items) + 1), complete=st.booleans())
def test_no_report_ever_counts_a_stop_the_track_never_came_near(
        fixes: list[tuple[float, float]], index: int, complete: bool) -> None:
    state = flying()
    for fix in fixes:
        state, _ = mc.step(state, mc.PositionFix(fix), NOW)
    state, _ = mc.step(state, mc.Progress(index=index, complete=complete, t_vehicle=1.0), NOW)
    state, _ = mc.step(state, mc.ItemReached(index, position=fixes[-1]), NOW)
    track = [fixes[0], *fixes]
    positions = {w.id: w.at for w in SPEC.waypoints} | {t.id: t.at for t in SPEC.targets}
    reach = SPEC.acceptance_radius_m + 3.0 + 1e-6
    assert state.world is not None
    for stop in state.world.done:
        at = positions[stop]
        near = min(_seg(at, a, b) for a, b in itertools.pairwise(track))
        assert near <= reach, (stop, near)


def _seg(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    import math
    dx, dy = b[0] - a[0], b[1] - a[1]
    span = dx * dx + dy * dy
    t = 0.0 if span == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / span))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def test_the_shell_takes_its_retry_and_drop_policy_from_the_commands() -> None:
    """issue 20: the shell decides no flight policy; it reads it from what step returned."""
    state, job, plan = replan(flying())
    assert job.drop_unreachable and not replace(job, home=True).drop_unreachable
    _, out = mc.step(state, mc.Planned(job, plan), NOW)
    upload = only(out, mc.Upload)
    assert upload.in_flight and upload.plan_each_retry
    assert not replace(upload, in_flight=False).plan_each_retry
