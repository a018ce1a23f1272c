"""One flown run: mosquitto, the simulated vehicle, the real agent process, the operator's events.

What the run records here is only what an operator and a ground station see: the agent's MQTT
replies and statuses (for planning times and latencies, which only the agent can measure) and
the vehicle's clock from the ground-station link (so events go out at their simulated time after
take-off, whatever the speed-up). The verdict comes later, from the simulator's trace alone
(:mod:`umca.experiments.judge`).

Limited compute: the agent process is pinned to one core (``os.sched_setaffinity``) and runs at
``nice`` 10, below the simulator and the other flights' agents; with ``--jobs 2`` the two agents
get different cores. No cgroup CPU quota: this machine's cgroup tree is not writable by us.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pymavlink.dialects.v20 import common as mavlink

from umca.modules import contract
from umca.sitl_scripts.broker import MosquittoBroker
from umca.sitl_scripts.external import FIXED_PORTS
from umca.sitl_scripts.rig import AgentProcess, agent_command
from umca.sitl_scripts.sim.harness import SimHandle, running_external, running_sim

AGENT_NICE = 10
# The real autopilots (``--flavour px4-sitl|ardupilot-sitl``): a fresh SITL for every flight, at their
# tested speed-up, judged from the SITL's own ground-station link (its track and mission state),
# where the simulator's trace has no camera: a target counts as serviced where the vehicle came
# within 5 m of it. PX4 keeps its own UDP ports: one at a time.
SITL_FLAVOURS = {"px4-sitl": "px4", "ardupilot-sitl": "ardupilot"}
SITL_SPEEDUP = 5.0
STRATEGIES: dict[str, dict[str, Any]] = {
    "ours": {},
    "fixed": {"agent": {"replanning": False}},
    "regenerate": {"agent": {"replan_mode": "full"}},
    "distance": {"planning": {"ordering": "distance"}},
}


@dataclass(frozen=True, slots=True)
class Disturbances:
    """The paper's simulator conditions: wind with gusts, GPS noise (and, per flight, a seed)."""

    wind_m_s: float = 3.0
    wind_from_deg: float = 270.0
    gusts_m_s: float = 1.0
    gps_noise_m: float = 0.5

    def sim_args(self) -> tuple[str, ...]:
        return (
            "--wind",
            f"{self.wind_m_s:g},{self.wind_from_deg:g}",
            "--gusts",
            f"{self.gusts_m_s:g}",
            "--gps-noise",
            f"{self.gps_noise_m:g}",
        )


@dataclass
class FlightLog:
    """What was sent and what the agent said, in the operator's view."""

    takeoff_t: float | None = None  # vehicle seconds since boot
    sent: list[dict[str, Any]] = field(default_factory=list)  # {id, type, t_s, vehicle_t, wall}
    replies: dict[str, dict[str, Any]] = field(default_factory=dict)
    replans: list[dict[str, Any]] = field(default_factory=list)  # distinct status.progress.last_replan
    plans: list[dict[str, Any]] = field(default_factory=list)  # status.plan summaries, each new generation
    energy_reported_wh: float | None = None  # the vehicle's BATTERY_STATUS energy_consumed, last seen
    vehicle_id: str = ""
    last_status_wall: float = 0.0  # when the agent's latest status arrived (operator's clock)
    retained_cleared: list[str] = field(default_factory=list)
    timed_out: str = ""
    agent_exit: int | None = None
    wall_s: float = 0.0
    phases_s: dict[str, float] = field(default_factory=dict)  # wall seconds per phase of the run
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU seconds (user + system) per process
    plans_file: Path | None = None  # every plan the agent published (its legs' paths), one per line

    def mark(self, phase: str, since: float) -> float:
        """Add the wall time from ``since`` to now to ``phase``; returns now (the next phase's start)."""
        now = time.monotonic()
        self.phases_s[phase] = round(self.phases_s.get(phase, 0.0) + now - since, 3)
        return now


