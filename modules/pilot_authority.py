"""Who has the vehicle: the agent, or a pilot (a ground station, an RC switch, an autopilot failsafe).

A mode the agent did not select is somebody else's decision. The agent remembers the mode it
last commanded (mission, hold, return to launch; a take-off it drives passes through the
autopilot's own take-off and guided modes). When the vehicle, in the air, enters any other mode —
Hold or Loiter chosen by a pilot, Position, Altitude, Stabilize, Manual, RTL, Land, a failsafe —
the pilot has control: the agent stops commanding modes (it still plans and uploads, so a pilot
who hands back finds the plan current) until the vehicle is put back into the mission mode by
someone else, or an operator sends ``resume``. Modes are MAVSDK's names (``hold``,
``mission``, ``return_to_launch`` ...), which both autopilots map to; the autopilot's own name
(``LOITER``, ``AUTO.LOITER``) is carried for the operator.

The mission's own end (its return-to-launch or land item, executed by PX4 as RTL and LAND modes)
is the agent's plan, not a pilot: the caller says when the mission is finishing.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

MISSION = "mission"
HOLD = "hold"
RETURN = "return_to_launch"
LAND = "land"
# Modes the autopilot passes through while the agent arms and takes off (PX4: ready, takeoff, then
# hold until the mission starts; ArduPilot: GUIDED, which MAVSDK calls offboard).
TAKE_OFF_MODES = frozenset({"ready", "takeoff", HOLD, "offboard", MISSION})
FINISH_MODES = frozenset({RETURN, LAND, "ready"})  # the mission's own end
UNKNOWN = "unknown"


class Control(enum.StrEnum):
    AGENT = "agent"
    PILOT = "pilot"


@dataclass(frozen=True, slots=True)
class Authority:
    """``commanded``: the mode the agent last selected (None: none yet, e.g. after a restart)."""

    control: Control = Control.AGENT
    commanded: str | None = None
    mode: str = UNKNOWN  # the vehicle's mode as last seen
    mode_name: str = ""  # the autopilot's own name for it, for the operator
    since_s: float | None = None  # when control last changed (the caller's clock)

    @property
    def pilot_has_control(self) -> bool:
        return self.control is Control.PILOT

    @property
    def shown_mode(self) -> str:
        return self.mode_name or self.mode.upper()

    def describe(self) -> str:
        return f"pilot has control ({self.shown_mode})" if self.pilot_has_control else "the agent has control"

    def commanding(self, mode: str) -> Authority:
        """The agent is about to select ``mode`` (only while it has control)."""
        return replace(self, commanded=mode)

    def take_back(self, t_s: float) -> Authority:
        """An operator's explicit ``resume``: the agent commands again, starting with the mission."""
        return replace(self, control=Control.AGENT, commanded=MISSION, since_s=t_s)

    def observe(self, t_s: float, mode: str, *, in_air: bool, taking_off: bool, finishing: bool,
                mode_name: str = "") -> Authority:
        """The vehicle reports ``mode``: who has control now?"""
        seen = replace(self, mode=mode, mode_name=mode_name or (self.mode_name if mode == self.mode else ""))
        if mode == UNKNOWN:
            return seen
        if not in_air:
            # On the ground nobody is flying it; whoever starts the next flight has it.
            return seen if self.control is Control.AGENT else replace(seen, control=Control.AGENT, since_s=t_s)
        if mode == self.mode:
            # Only a change is news: the report that follows a command of ours may still show the
            # mode before it, which is no takeover.
            return seen
        if self.control is Control.PILOT:
            if mode == MISSION:  # handed back: the mission runs again, by someone else's hand
                return replace(seen, control=Control.AGENT, commanded=MISSION, since_s=t_s)
            return seen
        if mode == self.commanded or (taking_off and mode in TAKE_OFF_MODES) or (finishing and mode in FINISH_MODES):
            return seen
        if mode == MISSION:
            # Our mission, started by someone else (after a restart, or out of the agent's own hold).
            return replace(seen, commanded=MISSION)
        return replace(seen, control=Control.PILOT, since_s=t_s)
