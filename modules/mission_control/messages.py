"""Mission control's inputs and commands: the values ``step`` takes and returns.

Inputs are what the agent's shell makes of telemetry, operator events, timer ticks and the
outcomes of the commands it carried out; commands are what it carries out. A :class:`PlanJob`
is the context of the decision that started a plan, carried through :class:`MakePlan` ->
:class:`Planned` -> :class:`Upload` -> :class:`Uploaded`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from umca.modules.contract import Result
from umca.modules.mission import MissionSpec, Point
from umca.modules.perception import Change, World
from umca.modules.planning import Plan, VehicleSituation
from umca.modules.state_estimation import VehicleState
from umca.modules.trajectory import MissionItem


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


@dataclass(frozen=True, slots=True)
class TransferEnded:
    """An in-flight transfer of ``items`` to an autopilot that writes uploads in place (ArduPilot) has
    ended: the vehicle flies on into them at once, so where it goes on is decided now, before the
    read-back (which takes seconds on a lossy link). Answered by one :class:`ResumeAt`."""

    items: tuple[MissionItem, ...]
    resume: int  # the plan's resume item
    new_mission: bool = False


Input = (Restore | LinkUp | LinkDown | Status | ModeName | Progress | ItemReached | PositionFix | Ready | StartMission
         | ChangeGoals | Pause | Resume | ReturnHome | GoHome | Replan | Supervise | Planned | Uploaded | ModeSet
         | TakeOffEnded | FenceRestored | SetCurrentFailed | Restored | TransferEnded)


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
class CameraOff:
    """MAV_CMD_DO_SET_CAM_TRIGG_DIST 0 as a command, before an in-flight upload replaces a plan whose
    passes trigger the camera: the autopilot keeps a trigger distance across uploads, and an
    in-flight upload resumes at its first navigation item, past any DO item before it."""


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


@dataclass(frozen=True, slots=True)
class ResumeAt:
    """The answer to :class:`TransferEnded`: make ``index`` current at once (the plan's resume item,
    or past the stops at its head the vehicle did while the transfer ran)."""

    index: int


Command = (Reply | MakePlan | Upload | SelectMode | TakeOff | SetSpeed | SetCurrent | CancelReplan | UnderLock
           | UploadFence
           | PublishPlan | Persist | Record | Log | ResumeAt)


Out = list[Command]
