"""Mission control's state: :class:`MissionState`, the phase derived from it, and what is persisted.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from umca.modules.mavlink_commands import NAV_LAND, NAV_RETURN_TO_LAUNCH
from umca.modules.mission import Finish, MissionSpec, Point
from umca.modules.mission_control.messages import Reply
from umca.modules.perception import World
from umca.modules.pilot_authority import Authority
from umca.modules.planning import Plan
from umca.modules.task_supervision import TaskSupervisor
from umca.modules.trajectory import MissionItem

REPLAN_COOLDOWN_S = 3.0


SUPERVISED_MODES = frozenset({"mission", "hold", "unknown"})  # modes in which the agent steers


FINISH_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, NAV_LAND})


LAUNCHING_REASONS = frozenset({"start_mission", "resume", "restart"})  # replans that may take off


RETURNING_NOTE = "returning home: send resume to fly it"


class Flight(enum.StrEnum):
    """How far the mission got; the part of the phase that survives a restart (``phase`` on disk)."""

    IDLE = "idle"
    PLANNED = "planned"  # uploaded, vehicle on the ground
    AIRBORNE = "airborne"
    FINISHED = "finished"


class Phase(enum.StrEnum):
    IDLE = "idle"  # no mission
    PLANNED = "planned"  # uploaded, on the ground, not launching
    TAKING_OFF = "taking off"  # arming and climbing
    FLYING = "flying the mission"
    PAUSED = "paused by the operator"
    RETURNING = "returning home"
    LANDING = "landing"  # flying the mission's own return or landing
    LANDED = "landed mid-mission"
    PILOT = "pilot has control"
    FINISHED = "finished"


@dataclass(frozen=True, slots=True)
class Settings:
    """The configuration the decisions read (``agent.*`` and ``vehicle.*`` of the agent's config)."""

    replanning: bool = True  # False: the fixed-plan baseline
    no_safe_plan: str = "hold"  # or "return_home"
    max_range_m: float | None = None
    endurance_s: float | None = None


@dataclass(frozen=True, slots=True)
class MissionState:
    settings: Settings = field(default_factory=Settings)
    world: World | None = None
    flight: Flight = Flight.IDLE
    paused: bool = False  # the operator's pause stands
    returning: bool = False  # the operator or supervision sent the vehicle home
    authority: Authority = field(default_factory=Authority)
    taking_off: bool = False
    linked: bool = False  # a vehicle is connected
    atomic_upload: bool = True  # the connected autopilot swaps missions whole (PX4) or tears them (ArduPilot)
    in_air: bool = False
    armed: bool = False
    plan: Plan | None = None  # the plan in force (uploaded)
    items: tuple[MissionItem, ...] = ()  # its items, once the upload was confirmed
    uploading: bool = False  # a newer mission is being uploaded and is not confirmed yet
    mission_id: int | None = None  # the confirmed plan's id, where the autopilot names plans (PX4)
    reported: bool = False  # MISSION_CURRENT came since the last confirmation
    current_index: int | None = None  # the autopilot's current item, in our numbering
    supervisor: TaskSupervisor = field(default_factory=TaskSupervisor)
    generation: int = 0
    source: str | None = None  # digest of the command line's mission this flight came from
    pending_start: MissionSpec | None = None  # the command line's mission, flown once the vehicle is ready
    last_replan_t: float = -math.inf
    withheld_fence: frozenset[str] = frozenset()  # zones kept out of the geofence until the vehicle left them
    last_decision: str = ""
    first_leg_replans: int = 0  # replans in a row because the vehicle had moved on (not persisted)
    upload_travel_m: float = 0.0  # how far the vehicle moved during the last in-flight plan and upload
    # Missions sent in flight, not confirmed, to an autopilot that writes them in place (ArduPilot):
    # it may hold any mix of them and ``items``, so an item number may name an item of any of them.
    unconfirmed: tuple[tuple[MissionItem, ...], ...] = ()
    sending: tuple[MissionItem, ...] = ()  # the upload under way: PX4 holds it from its ack on
    # Where the vehicle has been: (stop, its position) for each stop its track came within reach
    # of, the evidence every "done" needs; and the last fix, the start of the next piece of track.
    visited: frozenset[tuple[str, Point]] = frozenset()
    last_fix: Point | None = None
    # Stops named by a MISSION_ITEM_REACHED before a fix showed the vehicle there (the report
    # can outrun the position stream); done when the track gets there, forgotten at the next
    # confirmed upload (its item numbers are then another mission's).
    reached_pending: frozenset[str] = frozenset()
    launch_reply: Reply | None = None  # a start's answer, sent once the take-off has ended one way or the other
    restore_failures: int = 0  # restores of the previous mission that failed since the last confirmed upload

    @property
    def phase(self) -> Phase:
        if self.world is None or self.flight is Flight.IDLE:
            return Phase.IDLE
        if self.flight is Flight.FINISHED:
            return Phase.FINISHED
        if self.authority.pilot_has_control and self.in_air:
            return Phase.PILOT
        if self.taking_off:
            return Phase.TAKING_OFF
        if self.flight is Flight.PLANNED:
            return Phase.PLANNED
        if not self.in_air:
            return Phase.LANDED
        if self.paused:
            return Phase.PAUSED
        if self.returning:
            return Phase.RETURNING
        if self.finishing:
            return Phase.LANDING
        return Phase.FLYING

    @property
    def finishing(self) -> bool:
        """The vehicle flies the mission's own end (its return or landing item), or has finished."""
        index = self.supervisor.current_index
        if self.flight is Flight.FINISHED:
            return True
        return index is not None and 0 <= index < len(self.items) and self.items[index].command in FINISH_COMMANDS

    def may_start_mission(self) -> bool:
        """At the top of the climb: start the mission unless paused or a pilot took over meanwhile."""
        return not self.paused and not self.authority.pilot_has_control


def persisted(state: MissionState, mission: Mapping[str, Any]) -> dict[str, Any]:
    """What the state store keeps (the format restarts and older agents read)."""
    assert state.world is not None
    return {"phase": str(state.flight), "mission": dict(mission), "done": sorted(state.world.done),
            "dropped": dict(state.world.dropped), "generation": state.generation, "source": state.source,
            "returning_home": state.returning, "paused": state.paused}


def home_only(spec: MissionSpec) -> MissionSpec:
    """The mission reduced to its way home: same world, no stops left."""
    return dataclasses.replace(spec, waypoints=(), targets=(), areas=(), finish=Finish.RETURN_HOME)
