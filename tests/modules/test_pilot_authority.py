"""Pilot authority, table-driven: which mode changes hand the vehicle to a pilot, and which hand it back."""

from __future__ import annotations

import pytest

from umca.modules.pilot_authority import HOLD, LAND, MISSION, RETURN, Authority, Control

FLYING = {"in_air": True, "taking_off": False, "finishing": False}


def after(authority: Authority, *modes: str, **flags: bool) -> Authority:
    state = {**FLYING, **flags}
    for k, mode in enumerate(modes):
        authority = authority.observe(float(k), mode, **state)
    return authority


@pytest.mark.parametrize(("commanded", "mode", "control"), [
    (MISSION, MISSION, Control.AGENT),          # flying what the agent selected
    (MISSION, HOLD, Control.PILOT),             # a pilot's Hold / Loiter
    (MISSION, "posctl", Control.PILOT),         # Position / PosHold
    (MISSION, "altctl", Control.PILOT),
    (MISSION, "stabilized", Control.PILOT),
    (MISSION, "manual", Control.PILOT),
    (MISSION, RETURN, Control.PILOT),           # RTL by a pilot or a failsafe
    (MISSION, LAND, Control.PILOT),
    (MISSION, "offboard", Control.PILOT),       # ArduPilot GUIDED by a ground station
    (HOLD, HOLD, Control.AGENT),                # the agent's own pause
    (HOLD, MISSION, Control.AGENT),             # somebody restarted our mission out of the agent's hold
    (RETURN, RETURN, Control.AGENT),
    (MISSION, "unknown", Control.AGENT),        # no information is no change
    (None, MISSION, Control.AGENT),             # after a restart: flying a mission
    (None, HOLD, Control.PILOT),                # after a restart: a hold the agent did not select
])
def test_in_flight(commanded: str | None, mode: str, control: Control) -> None:
    assert after(Authority(commanded=commanded), mode).control is control


def test_the_mission_mode_is_never_a_takeover_it_is_what_the_agent_flies() -> None:
    a = after(Authority(commanded=HOLD), MISSION)
    assert a.control is Control.AGENT and a.commanded == MISSION


def test_the_agents_take_off_passes_through_the_autopilots_own_modes() -> None:
    a = Authority(commanded=MISSION)
    for mode in ("ready", "takeoff", HOLD, "offboard", MISSION):
        a = a.observe(1.0, mode, in_air=True, taking_off=True, finishing=False)
        assert a.control is Control.AGENT, mode
    assert a.observe(2.0, "posctl", in_air=True, taking_off=True, finishing=False).pilot_has_control


def test_the_missions_own_end_is_not_a_pilot() -> None:
    a = after(Authority(commanded=MISSION), RETURN, LAND, finishing=True)
    assert a.control is Control.AGENT


def test_the_pilot_hands_back_by_selecting_the_mission() -> None:
    a = after(Authority(commanded=MISSION), HOLD, "posctl", HOLD)
    assert a.pilot_has_control and a.mode == HOLD
    back = after(a, MISSION)
    assert back.control is Control.AGENT and back.commanded == MISSION


def test_an_operator_resume_takes_control_back() -> None:
    a = after(Authority(commanded=MISSION), HOLD)
    assert a.pilot_has_control
    b = a.take_back(5.0)
    assert b.control is Control.AGENT and b.commanded == MISSION
    # The vehicle still in the pilot's hold until the agent's start takes effect is not a new takeover
    # once the agent has commanded the mission and the autopilot reports it.
    assert after(b, MISSION).control is Control.AGENT


def test_a_report_of_the_old_mode_after_a_command_is_no_takeover() -> None:
    flying = after(Authority(commanded=MISSION), MISSION)
    paused = flying.commanding(HOLD)
    late = paused.observe(1.0, MISSION, **FLYING)  # the autopilot has not switched yet
    assert late.control is Control.AGENT and late.commanded == HOLD
    assert late.observe(2.0, HOLD, **FLYING).control is Control.AGENT


def test_on_the_ground_the_agent_has_it() -> None:
    a = after(Authority(commanded=MISSION), HOLD)
    assert a.pilot_has_control
    landed = a.observe(9.0, "ready", in_air=False, taking_off=False, finishing=False)
    assert landed.control is Control.AGENT


def test_the_operator_sees_the_autopilots_own_name() -> None:
    a = Authority(commanded=MISSION).observe(1.0, HOLD, mode_name="LOITER", **FLYING)
    assert a.describe() == "pilot has control (LOITER)"
    assert Authority(commanded=MISSION).observe(1.0, HOLD, **FLYING).describe() == "pilot has control (HOLD)"
