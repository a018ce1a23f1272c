"""Mission control: every flight decision of the agent, as a pure state machine.

``step(state, input, now) -> (state, commands)``. The state is a frozen :class:`MissionState`;
inputs are values the agent's shell makes of telemetry, operator events, timer ticks and the
outcomes of the commands it carried out; commands are values the shell carries out (plan,
upload with its resume item, select a mode, take off, reply, publish, persist). No I/O and no
clock in here: ``now`` is an input, so every decision can be tested from a table.

The paper's supervision modules feed it under their own names: USEM's estimate
(:class:`~umca.modules.state_estimation.VehicleState`) rides in the inputs that need it, EPM
(:func:`~umca.modules.perception.apply_change`) changes the world, SAM
(:func:`~umca.modules.situation.assess`) judges the vehicle against it, and TSM
(:class:`~umca.modules.task_supervision.TaskSupervisor`, :func:`decide`) follows progress and
picks the action.

Planning and uploading are long and happen in the shell between two inputs: a :class:`MakePlan`
comes back as :class:`Planned`, an :class:`Upload` as :class:`Uploaded`. The job they carry
(:class:`PlanJob`) is the context of the decision that started them, so nothing about a replan
in progress has to live in the state except that an upload is unconfirmed.

The flight's phase (:class:`Phase`) is derived from facts that cannot contradict each other:
how far the mission got (:class:`Flight`, the persisted part), the operator's standing orders
(paused, going home), who has control (:class:`~umca.modules.pilot_authority.Authority`), and
what the vehicle last reported.
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from umca.modules.contract import Result
from umca.modules.feasibility import EnergyBudget, infeasibility
from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import GLOBAL_INT_FRAMES, LEG_ENDS, NAV_LAND, NAV_RETURN_TO_LAUNCH
from umca.modules.mission import Finish, MissionSpec, Point
from umca.modules.mission_schema import MissionError, parse_mission
from umca.modules.perception import Change, World, apply_change
from umca.modules.pilot_authority import HOLD, MISSION, RETURN, Authority
from umca.modules.planning import Plan, VehicleSituation
from umca.modules.situation import Finding, Situation, assess
from umca.modules.state_estimation import VehicleState
from umca.modules.task_supervision import (
    REACHED_LATENCY_S,
    Action,
    TaskSupervisor,
    arrival_tolerance_m,
    decide,
    done_stops,
    expected_item_time_s,
    last_item_of_stops,
    reached_stops,
    stop_positions,
    visited_stops,
)
from umca.modules.trajectory import ItemRole, MissionItem, renumber
from umca.modules.validation import (
    GEO_ROUNDING_M,
    LegClearance,
    ValidationError,
    flown_legs,
    leg_clearances,
    validate_items,
)

REPLAN_COOLDOWN_S = 3.0
SUPERVISED_MODES = frozenset({"mission", "hold", "unknown"})  # modes in which the agent steers
FINISH_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, NAV_LAND})
LAUNCHING_REASONS = frozenset({"start_mission", "resume", "restart"})  # replans that may take off
RETURNING_NOTE = "returning home: send resume to fly it"


# -- state -----------------------------------------------------------------------------------------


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


# -- inputs ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Restore:
    """The agent starts: what the state store holds, and the mission the command line names."""

    saved: Mapping[str, Any] | None
    mission: MissionSpec | None
    digest: str | None  # of ``mission``'s content


@dataclass(frozen=True, slots=True)
class LinkUp:
    atomic_upload: bool


@dataclass(frozen=True, slots=True)
class LinkDown:
    pass


@dataclass(frozen=True, slots=True)
class Status:
    """USEM's view after a status report: armed, in the air, MAVSDK's mode and the autopilot's name."""

    armed: bool
    in_air: bool
    mode: str
    mode_name: str = ""
    was_in_air: bool = False
    mode_reported: bool = True  # the report carried a mode or an in-air flag (not only armed)


@dataclass(frozen=True, slots=True)
class ModeName:
    """The autopilot's own name of its mode (HEARTBEAT custom_mode), for the operator."""

    name: str


@dataclass(frozen=True, slots=True)
class Progress:
    """MISSION_CURRENT, in our item numbering; ``t_vehicle`` is the vehicle's clock (TSM's time)."""

    index: int
    complete: bool
    t_vehicle: float
    mission_id: int = 0  # the plan MISSION_CURRENT names (0: not named)


@dataclass(frozen=True, slots=True)
class ItemReached:
    """MISSION_ITEM_REACHED, in our item numbering, with USEM's position at its receipt (None when
    stale) and ground speed: the position must show the vehicle at the stop."""

    index: int
    position: Point | None
    speed_m_s: float = 0.0


@dataclass(frozen=True, slots=True)
class PositionFix:
    """A position fix (local metres): a piece of the track that shows where the vehicle has been."""

    position: Point


@dataclass(frozen=True, slots=True)
class Ready:
    """The vehicle is connected, its home and a fresh position known: fly what is waiting."""

    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class StartMission:
    event_id: str | None
    spec: MissionSpec
    received: float
    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class ChangeGoals:
    """add/remove a target or zone, set priorities: EPM's change, applied when its turn comes."""

    event_id: str
    event_type: str
    change: Change
    received: float
    vehicle: VehicleState
    zone_change: bool = False


@dataclass(frozen=True, slots=True)
class Pause:
    event_id: str


@dataclass(frozen=True, slots=True)
class Resume:
    event_id: str
    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class ReturnHome:
    event_id: str
    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class GoHome:
    """Under the plan lock: plan the way home now (an operator's return_home, after preemption)."""

    event_id: str | None
    reason: str
    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class Replan:
    """Under the plan lock: plan the current world again (resume after a return or a landing)."""

    reason: str
    event_id: str | None
    received: float
    vehicle: VehicleState


@dataclass(frozen=True, slots=True)
class Supervise:
    """TSM's tick: USEM's estimate, whether the telemetry is judgeable, the vehicle's clock."""

    vehicle: VehicleState
    not_judgeable: str | None
    t_vehicle: float


@dataclass(frozen=True, slots=True)
class PlanJob:
    """One replanning in progress: why, for whom, and against which world."""

    reason: str
    event_id: str | None
    event_type: str | None
    received: float
    world: World
    spec: MissionSpec  # what is planned: the world's mission, or its way home
    situation: VehicleSituation
    vehicle: VehicleState
    geometry_changed: bool = False
    new_mission: bool = False
    home: bool = False  # the way home (operator, supervision, a failsafe of ours)
    home_reply: tuple[str, str] | None = None  # (result, reason prefix) to answer once home is decided
    attempts_before: int = 0  # upload attempts that failed in flight: planned again for the next one

    @property
    def drop_unreachable(self) -> bool:
        """Targets no path reaches are dropped and named in the reply; the way home drops nothing
        (it has no targets, and a home it cannot reach is a failure to report, not to plan around)."""
        return not self.home


