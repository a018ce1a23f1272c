"""The flight rig: a broker, a vehicle, the agent as its own process and an MQTT observer of what it
publishes, with their ports, logs and teardown.

One rig for everything that flies the real agent: the demo, the benchmarks and the end-to-end tests
fly :func:`flight_rig`; the experiments, which keep one broker and simulator for flight after
flight (and real SITLs), start their agents with :class:`AgentProcess`.

The agent is always ``python -m umca.agent.cli run`` (never imported: what is measured and tested is
the program a user runs), its output in a log file, stopped by SIGTERM and killed only if it hangs;
the observer is a plain aiomqtt client on ``PREFIX/VID/#`` that reconnects
by itself (it survives a broker restart) and stamps what it records with the monotonic wall time.

    async with flight_rig(directory, config=AGENT_YAML, mission=mission_file,
                          sim={"flavour": "px4", "speedup": 20}) as rig:
        await rig.observer.publish(payload)
        reply = await rig.observer.wait_for(lambda: rig.observer.replies.get("e1"), 20, "the reply to e1")
    rig.agent.exits, rig.vehicle.events()   # after the block: the exit codes, the complete trace
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import os
import signal
import sys
import time
import uuid
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiomqtt

from umca.modules import contract
from umca.sitl_scripts.broker import MosquittoBroker
from umca.sitl_scripts.sim.harness import SimHandle, running_sim


def agent_command(config: str | os.PathLike[str], *, mission: str | os.PathLike[str] | None = None,
                  vehicle_url: str | None = None, vehicle_id: str | None = None, mqtt_host: str | None = None,
                  mqtt_port: int | None = None, state_dir: str | os.PathLike[str] | None = None) -> list[str]:
    """``umca run``'s arguments: the configuration file, and what the command line overrides in it."""
    args = ["--config", str(config)]
    for flag, value in (("--vehicle-url", vehicle_url), ("--vehicle-id", vehicle_id), ("--mqtt-host", mqtt_host),
                        ("--mqtt-port", mqtt_port), ("--state-dir", state_dir), ("--mission", mission)):
        if value is not None:
            args += [flag, str(value)]
    return args


@dataclass
class AgentProcess:
    """``python -m umca.agent.cli run ARGS`` with its stdout and stderr in ``log``.

    ``append``: add to ``log`` with a line naming each start and exit (a test that restarts the agent
    keeps one log); else the log is written afresh. ``cwd``: where it runs (a flight's own directory:
    the agent must not depend on the checkout). ``preexec``: run in the child before exec (e.g. pin it
    to a core; MAVSDK's threads inherit it)."""

    args: Sequence[str]
    log: Path
    append: bool = False
    cwd: Path | None = None
    preexec: Callable[[], None] | None = None
    process: asyncio.subprocess.Process | None = None
    exits: list[int] = field(default_factory=list)

    @property
    def pid(self) -> int:
        assert self.process is not None, "the agent was not started"
        return self.process.pid

    @property
    def exited(self) -> int | None:
        """The exit code, if the process has ended by itself (or None while it runs)."""
        return self.process.returncode if self.process is not None else None

    async def start(self) -> None:
        command = [sys.executable, "-m", "umca.agent.cli", "run", *self.args]
        with self.log.open("ab" if self.append else "wb") as log:
            if self.append:
                log.write(f"===== rig: starting agent: {' '.join(command[1:])}\n".encode())
                log.flush()
            self.process = await asyncio.create_subprocess_exec(
                *command, cwd=str(self.cwd) if self.cwd is not None else None, stdin=asyncio.subprocess.DEVNULL,
                stdout=log, stderr=asyncio.subprocess.STDOUT, preexec_fn=self.preexec,
                env={**os.environ, "PYTHONUNBUFFERED": "1"})

    async def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        """Signal the agent and wait for its exit code (killed after ``timeout_s``); 0 if not running."""
        proc, self.process = self.process, None
        if proc is None:
            return 0
        if proc.returncode is None:
            proc.send_signal(sig)
            try:
                async with asyncio.timeout(timeout_s):
                    await proc.wait()
            except TimeoutError:
                proc.kill()
                await proc.wait()
        code = proc.returncode
        assert code is not None
        self.exits.append(code)
        if self.append:
            with self.log.open("a") as log:
                log.write(f"===== rig: agent exited with {code} after signal {sig}\n")
        return code

    def tail(self, lines: int = 60) -> str:
        """The end of the log, without MAVSDK's debug chatter."""
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return "(no agent log)"
        return "\n".join([line for line in text if "|Debug]" not in line][-lines:])


