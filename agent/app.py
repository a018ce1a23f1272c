"""The onboard agent's shell: wiring between the vehicle, the broker, the disk and mission control.

Every flight decision is :func:`umca.modules.mission_control.step`'s. The shell turns MAVSDK
telemetry, MQTT messages and timers into its inputs, and carries out the commands it returns
through three small ports (:mod:`umca.agent.ports`): the vehicle, the broker, the state store.
One asyncio TaskGroup owns every long-lived loop:

    vehicle   MAVSDK link (reconnected with backoff) -> samples -> USEM, Status / Progress inputs
    mqtt      broker link -> intake: the safety lane (pause, resume, return home) or the ordinary one
    events    ordinary events one at a time, each under the plan lock: plan -> check -> upload -> reply
    safety    safety events at once: cancel the replan in progress, command the vehicle, reply
    supervise 2 Hz Supervise input (SAM + TSM decide: continue / replan / hold / return home)
    status    1 Hz retained status, systemd watchdog (fed only while supervision is alive)
    persist   state writes (fsync) off the event loop, latest wins

Planning and uploading are serialised by one lock, so an event and a supervision replan never
interleave. The previous mission keeps flying until a new one is confirmed.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import Any

from umca.agent.config import AgentConfig
from umca.agent.errors import AgentError, CommandRejected, EventError, LinkError, MissionInvalid
from umca.agent.mqtt import MqttLink
from umca.agent.planner import timed_plan
from umca.agent.ports import Broker, BrokerFactory, StateStore, Vehicle, VehicleFactory
from umca.agent.sdnotify import Notifier
from umca.agent.state_store import StateStore as DiskStore
from umca.agent.vehicle import (
    BatterySample,
    ItemReachedSample,
    LinkSample,
    MissionCurrentSample,
    PositionSample,
    Sample,
    StatusSample,
    StatusTextSample,
    VehicleLink,
    total_matches,
)
from umca.modules import contract as ev
from umca.modules import mission_control as mc
from umca.modules.domain import Domain
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import MissionSpec
from umca.modules.mission_schema import mission_to_dict
from umca.modules.path_planning import FreeSpace, StopGraph
from umca.modules.perception import (
    AddArea,
    AddTarget,
    AddZone,
    Change,
    RemoveTarget,
    RemoveZone,
    SetPriorities,
    World,
)
from umca.modules.pilot_authority import HOLD, MISSION, RETURN, Authority
from umca.modules.plan_export import plan_report
from umca.modules.planning import Plan, PlanningFailure, area_progress
from umca.modules.routing import WorldKey, padded_world, world_of
from umca.modules.state_estimation import Freshness, StateEstimator, VehicleState

log = logging.getLogger("umca.agent")

SUPERVISION_PERIOD_S = 0.5
TELEMETRY_STALE_S = 3.0
SUPERVISION_ROUND_LIMIT_S = 120.0  # a round busy longer (a replan stuck) no longer counts as alive
REMEMBERED_REPLIES = 256
MISSION_COMPLETE = 5
UPLOAD_BACKOFF_S = 0.5

@dataclass
class ReplanRecord:
    """One replanning, for the status, the demo report and the latency benchmark."""

    reason: str
    event_id: str | None
    event_type: str | None
    received_t: float  # monotonic
    planned_ms: float = 0.0
    upload_ms: float = 0.0
    accepted_ms: float = 0.0  # event received -> mission accepted and current item confirmed
    result: str = ""
    stage_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Inbound:
    """An event waiting in a lane: its raw payload (parsed when its turn comes, in the mission
    frame of that moment) or, for safety events, already parsed."""

    event_id: str
    received: float  # monotonic
    payload: bytes = b""
    event: ev.Event | None = None


class VehicleClock:
    """Our monotonic time -> the vehicle's boot time, learning the vehicle's rate.

    A real vehicle's rate is 1; a simulator at speed-up runs faster. USEM and TSM work in the
    vehicle's time, so filters and stall timers hold at any speed-up.
    """

    def __init__(self) -> None:
        self.rate = 1.0
        self._last: tuple[float, float] | None = None  # vehicle_t, wall_t
        self._anchor: tuple[float, float] | None = None

    def observe(self, vehicle_t: float, wall_t: float) -> None:
        if self._last is not None and vehicle_t < self._last[0] - 1.0:
            self._anchor = None  # the vehicle rebooted
            self.rate = 1.0
        if self._anchor is None:
            self._anchor = (vehicle_t, wall_t)
        elif wall_t - self._anchor[1] >= 0.5:
            measured = (vehicle_t - self._anchor[0]) / (wall_t - self._anchor[1])
            if measured > 0:
                self.rate += 0.5 * (measured - self.rate)
            self._anchor = (vehicle_t, wall_t)
        self._last = (vehicle_t, wall_t)

    def now(self, wall_t: float) -> float:
        if self._last is None:
            return wall_t
        return self._last[0] + (wall_t - self._last[1]) * self.rate




class Agent:
    """The onboard mission agent. ``await Agent(config, domain).run()`` until cancelled.

    ``vehicle``, ``broker`` and ``store`` replace the real MAVSDK link, MQTT link and state
    directory (the tests' scripted fakes); by default they are built from ``config``.
    """

    def __init__(self, config: AgentConfig, domain: Domain, *, mission: MissionSpec | None = None,
                 logger: logging.Logger | None = None, vehicle: VehicleFactory | None = None,
                 broker: BrokerFactory | None = None, store: StateStore | None = None) -> None:
        self.config = config
        self.domain = domain
        self.log = logger or log
        self.store: StateStore = store if store is not None else DiskStore(config.agent.state_dir)
        self._vehicle_factory = vehicle or self._real_vehicle
        self._broker_factory = broker or self._real_broker
        self.notifier = Notifier()
        self.initial_mission = mission
        self.control = mc.MissionState(settings=mc.Settings(
            replanning=config.agent.replanning, no_safe_plan=config.agent.no_safe_plan,
            max_range_m=config.vehicle.max_range_m, endurance_s=config.vehicle.endurance_s))
        self.replans: collections.deque[ReplanRecord] = collections.deque(maxlen=100)  # the latest
        self.replan_count = 0
        self.estimator = StateEstimator()  # USEM
        self.clock = VehicleClock()
        self.freshness = Freshness()  # may supervision judge from the telemetry it has?
        self.vehicle: Vehicle | None = None
        self.vehicle_connected = False
        self.mqtt: Broker | None = None
        self.mission_current: MissionCurrentSample | None = None
        self.mission_current_count = 0
        self.last_position: PositionSample | None = None
        self.status_text: list[str] = []
        self._space_cache: tuple[WorldKey, FreeSpace] | None = None
        self._last_graph: StopGraph | None = None  # the last plan's, for the next one (connect_stops)
        self._space_lock = threading.Lock()  # the planner runs in worker threads (see _make_plan)
        self._report: tuple[Plan, dict[str, Any]] | None = None  # plan_report of the plan in force
        self._plan_lock = asyncio.Lock()
        self._lock_owner: asyncio.Task[Any] | None = None
        self._current_changed = asyncio.Event()  # set (and replaced) by each MISSION_CURRENT
        self._vehicle_ready = asyncio.Event()
        self._inbox: asyncio.Queue[Inbound] = asyncio.Queue(config.agent.max_queued_events)
        self._safety_inbox: asyncio.Queue[Inbound] = asyncio.Queue()  # never refused, see _intake
        self._pending_ids: set[str] = set()  # queued or being handled
        # Pending events already answered: a flood of other replies may push theirs out of
        # _replies (bounded) while they are still being handled, and they must not be answered twice.
        self._answered: set[str] = set()
        self._deferred_ids: set[str] = set()  # handled, answered once the take-off ends (start_mission)
        self._unsaved: dict[str, Any] | None = None  # state waiting for _persist_loop
        self._unsaved_event = asyncio.Event()
        self._supervised_t = -math.inf  # the supervision loop's last round (for the watchdog)
        self._supervising = False
        self._preemptible: asyncio.Task[None] | None = None  # the ordinary event in progress
        self._preempted_by = ""
        self._preempt_restores = False
        self._received_at: dict[str, float] = {}  # event id -> monotonic receipt, until its reply
        self._records: dict[int, ReplanRecord] = {}  # id(PlanJob) -> its timings, until recorded
        self._busy_refusals = 0
        self._busy_logged_t = -math.inf
        self._replies: collections.OrderedDict[str, dict[str, Any]] = collections.OrderedDict()
        self._tasks: asyncio.TaskGroup | None = None
        self._take_off_task: asyncio.Task[None] | None = None
        self._resume_task: asyncio.Task[None] | None = None  # a mission start under way (see _select_mode)

    # -- what mission control knows, by the names the status and the tests use ---------------------

    @property
    def world(self) -> World | None:
        return self.control.world

    @property
    def plan(self) -> Plan | None:
        return self.control.plan

    @property
    def items(self) -> tuple:
        return self.control.items

    @property
    def phase(self) -> str:
        return str(self.control.flight)

    @property
    def paused(self) -> bool:
        return self.control.paused

    @property
    def returning_home(self) -> bool:
        return self.control.returning

    @property
    def authority(self) -> Authority:
        return self.control.authority

    @property
    def generation(self) -> int:
        return self.control.generation

    @property
    def frame(self) -> LocalFrame | None:
        world = self.control.world
        return LocalFrame(world.spec.origin) if world is not None else None

    # -- lifecycle ---------------------------------------------------------------------------------

    async def run(self) -> None:
        self._restore()
        self._supervised_t = self._now()
        async with asyncio.TaskGroup() as tg:
            self._tasks = tg
            tg.create_task(self._vehicle_loop(), name="vehicle")
            tg.create_task(self._mqtt_loop(), name="mqtt")
            tg.create_task(self._event_loop(self._inbox, preemptible=True), name="events")
            tg.create_task(self._event_loop(self._safety_inbox), name="safety-events")
            tg.create_task(self._supervision_loop(), name="supervision")
            tg.create_task(self._status_loop(), name="status")
            tg.create_task(self._autostart(), name="autostart")
            tg.create_task(self._persist_loop(), name="persist")

    def _real_vehicle(self) -> AbstractAsyncContextManager[Vehicle]:
        vc = self.config.vehicle
        return VehicleLink(vc.url, connect_timeout_s=vc.connect_timeout_s, heartbeat_timeout_s=vc.heartbeat_timeout_s,
                           arm_deadline_s=vc.arm_deadline_s, enable_fence=vc.enable_fence, logger=self.log)

    def _real_broker(self) -> AbstractAsyncContextManager[Broker]:
        return MqttLink(self.config.mqtt, self.config.vehicle.id, logger=logging.getLogger("umca.mqtt"))

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _vehicle_now(self) -> float:
        return self.clock.now(self._now())

    def _estimate(self) -> VehicleState:
        """USEM's estimate now, in the vehicle's time; stale when no telemetry came for 3 s of ours."""
        state = self.estimator.estimate(self._vehicle_now())
        last = self.freshness.last_t
        stale = last is None or self._now() - last > TELEMETRY_STALE_S
        return dataclasses.replace(state, link_stale=stale, position_stale=state.position is None or stale)

    # -- mission control: inputs in, commands out --------------------------------------------------

    def _step(self, event: mc.Input) -> list[mc.Command]:
        self.control, commands = mc.step(self.control, event, self._now())
        return commands

    async def _feed(self, event: mc.Input) -> None:
        for command in self._step(event):
            await self._carry_out(command)

    def _feed_now(self, event: mc.Input) -> None:
        """From a telemetry callback: quick commands here, the rest in a task of the group."""
        later = [c for c in self._step(event) if not self._carry_out_now(c)]
        if later and self._tasks is not None:
            self._tasks.create_task(self._carry_out_all(later), name=f"after {type(event).__name__}")

    async def _carry_out_all(self, commands: Sequence[mc.Command]) -> None:
        try:
            for command in commands:
                await self._carry_out(command)
        except AgentError as exc:
            self.log.warning("%s", exc)
        except Exception:  # a task of the group: an error here must not end the agent
            self.log.exception("internal error carrying out %s (the agent carries on)", commands)

    def _carry_out_now(self, command: mc.Command) -> bool:
        if isinstance(command, mc.Log):
            getattr(self.log, command.level)("%s", command.message)
        elif isinstance(command, mc.Persist):
            self._persist()
        else:
            return False
        return True

    def _resume_at(self, ended: mc.TransferEnded) -> int:
        """Mission control's answer, mid-transfer, to where the vehicle goes on (:class:`mc.ResumeAt`)."""
        at = ended.resume
        for command in self._step(ended):
            if isinstance(command, mc.ResumeAt):
                at = command.index
            elif not self._carry_out_now(command):
                raise TypeError(f"{command!r} in answer to a transfer's end")
        return at

    async def _carry_out(self, command: mc.Command) -> None:
        if self._carry_out_now(command):
            return
        if isinstance(command, mc.Reply):
            await self._reply(command.event_id, ev.ReplyResult(command.result), command.reason,
                              dict(command.dropped) if command.dropped else None)
        elif isinstance(command, mc.MakePlan):
            await self._make_plan(command.job)
        elif isinstance(command, mc.Upload):
            await self._upload(command)
        elif isinstance(command, mc.SelectMode):
            await self._select_mode(command)
        elif isinstance(command, mc.TakeOff):
            self._launch(command.altitude_m)
        elif isinstance(command, mc.SetSpeed):
            await self._set_speed(command.m_s)
        elif isinstance(command, mc.CameraOff):
            await self._camera_off()
        elif isinstance(command, mc.SetCurrent):
            await self._set_current(command)
        elif isinstance(command, mc.CancelReplan):
            await self._preempt(command.by, restore=command.restore)
        elif isinstance(command, mc.UnderLock):
            async with self._locked():
                # Its estimate as it is now that the lock is ours, not when it was asked for.
                await self._feed(dataclasses.replace(command.input, vehicle=self._estimate()))
        elif isinstance(command, mc.UploadFence):
            await self._restore_fence(command.fence)
        elif isinstance(command, mc.PublishPlan):
            await self._publish(ev.PLAN, ev.plan_payload(self._plan_summary(detail=True), t=time.time()), retain=True)
        elif isinstance(command, mc.Record):
            self._record(command)
        else:
            raise TypeError(f"unknown command {command!r}")

    @contextlib.asynccontextmanager
    async def _locked(self):  # type: ignore[no-untyped-def]
        """The plan lock, re-entered freely by the task that holds it."""
        me = asyncio.current_task()
        if self._lock_owner is me:
            yield
            return
        async with self._plan_lock:
            self._lock_owner = me
            try:
                yield
            finally:
                self._lock_owner = None

    # -- persistence -------------------------------------------------------------------------------

    def _restore(self) -> None:
        """Pick up the saved mission after a restart (mission control decides what it means)."""
        source = _digest(self.initial_mission) if self.initial_mission is not None else None
        for command in self._step(mc.Restore(self.store.load(), self.initial_mission, source)):
            self._carry_out_now(command)

    def _persist(self) -> None:
        """Queue the state for the store; ``_persist_loop`` writes it (fsync) off the event loop, so a
        telemetry callback never blocks on the disk. Writes coalesce: the latest state wins."""
        state = self.control
        if state.world is None:
            return
        self._unsaved = {**mc.persisted(state, mission_to_dict(state.world.spec)), "saved_t": time.time()}
        self._unsaved_event.set()

    async def _persist_loop(self) -> None:
        try:
            while True:
                await self._unsaved_event.wait()
                await self._flush_state()
        finally:
            if self._unsaved is not None:  # cancelled (shutdown): the last state still reaches the disk
                self.store.save(self._unsaved)

    async def _flush_state(self) -> None:
        self._unsaved_event.clear()
        state, self._unsaved = self._unsaved, None
        if state is not None:
            try:
                await asyncio.to_thread(self.store.save, state)
            except OSError as exc:
                self.log.error("state: cannot save (%s); the flight goes on", exc)

    # -- vehicle -----------------------------------------------------------------------------------

    async def _vehicle_loop(self) -> None:
        backoff = 1.0
        while True:
            try:
                async with self._vehicle_factory() as vehicle:
                    self.vehicle = vehicle
                    self.vehicle_connected = True
                    self._step(mc.LinkUp(atomic_upload=vehicle.dialect.atomic_upload))
                    backoff = 1.0
                    self._vehicle_ready.set()
                    await vehicle.stream(self._on_sample)
            except* (LinkError, OSError) as group:
                self.log.warning("vehicle: link failed (%s); reconnecting in %.0f s",
                                 "; ".join(str(e) for e in group.exceptions), backoff)
            except* Exception as group:  # a MAVSDK error inside a stream
                self.log.error("vehicle: %s; reconnecting in %.0f s",
                               "; ".join(repr(e) for e in group.exceptions), backoff)
            finally:
                self.vehicle_connected = False
                self._vehicle_ready.clear()
                self.vehicle = None
                self._step(mc.LinkDown())
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 30.0)

    def _on_sample(self, sample: Sample) -> None:
        """A telemetry sample: into USEM, then into mission control as a Status or Progress input."""
        now = self._now()
        if self.vehicle is not None and self.vehicle.autopilot_mode:
            self._feed_now(mc.ModeName(self.vehicle.autopilot_mode))
        if not isinstance(sample, LinkSample | StatusTextSample):  # telemetry, not news about the link
            self.freshness = self.freshness.observe(now, position=isinstance(sample, PositionSample),
                                                    progress=isinstance(sample, MissionCurrentSample))
        e = self.estimator
        if isinstance(sample, PositionSample):
            self.clock.observe(sample.time_s, now)
            self.last_position = sample
            frame = self.frame or (LocalFrame(self.initial_mission.origin) if self.initial_mission else None)
            if frame is not None and math.isfinite(sample.lat_deg):
                xy = frame.to_local(sample.lat_deg, sample.lon_deg)
                t = sample.time_s
                self.estimator = e.with_position(t, xy, sample.rel_alt_m).with_velocity(
                    t, sample.east_m_s, sample.north_m_s, -sample.down_m_s)
                self._feed_now(mc.PositionFix(xy))
            return
        vnow = self.clock.now(now)
        if isinstance(sample, BatterySample):
            if math.isfinite(sample.fraction):
                self.estimator = e.with_battery(vnow, sample.fraction)
        elif isinstance(sample, StatusSample):
            was_in_air = e.in_air
            self.estimator = e = e.with_status(vnow, armed=sample.armed, in_air=sample.in_air, mode=sample.mode)
            self._feed_now(mc.Status(armed=e.armed, in_air=e.in_air, mode=e.mode,
                                     mode_name=self.vehicle.autopilot_mode if self.vehicle else "",
                                     was_in_air=was_in_air,
                                     mode_reported=sample.mode is not None or sample.in_air is not None))
        elif isinstance(sample, MissionCurrentSample):
            self.mission_current = sample
            self.mission_current_count += 1
            self.estimator = e.with_status(vnow, mission_seq=sample.seq)
            offset = self.vehicle.dialect.offset if self.vehicle else 0
            self._feed_now(mc.Progress(sample.seq - offset, sample.state == MISSION_COMPLETE, self._vehicle_now(),
                                       mission_id=sample.mission_id))
            self._notify_current()
        elif isinstance(sample, ItemReachedSample):
            offset = self.vehicle.dialect.offset if self.vehicle else 0
            state = self._estimate()
            self._feed_now(mc.ItemReached(sample.seq - offset, None if state.position_stale else state.position,
                                          state.speed_m_s))
        elif isinstance(sample, LinkSample):
            self.vehicle_connected = sample.connected
            if not sample.connected:
                self.log.warning("vehicle: heartbeat lost")
        elif isinstance(sample, StatusTextSample):
            self.status_text = ([*self.status_text, sample.text])[-10:]

    def _notify_current(self) -> None:
        """Wake every waiter of ``_wait_current`` (synchronously: no task outside the TaskGroup)."""
        self._current_changed.set()
        self._current_changed = asyncio.Event()

    async def _wait_current(self, seq: int, mission_id: int | None, total: int, after_count: int) -> None:
        """Until MISSION_CURRENT (newer than ``after_count``) reports the new mission at ``seq`` or later.

        The plan is named by ``mission_id`` where the autopilot reports one (MAVLink 2 extension);
        otherwise the upload was read back and compared first, so the seq is the new mission's.
        ``total`` 0 or UINT16_MAX (not reported) is no disagreement.
        """
        def ok() -> bool:
            m = self.mission_current
            # At the resume item, or just past it (a short first leg); an old index kept by the
            # autopilot would be elsewhere and does not count.
            return (m is not None and self.mission_current_count > after_count and seq <= m.seq <= seq + 2
                    and total_matches(m.total, total)
                    and (mission_id is None or m.mission_id in (0, mission_id)))
        while not ok():
            await self._current_changed.wait()

    async def _wait_vehicle_state(self) -> None:
        while True:
            await self._vehicle_ready.wait()
            state = self._estimate()
            if self.vehicle is not None and self.vehicle.home is not None and state.position is not None \
                    and not state.position_stale:
                return
            await asyncio.sleep(0.2)

    # -- carrying out commands ---------------------------------------------------------------------

    def _space_for(self, spec: MissionSpec) -> FreeSpace:
        """The obstacle graph, reused while the keep-outs stay the same (``agent.replan_mode:
        full`` rebuilds it for every plan: the full-regeneration baseline)."""
        if self.config.agent.replan_mode == "full":
            return world_of(spec, tracking=True)
        with self._space_lock:  # plans run in worker threads, two at once when a safety event cuts in
            cached = self._space_cache
        # The same keep-outs: reused; a zone added: the graph updated, not rebuilt (padded_world).
        world = padded_world(spec, cached)
        if world is not cached:
            with self._space_lock:
                self._space_cache = world
        return world[1]

    def _plan_now(self, job: mc.PlanJob) -> tuple[Plan | None, str | None, dict[str, float]]:
        """The planning chain (pure) for ``job``: (plan, None, stage times) or (None, why, {})."""
        space = self._space_for(job.world.spec)
        incremental = self.config.agent.replan_mode != "full"
        with self._space_lock:
            previous = self._last_graph if incremental else None
        try:
            plan, times = timed_plan(job.spec, self.domain, job.situation, space=space,
                                     drop_unreachable=job.drop_unreachable, ordering=self.config.planning.ordering,
                                     previous=previous)
        except PlanningFailure as failure:
            return None, failure.reason, {}
        if incremental:
            with self._space_lock:
                self._last_graph = plan.reach.graph  # any graph of this world will do (it is immutable)
        return plan, None, times.as_dict()

    async def _make_plan(self, job: mc.PlanJob) -> None:
        """The planning chain for ``job``, timed stage by stage; its outcome goes back in.

        In a worker thread: a plan of many stops takes hundreds of milliseconds of CPU (measured under a
        flood of add_target events: the status fell 3-4 s behind while the loop planned). Off the loop,
        the status, supervision and safety lanes go on meanwhile (the GIL changes hands every 5 ms). A
        plan whose replan was cancelled runs on to its end in its thread, beside the one that replaced
        it (a way home); its result is never fed in.
        """
        record = ReplanRecord(job.reason, job.event_id, job.event_type, job.received)
        t0 = self._now()
        plan, reason, stage_ms = await asyncio.to_thread(self._plan_now, job)
        if plan is not None:
            record.planned_ms = (self._now() - t0) * 1e3
            record.stage_ms = stage_ms
        self._records[id(job)] = record
        try:
            await self._feed(mc.Planned(job, plan, reason))  # and on: check, upload, reply
        finally:
            self._records.pop(id(job), None)  # recorded by then, or not a replan to record

    async def _upload(self, command: mc.Upload) -> None:
        """Upload and confirm, retrying; the previous mission stays until this one is confirmed.
        A cancellation (a safety event) is fed back as such, then goes on up."""
        vehicle = self.vehicle
        # Asked when the transfer ends: stops the vehicle did meanwhile are not flown again.
        resume = command.resume
        new_mission = command.job is not None and command.job.new_mission
        resume_now = None if resume is None else \
            (lambda: self._resume_at(mc.TransferEnded(command.items, resume, new_mission)))
        if command.restore:
            await self._restore_previous(command, resume_now)
            return
        job = command.job
        assert job is not None
        if vehicle is None:
            await self._feed(mc.Uploaded(job, command.plan, 0, error="no vehicle connected"))
            return
        if not job.attempts_before:
            self._log_latency(f"upload ({job.reason})", job.event_id)
        attempts = max(1, self.config.agent.upload_retries)
        total = len(command.items) + vehicle.dialect.offset
        t1 = self._now()
        attempt, last_error, confirmation, retry = 0, "", None, False
        try:
            for attempt in range(job.attempts_before + 1, attempts + 1):
                try:
                    # The count is read when the wait starts (after the transfer): only MISSION_CURRENT
                    # sent after the new mission was in may confirm it.
                    confirmation = await vehicle.upload(
                        command.items, command.fence, resume=command.resume, in_flight=command.in_flight,
                        wait_current=lambda seq, mission_id: self._wait_current(seq, mission_id, total,
                                                                                self.mission_current_count),
                        resume_now=resume_now)
                    break
                except MissionInvalid as exc:
                    # Not a transfer that failed: the vehicle judged the plan, and would judge it so again.
                    self.log.warning("upload attempt %d/%d: %s", attempt, attempts, exc)
                    await self._feed(mc.Uploaded(job, command.plan, attempt, error=str(exc), replaced=True,
                                                 vehicle=self._estimate()))
                    return
                except (LinkError, CommandRejected) as exc:
                    last_error = str(exc)
                    self.log.warning("upload attempt %d/%d failed: %s", attempt, attempts, exc)
                    if attempt < attempts:
                        await asyncio.sleep(UPLOAD_BACKOFF_S * attempt)
                        # In flight the vehicle flew on: mission control plans the next attempt from here.
                        retry = command.plan_each_retry
                        if retry:
                            break
            else:
                attempt = 0  # none confirmed
        except asyncio.CancelledError:
            # Cancelled before any attempt was confirmed: mission control hears it as such. (A cancel
            # after the outcome was fed lands in what followed it, answered already.) PX4 may hold the
            # new mission by then (its transfer was acknowledged): found not valid, that is the outcome
            # (PX4's own hold is what cancelled it); valid, it is put back like a torn one.
            invalid = vehicle.transferred_invalid() if vehicle is not None else None
            holds_it = vehicle is not None and vehicle.transferred is not None and command.in_flight
            if invalid is not None:
                await self._feed(mc.Uploaded(job, command.plan, attempt, error=str(MissionInvalid(invalid)),
                                             replaced=True, vehicle=self._estimate()))
            else:
                await self._feed(mc.Uploaded(job, command.plan, attempt, cancelled_by=self._preempted_by or
                                             "the agent shutting down", restore_after_cancel=self._preempt_restores,
                                             replaced=holds_it, vehicle=self._estimate()))
            raise
        if retry:
            # Outside the try: a cancel of the next attempt is that attempt's to report, not this one's.
            await self._feed(mc.Uploaded(job, command.plan, attempt, error=last_error, retry=True,
                                         vehicle=self._estimate()))
            return
        if attempt == 0:
            await self._feed(mc.Uploaded(job, command.plan, attempts, error=last_error, vehicle=self._estimate()))
            return
        record = self._records.get(id(job))
        if record is not None:
            record.upload_ms = (self._now() - t1) * 1e3
        mission_id = (confirmation.mission_id if confirmation is not None else None) or None
        await self._feed(mc.Uploaded(job, command.plan, attempt, mission_id=mission_id, vehicle=self._estimate(),
                                     resumed_at=confirmation.resumed_at if confirmation is not None else None))

    async def _select_mode(self, command: mc.SelectMode) -> None:
        """Mission control chose the mode (only ever while the agent has control). The mission (a
        resume) may be refused for a while (retried with back-off, believed from the heartbeat): it
        runs as its own task, which any safety event arriving meanwhile cancels (``_intake``), so
        that a pause or a return home never waits behind it."""
        self._supersede_resume()
        if command.mode == MISSION:
            task = self._resume_task = asyncio.ensure_future(self._set_mode(command))
            try:
                await asyncio.wait({task})
            except asyncio.CancelledError:  # the caller's own cancel ends the attempt with it
                task.cancel()
                await asyncio.wait({task})
                raise
            return
        await self._set_mode(command)

    def _supersede_resume(self) -> None:
        if self._resume_task is not None and not self._resume_task.done():
            self._resume_task.cancel()

    async def _set_mode(self, command: mc.SelectMode) -> None:
        error: str | None = None
        vehicle = self.vehicle
        try:
            if vehicle is None:
                raise LinkError("no vehicle connected")
            self._log_latency(f"mode {command.mode}", command.event_id)
            await {HOLD: vehicle.hold, MISSION: vehicle.resume, RETURN: vehicle.return_home}[command.mode]()
        except AgentError as exc:
            error = str(exc)
        except asyncio.CancelledError:
            error = "superseded by a newer mode command"
            if command.event_id is not None or command.then is not None:
                await asyncio.shield(self._feed(mc.ModeSet(command.mode, command.event_id, error, command.then,
                                                           command.undo_pause)))
            raise
        if command.event_id is not None or command.then is not None:
            await self._feed(mc.ModeSet(command.mode, command.event_id, error, command.then, command.undo_pause))
        elif error is not None:
            self.log.warning("%s not selected: %s", command.mode, error)

    def _log_latency(self, what: str, event_id: str | None) -> None:
        """What an operator's event made the agent send the vehicle, and how soon after its receipt."""
        received = self._received_at.get(event_id) if event_id is not None else None
        if received is not None:
            self.log.info("%s commanded for event %s, %.0f ms after receipt", what, event_id,
                          (self._now() - received) * 1e3)

    async def _set_speed(self, speed_m_s: float) -> None:
        if self.vehicle is None:
            return
        try:
            await self.vehicle.set_speed(speed_m_s)
        except (LinkError, CommandRejected) as exc:
            # Not fatal: ArduPilot refuses it outside AUTO/GUIDED, and the mission keeps its own.
            self.log.warning("upload: speed command refused (%s); the mission keeps its own", exc)

    async def _camera_off(self) -> None:
        if self.vehicle is None:
            return
        try:
            result = await self.vehicle.camera_off()  # 1 s: it goes before an upload
        except LinkError as exc:
            self.log.warning("camera: the trigger-off command was not acknowledged (%s)", exc)
            return
        if result != 0:  # MAV_RESULT_ACCEPTED; a vehicle without a camera trigger may refuse it
            self.log.warning("camera: the trigger-off command was refused (MAV_RESULT %d)", result)

    async def _restore_previous(self, command: mc.Upload, resume_now: Callable[[], int] | None) -> None:
        """Put the previous mission back after a failed upload; mission control hears how it went (a
        failed restore leaves the vehicle with a mission nobody planned: never a silent outcome)."""
        vehicle = self.vehicle
        try:
            if vehicle is None:
                raise LinkError("no vehicle connected")
            await vehicle.cancel_upload()  # a transfer cut short by a cancel must not block this one
            confirmation = await vehicle.upload(command.items, command.fence, resume=command.resume,
                                                in_flight=True, resume_now=resume_now)
        except (LinkError, CommandRejected) as exc:
            await self._feed(mc.Restored(error=str(exc), vehicle=self._estimate()))
            return
        resumed_at = confirmation.resumed_at if confirmation is not None else None
        self.log.warning("upload failed; previous mission restored at item %s",
                         command.resume if resumed_at is None else resumed_at)
        await self._feed(mc.Restored(vehicle=self._estimate()))

    async def _set_current(self, command: mc.SetCurrent) -> None:
        if self.vehicle is None or self.control.generation != command.generation:
            return  # another plan is flown by now: its own resume item stands
        try:
            await self.vehicle.set_current(command.index)
        except (LinkError, CommandRejected) as exc:
            # The autopilot turns back for the lead-in's first item: mission control replans.
            async with self._locked():
                await self._feed(mc.SetCurrentFailed(command.generation, str(exc), self._estimate()))

    def _launch(self, altitude_m: float) -> None:
        """Take off in the background: a climb (ArduPilot: GUIDED, then AUTO) may take a while,
        and a pause or return home sent meanwhile must be handled at once, not after it."""
        if self._take_off_task is not None and not self._take_off_task.done():
            return  # already climbing: it starts whatever mission is uploaded by then
        assert self._tasks is not None
        self._take_off_task = self._tasks.create_task(self._take_off(altitude_m), name="take-off")

    async def _take_off(self, altitude_m: float) -> None:
        vehicle = self.vehicle
        error: str | None = "no vehicle connected"
        if vehicle is not None:
            try:
                # Paused during the climb (or a pilot took over): stay at altitude; resume starts the mission.
                await vehicle.take_off_and_start(altitude_m, start_mission=lambda: self.control.may_start_mission())
                error = None
            except AgentError as exc:
                error = str(exc)
            except Exception as exc:  # a bug of ours must not end the agent: the take-off is reported failed
                self.log.exception("take-off: internal error")
                error = f"internal error in the agent ({type(exc).__name__}); see the vehicle's log"
        await self._feed(mc.TakeOffEnded(error))

    async def _restore_fence(self, fence: Sequence[Any]) -> None:
        """The vehicle has left the zones it was caught in: now the geofence may guard them too."""
        error: str | None = "no vehicle connected"
        if self.vehicle is not None:
            try:
                await self.vehicle.upload_fence(fence)
                error = None
            except AgentError as exc:
                error = str(exc)
        await self._feed(mc.FenceRestored(error))

    def _record(self, command: mc.Record) -> None:
        job = command.job
        record = self._records.pop(id(job), None) or ReplanRecord(job.reason, job.event_id, job.event_type,
                                                                   job.received)
        record.result = command.result
        if command.result.startswith("replanned"):
            record.accepted_ms = (self._now() - job.received) * 1e3
            self.log.info("plan %d (%s): planned in %.1f ms, uploaded in %.0f ms", self.control.generation,
                          job.reason, record.planned_ms, record.upload_ms)
        self.replans.append(record)
        self.replan_count += 1

    # -- MQTT --------------------------------------------------------------------------------------

    async def _mqtt_loop(self) -> None:
        async with self._broker_factory() as link:
            self.mqtt = link
            try:
                async for payload in link.messages():
                    try:
                        await self._intake(payload)
                    except Exception:
                        self.log.exception("events: internal error taking in an event (the agent carries on)")
                    await asyncio.sleep(0)  # in a burst, let status and supervision run between events
            finally:
                self.mqtt = None

    async def _intake(self, payload: bytes) -> None:
        """Answer, or queue, each event the moment it arrives; never drop one silently.

        Safety events (pause, resume, return home) go to their own lane, are never refused and
        are handled beside the ordinary lane, so they never wait behind a queue of replans. Other
        events wait in order, up to ``agent.max_queued_events``; beyond that each is answered
        ``rejected`` (busy) at once. A payload without a readable id is reported on ``errors``.
        """
        received = self._now()
        try:
            event_id, kind = ev.peek_envelope(payload, max_bytes=self.config.agent.max_event_bytes)
        except EventError as exc:
            if exc.event_id is not None and exc.event_id not in self._pending_ids:
                # Readable id, unreadable rest (a limit broken, broken JSON further on): its sender
                # waits on events/reply, so the answer goes there; only an id-less payload goes to errors.
                await self._reply(exc.event_id, ev.ReplyResult.REJECTED, exc.reason)
                return
            await self._publish_error(exc.reason, payload)
            return
        if event_id in self._replies:
            # QoS 1 is at-least-once: a redelivered event is answered again, not executed again.
            await self._publish(ev.REPLY, self._replies[event_id])
            return
        if event_id in self._pending_ids:
            self.log.info("event %s: already waiting; the duplicate is ignored (one reply follows)", event_id)
            return
        self._received_at[event_id] = received
        if kind in ev.SAFETY_EVENT_TYPES:
            self._supersede_resume()  # a mission start still retried gives way to the newer order
            try:
                event = ev.parse_event(payload, max_bytes=self.config.agent.max_event_bytes, frame=None)
            except EventError as exc:
                await self._reply(event_id, ev.ReplyResult.REJECTED, exc.reason)
                return
            self._pending_ids.add(event_id)
            self._safety_inbox.put_nowait(Inbound(event_id, received, event=event))
            return
        if self._inbox.full():
            await self._reply(event_id, ev.ReplyResult.REJECTED,
                              f"busy: {self._inbox.qsize()} events are waiting to be planned "
                              f"(agent.max_queued_events); send it again later")
            return
        self._pending_ids.add(event_id)
        self._inbox.put_nowait(Inbound(event_id, received, payload=payload))

    async def _publish(self, suffix: str, payload: dict[str, Any], *, retain: bool = False) -> None:
        if self.mqtt is not None:
            try:
                await self.mqtt.publish(suffix, payload, retain=retain)
            except ValueError as exc:
                self.log.error("mqtt: cannot publish on %s: %s", suffix, exc)

    async def _publish_error(self, reason: str, payload: bytes) -> None:
        self.log.warning("event rejected: %s", reason)
        await self._publish(ev.ERRORS, ev.error_payload(reason, payload, t=time.time()))

    async def _reply(self, event_id: str, result: ev.ReplyResult, reason: str | None = None,
                     dropped: dict[str, str] | None = None) -> None:
        replanned = result in (ev.ReplyResult.REPLANNED, ev.ReplyResult.REPLANNED_WITH_DROPS)
        plan = self._plan_summary() if replanned else None
        received = self._received_at.pop(event_id, None)
        handled_ms = None if received is None else (self._now() - received) * 1e3
        if reason is None or not reason.startswith("busy:"):
            self.log.info("event %s: %s%s", event_id, result, f" ({reason})" if reason else "")
        else:
            self._busy_refusals += 1  # a flood is logged as a count, not line by line
            if self._now() - self._busy_logged_t > 1.0:
                self.log.warning("busy: %d events refused so far (queue of %d full)", self._busy_refusals,
                                 self._inbox.maxsize)
                self._busy_logged_t = self._now()
        payload = ev.reply_payload(event_id, result, t=time.time(), reason=reason, dropped=dropped or None, plan=plan,
                                   handled_ms=handled_ms)
        self._replies[event_id] = payload
        if event_id in self._deferred_ids:  # the take-off's outcome: the event is done with
            self._deferred_ids.discard(event_id)
            self._pending_ids.discard(event_id)
        elif event_id in self._pending_ids:
            self._answered.add(event_id)
        while len(self._replies) > REMEMBERED_REPLIES:
            self._replies.popitem(last=False)
        await self._publish(ev.REPLY, payload)

    # -- events ------------------------------------------------------------------------------------

    async def _event_loop(self, inbox: asyncio.Queue[Inbound], *, preemptible: bool = False) -> None:
        """One lane's events, strictly in order; whatever one raises, it is answered and the
        lane goes on. In the ordinary (``preemptible``) lane each event runs as its own task, so
        that a pause or return home can cancel a replan or upload in progress (``_preempt``)."""
        assert self._tasks is not None
        while True:
            item = await inbox.get()
            try:
                if not preemptible:
                    await self._process_guarded(item)
                    continue
                task = self._tasks.create_task(self._process_guarded(item), name=f"event {item.event_id}")
                self._preemptible = task
                await asyncio.wait({task})
                if task.cancelled() and not self._was_answered(item.event_id):
                    await self._reply(item.event_id, ev.ReplyResult.FAILED,
                                      f"superseded by {self._preempted_by}: the replan was cancelled, nothing changed")
            finally:
                self._preemptible = None
                if self._deferred(item.event_id):
                    # Answered when the take-off ends; until then a redelivery must not start it again.
                    self._deferred_ids.add(item.event_id)
                else:
                    self._pending_ids.discard(item.event_id)
                self._answered.discard(item.event_id)

    async def _process_guarded(self, item: Inbound) -> None:
        try:
            await self._process(item)
        except Exception:
            self.log.exception("event %s: internal error (the agent carries on)", item.event_id)
            with contextlib.suppress(Exception):
                await self._reply(item.event_id, ev.ReplyResult.FAILED,
                                  "internal error in the agent (logged on the vehicle); nothing changed")

    async def _preempt(self, by: str, *, restore: bool = False) -> None:
        """A safety input first: cancel the ordinary event being planned or uploaded (the previous
        mission stays in force; the safety command then sets what the vehicle flies)."""
        task = self._preemptible
        if task is None or task.done() or task is asyncio.current_task():
            return
        self._preempted_by, self._preempt_restores = by, restore
        self.log.warning("%s: cancelling the replan in progress (%s)", by, task.get_name())
        task.cancel()
        try:
            await asyncio.wait({task})
        finally:
            self._preempted_by, self._preempt_restores = "", False
        if self.vehicle is not None:
            await self.vehicle.cancel_upload()

    def _deferred(self, event_id: str) -> bool:
        """A start whose answer waits for the take-off's outcome (mission control holds it)."""
        waiting = self.control.launch_reply
        return waiting is not None and waiting.event_id == event_id

    def _was_answered(self, event_id: str) -> bool:
        return event_id in self._answered or event_id in self._replies

    async def _process(self, item: Inbound) -> None:
        event = item.event
        if event is None:
            try:
                event = ev.parse_event(item.payload, max_bytes=self.config.agent.max_event_bytes, frame=self.frame)
            except EventError as exc:
                await self._reply(item.event_id, ev.ReplyResult.REJECTED, exc.reason)
                return
        try:
            await self._handle(event, item.received)
        except AgentError as exc:
            await self._reply(event.id, ev.ReplyResult.FAILED, str(exc))
        if not self._was_answered(event.id) and not self._deferred(event.id):
            # Every event gets its one reply, even from a path that forgot to give it.
            self.log.error("event %s (%s): handled without a reply", event.id, event.type)
            await self._reply(event.id, ev.ReplyResult.FAILED, "internal error: no outcome recorded")

    async def _handle(self, event: ev.Event, received: float) -> None:
        """An operator event as mission control's input: safety ones at once, the rest under the lock."""
        if isinstance(event, ev.Pause):
            await self._feed(mc.Pause(event.id))
        elif isinstance(event, ev.Resume):
            await self._feed(mc.Resume(event.id, self._estimate()))
        elif isinstance(event, ev.ReturnHome):
            await self._feed(mc.ReturnHome(event.id, self._estimate()))
        else:
            async with self._locked():
                if isinstance(event, ev.StartMission):
                    await self._feed(mc.StartMission(event.id, event.mission, received, self._estimate()))
                else:
                    zone = isinstance(event, ev.AddNoFlyZone | ev.RemoveNoFlyZone)
                    await self._feed(mc.ChangeGoals(event.id, event.type, _change_of(event), received,
                                                    self._estimate(), zone_change=zone))

    async def _autostart(self) -> None:
        """Fly the configured or persisted mission as soon as the vehicle is ready.

        A failure here (arming refused, an upload that keeps failing) is reported and leaves the
        agent up, answering events; it must not end the task group and the agent with it.
        """
        try:
            if self.control.pending_start is None and self.control.world is None:
                return
            await self._wait_vehicle_state()
            async with self._locked():
                await self._feed(mc.Ready(self._estimate()))
        except AgentError as exc:
            self.log.error("start-up mission not started: %s (the agent stays up; send start_mission or resume)", exc)
        except Exception:
            self.log.exception("start-up mission: internal error (the agent stays up)")

    # -- supervision -------------------------------------------------------------------------------

    async def _supervision_loop(self) -> None:
        while True:
            await asyncio.sleep(SUPERVISION_PERIOD_S)
            self._supervised_t, self._supervising = self._now(), True
            try:
                await self._supervise()
            except AgentError as exc:
                self.log.warning("supervision: %s", exc)
            except Exception:
                self.log.exception("supervision: internal error (supervision continues)")
            finally:
                self._supervised_t, self._supervising = self._now(), False

    def _supervision_alive(self) -> bool:
        """Its rounds keep coming, or one is busy with a replan (bounded by the upload's own timeouts)."""
        since = self._now() - self._supervised_t
        return since < 3 * SUPERVISION_PERIOD_S + 1.0 or (self._supervising and since < SUPERVISION_ROUND_LIMIT_S)

    async def _supervise(self) -> None:
        state = self.control
        if state.world is None or state.plan is None or state.flight is not mc.Flight.AIRBORNE \
                or self._plan_lock.locked():
            return  # a replan in progress: the next round looks at its outcome
        async with self._locked():
            await self._feed(mc.Supervise(self._estimate(), self.freshness.not_judgeable(self._now()),
                                          self._vehicle_now()))

    # -- status ------------------------------------------------------------------------------------

    def _plan_summary(self, detail: bool = False) -> dict[str, Any]:
        if self.plan is None:
            return {}
        if self._report is None or self._report[0] is not self.plan:
            # Built once per plan, not at every status (a 100-stop report costs tens of milliseconds).
            self._report = (self.plan, plan_report(self.plan))
        report = self._report[1]
        summary: dict[str, Any] = {"generation": self.generation, "mission": self.plan.spec.name,
                                   **report["summary"], "dropped": dict(self.world.dropped) if self.world else {},
                                   "fence": self._fence_summary()}
        if detail:
            summary["route"] = {"order": report["route"]["order"], "length_m": report["route"]["length_m"],
                                "legs": [{"to": leg["to"], "path": leg["path"], "path_geo": leg["path_geo"]}
                                         for leg in report["route"]["legs"]],
                                "lead_in": report["route"]["lead_in"], "lead_in_via": report["route"]["lead_in_via"]}
            summary["stop_items"] = self.plan.flight.stop_items
            summary["zones"] = [{"id": z.id, "polygon": [list(p) for p in z.polygon]}
                                for z in self.plan.spec.no_fly_zones]
            summary["map"] = _map_summary(self.world.spec if self.world is not None else self.plan.spec)
            if "areas" in report:  # each area's passes as planned (local metres), for a map
                summary["areas"] = {a: {k: r[k] for k in ("kind", "passes", "pass_ids", "trigger_m", "lost")}
                                    for a, r in report["areas"].items()}
        return summary

    def _vehicle_status(self) -> dict[str, Any]:
        """What the vehicle adapter knows: autopilot, what it keeps us waiting for, whether the
        fence is enforced, and how the last upload was confirmed."""
        v = self.vehicle
        if v is None:
            return {"autopilot": None, "target": None, "waiting": None, "fence": None, "upload_confirmed": None}
        return {"autopilot": v.autopilot, "target": list(v.target), "waiting": v.waiting,
                "fence": {"enforced": v.fence.enforced, "why": v.fence.why},
                "upload_confirmed": v.confirmation.as_dict() if v.confirmation else None}

    def _fence_summary(self) -> dict[str, Any] | None:
        """Whether the uploaded exclusion zones are enforced by the autopilot (plan.fence)."""
        v = self.vehicle
        if v is None:
            return None
        return {"uploaded": v.fence_zones, "enforced": v.fence.enforced, "why": v.fence.why}

    def status(self) -> dict[str, Any]:
        state = self._estimate()
        pos = self.last_position
        position = None if pos is None else {"lat": pos.lat_deg, "lon": pos.lon_deg,
                                             "rel_alt_m": round(pos.rel_alt_m, 2)}
        if position is not None and state.position is not None:
            position["x_m"], position["y_m"] = round(state.position[0], 2), round(state.position[1], 2)
        if position is not None:
            position.update(_course(pos.north_m_s, pos.east_m_s))
        battery = None
        if state.battery_fraction is not None:
            endurance = self.config.vehicle.endurance_s or (self.world.spec.vehicle.endurance_s if self.world else None)
            battery = {"remaining": round(state.battery_fraction, 4),
                       "drain_per_min": round(state.drain_per_s(endurance) * 60, 5),
                       "drain_source": state.drain_source(endurance)}
        progress = None
        if self.world is not None:
            offset = self.vehicle.dialect.offset if self.vehicle else 0
            progress = {"phase": self.phase, "mission": self.world.spec.name,
                        "current_item": None if self.mission_current is None or self.mission_current.seq < offset
                        else self.mission_current.seq - offset,
                        "items": len(self.items), "done": sorted(self.world.done),
                        "pending_targets": [t for t in self.world.pending_targets() if t not in self.world.dropped],
                        "dropped": dict(self.world.dropped), "replans": self.replan_count,
                        "last_replan": _replan_summary(self.replans[-1]) if self.replans else None,
                        "supervision": self.control.last_decision,
                        "state": str(self.control.phase)}
            if self.world.spec.areas:
                progress["areas"] = area_progress(self.world.spec, self.world.done, self.world.dropped,
                                                  self.plan.areas if self.plan is not None else {})
        link = {"vehicle": {"connected": self.vehicle_connected, **self._vehicle_status()},
                "mqtt": self.mqtt.state.as_dict() if self.mqtt else None}
        plan = self._plan_summary() or None
        control = {"by": str(self.authority.control), "mode": self.authority.shown_mode,
                   "commanded": self.authority.commanded}
        return ev.status_payload(t=time.time(), link=link, mode=state.mode, armed=state.armed, position=position,
                                 battery=battery, progress=progress, plan=plan, control=control)

    async def _status_loop(self) -> None:
        self.notifier.ready()
        period = self.config.agent.status_interval_s
        while True:
            try:
                await self._publish(ev.STATUS, self.status(), retain=True)
            except Exception:
                self.log.exception("status: could not build the status")
            if self._supervision_alive():
                self.notifier.watchdog()  # systemd restarts an agent whose supervision has stopped
            elif self._now() - self._supervised_t > 3 * SUPERVISION_PERIOD_S + 1.0:
                self.log.error("supervision has not run for %.0f s: not feeding the watchdog",
                               self._now() - self._supervised_t)
            await asyncio.sleep(period)