@dataclass(frozen=True, slots=True)
class Planned:
    job: PlanJob
    plan: Plan | None
    failure: str | None = None  # PlanningFailure's reason


@dataclass(frozen=True, slots=True)
class Uploaded:
    job: PlanJob
    plan: Plan
    attempts: int
    error: str | None = None  # None: confirmed
    cancelled_by: str | None = None  # a safety event cancelled it
    mission_id: int | None = None  # the id the autopilot gave the plan, if it names plans
    restore_after_cancel: bool = False  # the cancel was a CancelReplan(restore=True)
    vehicle: VehicleState | None = None  # USEM's estimate when the outcome came (fresher than the job's)
    retry: bool = False  # a failed attempt in flight with attempts left: plan again from here, try again
    resumed_at: int | None = None  # where the vehicle was set to go on, if not the plan's resume item
    replaced: bool = False  # failed, yet the vehicle holds it (PX4 took it, then found it not valid)


@dataclass(frozen=True, slots=True)
class ModeSet:
    """The outcome of a :class:`SelectMode` that asked to hear it."""

    mode: str
    event_id: str | None
    error: str | None = None
    then: Reply | None = None
    undo_pause: bool = False


@dataclass(frozen=True, slots=True)
class TakeOffEnded:
    error: str | None = None


@dataclass(frozen=True, slots=True)
class FenceRestored:
    error: str | None = None


@dataclass(frozen=True, slots=True)
class Restored:
    """The restore :class:`Upload` of the previous mission, on a vehicle a failed upload may have torn:
    confirmed (``error`` None), or failed with ``error`` (the vehicle may hold a mission nobody sent)."""

    error: str | None = None
    vehicle: VehicleState | None = None


@dataclass(frozen=True, slots=True)
class SetCurrentFailed:
    """The autopilot did not take the lead-in item ahead (:class:`SetCurrent`) of plan ``generation``."""

    generation: int
    error: str
    vehicle: VehicleState


Input = (Restore | LinkUp | LinkDown | Status | ModeName | Progress | ItemReached | PositionFix | Ready | StartMission
         | ChangeGoals | Pause | Resume | ReturnHome | GoHome | Replan | Supervise | Planned | Uploaded | ModeSet
         | TakeOffEnded | FenceRestored | SetCurrentFailed | Restored)


# -- commands --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Reply:
    event_id: str
    result: Result
    reason: str | None = None
    dropped: Mapping[str, str] | None = None


@dataclass(frozen=True, slots=True)
class MakePlan:
    job: PlanJob


@dataclass(frozen=True, slots=True)
class Upload:
    """Upload ``items`` (and the geofence) and confirm; in flight, resume at ``resume``."""

    job: PlanJob | None
    plan: Plan
    items: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    resume: int | None
    in_flight: bool
    restore: bool = False  # putting the previous mission back after a torn upload (fed back: Restored)

    @property
    def plan_each_retry(self) -> bool:
        """In flight a failed attempt is fed back (``Uploaded.retry``) and the next one planned again
        from where the vehicle is by then: on a lossy link an attempt takes seconds, and the vehicle
        flies on (a stale plan flew stops twice). On the ground the same plan is simply sent again."""
        return self.in_flight


@dataclass(frozen=True, slots=True)
class SelectMode:
    mode: str  # HOLD, MISSION, RETURN
    event_id: str | None = None  # feed ModeSet back (an operator waits for it)
    then: Reply | None = None  # the reply to send once the mode was set
    undo_pause: bool = False  # refused: the pause this hold was for did not take


@dataclass(frozen=True, slots=True)
class TakeOff:
    altitude_m: float


@dataclass(frozen=True, slots=True)
class SetSpeed:
    m_s: float


@dataclass(frozen=True, slots=True)
class SetCurrent:
    """Make ``index`` the autopilot's current item, if plan ``generation`` is still the one flown."""

    index: int
    generation: int


@dataclass(frozen=True, slots=True)
class CancelReplan:
    """Cancel the ordinary event being planned or uploaded, and its MAVLink transfer. ``restore``:
    a torn mission is put back afterwards (a pilot's takeover); a pause or a return home sets
    what the vehicle flies itself, and a restore would race it."""

    by: str
    restore: bool = False


@dataclass(frozen=True, slots=True)
class UnderLock:
    """Feed ``input`` once the plan lock is held (after any replan in progress was cancelled)."""

    input: GoHome | Replan


@dataclass(frozen=True, slots=True)
class UploadFence:
    fence: tuple[MissionItem, ...]


@dataclass(frozen=True, slots=True)
class PublishPlan:
    pass


@dataclass(frozen=True, slots=True)
class Persist:
    pass


@dataclass(frozen=True, slots=True)
class Record:
    """A replanning's outcome, for the status and the benchmarks."""

    job: PlanJob
    result: str


@dataclass(frozen=True, slots=True)
class Log:
    level: str  # "info", "warning", "error"
    message: str


Command = (Reply | MakePlan | Upload | SelectMode | TakeOff | SetSpeed | SetCurrent | CancelReplan | UnderLock
           | UploadFence
           | PublishPlan | Persist | Record | Log)
Out = list[Command]


# -- the state machine -----------------------------------------------------------------------------


def step(state: MissionState, event: Input, now: float) -> tuple[MissionState, Out]:
    """The state after ``event`` at ``now`` (the agent's monotonic seconds), and what to do."""
    handler = _HANDLERS[type(event)]
    return handler(state, event, now)


def persisted(state: MissionState, mission: Mapping[str, Any]) -> dict[str, Any]:
    """What the state store keeps (the format restarts and older agents read)."""
    assert state.world is not None
    return {"phase": str(state.flight), "mission": dict(mission), "done": sorted(state.world.done),
            "dropped": dict(state.world.dropped), "generation": state.generation, "source": state.source,
            "returning_home": state.returning, "paused": state.paused}


def home_only(spec: MissionSpec) -> MissionSpec:
    """The mission reduced to its way home: same world, no stops left."""
    return dataclasses.replace(spec, waypoints=(), targets=(), finish=Finish.RETURN_HOME)


def _on_restore(state: MissionState, r: Restore, now: float) -> tuple[MissionState, Out]:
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
    known = set(spec.stop_ids())
    done = frozenset(s for s in saved.get("done", []) if s in known)
    paused = bool(saved.get("paused", False))
    restored = replace(fresh, world=World(spec, done, dict(saved.get("dropped", {}))), flight=flight,
                       returning=bool(saved.get("returning_home", False)), paused=paused,
                       # the hold it finds is the operator's pause, so ours
                       authority=Authority(commanded=HOLD) if paused else state.authority,
                       source=saved.get("source"), pending_start=None)
    return restored, [Log("info", f"state: resuming mission {spec.name!r} ({flight}), {len(done)} stops done")]


