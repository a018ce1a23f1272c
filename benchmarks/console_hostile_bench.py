"""The operator console against a hostile network and broker (issue 19): figures, not pass/fail.

    .venv/bin/python benchmarks/console_hostile_bench.py      # ~1 min; part of make bench-console

Everything is real: mosquitto, and ``umca console`` as its own process under the usual 1024-file
limit (with a password, on loopback).

1. **Guessing**: for 10 s one client sends wrong passwords as fast as it can over 50 connections
   (login form and HTTP basic alternately); then 50 clients (source addresses 127.0.0.2..51) do
   the same. Reported: passwords the console compared per second (the rest were answered 429
   before any comparison) -- what an attacker gets.
2. **Slowloris**: 1100 connections each sending a partial request and never more; meanwhile 5
   page loads from a real client. Reported: page loads that succeeded and their time; the
   partial requests still open after the header timeout.
3. **Memory under a hostile broker**: the console's resident memory before and after four retained
   statuses of 6.8 MB, 40 events of 1.36 MB, and 200 plans of ~0.8 MB while one WebSocket never
   reads. Reported: RSS at each step, and whether the non-reading page was dropped.

Each run prints the load average it ran under.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import resource
import socket
import sys
import tempfile
import time
from collections.abc import AsyncIterator
from pathlib import Path

import aiohttp
import aiomqtt
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from umca.modules import contract  # noqa: E402
from umca.sitl_scripts.broker import MosquittoBroker  # noqa: E402
from umca.sitl_scripts.sim.harness import terminate  # noqa: E402

PASSWORD = "bench correct horse battery"
FILE_LIMIT = 1024


@contextlib.asynccontextmanager
async def console(broker: MosquittoBroker, directory: Path) -> AsyncIterator[tuple[str, psutil.Process]]:
    log = (directory / "console.log").open("wb")

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (FILE_LIMIT, FILE_LIMIT))

    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "umca.agent.cli", "console", "--listen", "127.0.0.1:0", "--mqtt-host", broker.host,
        "--mqtt-port", str(broker.port), stdout=asyncio.subprocess.PIPE, stderr=log, preexec_fn=limit,
        env={**os.environ, "UMCA_CONSOLE_PASSWORD": PASSWORD})
    try:
        assert process.stdout is not None
        line = (await asyncio.wait_for(process.stdout.readline(), 20)).decode()
        yield line.split()[1], psutil.Process(process.pid)
    finally:
        await terminate(process)
        log.close()


def basic(password: str) -> dict[str, str]:
    return {"Authorization": "Basic " + base64.b64encode(f"op:{password}".encode()).decode()}


async def guessing(url: str, clients: int, seconds: float = 10.0) -> dict[str, float]:
    """Wrong passwords for ``seconds`` from ``clients`` source addresses, 50 connections in all."""
    compared = refused = 0
    deadline = time.monotonic() + seconds

    async def one_client(k: int, connections: int) -> None:
        nonlocal compared, refused
        connector = aiohttp.TCPConnector(local_addr=(f"127.0.0.{2 + k}", 0) if clients > 1 else None,
                                         limit=connections)
        async with aiohttp.ClientSession(connector=connector) as http:
            async def worker(w: int) -> None:
                nonlocal compared, refused
                n = 0
                while time.monotonic() < deadline:
                    n += 1
                    if n % 2:
                        request = http.post(url + "login", data={"password": f"guess-{w}-{n}"}, allow_redirects=False)
                    else:
                        request = http.get(url + "ws", headers=basic(f"guess-{w}-{n}"), allow_redirects=False)
                    async with request as r:
                        await r.read()
                        if r.status == 429:
                            refused += 1
                        else:
                            compared += 1
            await asyncio.gather(*(worker(w) for w in range(connections)))

    per = max(1, 50 // clients)
    await asyncio.gather(*(one_client(k, per) for k in range(clients)))
    return {"compared_per_s": compared / seconds, "refused_429": refused, "compared": compared}


async def slowloris(url: str, count: int = 1100) -> dict[str, object]:
    host, port = url.split("//")[1].rstrip("/").rsplit(":", 1)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, min(hard, count + 256)), hard))
    partial: list[socket.socket] = []
    for _ in range(count):
        try:
            s = socket.create_connection((host, int(port)), timeout=2)
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
            s.setblocking(False)
            partial.append(s)
        except OSError:
            break
    loads: list[float | None] = []
    async with aiohttp.ClientSession() as http:
        for _ in range(5):
            t = time.monotonic()
            try:
                async with http.get(url, headers=basic(PASSWORD), timeout=aiohttp.ClientTimeout(total=10)) as r:
                    await r.read()
                    loads.append(time.monotonic() - t if r.status == 200 else None)
            except (aiohttp.ClientError, TimeoutError):
                loads.append(None)
    await asyncio.sleep(12.0)  # past the 10 s header timeout
    still = 0
    for s in partial:
        try:
            still += s.recv(1) != b""
        except BlockingIOError:
            still += 1
        except OSError:
            pass
        s.close()
    ok = [x for x in loads if x is not None]
    return {"partial_opened": len(partial), "page_loads_ok": f"{len(ok)}/5",
            "page_load_s": round(max(ok), 3) if ok else None, "partial_open_after_12_s": still}


async def memory(url: str, broker: MosquittoBroker, process: psutil.Process) -> dict[str, object]:
    rss = lambda: round(process.memory_info().rss / 2**20, 1)  # noqa: E731
    out: dict[str, object] = {"rss_start_mib": rss()}
    huge_status = json.dumps({"v": contract.PAYLOAD_VERSION, "state": "online", "pad": "x" * 6_800_000}).encode()
    huge_event = json.dumps({**contract.envelope("e", "pause"), "pad": "y" * 1_360_000}).encode()
    legs = [{"to": f"T{i}", "path": [[k * 1.5, k * 2.5] for k in range(150)]} for i in range(450)]
    plan = json.dumps({"v": contract.PAYLOAD_VERSION, "plan": {"generation": 1, "route": {"legs": legs}}}).encode()
    big = [contract.Topics.for_vehicle(contract.PREFIX, f"big{k}") for k in range(4)]
    uav1 = contract.Topics.for_vehicle(contract.PREFIX, "uav1")
    async with aiomqtt.Client(broker.host, broker.port) as agent:
        for topics in big:
            await agent.publish(topics.status, huge_status, qos=1, retain=True)
        await asyncio.sleep(1.0)
        out["rss_after_4_statuses_of_6_8_mb_mib"] = rss()
        for _ in range(40):
            await agent.publish(uav1.events, huge_event, qos=1)
        await asyncio.sleep(1.0)
        out["rss_after_40_events_of_1_36_mb_mib"] = rss()
        stalled = _never_reading(url)
        await asyncio.sleep(0.5)
        for _ in range(200):
            await agent.publish(uav1.plan, plan, qos=1, retain=True)
        await asyncio.sleep(3.0)
        out["plan_bytes"] = len(plan)
        out["rss_after_200_plans_to_a_page_that_never_reads_mib"] = rss()
        dropped, buffered = await asyncio.to_thread(_drain, stalled)
        out["non_reading_page_dropped"] = dropped
        out["bytes_buffered_for_it"] = buffered
        stalled.close()
        for topics in big:
            await agent.publish(topics.status, b"", qos=1, retain=True)
        await agent.publish(uav1.plan, b"", qos=1, retain=True)
    t = time.monotonic()
    async with aiohttp.ClientSession() as http, http.get(url, headers=basic(PASSWORD)) as r:
        await r.read()
    out["page_load_after_s"] = round(time.monotonic() - t, 3)
    return out


def _drain(s: socket.socket, quiet_s: float = 2.0) -> tuple[bool, int]:
    """Read what the kernel buffered for a page that never read: (the console closed it, bytes).
    A closed connection ends in EOF or a reset once the buffers are read; an open one goes quiet."""
    total = 0
    s.settimeout(quiet_s)
    until = time.monotonic() + 20.0
    try:
        while chunk := s.recv(1 << 20):
            total += len(chunk)
            if time.monotonic() > until:
                return False, total
    except TimeoutError:
        return False, total
    except OSError:
        return True, total
    return True, total


def _never_reading(url: str) -> socket.socket:
    host, port = url.split("//")[1].rstrip("/").rsplit(":", 1)
    s = socket.create_connection((host, int(port)))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(b"0123456789abcdef").decode()
    auth = basic(PASSWORD)["Authorization"]
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nAuthorization: {auth}\r\n\r\n").encode())
    return s


async def main() -> int:
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs)")
    with tempfile.TemporaryDirectory(prefix="umca-console-hostile-") as tmp:
        async with MosquittoBroker() as broker:
            async with console(broker, Path(tmp)) as (url, _process):
                one = await guessing(url, clients=1)
            async with console(broker, Path(tmp)) as (url, _process):
                many = await guessing(url, clients=50)
            async with console(broker, Path(tmp)) as (url, _process):
                loris = await slowloris(url)
            async with console(broker, Path(tmp)) as (url, process):
                mem = await memory(url, broker, process)
    figures = {"guessing_one_client": one, "guessing_50_clients": many, "slowloris": loris, "memory": mem}
    for name, values in figures.items():
        print(f"{name}: {json.dumps(values)}")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
