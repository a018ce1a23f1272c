"""TSM's tick: supervision of the flight in progress (replan, return home, hold, the withheld fence).
"""

from __future__ import annotations

from dataclasses import replace

from umca.modules.mission_control.assessment import clear_of, expected_item_s, situation_of
from umca.modules.mission_control.messages import Log, Out, Supervise, UploadFence
from umca.modules.mission_control.replanning import begin_replan, go_home, select_mode
from umca.modules.mission_control.state import REPLAN_COOLDOWN_S, SUPERVISED_MODES, Flight, MissionState
from umca.modules.pilot_authority import HOLD
from umca.modules.situation import Finding
from umca.modules.task_supervision import Action, decide


def on_supervise(state: MissionState, s: Supervise, now: float) -> tuple[MissionState, Out]:
    world, plan, vehicle = state.world, state.plan, s.vehicle
    if world is None or plan is None or state.flight is not Flight.AIRBORNE or not vehicle.in_air:
        return state, []
    if s.not_judgeable is not None:
        return replace(state, last_decision=f"continue: {s.not_judgeable}"), []
    if state.authority.pilot_has_control:
        return replace(state, last_decision=f"continue: {state.authority.describe()}; planning, not commanding"), []
    if vehicle.mode not in SUPERVISED_MODES:
        # The pilot or a failsafe (RTL, land, manual) has the vehicle: watch, do not replan.
        return replace(state, last_decision=f"continue: the autopilot flies {vehicle.mode}; not replanning"), []
    situation = situation_of(state, world.spec, vehicle)
    if situation is None:
        return state, []
    out: Out = []
    if state.withheld_fence and not situation.has(Finding.INSIDE_ZONE) \
            and clear_of(world.spec, state.withheld_fence, vehicle.position):
        out.append(UploadFence(plan.flight.fence))
    stalled = not state.paused and state.supervisor.stalled(s.t_vehicle, expected_item_s(state, world.spec, vehicle))
    decision = decide(situation, stalled=stalled, stalls_so_far=state.supervisor.stalls,
                      finished=state.flight is Flight.FINISHED)
    new = replace(state, last_decision=f"{decision.action}: {decision.reason}" if decision.reason
                  else str(decision.action))
    if decision.action is Action.CONTINUE or now - state.last_replan_t < REPLAN_COOLDOWN_S:
        return new, out
    new = replace(new, last_replan_t=now)
    out.append(Log("warning", f"supervision: {decision.action} ({decision.reason})"))
    if stalled:
        new = replace(new, supervisor=new.supervisor.after_stall(s.t_vehicle))
    if decision.action is Action.REPLAN and not state.settings.replanning:
        return replace(new, last_decision=f"continue: fixed plan ({decision.reason})"), out
    if decision.action is Action.REPLAN:
        new, begun = begin_replan(new, None, reason=f"supervision: {decision.reason}", event_id=None, event_type=None,
                                  received=now, vehicle=vehicle)
        return new, [*out, *begun]
    if decision.action is Action.RETURN and not state.returning:
        new, home = go_home(new, decision.reason, None, vehicle, now, None)
        return new, [*out, *home]
    if decision.action is Action.HOLD:
        new, select = select_mode(new, HOLD)
        return new, [*out, *select]
    return new, out