def _on_link_up(state: MissionState, e: LinkUp, now: float) -> tuple[MissionState, Out]:
    return replace(state, linked=True, atomic_upload=e.atomic_upload), []


def _on_link_down(state: MissionState, e: LinkDown, now: float) -> tuple[MissionState, Out]:
    return replace(state, linked=False), []


def _on_status(state: MissionState, s: Status, now: float) -> tuple[MissionState, Out]:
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
    return new, out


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


def _on_mode_name(state: MissionState, m: ModeName, now: float) -> tuple[MissionState, Out]:
    if m.name == state.authority.mode_name or not m.name:
        return state, []
    return replace(state, authority=replace(state.authority, mode_name=m.name)), []


def _on_progress(state: MissionState, p: Progress, now: float) -> tuple[MissionState, Out]:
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
    positions = stop_positions(state.world.spec)
    return frozenset(s for s, at in positions.items() if (s, at) in state.visited)


def _mark_done(state: MissionState, stops: frozenset[str], how: str) -> tuple[MissionState, Out]:
    if state.world is None or not stops - state.world.done:
        return state, []
    world = state.world.with_done(stops)
    return replace(state, world=world, reached_pending=state.reached_pending - stops), [
        Log("info", f"{how}: done " + ", ".join(sorted(world.done - state.world.done))), Persist()]


def _missions_held(state: MissionState) -> tuple[tuple[MissionItem, ...], ...]:
    """Every mission the vehicle may hold now: the confirmed one, those written in place and not
    confirmed (ArduPilot), and the one being uploaded (PX4 swaps to it at its ack)."""
    held: list[tuple[MissionItem, ...]] = []
    for items in (state.items, *state.unconfirmed, state.sending):
        if items and all(items is not h for h in held):
            held.append(items)
    return tuple(held)


def _on_item_reached(state: MissionState, r: ItemReached, now: float) -> tuple[MissionState, Out]:
    """MISSION_ITEM_REACHED: the stops whose last navigation item has that number in a mission the
    vehicle may hold, and which the track shows it at (now, or before). A report the track does
    not back yet waits for it (the report can outrun the position stream)."""
    world = state.world
    if world is None:
        return state, []
    named = reached_stops(_missions_held(state), r.index) - world.done
    if not named:
        return state, []
    positions = stop_positions(world.spec)
    reach = arrival_tolerance_m(world.spec) + r.speed_m_s * REACHED_LATENCY_S
    here = frozenset() if r.position is None else \
        frozenset(s for s in named if s in positions and math.dist(positions[s], r.position) <= reach)
    backed = here | (named & _visited_now(state))
    new = replace(state, visited=state.visited | {(s, positions[s]) for s in here},
                  reached_pending=state.reached_pending | (named - backed))
    return _mark_done(new, backed, "reached")


def _on_position_fix(state: MissionState, f: PositionFix, now: float) -> tuple[MissionState, Out]:
    """A piece of track: the stops it passes within reach of are visited (and done, if a
    MISSION_ITEM_REACHED named them already)."""
    world = state.world
    new = replace(state, last_fix=f.position)
    if world is None or not state.in_air:
        return new, []
    positions = {s: at for s, at in stop_positions(world.spec).items()
                 if s not in world.done and (s, at) not in state.visited}
    if not positions:
        return new, []
    near = visited_stops(positions, state.last_fix, f.position, arrival_tolerance_m(world.spec))
    if not near:
        return new, []
    new = replace(new, visited=state.visited | {(s, positions[s]) for s in near})
    return _mark_done(new, near & state.reached_pending, "reached")


def done_by_every(items: Sequence[MissionItem], unconfirmed: Sequence[Sequence[MissionItem]], index: int,
                  complete: bool) -> frozenset[str]:
    """The stops done at item ``index`` whichever mission's item each number holds: an autopilot
    that writes uploads in place (ArduPilot, notes 7.4) flies on through a mix of the confirmed
    ``items`` and the ``unconfirmed`` ones during an upload, and after one that failed. A stop the
    vehicle may not have flown stays to do (serviced twice rather than never)."""
    done = done_stops(items, index, complete)
    for other in unconfirmed:
        done &= done_stops(other, index, complete)
    return done


def _done_in_force(state: MissionState, new_mission: bool) -> frozenset[str]:
    """The stops done so far that count for a plan of the world in force, or of a new mission (none:
    until its upload is confirmed the world in force is the old mission's, whose ids are not its own)."""
    return state.world.done if state.world is not None and not new_mission else frozenset()


def resume_after_transfer(state: MissionState, items: Sequence[MissionItem], resume: int, *,
                          new_mission: bool = False) -> int:
    """Where a vehicle that tears uploads (ArduPilot) is to go on once ``items`` are in: ``resume``,
    or past the stops at its head that the vehicle has done since they were planned (it flew on
    while the transfer ran: seconds on a lossy link). Sending it to ``resume`` then would fly them
    again; their next leg starts where the vehicle now is, near their end. The stops of a
    ``new_mission`` are none of those done (the world still is the old mission's)."""
    done = _done_in_force(state, new_mission)
    ends = sorted((k, stop) for stop, k in last_item_of_stops(items).items() if k >= resume)
    at = resume
    for k, stop in ends:
        if stop not in done:
            break
        at = k + 1
    if at == resume:
        return resume
    return next((j for j in range(at, len(items)) if items[j].is_navigation), resume)


def _on_ready(state: MissionState, r: Ready, now: float) -> tuple[MissionState, Out]:
    if state.pending_start is not None:
        return _on_start(replace(state, pending_start=None),
                         StartMission(None, state.pending_start, now, r.vehicle), now)
    if state.world is None:
        return state, []
    if state.flight is Flight.AIRBORNE and not r.vehicle.in_air:
        return state, [Log("warning", "resume: the mission was airborne but the vehicle is on the ground; "
                                      "waiting for a resume or start_mission event (no automatic second take-off)")]
    return _begin(state, None, reason="restart", event_id=None, event_type=None, received=now,
                  vehicle=r.vehicle, geometry_changed=True)


def _on_start(state: MissionState, e: StartMission, now: float) -> tuple[MissionState, Out]:
    new = replace(state, returning=False, source=state.source if e.event_id is None else None)
    return _begin(new, World(e.spec), reason="start_mission", event_id=e.event_id, event_type="start_mission",
                  received=e.received, vehicle=e.vehicle, geometry_changed=True, new_mission=True)


def _on_change(state: MissionState, e: ChangeGoals, now: float) -> tuple[MissionState, Out]:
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
    return _begin(state, e.change, reason=e.event_type, event_id=e.event_id, event_type=e.event_type,
                  received=e.received, vehicle=e.vehicle)