class VehicleClock(asyncio.DatagramProtocol):
    """The ground-station link: the vehicle's own time, altitude, armed state and energy.

    With ``record`` it also keeps the ground truth of a real SITL in the simulator's trace format
    (``track``, ``takeoff_started``, ``landed``, ``mission_complete``, ``statustext``), from the
    autopilot's own messages on this link, and heartbeats as a ground station (PX4 sends its
    STATUSTEXT only then)."""

    def __init__(self, *, record: bool = False) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        self.t: float = 0.0
        self.rel_alt_m: float = 0.0
        self.armed = False
        self.energy_hj: int | None = None
        self.peer: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.changed = asyncio.Event()
        self._asked = False
        self.rows: list[dict[str, Any]] | None = [] if record else None
        self._mode = 0
        self._landed_state: int | None = None
        self._completed = False
        self._beat_wall = 0.0
        self._last = (0.0, 0.0)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer = addr
        try:
            messages = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for msg in messages:
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                self.t = msg.time_boot_ms / 1e3
                self.rel_alt_m = msg.relative_alt / 1e3
                if self.rows is not None and (msg.lat or msg.lon):
                    self._last = (msg.lat / 1e7, msg.lon / 1e7)
                    self.rows.append({"t": self.t, "ev": "track", "lat": msg.lat / 1e7, "lon": msg.lon / 1e7,
                                      "alt": self.rel_alt_m, "speed": round(math.hypot(msg.vx, msg.vy) / 100, 2),
                                      "armed": self.armed, "mode": self._mode})
            elif kind == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self._mode = msg.custom_mode
                if not self._asked:
                    self._ask_streams()
            elif kind == "BATTERY_STATUS" and msg.energy_consumed >= 0:
                self.energy_hj = msg.energy_consumed
            elif self.rows is not None:
                self._record(kind, msg)
        if self.rows is not None and self.transport is not None and self.peer is not None \
                and time.monotonic() - self._beat_wall >= 0.2:
            self._beat_wall = time.monotonic()
            beat = self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.transport.sendto(beat.pack(self.mav), self.peer)
        self.changed.set()

    def _record(self, kind: str, msg: Any) -> None:
        assert self.rows is not None
        at = {"lat": self._last[0], "lon": self._last[1]}
        if kind == "EXTENDED_SYS_STATE" and msg.landed_state != self._landed_state:
            was, self._landed_state = self._landed_state, msg.landed_state
            if msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and was not in (None,):
                self.rows.append({"t": self.t, "ev": "landed", **at})
            elif was == mavlink.MAV_LANDED_STATE_ON_GROUND:
                self.rows.append({"t": self.t, "ev": "takeoff_started", **at})
        elif kind == "MISSION_CURRENT" and getattr(msg, "mission_state", 0) == 5 and not self._completed \
                and any(r["ev"] == "takeoff_started" for r in self.rows):
            self._completed = True
            self.rows.append({"t": self.t, "ev": "mission_complete"})
        elif kind == "STATUSTEXT":
            self.rows.append({"t": self.t, "ev": "statustext", "text": msg.text})

    def write_trace(self, path: Path) -> None:
        with path.open("w") as out:
            for row in self.rows or []:
                out.write(json.dumps(row) + "\n")

    def _ask_streams(self) -> None:
        """ArduPilot sends nothing but heartbeats until asked, per link; PX4 ignores the repeat."""
        if self.transport is None or self.peer is None:
            return
        self._asked = True
        for message_id, hz in (
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10),
            (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 4),
            (mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 4),
        ):
            msg = self.mav.command_long_encode(
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, message_id, 1e6 / hz, 0, 0, 0, 0, 0
            )
            self.transport.sendto(msg.pack(self.mav), self.peer)

    async def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await self.changed.wait()
        return True


def agent_config(
    strategy: str, url: str, host: str, port: int, state_dir: Path, vehicle_id: str = "exp1"
) -> dict[str, Any]:
    """The agent's configuration for one strategy: the shared settings plus the strategy's knobs."""
    config: dict[str, Any] = {
        "vehicle": {"url": url, "id": vehicle_id, "connect_timeout_s": 60},
        "mqtt": {"host": host, "port": port, "keepalive_s": 10},
        "agent": {"state_dir": str(state_dir), "status_interval_s": 0.25, "no_safe_plan": "return_home"},
        "planning": {},
    }
    for section, values in STRATEGIES[strategy].items():
        config[section].update(values)
    return config


def flavour_speedup(flavour: str, speedup: float) -> float:
    """The speed-up a flavour is flown at: as asked; a real SITL at ``SITL_SPEEDUP`` (the speed-up its
    tests fly at). (The ArduPilot flavour was capped at 20x while it refused every take-off for ~3 s
    after arming; ArduCopter does not, and neither does the flavour now.)"""
    return SITL_SPEEDUP if flavour in SITL_FLAVOURS else speedup