class Observer:
    """Records every message under ``PREFIX/VID/#``, publishes events, reconnects by itself.

    ``statuses`` and ``plans`` are every payload in order, ``replies`` the last reply per event id
    (``reply_counts`` how many came), ``errors`` the error reports, ``events`` the raw payloads seen
    on the events topic (ours and anyone else's, unparsed). Each parsed payload gets ``_wall``, the
    monotonic time it was received. ``changed`` is notified on every message, so a waiter sees each."""

    def __init__(self, host: str, port: int, vehicle_id: str, *, prefix: str = contract.PREFIX,
                 name: str = "rig") -> None:
        self.host, self.port = host, port
        self.vehicle_id, self.prefix, self.name = vehicle_id, prefix, name
        self.topics = contract.Topics.for_vehicle(prefix, vehicle_id)
        self.events: list[bytes] = []
        self.replies: dict[str, dict[str, Any]] = {}
        self.reply_counts: collections.Counter[str] = collections.Counter()
        self.errors: list[dict[str, Any]] = []
        self.statuses: list[dict[str, Any]] = []
        self.plans: list[dict[str, Any]] = []
        self.connects = 0
        self.received = 0  # messages so far (a waiter for "anything new" compares it)
        self._client: aiomqtt.Client | None = None
        self._connected = asyncio.Event()
        self._changed = asyncio.Condition()
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Observer:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self, timeout_s: float = 10.0) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def status(self) -> dict[str, Any]:
        """The latest online status (empty before the first)."""
        for s in reversed(self.statuses):
            if s.get("state") == "online":
                return s
        return {}

    async def _run(self) -> None:
        while True:
            try:
                async with aiomqtt.Client(self.host, port=self.port, keepalive=5,
                                          identifier=f"{self.name}-{uuid.uuid4().hex[:8]}") as client:
                    await client.subscribe(f"{self.prefix}/{self.vehicle_id}/#", qos=1)
                    self._client = client
                    self.connects += 1
                    self._connected.set()
                    async for message in client.messages:
                        await self._record(str(message.topic), bytes(message.payload))  # type: ignore[arg-type]
            except aiomqtt.MqttError:
                pass
            finally:
                self._client = None
                self._connected.clear()
            await asyncio.sleep(0.2)

    async def _record(self, topic: str, payload: bytes) -> None:
        self.received += 1
        if topic == self.topics.events:
            self.events.append(payload)
        else:
            self._keep(topic, payload)
        async with self._changed:
            self._changed.notify_all()

    def _keep(self, topic: str, payload: bytes) -> None:
        try:
            data = json.loads(payload)
        except (ValueError, RecursionError):
            return
        if not isinstance(data, dict):
            return
        data["_wall"] = time.monotonic()
        suffix = (contract.Topics.split(topic, self.prefix) or ("", ""))[1]
        if suffix == contract.REPLY:
            self.replies[data.get("id")] = data  # type: ignore[index]
            self.reply_counts[data.get("id")] += 1  # type: ignore[index]
        elif suffix == contract.ERRORS:
            self.errors.append(data)
        elif suffix == contract.STATUS:
            self.statuses.append(data)
        elif suffix == contract.PLAN:
            self.plans.append(data)

    async def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        """``predicate()``'s first true value, checked at every message; AssertionError naming ``what``
        after ``timeout`` seconds."""
        try:
            async with asyncio.timeout(timeout), self._changed:
                while not (value := predicate()):
                    await self._changed.wait()
                return value
        except TimeoutError:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}") from None

    async def publish(self, payload: bytes, timeout: float = 10.0) -> None:
        """Publish on the vehicle's events topic (QoS 1), riding out a reconnect."""
        async with asyncio.timeout(timeout):
            while True:
                await self._connected.wait()
                client = self._client
                if client is None:
                    continue
                try:
                    await client.publish(self.topics.events, payload, qos=1)
                    return
                except aiomqtt.MqttError:
                    await asyncio.sleep(0.1)


