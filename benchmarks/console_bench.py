"""The operator console under load: page load with two 100-stop plans, server CPU with 20 open pages.

    .venv/bin/python benchmarks/console_bench.py            # ~1.5 min; make bench-console

Everything is real: mosquitto, two simulated vehicles (real time, different homes 1 km apart), two
agents (`umca run`, status at 1 Hz as deployed) flying seeded 100-target missions among 20
obstacles, and `umca console` as its own process.

1. **Page load**: a fresh headless Chromium page (Debian's chromium) opens the console; the time is
   the page's own clock (``performance.now()``, from navigation start) when both routes and all
   their stop markers are on the map. Target: under 1 s.
2. **Server CPU with 20 open pages**: 20 WebSocket clients (each reads and parses every message, as
   a page does) stay connected while both agents publish status at 1 Hz; the console process's CPU
   time (user + system, from /proc through psutil) over the window, as a percentage of one core.
   Target: under 5 %. The same window with no page open is shown for comparison.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import aiomqtt
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from console.support import CHROMIUM_FLAGS, find_chromium  # noqa: E402

from umca.modules import contract  # noqa: E402
from umca.modules.mission import GeoPoint, VehicleLimits  # noqa: E402
from umca.modules.mission_schema import mission_to_dict  # noqa: E402
from umca.modules.scenarios import ScenarioKind, random_mission  # noqa: E402
from umca.sitl_scripts.broker import MosquittoBroker  # noqa: E402
from umca.sitl_scripts.rig import flight_rig  # noqa: E402
from umca.sitl_scripts.sim.harness import terminate  # noqa: E402

VEHICLES = ("bench1", "bench2")
STOPS = 100
# 100 targets among 20 obstacles in 700 m: a plan the agent accepts (a long pack, no range cap).
KIND = ScenarioKind("console-bench", (0, 0), (20, 20), (STOPS, STOPS), area_m=700.0)
HOME = GeoPoint(47.397742, 8.545594, 488.0)
NORTH = GeoPoint(HOME.lat_deg + 1000 / 111_200, HOME.lon_deg, HOME.alt_m)


def mission(seed: int, origin: GeoPoint) -> dict[str, Any]:
    spec = random_mission(KIND, seed, constraints=False)
    spec = dataclasses.replace(spec, origin=origin, name=f"bench-{seed}",
                               vehicle=VehicleLimits(endurance_s=36_000.0, max_mission_items=2000))
    return mission_to_dict(spec)


@contextlib.asynccontextmanager
async def fleet(directory: Path, broker: MosquittoBroker) -> AsyncIterator[None]:
    """Two simulated vehicles and two agents on the broker, each with its 100-target mission."""
    async with contextlib.AsyncExitStack() as stack:
        for n, (vid, home) in enumerate(zip(VEHICLES, (HOME, NORTH), strict=True)):
            files = directory / vid
            files.mkdir()
            (files / "mission.json").write_text(json.dumps(mission(n + 1, home)))
            await stack.enter_async_context(flight_rig(
                files, config=json.dumps({"vehicle": {"connect_timeout_s": 30}, "agent": {"status_interval_s": 1.0}}),
                mission=files / "mission.json", vehicle_id=vid, broker=broker, agent_cwd=files,
                sim={"speedup": 1.0, "extra_args": ("--home", f"{home.lat_deg},{home.lon_deg},{home.alt_m}")}))
        yield


async def wait_plans(broker: MosquittoBroker, timeout_s: float = 90.0) -> dict[str, dict[str, Any]]:
    """Both agents' retained plans (the 100-stop routes) once both are on the broker."""
    plans: dict[str, dict[str, Any]] = {}
    async with aiomqtt.Client(broker.host, broker.port) as client, asyncio.timeout(timeout_s):
        await client.subscribe(contract.Topics.every_vehicle(contract.PREFIX, contract.PLAN), qos=1)
        async for message in client.messages:
            vehicle, _ = contract.Topics.split(str(message.topic), contract.PREFIX) or ("", "")
            plans[vehicle] = {"bytes": len(message.payload), **json.loads(message.payload)}
            if set(plans) == set(VEHICLES):
                return plans
    raise AssertionError("unreachable")


@contextlib.asynccontextmanager
async def console(broker: MosquittoBroker, directory: Path) -> AsyncIterator[tuple[str, psutil.Process]]:
    log = (directory / "console.log").open("wb")
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "umca.agent.cli", "console", "--listen", "127.0.0.1:0", "--mqtt-host", broker.host,
        "--mqtt-port", str(broker.port), stdout=asyncio.subprocess.PIPE, stderr=log)
    try:
        assert process.stdout is not None
        line = (await process.stdout.readline()).decode()
        yield line.split()[1], psutil.Process(process.pid)
    finally:
        await terminate(process)
        log.close()