def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) a live process has used so far; 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return round((int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), 2)


def _limit_compute(core: int | None) -> Callable[[], None] | None:
    if core is None:
        return None

    def limit() -> None:  # runs in the child before exec: MAVSDK's threads inherit it
        os.sched_setaffinity(0, {core})
        os.nice(AGENT_NICE)

    return limit


class Station:
    """One job's broker and simulator, kept running from flight to flight.

    Per flight only the agent is a new process. The broker stays; each flight's agent gets its own
    vehicle id (so its own topics and MQTT client id), and the retained messages under that id are
    cleared once the agent has stopped. The simulator stays while the flavour and the speed-up do;
    each flight starts a fresh vehicle in it (``SimHandle.new_flight``: new seed, new trace, clock at
    0, on the ground at home, no mission, default parameters) on the same UDP ports. ``reuse=False``
    starts a new simulator process for every flight, as before (the broker stays either way).
    """

    def __init__(self, disturbances: Disturbances, name: str = "s0", *, reuse: bool = True) -> None:
        self.disturbances = disturbances
        self.name = name
        self.reuse = reuse
        self.flights = 0
        self.broker: MosquittoBroker | None = None
        self.sim: SimHandle | None = None
        self._sim_key: tuple[str, float] | None = None
        self._sim_stack: contextlib.AsyncExitStack | None = None
        self._cpu_mark: dict[int, float] = {}

    async def __aenter__(self) -> Station:
        self.broker = MosquittoBroker()
        await self.broker.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self._stop_sim()
        if self.broker is not None:
            await self.broker.stop()
            self.broker.cleanup()
            self.broker = None

    def sim_cpu_since_last(self, sim: SimHandle) -> float:
        """The simulator's CPU seconds since the previous flight on it (all of it for a new one)."""
        now = process_cpu_s(sim.process.pid)
        used = now - self._cpu_mark.get(sim.process.pid, 0.0)
        self._cpu_mark[sim.process.pid] = now
        return round(used, 2)

    def next_vehicle_id(self) -> str:
        self.flights += 1
        return f"exp-{self.name}-{self.flights}"

    async def sim_for(self, flavour: str, speedup: float, seed: int, trace: Path, workdir: Path | None = None,
                      home: str | None = None) -> SimHandle:
        """A simulator of ``flavour`` at ``speedup`` with a fresh vehicle seeded ``seed``, tracing to ``trace``
        (a real SITL: a new one, booted at ``home``, its files in ``workdir``; no trace of its own)."""
        if flavour in SITL_FLAVOURS:
            return await self._sitl(SITL_FLAVOURS[flavour], speedup, workdir or trace.parent, home)
        key = (flavour, speedup)
        if self.reuse and self.sim is not None and self._sim_key == key and self.sim.process.returncode is None:
            try:
                await self.sim.new_flight(seed, trace)
                return self.sim
            except (RuntimeError, OSError, TimeoutError) as exc:  # a broken simulator: start another
                print(f"\numca experiment: station {self.name}: {exc}; restarting the simulator", file=sys.stderr)
        await self._stop_sim()
        stack = contextlib.AsyncExitStack()
        self.sim = await stack.enter_async_context(
            running_sim(
                flavour=flavour,
                speedup=speedup,
                trace=trace,
                seed=seed,
                extra_args=self.disturbances.sim_args(),
                reusable=self.reuse,
            )
        )
        self._sim_stack, self._sim_key = stack, key
        return self.sim

    async def _sitl(self, autopilot: str, speedup: float, workdir: Path, home: str | None) -> SimHandle:
        await self._stop_sim()
        stack = contextlib.AsyncExitStack()
        ports = FIXED_PORTS.get(autopilot, {})
        self.sim = await stack.enter_async_context(
            running_external(autopilot, speedup=speedup, home=home, workdir=workdir / "sitl",
                             log=workdir / f"{autopilot}.log", instance=self.flights % 200, **ports))
        self._sim_stack, self._sim_key = stack, None
        return self.sim

    async def end_flight(self) -> None:
        """After a flight: the trace closed and complete on disk (a reused simulator starts an idle
        vehicle with no trace; a throw-away one, and a real SITL, stops)."""
        if self.reuse and self._sim_key is not None and self.sim is not None and self.sim.process.returncode is None:
            try:
                await self.sim.new_flight(0, None)
                return
            except (RuntimeError, OSError, TimeoutError) as exc:
                print(f"\numca experiment: station {self.name}: {exc}; stopping the simulator", file=sys.stderr)
        await self._stop_sim()

    async def _stop_sim(self) -> None:
        stack, self._sim_stack, self.sim, self._sim_key = self._sim_stack, None, None, None
        if stack is not None:
            await stack.aclose()