@dataclass
class Rig:
    """A running rig: its directory, the broker's address (and the broker, if a mosquitto of the rig's
    or the caller's), the vehicle, the observer on the vehicle's topics and the agent."""

    directory: Path
    host: str
    port: int
    vehicle: SimHandle
    observer: Observer
    agent: AgentProcess
    vehicle_id: str
    config_file: Path
    mission_file: Path | None
    broker: MosquittoBroker | None = None

    @property
    def state_dir(self) -> Path:
        return self.directory / "state"

    async def start_agent(self, *, with_mission: bool = True) -> None:
        """Start the agent: the vehicle's URL and id, the broker and the state directory on its command
        line (the configuration file keeps the rest), ``--mission`` unless ``with_mission`` is false."""
        self.agent.args = agent_command(
            self.config_file, vehicle_url=self.vehicle.connection_url, vehicle_id=self.vehicle_id,
            mqtt_host=self.host, mqtt_port=self.port, state_dir=self.state_dir,
            mission=self.mission_file if with_mission else None)
        await self.agent.start()


@contextlib.asynccontextmanager
async def flight_rig(directory: Path, *, config: str, mission: Path | None = None, vehicle_id: str = "uav1",
                     broker: MosquittoBroker | tuple[str, int] | None = None, vehicle: SimHandle | None = None,
                     sim: Mapping[str, Any] | None = None, start_agent: bool = True, append_log: bool = False,
                     agent_cwd: Path | None = None, name: str = "rig") -> AsyncIterator[Rig]:
    """Broker, vehicle, observer and agent, for the block; torn down in reverse.

    ``broker``: a running mosquitto or an ``(host, port)`` (left running), else a mosquitto of the
    rig's own on a free port. ``vehicle``: a running vehicle (a real SITL; left running), else the
    built-in simulator run with ``sim`` (``running_sim``'s keyword arguments), its trace in
    ``DIRECTORY/trace.jsonl``. ``config``: the agent's configuration (YAML or JSON text), written to
    ``DIRECTORY/agent.yaml``; its log is ``DIRECTORY/agent.log`` (``append_log``: one log over restarts).
    At the end the agent gets SIGTERM, then the observer and the simulator stop (its trace flushed)."""
    directory.mkdir(parents=True, exist_ok=True)
    config_file = directory / "agent.yaml"
    config_file.write_text(config)
    async with contextlib.AsyncExitStack() as stack:
        if broker is None:
            broker = await stack.enter_async_context(MosquittoBroker())
        host, port = (broker.host, broker.port) if isinstance(broker, MosquittoBroker) else broker
        if vehicle is None:
            options = {"trace": directory / "trace.jsonl", **(sim or {})}
            vehicle = await stack.enter_async_context(running_sim(**options))
        observer = await stack.enter_async_context(Observer(host, port, vehicle_id, name=name))
        agent = AgentProcess([], directory / "agent.log", append=append_log, cwd=agent_cwd)
        rig = Rig(directory, host, port, vehicle, observer, agent, vehicle_id, config_file, mission,
                  broker if isinstance(broker, MosquittoBroker) else None)
        stack.push_async_callback(agent.stop)
        if start_agent:
            await rig.start_agent()
        yield rig