# Below this ground speed a hovering multicopter's velocity is GPS noise: its course means nothing.
_MIN_COURSE_SPEED_M_S = 0.5


def _course(north_m_s: float, east_m_s: float) -> dict[str, Any]:
    """Ground speed and course over ground (degrees clockwise from north; None while hovering), for
    a map's heading arrow: the status carries no attitude, and a mission multicopter flies nose first."""
    speed = math.hypot(north_m_s, east_m_s)
    course = round(math.degrees(math.atan2(east_m_s, north_m_s)) % 360.0, 1) if speed >= _MIN_COURSE_SPEED_M_S else None
    return {"ground_speed_m_s": round(speed, 2), "course_deg": course}


def _map_summary(spec: MissionSpec) -> dict[str, Any]:
    """What a map needs beyond the route (``plan.map``): the frame, home, the margin and every
    waypoint, target (dropped ones too: they are in no leg) and obstacle, in local metres."""
    origin = spec.origin
    return {"origin": {"lat": origin.lat_deg, "lon": origin.lon_deg, "alt": origin.alt_m},
            "home": list(spec.home), "safety_margin_m": spec.safety_margin_m,
            "waypoints": [{"id": w.id, "at": list(w.at)} for w in spec.waypoints],
            "targets": [{"id": t.id, "at": list(t.at), "task": t.task, "priority": t.priority,
                         "duration": t.duration_s} for t in spec.targets],
            "obstacles": [{"id": o.id, "polygon": [list(p) for p in o.polygon], "height": o.height_m}
                          for o in spec.obstacles]}


def _replan_summary(record: ReplanRecord) -> dict[str, Any]:
    return {"reason": record.reason, "event_id": record.event_id, "result": record.result,
            "planned_ms": round(record.planned_ms, 2), "upload_ms": round(record.upload_ms, 1),
            "accepted_ms": round(record.accepted_ms, 1),
            "stage_ms": {k: round(v, 3) for k, v in (record.stage_ms or {}).items()}}


def _digest(spec: MissionSpec) -> str:
    """Identifies a mission by its content (what ``--mission`` named), across restarts."""
    body = json.dumps(mission_to_dict(spec), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(body).hexdigest()


def _change_of(event: ev.Event) -> Change:
    if isinstance(event, ev.AddTarget):
        return AddTarget(event.target)
    if isinstance(event, ev.RemoveTarget):
        return RemoveTarget(event.target_id)
    if isinstance(event, ev.AddNoFlyZone):
        return AddZone(event.zone)
    if isinstance(event, ev.RemoveNoFlyZone):
        return RemoveZone(event.zone_id)
    if isinstance(event, ev.SetPriority):
        return SetPriorities(event.priorities)
    if isinstance(event, ev.AddArea):
        return AddArea(event.area)
    raise TypeError(f"no world change for {event.type}")
