"""The three things the agent's shell talks to, as protocols: the vehicle, the broker, the disk.

:class:`~umca.agent.vehicle.VehicleLink` (MAVSDK), :class:`~umca.agent.mqtt.MqttLink` (aiomqtt)
and :class:`~umca.agent.state_store.StateStore` are the real ones; the tests ship scripted fakes
of each (``tests/agent/fakes.py``), so the shell's wiring is tested without a simulator.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from contextlib import AbstractAsyncContextManager
from typing import Any, Protocol

from umca.agent.dialect import Dialect
from umca.agent.vehicle import Sample, UploadConfirmation
from umca.modules.fence_status import FenceStatus
from umca.modules.trajectory import MissionItem

WaitCurrent = Callable[[int, int | None], Awaitable[None]]


class Vehicle(Protocol):
    """A connected autopilot (what :class:`~umca.agent.vehicle.VehicleLink` offers the agent)."""

    dialect: Dialect
    autopilot: str
    autopilot_mode: str
    home: tuple[float, float, float] | None
    target: tuple[int, int]
    fence_zones: int
    transferred: int | None  # an acknowledged mission transfer not confirmed yet (the vehicle holds it)

    @property
    def waiting(self) -> str | None: ...
    @property
    def fence(self) -> FenceStatus: ...  # whether the autopilot enforces the uploaded zones, and why
    @property
    def confirmation(self) -> UploadConfirmation | None: ...  # how the last upload was confirmed

    async def stream(self, sink: Callable[[Sample], None]) -> None: ...
    async def upload(self, items: Sequence[MissionItem], fence: Sequence[MissionItem], *, resume: int | None,
                     in_flight: bool, wait_current: WaitCurrent | None = None,
                     resume_now: Callable[[], int] | None = None) -> UploadConfirmation: ...
    async def cancel_upload(self) -> None: ...
    async def set_current(self, index: int) -> None: ...  # our item ``index`` becomes the current one
    def transferred_invalid(self) -> str | None: ...  # why the vehicle found that transfer not valid
    async def upload_fence(self, fence: Sequence[MissionItem]) -> None: ...
    async def take_off_and_start(self, altitude_m: float, *, start_mission: Callable[[], bool]) -> None: ...
    async def hold(self) -> None: ...
    async def resume(self) -> None: ...
    async def return_home(self) -> None: ...
    async def set_speed(self, speed_m_s: float) -> None: ...
    async def camera_off(self) -> int: ...  # distance triggering off; the MAV_RESULT


class Broker(Protocol):
    """The MQTT link of one vehicle: inbound event payloads, outbound replies / status / plan."""

    @property
    def state(self) -> Any: ...  # MqttLinkState: .as_dict()

    def messages(self) -> AsyncIterator[bytes]: ...
    async def publish(self, topic_suffix: str, payload: dict[str, Any], qos: int = 1,
                      retain: bool = False) -> None: ...


class StateStore(Protocol):
    def load(self) -> dict[str, Any] | None: ...
    def save(self, state: dict[str, Any]) -> None: ...


VehicleFactory = Callable[[], AbstractAsyncContextManager[Vehicle]]
BrokerFactory = Callable[[], AbstractAsyncContextManager[Broker]]
