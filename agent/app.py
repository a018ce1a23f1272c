"""The onboard agent: one asyncio TaskGroup owns every long-lived loop.

    vehicle   MAVSDK link (reconnected with backoff) -> telemetry samples -> USEM, progress
    mqtt      broker link (reconnects itself) -> inbound events queue; replies, status, plan out
    events    one event at a time: EPM change -> replan -> independent check -> upload -> reply
    supervise 2 Hz: SAM findings + TSM progress -> continue / replan / hold / return home
    status    1 Hz retained status, systemd watchdog

Planning and uploading are serialised by one lock, so an event and a supervision replan never
interleave. A failure inside a loop is logged and retried in that loop; it never takes the
flight supervision down. The previous mission keeps flying until a new one is confirmed.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import hashlib
import itertools
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

from umca.agent import events as ev
from umca.agent.config import AgentConfig
from umca.agent.errors import AgentError, CommandRejected, EventError, LinkError, SafetyViolation
from umca.agent.mqtt import MqttLink
from umca.agent.planner import timed_plan
from umca.agent.sdnotify import Notifier
from umca.agent.state_store import StateStore
from umca.agent.vehicle import (
    BatterySample,
    LinkSample,
    MissionCurrentSample,
    PositionSample,
    Sample,
    StatusSample,
    StatusTextSample,
    VehicleLink,
    total_matches,
)
from umca.modules.domain import Domain
from umca.modules.feasibility import EnergyBudget, infeasibility
from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import GLOBAL_INT_FRAMES, LEG_ENDS, NAV_LAND, NAV_RETURN_TO_LAUNCH
from umca.modules.mission import Finish, MissionSpec, Point
from umca.modules.mission_schema import MissionError, mission_to_dict, parse_mission
from umca.modules.path_planning import FreeSpace
from umca.modules.perception import (
    AddTarget,
    AddZone,
    Change,
    RemoveTarget,
    RemoveZone,
    SetPriorities,
    World,
    apply_change,
)
from umca.modules.pilot_authority import HOLD, MISSION, RETURN, Authority
from umca.modules.plan_export import plan_report
from umca.modules.planning import Plan, PlanningFailure, VehicleSituation
from umca.modules.routing import world_of
from umca.modules.situation import Finding, assess
from umca.modules.state_estimation import Freshness, StateEstimator, VehicleState
from umca.modules.task_supervision import Action, TaskSupervisor, decide, done_stops, expected_item_time_s
from umca.modules.trajectory import renumber
from umca.modules.validation import ValidationError, validate_items

log = logging.getLogger("umca.agent")

SUPERVISION_PERIOD_S = 0.5
TELEMETRY_STALE_S = 3.0
REPLAN_COOLDOWN_S = 3.0
SUPERVISION_ROUND_LIMIT_S = 120.0  # a round busy longer (a replan stuck) no longer counts as alive
REMEMBERED_REPLIES = 256
SUPERVISED_MODES = frozenset({"mission", "hold", "unknown"})  # modes in which the agent steers
MISSION_COMPLETE = 5
FINISH_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, NAV_LAND})
LAUNCHING_REASONS = frozenset({"start_mission", "resume", "restart"})  # replans that may take off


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
    """The onboard mission agent. ``await Agent(config, domain).run()`` until cancelled."""

    def __init__(self, config: AgentConfig, domain: Domain, *, mission: MissionSpec | None = None,
                 logger: logging.Logger | None = None) -> None:
        self.config = config
        self.domain = domain
        self.log = logger or log
        self.store = StateStore(config.agent.state_dir)
        self.notifier = Notifier()
        self.initial_mission = mission
        self._source_digest: str | None = None
        self.world: World | None = None
        self.phase = "idle"
        self.plan: Plan | None = None
        self.items: tuple = ()
        self.replans: collections.deque[ReplanRecord] = collections.deque(maxlen=100)  # the latest
        self.replan_count = 0
        self.generation = 0
        self.confirmed_generation = -1
        self.estimator = StateEstimator()
        self.clock = VehicleClock()
        self.freshness = Freshness()  # may supervision judge from the telemetry it has?
        self.authority = Authority()  # who has the vehicle: the agent or a pilot
        self._taking_off = False
        self.supervisor = TaskSupervisor()
        self.vehicle: VehicleLink | None = None
        self.vehicle_connected = False
        self.mqtt: MqttLink | None = None
        self.mission_current: MissionCurrentSample | None = None
        self.mission_current_count = 0
        self._confirmed_count = 0
        self.last_position: PositionSample | None = None
        self.status_text: list[str] = []
        self._space_cache: tuple[tuple, FreeSpace] | None = None
        self._plan_lock = asyncio.Lock()
        self._current_changed = asyncio.Event()  # set (and replaced) by each MISSION_CURRENT
        self._vehicle_ready = asyncio.Event()
        self._inbox: asyncio.Queue[Inbound] = asyncio.Queue(config.agent.max_queued_events)
        self._safety_inbox: asyncio.Queue[Inbound] = asyncio.Queue()  # never refused, see _intake
        self._pending_ids: set[str] = set()  # queued or being handled
        self._unsaved: dict[str, Any] | None = None  # state waiting for _persist_loop
        self._unsaved_event = asyncio.Event()
        self._supervised_t = -math.inf  # the supervision loop's last round (for the watchdog)
        self._supervising = False
        self._preemptible: asyncio.Task[None] | None = None  # the ordinary event in progress
        self._preempted_by = ""
        self._received_at: dict[str, float] = {}  # event id -> monotonic receipt, until its reply
        self._busy_refusals = 0
        self._busy_logged_t = -math.inf
        self._last_replan_t = -math.inf
        self._withheld_fence: set[str] = set()
        self._replies: collections.OrderedDict[str, dict[str, Any]] = collections.OrderedDict()
        self._tasks: asyncio.TaskGroup | None = None
        self._take_off_task: asyncio.Task[None] | None = None
        self.paused = False
        self.returning_home = False
        self.last_decision = ""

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

    @property
    def frame(self) -> LocalFrame | None:
        return LocalFrame(self.world.spec.origin) if self.world is not None else None

    # -- persistence -------------------------------------------------------------------------------

    def _restore(self) -> None:
        """Pick up the saved mission after a restart.

        ``--mission`` on the command line (as in a systemd unit) names the mission to fly once: if
        the saved state came from the same file content, the state wins (resume it, or do nothing if
        it was finished); a different file is a new mission.
        """
        state = self.store.load()
        self._source_digest = _digest(self.initial_mission) if self.initial_mission is not None else None
        if state is None:
            return
        same_source = self._source_digest is not None and state.get("source") == self._source_digest
        if self.initial_mission is not None and not same_source:
            return  # a different mission was asked for: it replaces the saved one
        if state["phase"] in ("idle", "finished"):
            if same_source:
                self.log.info("state: mission %r was already flown; send start_mission to fly it again",
                              state["mission"].get("name"))
                self.initial_mission = None
            return
        try:
            spec = parse_mission(state["mission"])
        except (MissionError, KeyError) as exc:
            self.log.error("state: saved mission unusable (%s); ignored", exc)
            return
        known = set(spec.stop_ids())
        done = frozenset(s for s in state.get("done", []) if s in known)
        self.world = World(spec, done, dict(state.get("dropped", {})))
        self.phase = state["phase"]
        self.returning_home = bool(state.get("returning_home", False))
        self.paused = bool(state.get("paused", False))
        if self.paused:
            self.authority = Authority(commanded=HOLD)  # the hold it finds is the operator's pause, ours
        self._source_digest = state.get("source")
        self.initial_mission = None
        self.log.info("state: resuming mission %r (%s), %d stops done", spec.name, self.phase, len(done))

    def _persist(self) -> None:
        """Queue the state for the store; ``_persist_loop`` writes it (fsync) off the event loop, so a
        telemetry callback never blocks on the disk. Writes coalesce: the latest state wins."""
        if self.world is None:
            return
        self._unsaved = {"phase": self.phase, "mission": mission_to_dict(self.world.spec),
                         "done": sorted(self.world.done), "dropped": dict(self.world.dropped),
                         "generation": self.generation, "source": self._source_digest,
                         "returning_home": self.returning_home, "paused": self.paused, "saved_t": time.time()}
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
                vc = self.config.vehicle
                async with VehicleLink(vc.url, connect_timeout_s=vc.connect_timeout_s,
                                       heartbeat_timeout_s=vc.heartbeat_timeout_s, arm_deadline_s=vc.arm_deadline_s,
                                       enable_fence=vc.enable_fence, logger=self.log) as vehicle:
                    self.vehicle = vehicle
                    self.vehicle_connected = True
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
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 30.0)

    def _on_sample(self, sample: Sample) -> None:
        now = self._now()
        e = self.estimator
        if self.vehicle is not None and self.vehicle.autopilot_mode != self.authority.mode_name \
                and self.vehicle.autopilot_mode:
            self.authority = dataclasses.replace(self.authority, mode_name=self.vehicle.autopilot_mode)
        if not isinstance(sample, LinkSample | StatusTextSample):  # telemetry, not news about the link
            self.freshness = self.freshness.observe(now, position=isinstance(sample, PositionSample),
                                                    progress=isinstance(sample, MissionCurrentSample))
        if isinstance(sample, PositionSample):
            self.clock.observe(sample.time_s, now)
            self.last_position = sample
            frame = self.frame or (LocalFrame(self.initial_mission.origin) if self.initial_mission else None)
            if frame is not None and math.isfinite(sample.lat_deg):
                xy = frame.to_local(sample.lat_deg, sample.lon_deg)
                t = sample.time_s
                e = e.with_position(t, xy, sample.rel_alt_m).with_velocity(t, sample.east_m_s, sample.north_m_s,
                                                                           -sample.down_m_s)
            self.estimator = e
            return
        now = self.clock.now(now)
        if isinstance(sample, BatterySample):
            if math.isfinite(sample.fraction):
                e = e.with_battery(now, sample.fraction)
        elif isinstance(sample, StatusSample):
            was_in_air = e.in_air
            e = e.with_status(now, armed=sample.armed, in_air=sample.in_air, mode=sample.mode)
            if sample.mode is not None or sample.in_air is not None:
                self._observe_control(now, e)
            if sample.in_air and self.phase == "planned":
                self.phase = "airborne"
                self._persist()
            elif was_in_air and not sample.in_air and not sample.armed and self.returning_home \
                    and self.phase == "airborne":
                self.phase = "finished"  # home: the return is done even if its last upload raced the landing
                self.log.info("returned home and landed")
                self._persist()
        elif isinstance(sample, MissionCurrentSample):
            self.mission_current = sample
            self.mission_current_count += 1
            e = e.with_status(now, mission_seq=sample.seq)
            self._track_progress(sample)
            self._notify_current()
        elif isinstance(sample, LinkSample):
            self.vehicle_connected = sample.connected
            if not sample.connected:
                self.log.warning("vehicle: heartbeat lost")
        elif isinstance(sample, StatusTextSample):
            self.status_text = ([*self.status_text, sample.text])[-10:]
        self.estimator = e

    def _observe_control(self, now: float, e: StateEstimator) -> None:
        before = self.authority
        self.authority = before.observe(now, e.mode, in_air=e.in_air, taking_off=self._taking_off,
                                        finishing=self._finishing(),
                                        mode_name=self.vehicle.autopilot_mode if self.vehicle else "")
        if self.paused and before.commanded == HOLD and self.authority.commanded == MISSION:
            self.paused = False  # someone put the vehicle back into the mission: the pause is over
            self.log.warning("pause ended: the vehicle was put back into the mission by someone else")
        if self.authority.control is not before.control:
            # MAVSDK's mode name: the autopilot's own (from HEARTBEAT) may still be the one before.
            if self.authority.pilot_has_control:
                self.log.warning("pilot has control (mode %s): the agent stops commanding modes (it keeps planning)",
                                 e.mode)
            else:
                self.log.info("control back with the agent (mode %s)", e.mode)

    def _notify_current(self) -> None:
        """Wake every waiter of ``_wait_current`` (synchronously: no task outside the TaskGroup)."""
        self._current_changed.set()
        self._current_changed = asyncio.Event()

    def _track_progress(self, sample: MissionCurrentSample) -> None:
        if self.world is None or not self.items or self.confirmed_generation != self.generation:
            return
        offset = self.vehicle.dialect.offset if self.vehicle else 0
        index = sample.seq - offset
        finished = sample.state == MISSION_COMPLETE
        done = done_stops(self.items, index, finished)
        world = self.world.with_done(done)
        if world is not self.world:
            newly = sorted(world.done - self.world.done)
            self.world = world
            self.log.info("progress: done %s", ", ".join(newly))
            self._persist()
        if finished and self.phase != "finished":
            self.phase = "finished"
            self.log.info("mission %r finished", self.world.spec.name)
            self._persist()
        self.supervisor = self.supervisor.observe(self._vehicle_now(), index)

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

    # -- MQTT --------------------------------------------------------------------------------------

    async def _mqtt_loop(self) -> None:
        async with MqttLink(self.config.mqtt, self.config.vehicle.id, logger=logging.getLogger("umca.mqtt")) as link:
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
                if task.cancelled():
                    await self._reply(item.event_id, ev.ReplyResult.FAILED,
                                      f"superseded by {self._preempted_by}: the replan was cancelled, nothing changed")
            finally:
                self._preemptible = None
                self._pending_ids.discard(item.event_id)

    async def _process_guarded(self, item: Inbound) -> None:
        try:
            await self._process(item)
        except Exception:
            self.log.exception("event %s: internal error (the agent carries on)", item.event_id)
            with contextlib.suppress(Exception):
                await self._reply(item.event_id, ev.ReplyResult.FAILED,
                                  "internal error in the agent (logged on the vehicle); nothing changed")

    async def _preempt(self, by: str) -> None:
        """A safety event first: cancel the ordinary event being planned or uploaded (the previous
        mission stays in force; the safety command then sets what the vehicle flies)."""
        task = self._preemptible
        if task is None or task.done():
            return
        self._preempted_by = by
        self.log.warning("%s: cancelling the replan in progress (%s)", by, task.get_name())
        task.cancel()
        await asyncio.wait({task})
        if self.vehicle is not None:
            await self.vehicle.cancel_upload()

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
        if event.id not in self._replies:
            # Every event gets its one reply, even from a path that forgot to give it.
            self.log.error("event %s (%s): handled without a reply", event.id, event.type)
            await self._reply(event.id, ev.ReplyResult.FAILED, "internal error: no outcome recorded")

    async def _handle(self, event: ev.Event, received: float) -> None:
        if isinstance(event, ev.StartMission):
            await self._start_mission(event.mission, event_id=event.id, received=received)
            return
        if isinstance(event, ev.Pause | ev.Resume | ev.ReturnHome):
            await self._command(event)
            return
        if self.world is None:
            await self._reply(event.id, ev.ReplyResult.REJECTED, "no mission loaded (send start_mission first)")
            return
        if self.phase == "finished" and not self._estimate().in_air:
            # Changing a flown mission must not launch the vehicle again by surprise.
            await self._reply(event.id, ev.ReplyResult.REJECTED,
                              f"mission {self.world.spec.name!r} is finished; send start_mission for a new flight")
            return
        if self.phase == "airborne" and not self._estimate().in_air:
            # Landed mid-mission (returned home, a pilot landed it): a change must not take off again.
            await self._reply(event.id, ev.ReplyResult.REJECTED,
                              "the vehicle has landed; send resume to fly the rest of the mission, "
                              "or start_mission for a new one")
            return
        if self.returning_home and not isinstance(event, ev.AddNoFlyZone | ev.RemoveNoFlyZone):
            await self._record_while_returning(event)
            return
        if not self.config.agent.replanning:
            await self._reply(event.id, ev.ReplyResult.REJECTED,
                              f"fixed plan: agent.replanning is false, {event.type} is not replanned")
            return
        # The change is applied inside the plan lock, to the world as it is then.
        await self._replan(_change_of(event), reason=event.type, event_id=event.id, event_type=event.type,
                           received=received, geometry_changed=False)

    async def _record_while_returning(self, event: ev.Event) -> None:
        """Returning home, a change of goals does not alter the way home: it is kept in the world
        (a later resume flies it) without a replan or an upload."""
        async with self._plan_lock:
            if self.world is None:
                return
            try:
                world, _ = apply_change(self.world, _change_of(event))
            except MissionError as exc:
                await self._reply(event.id, ev.ReplyResult.REJECTED, str(exc))
                return
            waiting = {t: world.dropped.get(t, "returning home: send resume to fly it")
                       for t in world.pending_targets()}
            self.world = world.with_dropped(waiting)
            self._persist()
        await self._reply(event.id, ev.ReplyResult.ACCEPTED,
                          "returning home: recorded, not flown; send resume to fly it")

    async def _command(self, event: ev.Event) -> None:
        if isinstance(event, ev.Pause | ev.ReturnHome):
            await self._preempt(event.type)
        vehicle = self.vehicle
        if vehicle is None:
            await self._reply(event.id, ev.ReplyResult.FAILED, "no vehicle connected")
            return
        if isinstance(event, ev.Pause):
            if self.authority.pilot_has_control:
                await self._reply(event.id, ev.ReplyResult.REJECTED,
                                  f"{self.authority.describe()}: the agent does not command modes; "
                                  f"send resume to take control back")
                return
            was_paused, self.paused = self.paused, True  # first: an upload finishing meanwhile must not resume
            try:
                await self._select_mode(HOLD)
            except AgentError:
                self.paused = was_paused
                raise
            self._persist()
        elif isinstance(event, ev.Resume):
            self.paused = False
            if self.authority.pilot_has_control:
                self.log.warning("resume: the operator takes control back from the pilot (%s)",
                                 self.authority.shown_mode)
            self.authority = self.authority.take_back(self._now())
            self._persist()
            if self.returning_home and self.world is not None:
                # Resume after a return home: back to the remaining goals.
                self.returning_home = False
                self.world = self.world.with_dropped({})
                await self._replan(None, reason="resume", event_id=event.id, event_type=event.type,
                                   received=self._now(), geometry_changed=False)
                return
            if self.world is not None and self.phase == "airborne" and not self.estimator.in_air:
                await self._replan(None, reason="resume", event_id=event.id, event_type=event.type,
                                   received=self._now(), geometry_changed=False)
                return
            await self._select_mode(MISSION)
        else:
            if not self._estimate().in_air:
                await self._reply(event.id, ev.ReplyResult.REJECTED, "the vehicle is on the ground")
                return
            async with self._plan_lock:
                outcome = await self._return_home("operator request")
            if self.authority.pilot_has_control:
                outcome = f"{self.authority.describe()}: the way home is uploaded, not started"
            await self._reply(event.id, ev.ReplyResult.ACCEPTED, outcome)
            return
        await self._reply(event.id, ev.ReplyResult.ACCEPTED)

    async def _start_mission(self, spec: MissionSpec, *, event_id: str | None, received: float) -> None:
        world = World(spec)
        self.returning_home = False
        if event_id is not None:
            self._source_digest = None  # no longer the command line's mission
        if self.world is not None and self.world.spec.origin != spec.origin:
            self._space_cache = None
        await self._replan(world, reason="start_mission", event_id=event_id, event_type="start_mission",
                           received=received, geometry_changed=True, new_mission=True)

    async def _autostart(self) -> None:
        """Fly the configured or persisted mission as soon as the vehicle is ready.

        A failure here (arming refused, an upload that keeps failing) is reported and leaves the
        agent up, answering events; it must not end the task group and the agent with it.
        """
        try:
            await self._autostart_once()
        except AgentError as exc:
            self.log.error("start-up mission not started: %s (the agent stays up; send start_mission or resume)", exc)
        except Exception:
            self.log.exception("start-up mission: internal error (the agent stays up)")

    async def _autostart_once(self) -> None:
        if self.initial_mission is None and self.world is None:
            return
        await self._wait_vehicle_state()
        if self.initial_mission is not None:
            await self._start_mission(self.initial_mission, event_id=None, received=self._now())
        elif self.world is not None:
            state = self._estimate()
            if self.phase == "airborne" and not state.in_air:
                self.log.warning("resume: the mission was airborne but the vehicle is on the ground; "
                                 "waiting for a resume or start_mission event (no automatic second take-off)")
                return
            await self._replan(None, reason="restart", event_id=None, event_type=None,
                               received=self._now(), geometry_changed=True)

    async def _wait_vehicle_state(self) -> None:
        while True:
            await self._vehicle_ready.wait()
            state = self._estimate()
            if self.vehicle is not None and self.vehicle.home is not None and state.position is not None \
                    and not state.position_stale:
                return
            await asyncio.sleep(0.2)

    # -- replanning --------------------------------------------------------------------------------

    def _space_for(self, spec: MissionSpec, geometry_changed: bool) -> FreeSpace:
        """The obstacle graph, reused while the keep-outs stay the same (``agent.replan_mode:
        full`` rebuilds it for every plan: the full-regeneration baseline)."""
        if self.config.agent.replan_mode == "full":
            return world_of(spec)
        key = (spec.safety_margin_m, spec.cruise_altitude_m, tuple(spec.blocking_obstacles()), spec.no_fly_zones)
        if self._space_cache is not None and self._space_cache[0] == key:
            return self._space_cache[1]
        space = world_of(spec)
        self._space_cache = (key, space)
        return space

    async def _replan(self, target: World | Change | None, *, reason: str, event_id: str | None,
                      event_type: str | None, received: float, geometry_changed: bool,
                      new_mission: bool = False) -> None:
        """Plan and fly: ``target`` is a new world, a change to the current one, or None (the
        current world). Changes are applied here, under the plan lock, so that a replan queued
        behind another never plans against a world that has moved on (a zone added meanwhile)."""
        record = ReplanRecord(reason, event_id, event_type, received)
        async with self._plan_lock:
            if self.vehicle is None:
                raise LinkError("no vehicle connected: cannot upload a plan")
            if isinstance(target, World):
                world = World(target.spec) if new_mission else target
            elif self.world is None:
                return
            elif target is None:
                world = self.world
            else:
                try:
                    world, geometry = apply_change(self.world, target)
                except MissionError as exc:
                    if event_id is not None:
                        await self._reply(event_id, ev.ReplyResult.REJECTED, str(exc))
                    return
                geometry_changed = geometry_changed or geometry
            state = self._estimate()
            # Stops the old plan has passed while we waited for the lock are done.
            if not new_mission and self.world is not None:
                world = dataclasses.replace(world, done=world.done | self.world.done)
            airborne = state.in_air
            situation = VehicleSituation(position=state.position if airborne else None, airborne=airborne,
                                         done_stops=world.done)
            t0 = self._now()
            # Returning home, every replan (a new zone, supervision, a restart) replans the way home.
            plan_spec = _home_only(world.spec) if self.returning_home else world.spec
            try:
                space = self._space_for(world.spec, geometry_changed)
                plan, times = timed_plan(plan_spec, self.domain, situation, space=space, drop_unreachable=True,
                                         ordering=self.config.planning.ordering)
            except PlanningFailure as failure:
                record.result = "failed"
                self._record(record)
                await self._no_safe_plan(world, failure.reason, event_id, new_mission=new_mission)
                return
            record.planned_ms = (self._now() - t0) * 1e3
            record.stage_ms = times.as_dict()
            beyond = None if self.returning_home else self._beyond_reach(plan, world.spec)
            if beyond is not None:
                record.result = "beyond reach"
                self._record(record)
                if event_id is None and airborne:
                    # Supervision's own replan: fly it; SAM sends the vehicle home when the pack demands.
                    self.log.warning("plan %s: %s (flown: supervision returns home when needed)", reason, beyond)
                elif event_id is None:
                    raise SafetyViolation(f"{reason}: {beyond}")
                elif event_type == ev.AddNoFlyZone.type:
                    await self._no_safe_plan(world, beyond, event_id)  # the zone is real all the same
                    return
                else:
                    await self._reply(event_id, ev.ReplyResult.REJECTED, f"{beyond}; nothing changed")
                    return
            t1 = self._now()
            try:
                await self._upload(plan, in_flight=airborne, world_spec=world.spec)
            except ValidationError as exc:
                # The independent check caught what the planner missed: never upload it.
                record.result = "rejected by pre-upload check"
                self._record(record)
                await self._no_safe_plan(world, f"pre-upload check: {exc}", event_id, new_mission=new_mission)
                return
            record.upload_ms = (self._now() - t1) * 1e3
            dropped = {k: v for k, v in plan.dropped.items() if k not in world.done}
            if self.returning_home:
                # The way home is flown; every target waits (the reply must not claim them kept).
                dropped = {t: world.dropped.get(t, "returning home: send resume to fly it")
                           for t in world.pending_targets()}
            self.world = world.with_dropped(dropped) if dropped != dict(world.dropped) else world
            self.plan = plan
            if not airborne and (new_mission or reason in LAUNCHING_REASONS or self.phase in ("idle", "planned")):
                self.phase = "planned"
                self._persist()
                self._launch(world.spec.cruise_altitude_m)
            elif not airborne:
                # Landed after flying: only start_mission or resume may take off again.
                self.log.warning("plan %s: the vehicle has landed; uploaded, not launched", reason)
                self._persist()
            else:
                self.phase = "airborne"
                self._persist()
            record.accepted_ms = (self._now() - received) * 1e3
            record.result = "replanned_with_drops" if dropped else "replanned"
            self._record(record)
            self._last_replan_t = self._now()
            self.log.info("plan %d (%s): %d stops %s, %.0f m; planned in %.1f ms, uploaded in %.0f ms",
                          self.generation, reason, len(plan.route.order), " ".join(plan.route.order),
                          plan.route.length_m, record.planned_ms, record.upload_ms)
        # The plan first: whoever receives the reply finds the retained plan already current.
        await self._publish(ev.PLAN, ev.plan_payload(self._plan_summary(detail=True), t=time.time()), retain=True)
        if event_id is not None and airborne and self.authority.pilot_has_control:
            # Uploaded, so a pilot who hands back finds it current; not started: not our mode to choose.
            left_out = f"; left out: {', '.join(sorted(dropped))}" if dropped else ""
            await self._reply(event_id, ev.ReplyResult.ACCEPTED,
                              f"{self.authority.describe()}: plan uploaded, not started{left_out}")
        elif event_id is not None:
            result = ev.ReplyResult.REPLANNED_WITH_DROPS if dropped else ev.ReplyResult.REPLANNED
            await self._reply(event_id, result, dropped=dropped)

    def _beyond_reach(self, plan: Plan, spec: MissionSpec) -> str | None:
        """Why the vehicle cannot fly ``plan`` (range cap, battery above the reserve), or None."""
        state = self._estimate()
        caps = [c for c in (self.config.vehicle.max_range_m, spec.vehicle.max_range_m) if c is not None]
        budget = EnergyBudget(battery_fraction=state.battery_fraction, drain_per_s=state.battery_drain_per_s,
                              endurance_s=self.config.vehicle.endurance_s or spec.vehicle.endurance_s,
                              max_range_m=min(caps) if caps else None)
        return infeasibility(plan.flight.distance_m, plan.flight.flight_time_s, budget)

    def _launch(self, altitude_m: float) -> None:
        """Take off in the background: a climb (ArduPilot: GUIDED, then AUTO) may take a while,
        and a pause or return home sent meanwhile must be handled at once, not after it."""
        if self._take_off_task is not None and not self._take_off_task.done():
            return  # already climbing: it starts whatever mission is uploaded by then
        assert self._tasks is not None
        self._take_off_task = self._tasks.create_task(self._take_off(altitude_m), name="take-off")

    async def _take_off(self, altitude_m: float) -> None:
        vehicle = self.vehicle
        if vehicle is None:
            return
        self.authority = self.authority.commanding(MISSION)
        self._taking_off = True
        try:
            # Paused during the climb (or a pilot took over): stay at altitude; resume starts the mission.
            await vehicle.take_off_and_start(
                altitude_m, start_mission=lambda: not self.paused and not self.authority.pilot_has_control)
        except AgentError as exc:
            self.last_decision = f"take-off failed: {exc}"
            self.log.error("take-off failed: %s (the mission stays uploaded; send resume or start_mission)", exc)
        finally:
            self._taking_off = False

    async def _select_mode(self, mode: str) -> bool:
        """Select ``mode`` (hold, mission, return to launch) — only while the agent has control: a
        mode somebody else chose is never overridden. Returns whether the command was sent."""
        vehicle = self.vehicle
        if vehicle is None:
            raise LinkError("no vehicle connected")
        if self.authority.pilot_has_control:
            self.log.info("not selecting %s: %s", mode, self.authority.describe())
            return False
        self.authority = self.authority.commanding(mode)
        command = {HOLD: vehicle.hold, MISSION: vehicle.resume, RETURN: vehicle.return_home}[mode]
        await command()
        return True

    def _finishing(self) -> bool:
        """The vehicle flies the mission's own end (its return or landing item), or has finished."""
        index = self.supervisor.current_index
        if self.phase == "finished":
            return True
        return index is not None and 0 <= index < len(self.items) and self.items[index].command in FINISH_COMMANDS

    def _record(self, record: ReplanRecord) -> None:
        self.replans.append(record)
        self.replan_count += 1

    def _check_before_upload(self, spec: MissionSpec, plan: Plan) -> None:
        """Independent of the planner: every leg from where the vehicle is, against the world."""
        start = plan.route.start
        pending = [t.id for t in plan.spec.targets if t.id not in plan.situation.done_stops]
        escaping = plan.reach.escape.inside if plan.reach.escape else ()
        validate_items(spec if not plan.dropped else plan.spec, plan.flight.items, start=start,
                       on_ground=not plan.situation.airborne, pending_targets=pending, escaping=escaping)
        if plan.dropped:
            # Also against the full world: dropped targets change no keep-outs.
            validate_items(dataclasses.replace(spec, targets=plan.spec.targets), plan.flight.items, start=start,
                           on_ground=not plan.situation.airborne, pending_targets=pending, escaping=escaping)

    async def _upload(self, plan: Plan, *, in_flight: bool, world_spec: MissionSpec) -> None:
        """Check, upload and confirm, retrying; the previous mission stays until this one is confirmed.

        The independent check runs here, right before the transfer, against ``world_spec`` (the
        world as it is now), so no path to the vehicle can skip it. Raises ValidationError.
        """
        assert self.vehicle is not None
        self._check_before_upload(world_spec, plan)
        vehicle = self.vehicle
        items = plan.flight.items
        attempts = max(1, self.config.agent.upload_retries)
        total = len(items) + vehicle.dialect.offset
        # Resume at the first navigation item: a DO_ item made current is executed and left at
        # once, so MISSION_CURRENT would never confirm it (and MAVSDK's set_current never returns).
        resume = next((k for k, item in enumerate(items) if item.is_navigation), 0)
        last_error: Exception | None = None
        # A zone the vehicle is inside stays out of the geofence until it has left: the autopilot's
        # breach action (hold) would otherwise pin it inside, fighting the way out.
        escaping = set(plan.reach.escape.inside) if plan.reach.escape else set()
        fence = tuple(i for i in plan.flight.fence if i.subject not in escaping)
        for attempt in range(1, attempts + 1):
            self.generation += 1
            try:
                # The count is read when the wait starts (after the transfer): only MISSION_CURRENT
                # sent after the new mission was in may confirm it.
                await vehicle.upload(items, fence, resume=resume if in_flight else None, in_flight=in_flight,
                                     wait_current=lambda seq, mission_id: self._wait_current(
                                         seq, mission_id, total, self.mission_current_count))
                if in_flight and not self.authority.pilot_has_control:
                    # The skipped DO_CHANGE_SPEED, as a command. Not fatal: ArduPilot refuses it
                    # outside AUTO/GUIDED, and the mission is uploaded either way.
                    try:
                        await vehicle.set_speed(plan.spec.cruise_speed_m_s)
                    except (LinkError, CommandRejected) as exc:
                        self.log.warning("upload: speed command refused (%s); the mission keeps its own", exc)
                    if not self.paused and self.authority.commanded == HOLD:
                        # The agent held for want of a safe plan: a new safe plan is flown. A hold
                        # the agent did not select is the pilot's or a failsafe's: never overridden.
                        await self._select_mode(MISSION)
            except (LinkError, CommandRejected) as exc:
                last_error = exc
                self.log.warning("upload attempt %d/%d failed: %s", attempt, attempts, exc)
                await asyncio.sleep(0.5 * attempt)
                continue
            self.items = items
            self.confirmed_generation = self.generation
            self._confirmed_count = self.mission_current_count
            self.supervisor = TaskSupervisor(stalls=self.supervisor.stalls)
            self._withheld_fence = escaping & {i.subject for i in plan.flight.fence}
            return
        # Nothing new was confirmed: progress keeps following the previous mission's items.
        self.generation = self.confirmed_generation
        if self.items and not vehicle.dialect.atomic_upload and self.plan is not None:
            await self._restore_previous(world_spec)
        raise LinkError(f"upload failed after {attempts} attempts: {last_error}")

    async def _restore_previous(self, world_spec: MissionSpec) -> None:
        """ArduPilot may now hold a torn mission: put the previous one back, if it is still safe,
        and continue it where the vehicle was (checked from the vehicle's position onwards)."""
        assert self.vehicle is not None and self.plan is not None
        items = self.items
        resume = self.supervisor.current_index or 0
        resume = next((k for k in range(resume, len(items)) if items[k].is_navigation), resume)
        state = self._estimate()
        ahead = renumber(items[resume:])
        try:
            if state.position is None or not ahead:
                raise ValidationError(["the vehicle's position is unknown"])
            validate_items(world_spec, ahead, start=state.position, on_ground=False, pending_targets=[],
                           escaping=self.plan.reach.escape.inside if self.plan.reach.escape else ())
        except ValidationError as exc:
            self.log.error("upload failed and the previous mission is no longer safe (%s): holding", exc)
            with contextlib.suppress(LinkError, CommandRejected):
                await self._select_mode(HOLD)
            return
        fence = tuple(i for i in self.plan.flight.fence if i.subject not in self._withheld_fence)
        with contextlib.suppress(LinkError, CommandRejected):
            await self.vehicle.upload(items, fence, resume=resume, in_flight=True)
            self.log.warning("upload failed; previous mission restored at item %d", resume)

    async def _no_safe_plan(self, world: World, reason: str, event_id: str | None, *,
                            new_mission: bool = False) -> None:
        """No safe plan: keep the old one only if it is still safe; otherwise hold or go home."""
        self.log.error("no safe plan: %s", reason)
        if new_mission:
            # A new mission that cannot be flown changes nothing: the current one stays in force.
            if event_id is not None:
                await self._reply(event_id, ev.ReplyResult.FAILED, reason)
            return
        # A change takes effect even so (a zone is real even if we cannot route around it), so
        # that supervision and any way home see it.
        self.world = world
        current_unsafe = self.plan is not None and self._current_plan_blocked(world.spec)
        action = ""
        if current_unsafe and self.vehicle is not None and self.estimator.in_air:
            if self.config.agent.no_safe_plan == "return_home":
                action = await self._return_home(reason)
            elif await self._select_mode(HOLD):
                action = "holding position"
            else:
                action = f"{self.authority.describe()}: not commanding a hold"
        if event_id is not None:
            suffix = f"; {action}" if action else ("; the current mission is still safe and continues"
                                                   if self.plan is not None else "")
            await self._reply(event_id, ev.ReplyResult.FAILED, reason + suffix)
        self._persist()

    def _current_plan_blocked(self, spec: MissionSpec) -> bool:
        situation = self._assess(spec)
        return situation is not None and (situation.has(Finding.LEG_BLOCKED) or situation.has(Finding.INSIDE_ZONE))

    async def _return_home(self, reason: str) -> str:
        """Home by a planned, zone-free route when one exists; hold otherwise (never a blind RTL
        through a known zone). The caller holds the plan lock. Returns what was done."""
        assert self.vehicle is not None
        if self.world is None:
            await self._select_mode(RETURN)  # no mission, no known zones: the autopilot's RTL
            return "returning to launch"
        self.returning_home = True
        self.world = self.world.with_dropped({t: f"returned home: {reason}" for t in self.world.pending_targets()})
        self._persist()
        spec = _home_only(self.world.spec)
        try:
            situation = VehicleSituation(position=self._estimate().position, airborne=True)
            plan, _ = timed_plan(spec, self.domain, situation, space=self._space_for(self.world.spec, False),
                                 ordering=self.config.planning.ordering)
            await self._upload(plan, in_flight=True, world_spec=self.world.spec)
        except (PlanningFailure, ValidationError, LinkError, CommandRejected) as exc:
            self.log.warning("return home: no planned route (%s); holding instead of a straight RTL", exc)
            await self._select_mode(HOLD)
            return "holding position: no zone-free way home"
        self.plan = plan
        await self._publish(ev.PLAN, ev.plan_payload(self._plan_summary(detail=True), t=time.time()), retain=True)
        return "returning home by a zone-free route"

    # -- supervision -------------------------------------------------------------------------------

    def _assess(self, spec: MissionSpec):  # type: ignore[no-untyped-def]
        if not self.items:
            return None
        state = self._estimate()
        offset = self.vehicle.dialect.offset if self.vehicle else 0
        index = (self.mission_current.seq - offset) if self.mission_current else 0
        index = max(0, min(index, len(self.items) - 1))
        path = self._nav_path(index)
        remaining = 0.0
        if state.position is not None and path:
            pts = [state.position, *path]
            remaining = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
        leg_from = self._nav_before(index)
        escaping = self.plan.reach.escape.inside if self.plan and self.plan.reach.escape else ()
        known = {k.id for k in self.plan.space.keepouts} if self.plan else set()
        # The autopilot's current item is only ours once the upload is confirmed and reported anew.
        fresh = self.confirmed_generation == self.generation and self.mission_current_count > self._confirmed_count
        return assess(spec, position=state.position if state.in_air else None, remaining_path=path,
                      remaining_m=remaining,
                      battery_fraction=None if state.battery_stale else state.battery_fraction,
                      drain_per_s=state.battery_drain_per_s, telemetry_stale=state.link_stale,
                      leg_from=leg_from if fresh else None, escaping=escaping, planned_around=known)

    def _nav_points(self) -> list[tuple[int, Point]]:
        if self.plan is None:
            return []
        frame = LocalFrame(self.plan.spec.origin)
        nav = [(k, i) for k, i in enumerate(self.items) if i.command in LEG_ENDS and i.frame in GLOBAL_INT_FRAMES]
        if not nav:
            return []
        geo = [(i.x / 1e7, i.y / 1e7) for _, i in nav]
        local = frame.to_local_many(geo)
        return [(k, (float(x), float(y))) for (k, _), (x, y) in zip(nav, local, strict=True)]

    def _leg_length(self, index: int) -> float:
        """Length of the leg that ends at item ``index`` (0 for commands that do not move)."""
        points = self._nav_points()
        if points and points[0][0] == index and self.plan is not None:
            # The first leg starts where the plan does (home, or the vehicle in flight), not at 0 m.
            return math.dist(self.plan.route.start, points[0][1])
        for (_, p0), (k1, p1) in itertools.pairwise(points):
            if k1 == index:
                return math.dist(p0, p1)
        return 0.0

    def _nav_path(self, index: int) -> list[Point]:
        return [p for k, p in self._nav_points() if k >= index]

    def _nav_before(self, index: int) -> Point | None:
        before = [p for k, p in self._nav_points() if k < index]
        return before[-1] if before else None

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
        if self.world is None or self.plan is None or self.phase != "airborne" or self._plan_lock.locked():
            return
        now = self._now()
        state = self._estimate()
        if not state.in_air:
            return
        stale = self.freshness.not_judgeable(now)
        if stale is not None:
            self.last_decision = f"continue: {stale}"
            return
        if self.authority.pilot_has_control:
            self.last_decision = f"continue: {self.authority.describe()}; planning, not commanding"
            return
        if state.mode not in SUPERVISED_MODES:
            # The pilot or a failsafe (RTL, land, manual) has the vehicle: watch, do not replan.
            self.last_decision = f"continue: the autopilot flies {state.mode}; not replanning"
            return
        situation = self._assess(self.world.spec)
        if situation is None:
            return
        if self._withheld_fence and not situation.has(Finding.INSIDE_ZONE) \
                and self._clear_of(self._withheld_fence, state):
            await self._restore_fence()
        index = self.supervisor.current_index
        expected = 60.0
        if index is not None and 0 <= index < len(self.items):
            leg = self._leg_length(index)
            if self.items[index].command == NAV_RETURN_TO_LAUNCH and state.position is not None:
                leg = math.dist(state.position, self.world.spec.home)
            expected = expected_item_time_s(self.items, index, leg, self.world.spec.cruise_speed_m_s,
                                            self.world.spec.cruise_altitude_m)
        # Holding on the operator's pause is not a stall.
        stalled = not self.paused and self.supervisor.stalled(self._vehicle_now(), expected)
        finished = self.phase == "finished"
        decision = decide(situation, stalled=stalled, stalls_so_far=self.supervisor.stalls, finished=finished)
        self.last_decision = f"{decision.action}: {decision.reason}" if decision.reason else str(decision.action)
        if decision.action is Action.CONTINUE:
            return
        if now - self._last_replan_t < REPLAN_COOLDOWN_S:
            return
        self._last_replan_t = now
        self.log.warning("supervision: %s (%s)", decision.action, decision.reason)
        if stalled:
            self.supervisor = self.supervisor.after_stall(self._vehicle_now())
        if decision.action is Action.REPLAN and not self.config.agent.replanning:
            self.last_decision = f"continue: fixed plan ({decision.reason})"
        elif decision.action is Action.REPLAN:
            await self._replan(None, reason=f"supervision: {decision.reason}", event_id=None, event_type=None,
                               received=now, geometry_changed=False)
        elif decision.action is Action.RETURN and not self.returning_home:
            async with self._plan_lock:
                await self._return_home(decision.reason)
        elif decision.action is Action.HOLD and self.vehicle is not None:
            await self._select_mode(HOLD)

    def _clear_of(self, zone_ids: set[str], state: VehicleState) -> bool:
        if state.position is None or self.world is None:
            return False
        import shapely
        p = shapely.Point(state.position)
        return all(shapely.Polygon(z.polygon).distance(p) > self.world.spec.safety_margin_m
                   for z in self.world.spec.no_fly_zones if z.id in zone_ids)

    async def _restore_fence(self) -> None:
        """The vehicle has left the zones it was caught in: now the geofence may guard them too."""
        async with self._plan_lock:
            if self.plan is None or self.vehicle is None:
                return
            await self.vehicle.upload_fence(self.plan.flight.fence)
            self.log.info("fence: %s added back now that the vehicle is clear", ", ".join(sorted(self._withheld_fence)))
            self._withheld_fence = set()

    # -- status ------------------------------------------------------------------------------------

    def _plan_summary(self, detail: bool = False) -> dict[str, Any]:
        if self.plan is None:
            return {}
        report = plan_report(self.plan)
        summary: dict[str, Any] = {"generation": self.generation, "mission": self.plan.spec.name,
                                   **report["summary"], "dropped": dict(self.world.dropped) if self.world else {},
                                   "fence": self._fence_summary()}
        if detail:
            summary["route"] = {"order": report["route"]["order"], "length_m": report["route"]["length_m"],
                                "legs": [{"to": leg["to"], "path": leg["path"], "path_geo": leg["path_geo"]}
                                         for leg in report["route"]["legs"]]}
            summary["stop_items"] = self.plan.flight.stop_items
            summary["zones"] = [{"id": z.id, "polygon": [list(p) for p in z.polygon]}
                                for z in self.plan.spec.no_fly_zones]
            summary["map"] = _map_summary(self.world.spec if self.world is not None else self.plan.spec)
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
        battery = None if state.battery_fraction is None else {
            "remaining": round(state.battery_fraction, 4), "drain_per_min": round(state.battery_drain_per_s * 60, 5)}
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
                        "supervision": self.last_decision}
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


def _home_only(spec: MissionSpec) -> MissionSpec:
    """The mission reduced to its way home: same world, no stops left."""
    return dataclasses.replace(spec, waypoints=(), targets=(), finish=Finish.RETURN_HOME)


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
    raise TypeError(f"no world change for {event.type}")
