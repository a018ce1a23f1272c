"""Start the simulated vehicle as a subprocess for tests and tools.

    async with running_sim(flavour="ardupilot", speedup=20, trace=tmp_path / "t.jsonl") as sim:
        await mavsdk.add_any_connection(sim.connection_url)
        ...
    events = sim.events()   # the trace, after the vehicle has flushed it on SIGTERM
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import sys
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from .trace import read_trace


def free_udp_port() -> int:
    """A UDP port nobody is bound to right now on this host."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class SimHandle:
    flavour: str
    api_port: int
    gcs_port: int
    trace: Path | None
    process: asyncio.subprocess.Process

    @property
    def connection_url(self) -> str:
        """What MAVSDK (the agent) connects with: ``udpin://0.0.0.0:API_PORT``."""
        return f"udpin://0.0.0.0:{self.api_port}"

    @property
    def gcs_url(self) -> str:
        """pymavlink/MAVProxy address of the ground-station link: ``udpin:0.0.0.0:GCS_PORT``."""
        return f"udpin:0.0.0.0:{self.gcs_port}"

    async def new_flight(self, seed: int, trace: str | os.PathLike | None,
                         timeout_s: float = 10.0) -> None:
        """Start a fresh flight on this simulator (``running_sim(..., reusable=True)``): the
        current trace is ended and closed, a new vehicle boots with ``seed``, writing ``trace``."""
        assert self.process.stdin is not None and self.process.stdout is not None, "not reusable"
        self.trace = Path(trace).resolve() if trace is not None else None
        self.process.stdin.write(f"NEW_FLIGHT {seed} {self.trace or '-'}\n".encode())
        await self.process.stdin.drain()
        line = await asyncio.wait_for(self.process.stdout.readline(), timeout_s)
        if not line.startswith(b"READY"):
            raise RuntimeError(f"simulator did not start a new flight: {line.decode().strip()}")

    def events(self, ev: str | None = None) -> list[dict]:
        """Trace events so far (all, or those named ``ev``); complete once the sim has stopped."""
        if self.trace is None or not self.trace.exists():
            return []
        try:
            events = read_trace(str(self.trace))
        except ValueError:  # a line half-written by the running vehicle
            text = self.trace.read_text().rsplit("\n", 1)[0]
            import json

            events = [json.loads(line) for line in text.splitlines() if line.strip()]
        return [e for e in events if ev is None or e["ev"] == ev]


@contextlib.asynccontextmanager
async def running_sim(flavour: str = "px4", speedup: float = 20.0, api_port: int | None = None,
                      gcs_port: int | None = None, trace: str | os.PathLike | None = None,
                      seed: int = 0, extra_args: Sequence[str] = (),
                      startup_timeout: float = 10.0, loss_pct: float = 0.0,
                      latency_ms: float = 0.0, link_drops: Sequence[tuple[float, float]] = (),
                      reusable: bool = False) -> AsyncIterator[SimHandle]:
    """Run ``python -m umca.sitl_scripts.sim_cli`` until the block exits, then SIGTERM it.

    Ports default to free ones (never 14540/14550) so tests can run in parallel. ``extra_args``
    are more ``umca sim`` options, e.g. ``("--wind", "5,270", "--ekf-delay", "0.5")``.
    ``loss_pct``, ``latency_ms`` and ``link_drops`` ((at, seconds) of vehicle time) are faults
    on the API link (``--loss``, ``--latency``, ``--link-drop``). ``reusable``: the simulator
    takes control lines on stdin, so that ``SimHandle.new_flight`` can start flight after flight
    in one process.
    """
    api_port = api_port or free_udp_port()
    gcs_port = gcs_port or free_udp_port()
    args = [sys.executable, "-m", "umca.sitl_scripts.sim_cli", "--flavour", flavour,
            "--speedup", str(speedup), "--api-port", str(api_port), "--gcs-port", str(gcs_port),
            "--seed", str(seed), "--loss", str(loss_pct), "--latency", str(latency_ms),
            *(arg for at, seconds in link_drops for arg in ("--link-drop", f"{at}:{seconds}")),
            *extra_args, *(("--control-stdin",) if reusable else ())]
    # Absolute: the simulator runs in the caller's working directory, but say exactly where.
    trace_path = Path(trace).resolve() if trace is not None else None
    if trace_path is not None:
        args += ["--trace", str(trace_path)]
    proc = await asyncio.create_subprocess_exec(
        *args, stdin=asyncio.subprocess.PIPE if reusable else None,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    drain: asyncio.Task[None] | None = None
    try:
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), startup_timeout)
        if not line.startswith(b"READY"):
            err = (await proc.stderr.read()).decode() if proc.stderr else ""
            raise RuntimeError(f"simulator did not start: {line.decode()}{err}".strip())
        # A long-lived simulator's stderr must be read, or a full pipe would stall it.
        if reusable and proc.stderr is not None:
            drain = asyncio.create_task(_drain(proc.stderr))
        yield SimHandle(flavour, api_port, gcs_port, trace_path, proc)
    finally:
        await terminate(proc)
        if drain is not None:
            drain.cancel()


