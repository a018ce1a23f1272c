"""End-to-end harness: a real mosquitto, the simulated vehicle and the real agent process.

    async with flight(tmp_path, "px4", mission=MISSION) as f:
        await f.wait_status(lambda s: "T1" in done(s), timeout=30)
        reply = await f.send({"type": "add_target", "target": {...}})
        await f.wait_finished()
    trace = f.trace            # the vehicle's ground truth, complete once the block has exited
    f.statuses, f.plans, f.replies, f.errors   # everything the agent published

The rig is ``umca.sitl_scripts.rig`` (the demo's, the experiments' and the benchmarks' too): the
agent runs as ``python -m umca.agent.cli run ...`` with its stdout/stderr in ``agent.log`` in the
test's directory (``f.log_tail()`` gives its end; the e2e conftest prints it when a test fails), and
the observer is a plain aiomqtt client on ``umca/uav1/#`` that reconnects by itself, so it survives
a broker restart. Nothing here is mocked.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import signal
import uuid
from collections.abc import AsyncIterator, Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shapely.geometry import Point as ShapelyPoint
from shapely.geometry import Polygon

from umca.modules import contract
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint
from umca.sitl_scripts.broker import MosquittoBroker
from umca.sitl_scripts.rig import AgentProcess, Observer, Rig, flight_rig
from umca.sitl_scripts.sim.harness import SimHandle
from umca.sitl_scripts.sim.trace import read_trace

VID = "uav1"
TOPICS = contract.Topics.for_vehicle(contract.PREFIX, VID)
ORIGIN = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}  # the simulator's default home
SPEEDUP = 20.0
FRAME = LocalFrame(GeoPoint(ORIGIN["lat"], ORIGIN["lon"], ORIGIN["alt"]))

# Test-friendly agent configuration: status 4 Hz (events are triggered from it at 20x speed-up),
# quick MQTT reconnects (the broker-restart test), a short keepalive.
AGENT_CONFIG = """\
vehicle:
  connect_timeout_s: 30
mqtt:
  keepalive_s: 5
  reconnect_min_s: 0.2
  reconnect_max_s: 1.0
agent:
  status_interval_s: 0.25
  log_level: INFO
