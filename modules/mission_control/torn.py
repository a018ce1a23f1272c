"""What the vehicle may hold: the bookkeeping of uploads an autopilot writes in place.

ArduPilot writes an upload item by item over the mission it flies (notes 7.4), so during an
upload, and after one that failed, an item number may name an item of any mission sent since
the last confirmed one; PX4 swaps whole missions at its ack (MAVLink mission protocol). A stop
counts done only if it is done by every numbering the vehicle may hold.
"""

from __future__ import annotations

from collections.abc import Sequence

from umca.modules.mission_control.messages import Log, Out, ResumeAt, TransferEnded
from umca.modules.mission_control.state import MissionState
from umca.modules.task_supervision import done_stops, last_item_of_stops
from umca.modules.trajectory import MissionItem


def missions_held(state: MissionState) -> tuple[tuple[MissionItem, ...], ...]:
    """Every mission the vehicle may hold now: the confirmed one, those written in place and not
    confirmed (ArduPilot), and the one being uploaded (PX4 swaps to it at its ack)."""
    held: list[tuple[MissionItem, ...]] = []
    for items in (state.items, *state.unconfirmed, state.sending):
        if items and all(items is not h for h in held):
            held.append(items)
    return tuple(held)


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


def done_in_force(state: MissionState, new_mission: bool) -> frozenset[str]:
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
    done = done_in_force(state, new_mission)
    ends = sorted((k, stop) for stop, k in last_item_of_stops(items).items() if k >= resume)
    at = resume
    for k, stop in ends:
        if stop not in done:
            break
        at = k + 1
    if at == resume:
        return resume
    return next((j for j in range(at, len(items)) if items[j].is_navigation), resume)


def on_transfer_ended(state: MissionState, t: TransferEnded, now: float) -> tuple[MissionState, Out]:
    """Where the vehicle goes on once an in-place transfer has ended (see :func:`resume_after_transfer`);
    a move past the plan's resume item is logged, and the confirmation carries it (``Uploaded.resumed_at``)."""
    at = resume_after_transfer(state, t.items, t.resume, new_mission=t.new_mission)
    out: Out = [ResumeAt(at)]
    if at != t.resume:
        out.append(Log("info", f"mission: going on at item {at}, not {t.resume}: the stops between were done "
                               "while the transfer ran"))
    return state, out


def resume_item(items: Sequence[MissionItem]) -> int:
    """Where an in-flight upload resumes: the first navigation item. A DO_ item made current is
    executed and left at once, so MISSION_CURRENT would never confirm it (and MAVSDK's set_current
    never returns)."""
    return next((k for k, item in enumerate(items) if item.is_navigation), 0)