async def clear_retained(broker: MosquittoBroker, vehicle_id: str, timeout_s: float = 5.0) -> list[str]:
    """Remove every retained message under ``umca/VEHICLE_ID/``; returns the topics cleared.

    The broker sends a new subscriber the retained messages first, so once a marker published
    after subscribing comes back, every retained message has been seen."""
    import aiomqtt

    cleared: list[str] = []
    marker = f"umca/{vehicle_id}/_experiment/marker"
    async with aiomqtt.Client(broker.host, port=broker.port, identifier=f"umca-exp-clear-{vehicle_id}") as client:
        await client.subscribe(f"{contract.PREFIX}/{vehicle_id}/#", qos=1)
        await client.publish(marker, b"x", qos=1)
        async with asyncio.timeout(timeout_s):
            async for message in client.messages:
                topic = str(message.topic)
                if topic == marker:
                    break
                if message.retain and message.payload:
                    cleared.append(topic)
        for topic in cleared:
            await client.publish(topic, b"", qos=1, retain=True)
    return cleared


async def fly(
    *,
    station: Station,
    directory: Path,
    mission_file: Path,
    trace_file: Path,
    events: list[dict[str, Any]],
    strategy: str,
    flavour: str,
    speedup: float,
    seed: int,
    core: int | None,
    flight_budget_s: float,
) -> FlightLog:
    """Fly one run through ``station``; ``events`` are ``{"t_s": .., "payload": {...}}``; the trace
    lands in ``trace_file``, complete when this returns."""
    log = FlightLog()
    started = t = time.monotonic()
    directory.mkdir(parents=True, exist_ok=True)
    trace_file.unlink(missing_ok=True)
    # A run flown again (resumed after an interrupted flight, or its result removed) starts clean:
    # the agent's state from before would say the mission was already flown, and plans would mix.
    shutil.rmtree(directory / "state", ignore_errors=True)
    (directory / "plans.jsonl").unlink(missing_ok=True)
    broker = station.broker
    assert broker is not None, "fly() needs a started Station"
    vehicle_id = station.next_vehicle_id()
    log.vehicle_id = vehicle_id
    sitl = flavour in SITL_FLAVOURS
    home = None
    if sitl:
        origin = yaml.safe_load(mission_file.read_text())["origin"]
        home = f"{origin['lat']},{origin['lon']},{origin.get('alt', 0.0)}"
    sim = await station.sim_for(flavour, speedup, seed, trace_file, workdir=directory, home=home)
    t = log.mark("sim_start", t)
    loop = asyncio.get_running_loop()
    clock = VehicleClock(record=sitl)
    transport, _ = await loop.create_datagram_endpoint(lambda: clock, local_addr=("127.0.0.1", sim.gcs_port))
    try:
        config_file = directory / "agent.json"
        log.plans_file = directory / "plans.jsonl"
        config_file.write_text(
            json.dumps(
                agent_config(strategy, sim.connection_url, broker.host, broker.port, directory / "state", vehicle_id)
            )
        )
        agent = AgentProcess(agent_command(config_file, mission=mission_file), directory / "agent.log",
                             preexec=_limit_compute(core))
        await agent.start()
        try:
            await _operate(broker, clock, agent, events, log, speedup, flight_budget_s, vehicle_id)
        finally:
            t = time.monotonic()
            log.cpu_s["agent"] = process_cpu_s(agent.pid)
            log.cpu_s["sim"] = station.sim_cpu_since_last(sim)
            log.agent_exit = await agent.stop()
            t = log.mark("agent_stop", t)
    finally:
        transport.close()
        if sitl:
            clock.write_trace(trace_file)
    try:
        log.retained_cleared = await clear_retained(broker, vehicle_id)
    except Exception as exc:  # the next flight has its own topics: say so and go on
        log.retained_cleared = [f"not cleared: {exc!r}"]
    await station.end_flight()
    log.mark("clear_and_end_flight", t)
    log.energy_reported_wh = None if clock.energy_hj is None else clock.energy_hj / 36.0
    log.wall_s = time.monotonic() - started
    return log