async def _drain(stream: asyncio.StreamReader) -> None:
    while await stream.read(65536):
        pass


@contextlib.asynccontextmanager
async def running_external(autopilot: str, *, speedup: float = 5.0, instance: int = 0,
                           home: str | None = None, api_port: int | None = None,
                           gcs_port: int | None = None, workdir: str | os.PathLike | None = None,
                           log: str | os.PathLike | None = None, params: Sequence[str] = (),
                           startup_timeout: float = 10.0) -> AsyncIterator[SimHandle]:
    """Run the real SITL (``umca sim --external px4|ardupilot``) until the block exits.

    Its console goes to ``log`` (else nowhere: a pipe nobody reads would stall it), its files to
    ``workdir``. Raises RuntimeError with the launcher's one-line reason when it is not installed.
    The handle has no trace: the ground truth is the SITL's own MAVLink (``gcs_url``).
    """
    api_port = api_port or free_udp_port()
    gcs_port = gcs_port or free_udp_port()
    args = [sys.executable, "-m", "umca.sitl_scripts.sim_cli", "--external", autopilot,
            "--speedup", f"{speedup:g}", "--api-port", str(api_port), "--gcs-port", str(gcs_port),
            "--instance", str(instance)]
    if home:
        args += ["--home", home]
    if workdir is not None:
        args += ["--workdir", str(workdir)]
    for param in params:  # NAME=VALUE
        args += ["--param", param]
    sink = open(log, "ab") if log is not None else open(os.devnull, "wb")  # noqa: SIM115
    proc = await asyncio.create_subprocess_exec(
        *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None

    async def drain(stream: asyncio.StreamReader) -> None:
        while chunk := await stream.read(65536):
            sink.write(chunk)
            sink.flush()

    drains: list[asyncio.Task[None]] = []
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), startup_timeout)
        if not line.startswith(b"READY"):
            err = (await proc.stderr.read()).decode()
            raise RuntimeError(f"{autopilot} SITL did not start: {line.decode()}{err}".strip())
        sink.write(line)
        drains = [asyncio.create_task(drain(proc.stdout)), asyncio.create_task(drain(proc.stderr))]
        yield SimHandle(autopilot, api_port, gcs_port, None, proc)
    finally:
        await terminate(proc)
        for task in drains:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.wait_for(task, 5.0)
        sink.close()


async def terminate(proc: asyncio.subprocess.Process, timeout_s: float = 10.0) -> None:
    """SIGTERM (a clean exit: traces flushed, vehicle left flying), SIGKILL if it hangs."""
    if proc.returncode is None:
        proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), timeout_s)
        except TimeoutError:
            proc.kill()
            await proc.wait()