"""


class AgentDied(AssertionError):
    pass


# --- small helpers on payloads and traces --------------------------------------------------------

def progress(status: dict[str, Any]) -> dict[str, Any]:
    return status.get("progress") or {}


def done(status: dict[str, Any]) -> list[str]:
    return list(progress(status).get("done") or [])


def local(e: dict[str, Any]) -> tuple[float, float]:
    """A trace event's true position in the mission frame (from lat/lon, not the sim's x/y)."""
    return FRAME.to_local(e["lat"], e["lon"])


def track(trace: list[dict[str, Any]], airborne_only: bool = True) -> list[dict[str, Any]]:
    return [e for e in trace if e["ev"] == "track" and (not airborne_only or e.get("alt", 0) > 1.0)]


def of(trace: list[dict[str, Any]], ev: str) -> list[dict[str, Any]]:
    return [e for e in trace if e["ev"] == ev]


def track_points_inside(trace: list[dict[str, Any]], polygon: Iterable[Iterable[float]],
                        buffer_m: float = 0.0) -> list[tuple[float, tuple[float, float]]]:
    """Every track sample (time, local xy) inside ``polygon`` (grown by ``buffer_m``)."""
    zone = Polygon([tuple(p) for p in polygon]).buffer(buffer_m)
    hits = []
    for e in trace:
        if e["ev"] != "track":
            continue
        xy = local(e)
        if zone.contains(ShapelyPoint(xy)):
            hits.append((e["t"], xy))
    return hits


def services_near(trace: list[dict[str, Any]], at: tuple[float, float], radius_m: float = 5.0,
                  kinds: tuple[str, ...] = ("photo", "video", "drop", "roi")) -> list[dict[str, Any]]:
    """Task events (photo, video start, drop, ROI set on ``at``) taken within ``radius_m`` of ``at``.

    ``roi`` events carry the region of interest, not the vehicle's position: they count when the
    ROI is ``at`` and the vehicle (its last position in the trace) is within ``radius_m``.
    """
    out = []
    here: tuple[float, float] | None = None
    for e in trace:
        if "lat" in e:
            here = local(e)
        if e["ev"] not in kinds:
            continue
        if e["ev"] == "video" and e.get("state") != "start":
            continue
        if e["ev"] == "roi":
            if not e.get("roi") or here is None or math.dist(FRAME.to_local(e["roi"][0], e["roi"][1]), at) > 1.0:
                continue
            if math.dist(here, at) <= radius_m:
                out.append({**e, "vehicle_xy": here})
            continue
        if math.dist(local(e), at) <= radius_m:
            out.append(e)
    return out


# --- the flight ----------------------------------------------------------------------------------

@dataclass
class Flight:
    """A test's hold on a flight rig (``umca.sitl_scripts.rig``): what the agent published, and waits on it."""

    rig: Rig
    flavour: str
    trace: list[dict[str, Any]] = field(default_factory=list)  # the vehicle's, complete after the block
    _seq: int = 0

    @property
    def directory(self) -> Path:
        return self.rig.directory

    @property
    def broker(self) -> MosquittoBroker:
        assert self.rig.broker is not None, "the flight's broker is not a mosquitto"
        return self.rig.broker

    @property
    def sim(self) -> SimHandle:
        return self.rig.vehicle

    @property
    def observer(self) -> Observer:
        return self.rig.observer

    @property
    def vehicle_id(self) -> str:
        return self.rig.vehicle_id

    @property
    def mission_file(self) -> Path | None:
        return self.rig.mission_file

    @property
    def state_dir(self) -> Path:
        return self.rig.state_dir

    @property
    def config_file(self) -> Path:
        return self.rig.config_file

    @property
    def log_file(self) -> Path:
        return self.rig.agent.log

    # agent process ------------------------------------------------------------------------------

    @property
    def agent_process(self) -> AgentProcess:
        return self.rig.agent

    @property
    def agent(self) -> asyncio.subprocess.Process | None:
        return self.agent_process.process

    @property
    def agent_exits(self) -> list[int]:
        return self.agent_process.exits

    async def start_agent(self, *, with_mission: bool = True) -> None:
        await self.rig.start_agent(with_mission=with_mission)

    async def stop_agent(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        """Signal the agent and wait for its exit code (killed after ``timeout``)."""
        return await self.agent_process.stop(sig, timeout)

    def check_agent_alive(self) -> None:
        if self.agent_process.exited is not None:
            raise AgentDied(f"the agent exited with code {self.agent_process.exited}:\n{self.log_tail()}")

    def log_tail(self, lines: int = 60) -> str:
        return self.agent_process.tail(lines)

    def log_text(self) -> str:
        return self.log_file.read_text(errors="replace") if self.log_file.exists() else ""

    # MQTT ---------------------------------------------------------------------------------------

    @property
    def replies(self) -> dict[str, dict[str, Any]]:
        return self.observer.replies

    @property
    def statuses(self) -> list[dict[str, Any]]:
        return self.observer.statuses

    @property
    def plans(self) -> list[dict[str, Any]]:
        return self.observer.plans

    @property
    def errors(self) -> list[dict[str, Any]]:
        return self.observer.errors

    def new_id(self, kind: str = "ev") -> str:
        self._seq += 1
        return f"e2e-{kind}-{self._seq}-{uuid.uuid4().hex[:6]}"

    async def send(self, event: dict[str, Any], timeout: float = 20.0) -> dict[str, Any]:
        """Publish an event (``v`` and a fresh ``id`` added unless given) and return its reply."""
        event = {"v": contract.PAYLOAD_VERSION, **event}
        event.setdefault("id", self.new_id(event.get("type", "ev")))
        await self.send_raw(json.dumps(event).encode())
        return await self.reply(event["id"], timeout)

    async def send_raw(self, payload: bytes) -> None:
        self.check_agent_alive()
        await self.observer.publish(payload)

    async def reply(self, event_id: str, timeout: float = 20.0) -> dict[str, Any]:
        return await self._wait(lambda: self.replies.get(event_id), timeout, f"the reply to {event_id}")

    async def _wait(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        def check() -> Any:
            self.check_agent_alive()
            return predicate()
        # The condition is notified on every message (status at 4 Hz), so agent death is noticed.
        return await self.observer.wait_for(check, timeout, what)

    def status(self) -> dict[str, Any]:
        """The latest online status (empty before the first)."""
        return self.observer.status()

    async def wait_status(self, predicate: Callable[[dict[str, Any]], Any], timeout: float = 30.0,
                          what: str = "a status") -> dict[str, Any]:
        """The first status published from now on for which ``predicate`` holds."""
        start = len(self.statuses)

        def check() -> dict[str, Any] | None:
            for s in self.statuses[start:]:
                if s.get("state") == "online" and predicate(s):
                    return s
            return None
        return await self._wait(check, timeout, what)

    async def wait_done(self, stop_id: str, timeout: float = 40.0) -> dict[str, Any]:
        return await self.wait_status(lambda s: stop_id in done(s), timeout, f"stop {stop_id} done")

    async def wait_airborne(self, timeout: float = 40.0) -> dict[str, Any]:
        """Airborne above 10 m with a plan published (ArduPilot: after its GUIDED take-off)."""
        return await self.wait_status(lambda s: progress(s).get("phase") == "airborne" and self.plans
                                      and (s.get("position") or {}).get("rel_alt_m", 0) > 10,
                                      timeout, "airborne above 10 m with a plan")

    async def wait_finished(self, timeout: float = 90.0) -> dict[str, Any]:
        """Mission finished (status phase) and the vehicle disarmed on the ground. (Disarmed, a
        multicopter is down; the altitude only rules out a stale status: PX4 SIH's estimate read
        1.2 m above home after landing, measured.)"""
        await self.wait_status(lambda s: progress(s).get("phase") == "finished", timeout, "phase finished")
        return await self.wait_status(lambda s: s.get("armed") is False
                                      and (s.get("position") or {}).get("rel_alt_m", 99) < 3.0,
                                      30, "disarmed on the ground")

    def current_plan(self) -> dict[str, Any]:
        return self.plans[-1]["plan"] if self.plans else {}

    def position(self) -> tuple[float, float]:
        p = self.status().get("position") or {}
        return (p["x_m"], p["y_m"])

    def live_trace(self, ev: str | None = None) -> list[dict[str, Any]]:
        """The trace so far (the vehicle flushes it about once a wall second)."""
        return self.sim.events(ev)


def write_mission(directory: Path, mission: dict[str, Any]) -> Path:
    path = directory / "mission.json"
    path.write_text(json.dumps(mission, indent=1))
    return path


@contextlib.asynccontextmanager
async def flight(directory: Path, flavour: str, mission: dict[str, Any] | None = None, *,
                 start_agent: bool = True, with_mission: bool = True, speedup: float = SPEEDUP,
                 registry: list[Flight] | None = None, sim_args: tuple[str, ...] = (),
                 vehicle: SimHandle | None = None, agent_config: str = AGENT_CONFIG,
                 vehicle_id: str = VID, broker: MosquittoBroker | None = None) -> AsyncIterator[Flight]:
    """mosquitto + the simulated vehicle + the agent (``--mission`` if given); SIGTERM at the end.

    ``agent_config`` is the agent's YAML configuration (default: ``AGENT_CONFIG``).
    ``vehicle_id`` and ``broker``: several vehicles on one broker (a fleet) — pass a running
    ``MosquittoBroker``, which is then left running; each flight observes its own ``umca/VID/#``.
    After the block: ``f.trace`` holds the complete trace, ``f.agent_exits`` the exit codes.
    ``vehicle``: an already running vehicle (a real SITL, tests/sitl) instead of the built-in
    simulator; it is left running and ``f.trace`` stays empty.
    """
    directory.mkdir(parents=True, exist_ok=True)
    mission_file = write_mission(directory, mission) if mission is not None else None
    sim = {"flavour": flavour, "speedup": speedup, "extra_args": sim_args}
    async with flight_rig(directory, config=agent_config, mission=mission_file, vehicle_id=vehicle_id, broker=broker,
                          vehicle=vehicle, sim=sim, start_agent=False, append_log=True, agent_cwd=directory,
                          name="e2e") as rig:
        f = Flight(rig, flavour)
        if registry is not None:
            registry.append(f)
        if start_agent:
            await f.start_agent(with_mission=with_mission)
        yield f
    if vehicle is None:
        f.trace = read_trace(str(directory / "trace.jsonl"))