PAGE_READY = """(stops) => {
  const s = window.umcaConsole && umcaConsole.state;
  if (!s || s.vehicles.size < 2) return false;
  for (const id of s.vehicles.keys()) {
    if (document.querySelectorAll(`path.route-${id}`).length !== 1) return false;
    if (document.querySelectorAll(`.stop-label[data-vehicle="${id}"]`).length < stops) return false;
  }
  return performance.now();
}"""


async def page_loads(url: str, repeats: int) -> list[float]:
    from playwright.async_api import async_playwright

    chromium = find_chromium()
    if chromium is None:
        raise SystemExit("console_bench: chromium not found: apt-get install chromium")
    times = []
    with tempfile.TemporaryDirectory(prefix="umca-bench-chromium-") as profile:
        async with async_playwright() as playwright:
            context = await playwright.chromium.launch_persistent_context(
                profile, executable_path=chromium, headless=True, args=list(CHROMIUM_FLAGS[1:]),
                viewport={"width": 1400, "height": 900})
            for _ in range(repeats + 1):  # the first load warms the browser's caches: not counted
                page = await context.new_page()
                await page.goto(url)
                handle = await page.wait_for_function(PAGE_READY, arg=STOPS, timeout=30_000)
                times.append(float(await handle.json_value()))
                await page.close()
            await context.close()
    return times[1:]


async def cpu_percent(process: psutil.Process, seconds: float) -> float:
    before = process.cpu_times()
    start = time.monotonic()
    await asyncio.sleep(seconds)
    after = process.cpu_times()
    used = (after.user - before.user) + (after.system - before.system)
    return 100.0 * used / (time.monotonic() - start)


async def reader(url: str, counts: list[int], index: int, stop: asyncio.Event) -> None:
    """One 'page': a WebSocket that parses every message it is sent."""
    async with aiohttp.ClientSession() as http, http.ws_connect(url.replace("http", "ws", 1) + "ws") as ws:
        while not stop.is_set():
            try:
                frame = await asyncio.wait_for(ws.receive(), 0.5)
            except TimeoutError:
                continue
            if frame.type != aiohttp.WSMsgType.TEXT:
                break
            json.loads(frame.data)
            counts[index] += 1


async def main(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="umca-console-bench-") as tmp:
        directory = Path(tmp)
        broker = MosquittoBroker()
        await broker.start()
        try:
            async with fleet(directory, broker):
                plans = await wait_plans(broker)
                async with console(broker, directory) as (url, process):
                    await asyncio.sleep(2.0)
                    loads = await page_loads(url, args.repeats)
                    idle = await cpu_percent(process, args.seconds)
                    counts = [0] * args.pages
                    stop = asyncio.Event()
                    readers = [asyncio.create_task(reader(url, counts, i, stop)) for i in range(args.pages)]
                    await asyncio.sleep(2.0)  # every page connected and past its snapshot
                    start_counts = list(counts)
                    busy = await cpu_percent(process, args.seconds)
                    received = [c - s for c, s in zip(counts, start_counts, strict=True)]
                    stop.set()
                    await asyncio.gather(*readers)
        finally:
            await broker.stop()
            broker.cleanup()
    report(plans, loads, idle, busy, received, args)
    return 0 if statistics.median(loads) < 1000 and busy < 5.0 else 1


def report(plans: dict[str, dict[str, Any]], loads: list[float], idle: float, busy: float, received: list[int],
           args: argparse.Namespace) -> None:
    load = os.getloadavg()
    print(f"console benchmark ({os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f})")
    for vid, plan in sorted(plans.items()):
        p = plan["plan"]
        print(f"  {vid}: plan of {p.get('stops')} stops, {p.get('items')} mission items, "
              f"{len(p['route']['legs'])} legs, {plan['bytes'] / 1024:.0f} KiB retained")
    print(f"page load, 2 vehicles x {STOPS}-stop plans, until both routes and every stop are drawn "
          f"({len(loads)} fresh pages): median {statistics.median(loads):.0f} ms, max {max(loads):.0f} ms "
          f"(target < 1000 ms)")
    print(f"console server CPU, status 1 Hz per vehicle, {args.seconds:g} s each: no page {idle:.2f} %, "
          f"{args.pages} open pages {busy:.2f} % of one core (target < 5 %); each page got "
          f"{min(received)}-{max(received)} messages")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pages", type=int, default=20, help="open pages for the CPU figure (default 20)")
    parser.add_argument("--seconds", type=float, default=30.0, help="CPU measuring window (default 30 s)")
    parser.add_argument("--repeats", type=int, default=5, help="page loads measured (default 5)")
    sys.exit(asyncio.run(main(parser.parse_args())))