def _record_while_returning(state: MissionState, e: ChangeGoals) -> tuple[MissionState, Out]:
    """Returning home, a change of goals does not alter the way home: it is kept in the world (a
    later resume flies it) without a replan or an upload."""
    assert state.world is not None
    try:
        world, _ = apply_change(state.world, e.change)
    except MissionError as exc:
        return state, [Reply(e.event_id, Result.REJECTED, str(exc))]
    waiting = {t: world.dropped.get(t, RETURNING_NOTE) for t in world.pending_targets()}
    return replace(state, world=world.with_dropped(waiting)), [
        Persist(), Reply(e.event_id, Result.ACCEPTED, "returning home: recorded, not flown; send resume to fly it")]


def _on_pause(state: MissionState, e: Pause, now: float) -> tuple[MissionState, Out]:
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


def _on_resume(state: MissionState, e: Resume, now: float) -> tuple[MissionState, Out]:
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
    new, select = _select(new, MISSION, event_id=e.event_id, then=Reply(e.event_id, Result.ACCEPTED))
    return new, [*out, *select]


def _on_return_home(state: MissionState, e: ReturnHome, now: float) -> tuple[MissionState, Out]:
    out: Out = [CancelReplan("return_home")]
    if not state.linked:
        return state, [*out, Reply(e.event_id, Result.FAILED, "no vehicle connected")]
    if not e.vehicle.in_air:
        return state, [*out, Reply(e.event_id, Result.REJECTED, "the vehicle is on the ground")]
    return state, [*out, UnderLock(GoHome(e.event_id, "operator request", e.vehicle))]


def _on_go_home(state: MissionState, e: GoHome, now: float) -> tuple[MissionState, Out]:
    reply = (str(Result.ACCEPTED), "") if e.event_id is not None else None
    return _go_home(state, e.reason, e.event_id, e.vehicle, now, reply)


def _go_home(state: MissionState, reason: str, event_id: str | None, vehicle: VehicleState, now: float,
             reply: tuple[str, str] | None) -> tuple[MissionState, Out]:
    """Home by a planned, zone-free route when one exists; hold otherwise (never a blind RTL
    through a known zone)."""
    if state.world is None:
        # No mission, no known zones: the autopilot's own return to launch.
        then = _home_reply(state, event_id, reply, "returning to launch") \
            if event_id is not None and reply is not None else None
        return _select(state, RETURN, event_id=event_id, then=then)
    world = state.world.with_dropped({t: f"returned home: {reason}" for t in state.world.pending_targets()})
    new = replace(state, returning=True, world=world)
    job = PlanJob(reason=f"return home: {reason}", event_id=event_id, event_type="return_home", received=now,
                  world=world, spec=home_only(world.spec),
                  situation=_flying_from(state, vehicle), vehicle=vehicle, home=True, home_reply=reply)
    return new, [Persist(), MakePlan(job)]


def _home_reply(state: MissionState, event_id: str, reply: tuple[str, str], outcome: str) -> Reply:
    result, prefix = reply
    if result == Result.ACCEPTED and state.authority.pilot_has_control:
        outcome = f"{state.authority.describe()}: the way home is uploaded, not started"
    return Reply(event_id, Result(result), f"{prefix}; {outcome}" if prefix else outcome)


def _home_failed(state: MissionState, job: PlanJob, why: str) -> tuple[MissionState, Out]:
    then = _home_reply(state, job.event_id, job.home_reply, "holding position: no zone-free way home") \
        if job.event_id is not None and job.home_reply is not None else None
    new, out = _select(state, HOLD, event_id=job.event_id if then is not None else None, then=then)
    return new, [Log("warning", f"return home: no planned route ({why}); holding instead of a straight RTL"), *out]


def _on_replan(state: MissionState, e: Replan, now: float) -> tuple[MissionState, Out]:
    return _begin(state, None, reason=e.reason, event_id=e.event_id, event_type=e.event_id and "resume",
                  received=e.received, vehicle=e.vehicle)


