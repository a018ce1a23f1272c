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

The package, along its seams (``step`` is the one entry point; the parts import one way,
messages -> state -> torn, first_leg, assessment -> replanning -> operator, supervision):

- :mod:`.messages` -- the inputs and the commands;
- :mod:`.state` -- :class:`MissionState`, its phase, what is persisted;
- :mod:`.torn` -- what the vehicle may hold while uploads are written in place (ArduPilot), and where
  it goes on when such a transfer ends;
- :mod:`.first_leg` -- the lead-in and the first leg of a plan made in flight;
- :mod:`.assessment` -- SAM and TSM over the plan in force, the pre-upload check;
- handlers by the input's source: :mod:`.vehicle_reports`, :mod:`.operator`, :mod:`.replanning`
  (planned, uploaded, failed, restored), :mod:`.supervision`.
"""

from __future__ import annotations

from typing import Any

from umca.modules.mission_control.assessment import (
    beyond_reach,
    check_before_upload,
    current_plan_blocked,
    nav_points,
    situation_of,
)
from umca.modules.mission_control.first_leg import FIRST_LEG_REPLANS, LEAD_IN_OVERRUN_M
from umca.modules.mission_control.messages import (
    CameraOff,
    CancelReplan,
    ChangeGoals,
    Command,
    FenceRestored,
    GoHome,
    Input,
    ItemReached,
    LinkDown,
    LinkUp,
    Log,
    MakePlan,
    ModeName,
    ModeSet,
    Out,
    Pause,
    Persist,
    PlanJob,
    Planned,
    PositionFix,
    Progress,
    PublishPlan,
    Ready,
    Record,
    Replan,
    Reply,
    Restore,
    Restored,
    Resume,
    ResumeAt,
    ReturnHome,
    SelectMode,
    SetCurrent,
    SetCurrentFailed,
    SetSpeed,
    StartMission,
    Status,
    Supervise,
    TakeOff,
    TakeOffEnded,
    TransferEnded,
    UnderLock,
    Upload,
    Uploaded,
    UploadFence,
)
from umca.modules.mission_control.operator import (
    on_change,
    on_go_home,
    on_pause,
    on_ready,
    on_replan,
    on_restore,
    on_resume,
    on_return_home,
    on_start,
)
from umca.modules.mission_control.replanning import (
    RESTORE_REPLANS,
    on_planned,
    on_restored,
    on_set_current_failed,
    on_uploaded,
)
from umca.modules.mission_control.state import (
    FINISH_COMMANDS,
    LAUNCHING_REASONS,
    REPLAN_COOLDOWN_S,
    RETURNING_NOTE,
    SUPERVISED_MODES,
    Flight,
    MissionState,
    Phase,
    Settings,
    home_only,
    persisted,
)
from umca.modules.mission_control.supervision import on_supervise
from umca.modules.mission_control.torn import done_by_every, on_transfer_ended, resume_after_transfer
from umca.modules.mission_control.vehicle_reports import (
    on_fence_restored,
    on_item_reached,
    on_link_down,
    on_link_up,
    on_mode_name,
    on_mode_set,
    on_position_fix,
    on_progress,
    on_status,
    on_take_off_ended,
)


def step(state: MissionState, event: Input, now: float) -> tuple[MissionState, Out]:
    """The state after ``event`` at ``now`` (the agent's monotonic seconds), and what to do."""
    handler = _HANDLERS[type(event)]
    return handler(state, event, now)


_HANDLERS: dict[type, Any] = {
    Restore: on_restore, LinkUp: on_link_up, LinkDown: on_link_down, Status: on_status, ModeName: on_mode_name,
    Progress: on_progress, ItemReached: on_item_reached, PositionFix: on_position_fix, Ready: on_ready,
    StartMission: on_start, ChangeGoals: on_change, Pause: on_pause,
    Resume: on_resume, ReturnHome: on_return_home, GoHome: on_go_home, Replan: on_replan,
    Supervise: on_supervise, Planned: on_planned, Uploaded: on_uploaded, ModeSet: on_mode_set,
    TakeOffEnded: on_take_off_ended, FenceRestored: on_fence_restored, SetCurrentFailed: on_set_current_failed,
    Restored: on_restored, TransferEnded: on_transfer_ended,
}

__all__ = [  # what the agent"s shell and the tests use
    "FINISH_COMMANDS",
    "FIRST_LEG_REPLANS",
    "LAUNCHING_REASONS",
    "LEAD_IN_OVERRUN_M",
    "REPLAN_COOLDOWN_S",
    "RESTORE_REPLANS",
    "RETURNING_NOTE",
    "SUPERVISED_MODES",
    "CameraOff",
    "CancelReplan",
    "ChangeGoals",
    "Command",
    "FenceRestored",
    "Flight",
    "GoHome",
    "Input",
    "ItemReached",
    "LinkDown",
    "LinkUp",
    "Log",
    "MakePlan",
    "MissionState",
    "ModeName",
    "ModeSet",
    "Out",
    "Pause",
    "Persist",
    "Phase",
    "PlanJob",
    "Planned",
    "PositionFix",
    "Progress",
    "PublishPlan",
    "Ready",
    "Record",
    "Replan",
    "Reply",
    "Restore",
    "Restored",
    "Resume",
    "ResumeAt",
    "ReturnHome",
    "SelectMode",
    "SetCurrent",
    "SetCurrentFailed",
    "SetSpeed",
    "Settings",
    "StartMission",
    "Status",
    "Supervise",
    "TakeOff",
    "TakeOffEnded",
    "TransferEnded",
    "UnderLock",
    "Upload",
    "UploadFence",
    "Uploaded",
    "beyond_reach",
    "check_before_upload",
    "current_plan_blocked",
    "done_by_every",
    "home_only",
    "nav_points",
    "persisted",
    "resume_after_transfer",
    "situation_of",
    "step",
]