async def _operate(
    broker: MosquittoBroker,
    clock: VehicleClock,
    agent: AgentProcess,
    events: list[dict[str, Any]],
    log: FlightLog,
    speedup: float,
    budget_s: float,
    vehicle_id: str,
) -> None:
    import aiomqtt

    async with aiomqtt.Client(broker.host, port=broker.port, identifier=f"umca-exp-op-{vehicle_id}") as client:
        await client.subscribe(f"{contract.PREFIX}/{vehicle_id}/#", qos=1)
        watcher = asyncio.create_task(_watch(client, log, clock))
        try:
            await _script(client, clock, agent, events, log, speedup, budget_s, vehicle_id)
        finally:
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher


async def _script(
    client: Any,
    clock: VehicleClock,
    agent: AgentProcess,
    events: list[dict[str, Any]],
    log: FlightLog,
    speedup: float,
    budget_s: float,
    vehicle_id: str,
) -> None:
    """Wait for take-off, send each event at its vehicle time, wait for the landing (disarmed)."""
    wall = lambda sim_s: sim_s / speedup + 30.0  # noqa: E731  (wall allowance for a span of vehicle time)
    t = time.monotonic()
    # Armed and above 1 m: before its estimate is ready the vehicle's relative altitude means nothing.
    if not await clock.wait(lambda: (clock.armed and clock.rel_alt_m > 1.0) or agent.exited is not None, wall(180)):
        log.timed_out = "no take-off within 180 s of vehicle time"
        return
    if agent.exited is not None:
        log.timed_out = f"the agent exited with code {agent.exited} before take-off"
        return
    log.takeoff_t = clock.t
    t = log.mark("agent_start_to_takeoff", t)
    for event in events:
        due = log.takeoff_t + float(event["t_s"])
        await clock.wait(lambda due=due: clock.t >= due or not clock.armed, wall(event["t_s"]))
        payload = event["payload"]
        await client.publish(contract.Topics.for_vehicle(contract.PREFIX, vehicle_id).events,
                             json.dumps(payload), qos=1)
        log.sent.append(
            {
                "id": payload["id"],
                "type": payload["type"],
                "t_s": event["t_s"],
                "vehicle_t": clock.t,
                "wall": time.monotonic(),
            }
        )
    landed = await clock.wait(
        lambda: (not clock.armed and clock.rel_alt_m < 1.0) or agent.exited is not None, wall(budget_s)
    )
    if not landed:
        log.timed_out = f"still flying {budget_s:.0f} s of vehicle time after take-off"
    elif agent.exited is not None:
        log.timed_out = f"the agent exited with code {agent.exited} in flight"
    t = log.mark("takeoff_to_landed", t)
    await _settle(log, since=t, timeout_s=0.5)
    log.mark("after_landing_wait", t)


async def _settle(log: FlightLog, since: float, timeout_s: float) -> None:
    """Until the agent has answered every event sent and published a status after ``since`` (its
    last replanning and plan summaries are in), or ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.last_status_wall > since and all(s["id"] in log.replies for s in log.sent):
            return
        await asyncio.sleep(0.02)


async def _watch(client: Any, log: FlightLog, clock: VehicleClock) -> None:
    seen: set[str] = set()
    generations: set[Any] = set()
    async for message in client.messages:
        try:
            data = json.loads(message.payload)
        except ValueError:
            continue
        suffix = (contract.Topics.split(str(message.topic), contract.PREFIX) or ("", ""))[1]
        if suffix == contract.PLAN and log.plans_file is not None:
            # For the post-mortem of a run: the route the agent planned, beside what was flown.
            with log.plans_file.open("a") as f:
                f.write(json.dumps({"wall": time.monotonic(), "vehicle_t": clock.t, "plan": data}) + "\n")
        elif suffix == contract.REPLY:
            log.replies[data.get("id")] = {**data, "_wall": time.monotonic()}
        elif suffix == contract.STATUS and data.get("state") == "online":
            log.last_status_wall = time.monotonic()
            last = (data.get("progress") or {}).get("last_replan")
            if last:
                key = json.dumps(last, sort_keys=True)
                if key not in seen:
                    seen.add(key)
                    log.replans.append(last)
            plan = data.get("plan")
            if plan and plan.get("generation") not in generations:
                generations.add(plan.get("generation"))
                log.plans.append(plan)