def _begin(state: MissionState, target: World | Change | None, *, reason: str, event_id: str | None,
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
    world = replace(world, done=world.done | _done_in_force(state, new_mission))
    situation = replace(_flying_from(state, vehicle), done_stops=world.done) if vehicle.in_air \
        else VehicleSituation(done_stops=world.done)
    # Returning home, every replan (a new zone, supervision, a restart) replans the way home.
    spec = home_only(world.spec) if state.returning else world.spec
    job = PlanJob(reason=reason, event_id=event_id, event_type=event_type, received=received, world=world,
                  spec=spec, situation=situation, vehicle=vehicle, geometry_changed=geometry_changed,
                  new_mission=new_mission)
    return state, [MakePlan(job)]


def _flying_from(state: MissionState, vehicle: VehicleState) -> VehicleSituation:
    """Planning in flight starts from the vehicle's position, ahead of it when it is moving
    (see :func:`umca.modules.planning.lead_in_distance`)."""
    # A pilot's plan is uploaded, not started: it must not lead in along where the pilot flew.
    moving = vehicle.position is not None and not vehicle.position_stale and not state.authority.pilot_has_control
    return VehicleSituation(position=vehicle.position, airborne=True,
                            velocity=vehicle.velocity if moving else (0.0, 0.0),
                            upload_travel_m=state.upload_travel_m,
                            path_ahead=_path_ahead(state, vehicle) if moving else ())


PATH_AHEAD_OFFSET_M = 10.0  # farther off the confirmed plan's legs, the vehicle is not following them
PATH_AHEAD_ON = 2  # the legs the vehicle may be on: to the current item, and the next (MISSION_CURRENT lags)
PATH_AHEAD_POINTS = 6  # enough for any lead-in (at most LEAD_IN_MAX_M) but round the tightest corners


def _path_ahead(state: MissionState, vehicle: VehicleState) -> tuple[Point, ...]:
    """Where the confirmed plan takes the vehicle next if nothing changes: the end of the leg it
    is on (the one to the autopilot's current item, or the next if it is already flying that),
    then the following legs' ends. Nothing while an upload is under way (the current item may then
    number the new plan, or a torn one any plan) or when the vehicle is off those legs."""
    plan, current = state.plan, state.current_index
    if state.uploading or state.unconfirmed or plan is None or not state.items or current is None \
            or vehicle.position is None:
        return ()
    legs = [leg for leg in flown_legs(plan.spec, state.items, plan.route.start) if leg[1] >= current]
    offsets = [_segment_offset(vehicle.position, a, b) for _, _, a, b in legs[:PATH_AHEAD_ON]]
    if not offsets or min(offsets) > PATH_AHEAD_OFFSET_M:
        return ()
    on = offsets.index(min(offsets))  # the earlier of equals: at a corner, the leg that ends there
    return tuple(b for _, _, _, b in legs[on:on + PATH_AHEAD_POINTS])


def _segment_offset(p: Point, a: Point, b: Point) -> float:
    return math.dist(p, _segment_point(p, a, b, 0.0, 1.0))


def _segment_point(p: Point, a: Point, b: Point, lo: float, hi: float) -> Point:
    """The point of the line a-b nearest ``p``, its parameter held to [lo, hi] (0 at a, 1 at b)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    span = dx * dx + dy * dy
    t = 0.0 if span == 0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / span
    t = min(max(t, lo), hi)
    return (a[0] + t * dx, a[1] + t * dy)


def _on_planned(state: MissionState, p: Planned, now: float) -> tuple[MissionState, Out]:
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
    resume = _resume_item(items)
    # A zone the vehicle is inside stays out of the geofence until it has left: the autopilot's
    # breach action (hold) would otherwise pin it inside, fighting the way out.
    escaping = set(plan.reach.escape.inside) if plan.reach.escape else set()
    fence = tuple(i for i in plan.flight.fence if i.subject not in escaping)
    unconfirmed = (*state.unconfirmed, items) if in_flight and not state.atomic_upload else state.unconfirmed
    return replace(state, uploading=True, unconfirmed=unconfirmed, sending=items), [
        Upload(job, plan, items, fence, resume if in_flight else None, in_flight)]


def _resume_item(items: Sequence[MissionItem]) -> int:
    """Where an in-flight upload resumes: the first navigation item. A DO_ item made current is
    executed and left at once, so MISSION_CURRENT would never confirm it (and MAVSDK's set_current
    never returns)."""
    return next((k for k, item in enumerate(items) if item.is_navigation), 0)


def _on_uploaded(state: MissionState, u: Uploaded, now: float) -> tuple[MissionState, Out]:
    """The new plan is in force. The commands that cannot suspend (state, plan, reply) come first,
    those that wait on the vehicle (speed, mode, a follow-up replan) after the reply: a safety
    event that cancels them then finds the event answered, and the answer true."""
    job = u.job
    if u.retry and u.cancelled_by is None and u.error is not None:
        return _plan_again_for_retry(state, u)
    if u.cancelled_by is not None or u.error is not None:
        return _upload_failed(state, u)
    plan = u.plan
    escaping = set(plan.reach.escape.inside) if plan.reach.escape else set()
    new = replace(state, items=plan.flight.items, uploading=False, reported=False, plan=plan, unconfirmed=(),
                  sending=(), reached_pending=frozenset(), restore_failures=0,
                  visited=frozenset() if job.new_mission else state.visited,
                  mission_id=u.mission_id, generation=state.generation + u.attempts,
                  supervisor=TaskSupervisor(stalls=state.supervisor.stalls),
                  withheld_fence=frozenset(escaping & {i.subject for i in plan.flight.fence}))
    in_flight = job.situation.airborne
    new = replace(new, upload_travel_m=_travel(job.vehicle, u.vehicle) if in_flight else 0.0)
    # Stops done since planning skipped at the transfer's end (ArduPilot: resume_after_transfer).
    skipped = in_flight and u.resumed_at is not None and u.resumed_at != _resume_item(plan.flight.items)
    if in_flight:
        # Confirmed in flight at its resume item (the agent waits for MISSION_CURRENT to name it):
        # the old plan's current item must not number the new plan's items.
        new = replace(new, current_index=u.resumed_at if skipped else _resume_item(plan.flight.items))
    new, vehicle_commands = _fly_the_new_plan(new, plan, in_flight)
    if job.home:
        out: Out = [PublishPlan()]
        if job.event_id is not None and job.home_reply is not None:
            out.append(_home_reply(new, job.event_id, job.home_reply, "returning home by a zone-free route"))
        again = GoHome(None, job.reason.removeprefix("return home: "), u.vehicle or job.vehicle)
        new, resume, replan = _first_leg(state, new, u, escaping, in_flight, again, "the way home")
        return new, [*out, *resume, *vehicle_commands, *replan]
    # Stops the old mission passed while this one was uploaded are done, and must not be flown again.
    during = _done_in_force(state, job.new_mission) - job.world.done
    world = replace(job.world, done=job.world.done | during) if during else job.world
    passed = sorted(during & set(plan.route.order))
    dropped = {k: v for k, v in plan.dropped.items() if k not in world.done}
    if new.returning:
        # The way home is flown; every target waits (the reply must not claim them kept).
        dropped = {t: world.dropped.get(t, RETURNING_NOTE) for t in world.pending_targets()}
    new = replace(new, world=world.with_dropped(dropped) if dropped != dict(world.dropped) else world)
    out = []
    launching = not in_flight and (job.new_mission or job.reason in LAUNCHING_REASONS
                                   or state.flight in (Flight.IDLE, Flight.PLANNED))
    if launching:
        new, launch = _launch(replace(new, flight=Flight.PLANNED), job.world.spec.cruise_altitude_m)
        out += [Persist(), *launch]
    elif not in_flight:
        # Landed after flying: only start_mission or resume may take off again.
        out += [Log("warning", f"plan {job.reason}: the vehicle has landed; uploaded, not launched"), Persist()]
    else:
        new = replace(new, flight=Flight.AIRBORNE)
        out.append(Persist())
    new = replace(new, last_replan_t=now)
    out += [Record(job, "replanned_with_drops" if dropped else "replanned"),
            Log("info", f"plan {new.generation} ({job.reason}): {len(plan.route.order)} stops "
                        f"{' '.join(plan.route.order)}, {plan.route.length_m:.0f} m"),
            PublishPlan()]  # the plan first: whoever gets the reply finds the retained plan current
    if job.event_id is not None and in_flight and new.authority.pilot_has_control:
        # Uploaded, so a pilot who hands back finds it current; not started: not our mode to choose.
        left_out = f"; left out: {', '.join(sorted(dropped))}" if dropped else ""
        out.append(Reply(job.event_id, Result.ACCEPTED,
                         f"{new.authority.describe()}: plan uploaded, not started{left_out}"))
    elif job.event_id is not None and launching:
        # Answered once the vehicle has taken the mission (armed, in the mission mode) or has not:
        # an operator must not read "replanned" for a vehicle that never leaves the ground (issue 18).
        if state.launch_reply is not None:
            out.append(state.launch_reply)  # an earlier start's answer: its plan was uploaded, then replaced
        new = replace(new, launch_reply=Reply(job.event_id, Result.REPLANNED_WITH_DROPS if dropped
                                              else Result.REPLANNED, dropped=dropped))
    elif job.event_id is not None:
        out.append(Reply(job.event_id, Result.REPLANNED_WITH_DROPS if dropped else Result.REPLANNED,
                         dropped=dropped))
    if skipped:
        # Resumed past the passed stops: the plan's first leg is no longer the one flown.
        judged, resume, replan = replace(new, first_leg_replans=0), [], []
    else:
        from_here = Replan("first leg from the vehicle's position", None, now, u.vehicle or job.vehicle)
        judged, resume, replan = _first_leg(state, new, u, escaping, in_flight, from_here, "the mission")
    out += [*resume, *vehicle_commands]
    if (passed or skipped) and in_flight:
        # Replanned without them from where the vehicle is: that plan's first leg is judged then.
        out += [Log("warning", f"{', '.join(passed) or 'stops'} passed during the upload: replanning without them"
                               + (f" (resumed at item {u.resumed_at}, past them)" if skipped else "")),
                UnderLock(Replan("stops passed during the upload", None, now, u.vehicle or job.vehicle))]
        return replace(judged, first_leg_replans=state.first_leg_replans), out
    return judged, [*out, *replan]


def _plan_again_for_retry(state: MissionState, u: Uploaded) -> tuple[MissionState, Out]:
    """An attempt in flight failed and another is due: planned again from where the vehicle is now,
    without the stops it has done meanwhile. The plan of the failed attempt was made from where the
    vehicle was seconds ago; flown now, it would turn back (and service stops twice)."""
    job = u.job
    vehicle = u.vehicle or job.vehicle
    done = job.world.done | _done_in_force(state, job.new_mission)
    world = replace(job.world, done=done)
    situation = replace(_flying_from(state, vehicle), done_stops=done)
    again = replace(job, world=world, situation=situation, vehicle=vehicle, attempts_before=u.attempts)
    return replace(state, uploading=False, sending=()), [
        Log("info", f"plan {job.reason}: planned again from where the vehicle is for upload attempt "
                    f"{u.attempts + 1}"), MakePlan(again)]


def _first_leg(before: MissionState, new: MissionState, u: Uploaded, escaping: set[str], in_flight: bool,
               again: GoHome | Replan, what: str) -> tuple[MissionState, Out, Out]:
    """The new plan's first leg, judged from where the vehicle is when the upload is confirmed: the
    state, the commands that go before the vehicle commands (resume ahead on the lead-in) and those
    that go after them (plan ``again`` from here).

    The plan's first leg was checked from where the vehicle was when it was planned; the autopilot
    flies it from where the vehicle is when the mission is in (PX4 and ArduPilot both go straight to
    the current item). Moved on meanwhile (a slow upload, a fast vehicle), that leg may cut into a
    zone's margin, or lie behind the vehicle: then it goes on along the lead-in if it can, else it
    plans again from here at once -- the way home as much as any plan."""
    if not in_flight or new.authority.pilot_has_control:
        return replace(new, first_leg_replans=0), [], []
    plan = u.plan
    ahead = _lead_in_item_ahead(plan, u.vehicle, escaping)
    if ahead is not None:
        # Passed the lead-in's first item along the way the old plan flew: go on to the next one
        # rather than turn back (its way is the lead-in's own, checked when planned).
        return replace(new, first_leg_replans=0, current_index=ahead), [
            Log("info", f"the vehicle moved on along the lead-in of {what} during the upload: "
                        f"resuming at item {ahead}, ahead of it"),
            SetCurrent(ahead, new.generation)], []
    problem = _first_leg_problem(plan, u.vehicle, escaping)
    if problem is None:
        return replace(new, first_leg_replans=0), [], []
    if before.first_leg_replans >= FIRST_LEG_REPLANS:
        return replace(new, first_leg_replans=0), [], [
            Log("error", f"{problem} after {FIRST_LEG_REPLANS} replans: flying it (the geofence stays armed)")]
    return replace(new, first_leg_replans=before.first_leg_replans + 1), [], [
        Log("warning", f"the vehicle moved on during the upload: {problem}; replanning {what} from where it is"),
        UnderLock(again)]


FIRST_LEG_REPLANS = 3  # at most this many in a row: each one starts from where the vehicle is then
LEAD_IN_OVERRUN_M = 2.0  # past its lead-in by more, the vehicle would turn back for it


def _travel(before: VehicleState, after: VehicleState | None) -> float:
    if after is None or before.position is None or after.position is None or before.position_stale \
            or after.position_stale:
        return 0.0
    return math.dist(before.position, after.position)


def _first_leg_problem(plan: Plan, vehicle: VehicleState | None, escaping: set[str]) -> str | None:
    """What is wrong with the plan's first leg flown from where the vehicle is now, if anything."""
    blocked = _first_leg_blocked(plan, vehicle, escaping)
    if blocked is not None:
        return (f"its first leg from here passes {blocked.distance_m:.1f} m from {blocked.keepout} "
                f"(margin {plan.spec.safety_margin_m:g} m)")
    overrun = _lead_in_overrun(plan, vehicle)
    if overrun is not None:
        return f"it is {overrun:.0f} m past the plan's lead-in (it would turn back for it)"
    return None


def _lead_in_overrun(plan: Plan, vehicle: VehicleState | None) -> float | None:
    """How far the vehicle has flown past the plan's first lead-in item, if by more than
    LEAD_IN_OVERRUN_M: the autopilot would turn back for it."""
    lead, start = plan.route.lead_in, plan.route.start
    if lead is None or vehicle is None or vehicle.position is None or vehicle.position_stale:
        return None
    path = [start, *plan.route.lead_in_via, lead]
    first = math.dist(path[0], path[1])
    if first <= 0:
        return None
    past = _distance_along(path, vehicle.position) - first
    return past if past > LEAD_IN_OVERRUN_M else None


RESTORE_REPLANS = 2  # failed restores in a row answered by a fresh plan; after that the vehicle holds


def _on_restored(state: MissionState, r: Restored, now: float) -> tuple[MissionState, Out]:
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
    new, hold = _select(replace(new, last_decision=f"hold: restore failed: {r.error}"), HOLD)
    if failures > RESTORE_REPLANS or r.vehicle is None or state.world is None:
        return new, [Log("error", f"{what}; holding for the operator ({failures} restores failed)"), *hold]
    return new, [Log("error", f"{what}; holding and planning again from where it is"), *hold,
                 UnderLock(Replan("restore failed", None, now, r.vehicle))]


def _on_set_current_failed(state: MissionState, e: SetCurrentFailed, now: float) -> tuple[MissionState, Out]:
    """The autopilot turns back for the lead-in's first item: plan again from where the vehicle is."""
    if e.generation != state.generation or not state.in_air or state.authority.pilot_has_control:
        return state, []  # another plan (or the pilot) flies by now
    return state, [Log("warning", f"the autopilot did not resume at the lead-in item ahead ({e.error}); "
                                  f"replanning from where the vehicle is"),
                   UnderLock(Replan("first leg from the vehicle's position", None, now, e.vehicle))]


def _lead_in_item_ahead(plan: Plan, vehicle: VehicleState | None, escaping: set[str]) -> int | None:
    """The lead-in item to resume at when the vehicle has passed the first one (by more than
    LEAD_IN_OVERRUN_M) along the lead-in's way: the first one still ahead of it (the last up to
    LEAD_IN_OVERRUN_M behind: the autopilot takes it as reached), if the way there keeps the margin."""
    if not plan.route.lead_in_via or _lead_in_overrun(plan, vehicle) is None:
        return None
    assert vehicle is not None and vehicle.position is not None
    path = [plan.route.start, *plan.route.lead_in_via, plan.route.lead_in]
    along, offset = _along_and_offset(path, vehicle.position)
    items = [k for k, item in enumerate(plan.flight.items) if item.role is ItemRole.LEAD_IN]
    if offset > PATH_AHEAD_OFFSET_M or len(items) != len(path) - 1:
        return None  # off its way, or not the items this lead-in made: the first-leg check decides
    reach = math.dist(path[0], path[1])
    for n, k in enumerate(items[1:], start=1):
        reach += math.dist(path[n], path[n + 1])
        last = n == len(items) - 1
        if reach - along > (-LEAD_IN_OVERRUN_M if last else 0.0):
            return None if _first_leg_blocked(plan, vehicle, escaping, first=k) is not None else k
    return None


def _distance_along(path: Sequence[Point], p: Point) -> float:
    """How far along ``path`` the point of it nearest ``p`` lies (the path extended at both ends)."""
    return _along_and_offset(path, p)[0]


def _along_and_offset(path: Sequence[Point], p: Point) -> tuple[float, float]:
    """:func:`_distance_along`, and how far ``p`` is from that point."""
    best: tuple[float, float] | None = None  # (offset, along)
    done = 0.0
    last = len(path) - 2
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        length = math.dist(a, b)
        q = _segment_point(p, a, b, -math.inf if k == 0 else 0.0, math.inf if k == last else 1.0)
        offset = math.dist(p, q)
        toward = (q[0] - a[0]) * (b[0] - a[0]) + (q[1] - a[1]) * (b[1] - a[1])
        along = done + math.copysign(math.dist(a, q), toward)
        if best is None or offset < best[0] - 1e-9:
            best = (offset, along)
        done += length
    return (best[1], best[0]) if best is not None else (0.0, math.inf)


def _first_leg_blocked(plan: Plan, vehicle: VehicleState | None, escaping: set[str],
                       first: int = 0) -> LegClearance | None:
    """The keep-out whose margin the leg from the vehicle's position now to the plan's first item
    (from item ``first`` on) cuts, if any (keep-outs the plan leaves by the shortest way excepted)."""
    if vehicle is None or vehicle.position is None or vehicle.position_stale:
        return None
    first_leg = [c for c in leg_clearances(plan.spec, plan.flight.items[first:], vehicle.position)
                 if c.from_seq is None and c.keepout not in escaping]
    worst = min(first_leg, key=lambda c: c.distance_m, default=None)
    if worst is None or worst.distance_m >= plan.spec.safety_margin_m - GEO_ROUNDING_M:
        return None
    return worst


def _fly_the_new_plan(state: MissionState, plan: Plan, in_flight: bool) -> tuple[MissionState, Out]:
    """In flight: the plan's speed (the DO_CHANGE_SPEED the in-flight upload skips), and the
    mission mode again if the agent itself held for want of a safe plan."""
    if not in_flight or state.authority.pilot_has_control:
        return state, []
    # ArduPilot refuses the speed command outside AUTO/GUIDED: not fatal, the mission has its own.
    out: Out = [SetSpeed(plan.spec.cruise_speed_m_s)]
    if not state.paused and state.authority.commanded == HOLD:
        # A hold the agent did not select is the pilot's or a failsafe's: never overridden.
        state, select = _select(state, MISSION)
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
        new, out = _select(state, HOLD)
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
            new, home = _go_home(new, reason, job.event_id, job.vehicle, now, answer)
            return new, [*out, *home]
        suffix = "holding position" if not new.authority.pilot_has_control \
            else f"{new.authority.describe()}: not commanding a hold"
        reply = Reply(job.event_id, Result.FAILED, f"{reason}; {suffix}") if job.event_id is not None else None
        new, select = _select(new, HOLD, event_id=job.event_id, then=reply)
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


def _on_take_off_ended(state: MissionState, e: TakeOffEnded, now: float) -> tuple[MissionState, Out]:
    new = replace(state, taking_off=False, launch_reply=None)
    answer = state.launch_reply
    if e.error is None:
        return new, [answer] if answer is not None else []
    out: Out = [Log("error", f"take-off failed: {e.error} (the mission stays uploaded; send resume or start_mission)")]
    if answer is not None:
        out.append(Reply(answer.event_id, Result.FAILED,
                         f"the plan is uploaded, but the vehicle did not take off: {e.error}", answer.dropped))
    return replace(new, last_decision=f"take-off failed: {e.error}"), out


def _select(state: MissionState, mode: str, *, event_id: str | None = None,
            then: Reply | None = None) -> tuple[MissionState, Out]:
    """Select ``mode`` only while the agent has control: a mode somebody else chose is never overridden."""
    if state.authority.pilot_has_control:
        out: Out = [Log("info", f"not selecting {mode}: {state.authority.describe()}")]
        if then is not None:
            out.append(then)
        return state, out
    return replace(state, authority=state.authority.commanding(mode)), [SelectMode(mode, event_id, then)]


def _on_mode_set(state: MissionState, m: ModeSet, now: float) -> tuple[MissionState, Out]:
    if m.error is None:
        out: Out = [Persist()] if m.mode == HOLD and state.paused else []
        return state, [*out, m.then] if m.then is not None else out
    new = state
    if m.undo_pause and state.paused:
        new = replace(state, paused=False)  # the pause did not take: the vehicle flies on
    return new, [Reply(m.event_id, Result.FAILED, m.error)] if m.event_id is not None else [
        Log("warning", f"{m.mode}: {m.error}")]


def _on_supervise(state: MissionState, s: Supervise, now: float) -> tuple[MissionState, Out]:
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
            and _clear_of(world.spec, state.withheld_fence, vehicle.position):
        out.append(UploadFence(plan.flight.fence))
    stalled = not state.paused and state.supervisor.stalled(s.t_vehicle, _expected_s(state, world.spec, vehicle))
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
        new, begun = _begin(new, None, reason=f"supervision: {decision.reason}", event_id=None, event_type=None,
                            received=now, vehicle=vehicle)
        return new, [*out, *begun]
    if decision.action is Action.RETURN and not state.returning:
        new, home = _go_home(new, decision.reason, None, vehicle, now, None)
        return new, [*out, *home]
    if decision.action is Action.HOLD:
        new, select = _select(new, HOLD)
        return new, [*out, *select]
    return new, out


def _on_fence_restored(state: MissionState, f: FenceRestored, now: float) -> tuple[MissionState, Out]:
    if f.error is not None:
        return state, [Log("warning", f"fence: could not add the zones back ({f.error}); trying again")]
    zones = ", ".join(sorted(state.withheld_fence))
    return replace(state, withheld_fence=frozenset()), [Log("info", f"fence: {zones} added back now that the "
                                                                    f"vehicle is clear")]


_HANDLERS: dict[type, Any] = {
    Restore: _on_restore, LinkUp: _on_link_up, LinkDown: _on_link_down, Status: _on_status, ModeName: _on_mode_name,
    Progress: _on_progress, ItemReached: _on_item_reached, PositionFix: _on_position_fix, Ready: _on_ready,
    StartMission: _on_start, ChangeGoals: _on_change, Pause: _on_pause,
    Resume: _on_resume, ReturnHome: _on_return_home, GoHome: _on_go_home, Replan: _on_replan,
    Supervise: _on_supervise, Planned: _on_planned, Uploaded: _on_uploaded, ModeSet: _on_mode_set,
    TakeOffEnded: _on_take_off_ended, FenceRestored: _on_fence_restored, SetCurrentFailed: _on_set_current_failed,
    Restored: _on_restored,
}


# -- SAM and TSM over the plan in force -------------------------------------------------------------


def check_before_upload(spec: MissionSpec, plan: Plan) -> None:
    """Independent of the planner: every leg from where the vehicle is, against the world. Raises
    ValidationError. Every plan passes here before an :class:`Upload` is made of it."""
    start = plan.route.start
    pending = [t.id for t in plan.spec.targets if t.id not in plan.situation.done_stops]
    escaping = plan.reach.escape.inside if plan.reach.escape else ()
    validate_items(spec if not plan.dropped else plan.spec, plan.flight.items, start=start,
                   on_ground=not plan.situation.airborne, pending_targets=pending, escaping=escaping)
    if plan.dropped:
        # Also against the full world: dropped targets change no keep-outs.
        validate_items(dataclasses.replace(spec, targets=plan.spec.targets), plan.flight.items, start=start,
                       on_ground=not plan.situation.airborne, pending_targets=pending, escaping=escaping)


def beyond_reach(settings: Settings, plan: Plan, spec: MissionSpec, vehicle: VehicleState) -> str | None:
    """Why the vehicle cannot fly ``plan`` (range cap, battery above the reserve), or None."""
    caps = [c for c in (settings.max_range_m, spec.vehicle.max_range_m) if c is not None]
    budget = EnergyBudget(battery_fraction=vehicle.battery_fraction, drain_per_s=vehicle.battery_drain_per_s,
                          endurance_s=settings.endurance_s or spec.vehicle.endurance_s,
                          max_range_m=min(caps) if caps else None)
    return infeasibility(plan.flight.distance_m, plan.flight.flight_time_s, budget)


def current_plan_blocked(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> bool:
    situation = situation_of(state, spec, vehicle)
    return situation is not None and (situation.has(Finding.LEG_BLOCKED) or situation.has(Finding.INSIDE_ZONE))


def situation_of(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> Situation | None:
    """SAM: the vehicle and the rest of the plan in force, against ``spec``'s world."""
    if not state.items or state.plan is None:
        return None
    index = max(0, min(state.current_index or 0, len(state.items) - 1))
    points = nav_points(state.plan, state.items)
    path = [p for k, p in points if k >= index]
    remaining = 0.0
    if vehicle.position is not None and path:
        remaining = sum(math.dist(a, b) for a, b in itertools.pairwise([vehicle.position, *path]))
    before = [p for k, p in points if k < index]
    escaping = state.plan.reach.escape.inside if state.plan.reach.escape else ()
    known = {k.id for k in state.plan.space.keepouts}
    # The autopilot's current item is only ours once the upload is confirmed and reported anew.
    fresh = not state.uploading and state.reported
    endurance = state.settings.endurance_s or spec.vehicle.endurance_s
    return assess(spec, position=vehicle.position if vehicle.in_air else None, remaining_path=path,
                  remaining_m=remaining,
                  battery_fraction=None if vehicle.battery_stale else vehicle.battery_fraction,
                  drain_per_s=vehicle.drain_per_s(endurance), drain_source=vehicle.drain_source(endurance),
                  telemetry_stale=vehicle.link_stale,
                  leg_from=(before[-1] if before else None) if fresh else None, escaping=escaping,
                  planned_around=known)


def nav_points(plan: Plan, items: Sequence[MissionItem]) -> list[tuple[int, Point]]:
    """The items that end a leg, with their local positions."""
    frame = LocalFrame(plan.spec.origin)
    nav = [(k, i) for k, i in enumerate(items) if i.command in LEG_ENDS and i.frame in GLOBAL_INT_FRAMES]
    if not nav:
        return []
    local = frame.to_local_many([(i.x / 1e7, i.y / 1e7) for _, i in nav])
    return [(k, (float(x), float(y))) for (k, _), (x, y) in zip(nav, local, strict=True)]


def _leg_length(plan: Plan, items: Sequence[MissionItem], index: int) -> float:
    """Length of the leg that ends at item ``index`` (0 for commands that do not move)."""
    points = nav_points(plan, items)
    if points and points[0][0] == index:
        # The first leg starts where the plan does (home, or the vehicle in flight), not at 0 m.
        return math.dist(plan.route.start, points[0][1])
    for (_, p0), (k1, p1) in itertools.pairwise(points):
        if k1 == index:
            return math.dist(p0, p1)
    return 0.0


def _expected_s(state: MissionState, spec: MissionSpec, vehicle: VehicleState) -> float:
    """TSM: how long the current item should take (its leg and its task)."""
    index = state.supervisor.current_index
    if state.plan is None or index is None or not 0 <= index < len(state.items):
        return 60.0
    leg = _leg_length(state.plan, state.items, index)
    if state.items[index].command == NAV_RETURN_TO_LAUNCH and vehicle.position is not None:
        leg = math.dist(vehicle.position, spec.home)
    return expected_item_time_s(state.items, index, leg, spec.cruise_speed_m_s, spec.cruise_altitude_m)


def _clear_of(spec: MissionSpec, zone_ids: frozenset[str], position: Point | None) -> bool:
    if position is None:
        return False
    import shapely
    p = shapely.Point(position)
    return all(shapely.Polygon(z.polygon).distance(p) > spec.safety_margin_m
               for z in spec.no_fly_zones if z.id in zone_ids)

