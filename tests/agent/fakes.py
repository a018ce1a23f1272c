"""Scripted fakes of the agent's three ports (:mod:`umca.agent.ports`): vehicle, broker, state store.

They test the shell's wiring (lanes, preemption, replies, persistence) in milliseconds. They
model no autopilot behaviour beyond what a test scripts: autopilot behaviour is the simulator's
job (``sitl_scripts/sim``, sources named there) and the real SITL's (``tests/sitl``).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from umca.agent.dialect import DIALECTS, Dialect
from umca.agent.errors import CommandRejected, LinkError
from umca.agent.vehicle import MissionCurrentSample, PositionSample, Sample, StatusSample, UploadConfirmation
from umca.modules import contract
from umca.modules.fence_status import FenceStatus
from umca.modules.trajectory import MissionItem

ORIGIN = (47.397742, 8.545594, 488.0)


@dataclass
class Call:
    name: str
    t: float  # loop time when the call was made
    args: tuple[Any, ...] = ()


@dataclass
class UploadStep:
    """One scripted upload attempt: how long it takes, and whether it fails (a lossy link's timeout)."""

    seconds: float = 0.0
    fails: bool = False
    during: Callable[[], None] | None = None  # what happens while the transfer runs (the vehicle flies on)


class FakeVehicle:
    """A vehicle that is where the test puts it and does what the script says.

    ``uploads`` scripts the attempts in order (then every attempt succeeds at once). Mode commands
    are recorded with the loop time they were *sent* (before any acknowledgement).
    """

    def __init__(self, *, in_air: bool = False, dialect: str = "px4", uploads: Sequence[UploadStep] = (),
                 set_current_refused: bool = False) -> None:
        self.dialect: Dialect = DIALECTS[dialect]
        self.autopilot = dialect
        self.autopilot_mode = ""
        self.home: tuple[float, float, float] | None = ORIGIN
        self.target = (1, 1)
        self.fence_zones = 0
        self.waiting: str | None = None
        self.fence = FenceStatus(None, "fake")
        self.confirmation: UploadConfirmation | None = None
        self.set_current_refused = set_current_refused  # scripted: MISSION_SET_CURRENT refused
        self.transferred: int | None = None  # as VehicleLink: an acknowledged transfer not confirmed yet
        self.invalid_reason: str | None = None  # scripted: the vehicle found that transfer not valid
        self.in_air = in_air
        self.mode = "mission" if in_air else "hold"
        self.calls: list[Call] = []
        self.uploads = list(uploads)
        self._sink: Callable[[Sample], None] | None = None
        self._t = 0.0

    async def __aenter__(self) -> FakeVehicle:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _record(self, name: str, *args: Any) -> None:
        self.calls.append(Call(name, self._now(), args))

    def transferred_invalid(self) -> str | None:
        return self.invalid_reason if self.transferred is not None else None

    def called(self, name: str) -> list[Call]:
        return [c for c in self.calls if c.name == name]

    def emit(self, sample: Sample) -> None:
        if self._sink is not None:
            self._sink(sample)

    async def stream(self, sink: Callable[[Sample], None]) -> None:
        self._sink = sink
        sink(StatusSample(armed=self.in_air, in_air=self.in_air, mode=self.mode))
        while True:
            self._t += 0.05
            sink(PositionSample(self._t, ORIGIN[0], ORIGIN[1] + 0.0005, 30.0 if self.in_air else 0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.05)

    async def upload(self, items: Sequence[MissionItem], fence: Sequence[MissionItem], *, resume: int | None,
                     in_flight: bool, wait_current: Any = None, resume_now: Any = None) -> UploadConfirmation:
        self._record("upload", len(items), resume)
        step = self.uploads.pop(0) if self.uploads else UploadStep()
        await asyncio.sleep(step.seconds)
        if step.during is not None:
            step.during()
        if step.fails:
            raise LinkError("upload: timeout (no MISSION_ACK)")
        self.confirmation = UploadConfirmation("readback", None)
        if in_flight and resume is not None and not self.dialect.atomic_upload:
            # As VehicleLink: an autopilot writing in place is set to go on at the transfer's end.
            at = resume_now() if resume_now is not None else resume
            # Its set_current, never refused here: set_current_refused scripts the SetCurrent command.
            self._record("resume_at", at)
            self.emit(MissionCurrentSample(at + self.dialect.offset, len(items) + self.dialect.offset, 3))
            self.confirmation = UploadConfirmation("readback", None, resumed_at=at)
        elif in_flight and resume is not None:
            # MISSION_CURRENT at the resume item comes after the agent started waiting for it.
            current = MissionCurrentSample(resume + self.dialect.offset, len(items) + self.dialect.offset, 3)
            asyncio.get_running_loop().call_later(0.01, self.emit, current)
            if wait_current is not None:
                await wait_current(resume + self.dialect.offset, None)
        return self.confirmation

    async def cancel_upload(self) -> None:
        self._record("cancel_upload")

    async def set_current(self, index: int) -> None:
        self._record("set_current", index)
        if self.set_current_refused:
            raise CommandRejected("DENIED", "set_current_mission_item", (index,))
        self.emit(MissionCurrentSample(index + self.dialect.offset, 0, 3))

    async def upload_fence(self, fence: Sequence[MissionItem]) -> None:
        self._record("upload_fence", len(fence))

    async def take_off_and_start(self, altitude_m: float, *, start_mission: Callable[[], bool]) -> None:
        self._record("take_off", altitude_m)
        self.in_air = True
        self.emit(StatusSample(armed=True, in_air=True, mode="takeoff"))
        await asyncio.sleep(0.05)
        if start_mission():
            self._set_mode("mission")

    def _set_mode(self, mode: str) -> None:
        self.mode = mode
        self.emit(StatusSample(mode=mode))

    async def hold(self) -> None:
        self._record("hold")
        self._set_mode("hold")

    async def resume(self) -> None:
        self._record("resume")
        self._set_mode("mission")

    async def return_home(self) -> None:
        self._record("return_home")
        self._set_mode("return_to_launch")

    async def set_speed(self, speed_m_s: float) -> None:
        self._record("set_speed", speed_m_s)

    async def camera_off(self) -> int:
        self._record("camera_off")
        return 0


@dataclass
class _LinkState:
    def as_dict(self) -> dict[str, Any]:
        return {"connected": True}


@dataclass
class Published:
    suffix: str
    payload: dict[str, Any]
    retain: bool
    t: float


class FakeBroker:
    """The broker as the agent sees it: payloads in, publications recorded with their loop time."""

    def __init__(self) -> None:
        self.inbound: asyncio.Queue[bytes] = asyncio.Queue()
        self.published: list[Published] = []
        self.state = _LinkState()
        self._changed = asyncio.Event()

    async def __aenter__(self) -> FakeBroker:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    def send(self, event: dict[str, Any]) -> float:
        """An operator event; returns the loop time it was handed to the agent."""
        self.inbound.put_nowait(json.dumps(event).encode())
        return asyncio.get_running_loop().time()

    async def messages(self) -> AsyncIterator[bytes]:
        while True:
            yield await self.inbound.get()

    async def publish(self, topic_suffix: str, payload: dict[str, Any], qos: int = 1, retain: bool = False) -> None:
        self.published.append(Published(topic_suffix, payload, retain, asyncio.get_running_loop().time()))
        self._changed.set()

    def replies(self, event_id: str | None = None) -> list[dict[str, Any]]:
        return [p.payload for p in self.published if p.suffix == contract.REPLY
                and (event_id is None or p.payload.get("id") == event_id)]

    async def reply(self, event_id: str, timeout: float = 10.0) -> dict[str, Any]:
        async def wait() -> dict[str, Any]:
            while not (found := self.replies(event_id)):
                self._changed.clear()
                await self._changed.wait()
            return found[0]
        return await asyncio.wait_for(wait(), timeout)


@dataclass
class MemoryStore:
    """The state store in memory; ``saves`` counts the writes."""

    state: dict[str, Any] | None = None
    saves: list[dict[str, Any]] = field(default_factory=list)

    def load(self) -> dict[str, Any] | None:
        return None if self.state is None else dict(self.state)

    def save(self, state: dict[str, Any]) -> None:
        self.state = dict(state)
        self.saves.append(dict(state))
