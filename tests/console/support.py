"""The operator console under test: ``umca console`` as a real process, a real headless Chromium.

    async with running_console(broker) as console:      # python -m umca.agent.cli console ...
        async with browser_page(console.url) as page:   # Debian's chromium through Playwright
            ...

Chromium is the system's (``make test`` installs Debian's ``chromium``), never a browser that a
test tool downloads; ``find_chromium()`` says where it is, or None (the tests then skip).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from umca.sitl_scripts.sim.harness import terminate

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")
VIEWPORT = {"width": 1400, "height": 900}


def find_chromium() -> str | None:
    """``$UMCA_CHROMIUM``, else Debian's ``/usr/bin/chromium``, else ``chromium`` on PATH."""
    for candidate in (os.environ.get("UMCA_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


@dataclass
class Console:
    url: str
    process: asyncio.subprocess.Process
    log_file: Path

    def log_tail(self, lines: int = 40) -> str:
        text = self.log_file.read_text(errors="replace").splitlines() if self.log_file.exists() else []
        return "\n".join(text[-lines:])


@contextlib.asynccontextmanager
async def running_console(host: str, port: int, *extra: str, env: dict[str, str] | None = None,
                          log_dir: Path | None = None) -> AsyncIterator[Console]:
    """``umca console --listen 127.0.0.1:0`` on the broker; yields once it printed its URL."""
    directory = log_dir or Path(tempfile.mkdtemp(prefix="umca-console-"))
    log_file = directory / "console.log"
    log = log_file.open("wb")
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "umca.agent.cli", "console", "--listen", "127.0.0.1:0", "--mqtt-host", host,
        "--mqtt-port", str(port), *extra, stdout=asyncio.subprocess.PIPE, stderr=log,
        stdin=asyncio.subprocess.DEVNULL, cwd=str(directory), env={**os.environ, **(env or {})})
    try:
        assert process.stdout is not None
        async with asyncio.timeout(20):
            line = (await process.stdout.readline()).decode()
        if not line.startswith("console  http"):
            await process.wait()
            raise AssertionError(f"umca console did not start: {line!r}; log: {log_file.read_text()}")
        yield Console(line.split()[1], process, log_file)
    finally:
        await terminate(process)
        log.close()


@contextlib.asynccontextmanager
async def browser(chromium: str) -> AsyncIterator[Any]:
    """A headless Chromium (the system's) with a fresh profile, driven by Playwright."""
    from playwright.async_api import async_playwright

    with tempfile.TemporaryDirectory(prefix="umca-chromium-") as profile:
        async with async_playwright() as playwright:
            context = await playwright.chromium.launch_persistent_context(
                profile, executable_path=chromium, headless=True, args=list(CHROMIUM_FLAGS[1:]),
                viewport=VIEWPORT)
            try:
                yield context
            finally:
                await context.close()


async def open_console(context: Any, url: str) -> Any:
    """A page on the console, errors in its scripts collected in ``page.script_errors``."""
    page = await context.new_page()
    page.script_errors = []
    page.on("pageerror", lambda exc: page.script_errors.append(str(exc)))
    page.on("console", lambda msg: page.script_errors.append(msg.text) if msg.type == "error" else None)
    await page.goto(url)
    return page


# --- what a test does on the page ----------------------------------------------------------------

async def click_local(page: Any, vehicle_id: str, point: tuple[float, float]) -> None:
    """A real mouse click on the map where ``point`` (the vehicle's local metres) is drawn."""
    at = await page.evaluate("([v, p]) => umcaConsole.toScreen(v, p)", [vehicle_id, list(point)])
    await page.mouse.click(at["x"], at["y"])


async def select_vehicle(page: Any, vehicle_id: str) -> None:
    await page.click(f'.vehicle[data-vehicle="{vehicle_id}"]')
    await page.wait_for_selector(f'#hands-vehicle:text-is("{vehicle_id}")')


async def draw_zone(page: Any, vehicle_id: str, polygon: list[tuple[float, float]], zone_id: str) -> None:
    """Draw no-fly zone, one click per vertex, Finish zone, name it, send."""
    await page.click("#draw-zone")
    for vertex in polygon:
        await click_local(page, vehicle_id, vertex)
    await page.click("#finish-zone")
    await page.fill("#zone-form input[name=id]", zone_id)
    await page.click("#send-zone")


async def place_target(page: Any, vehicle_id: str, at: tuple[float, float], target_id: str, *, task: str = "photo",
                       priority: str = "0", duration: str = "0") -> None:
    """Add target, one click on the map, the small form, send."""
    await page.click("#add-target")
    await click_local(page, vehicle_id, at)
    await page.fill("#target-form input[name=id]", target_id)
    await page.fill("#target-form input[name=task]", task)
    await page.fill("#target-form input[name=priority]", priority)
    await page.fill("#target-form input[name=duration]", duration)
    await page.click("#send-target")


async def reply_shown(page: Any, event_id: str, timeout_s: float = 20.0) -> dict[str, str]:
    """The agent's reply as the page's log shows it beside the event: ``{"result", "text"}``."""
    selector = f'.log-row[data-event-id="{event_id}"] .reply:not([data-result="waiting"])'
    node = await page.wait_for_selector(selector, timeout=timeout_s * 1000)
    return {"result": await node.get_attribute("data-result"), "text": await node.inner_text()}


async def stops_shown(page: Any, vehicle_id: str) -> dict[str, dict[str, str]]:
    """Each stop marker drawn for the vehicle: ``{stop id: {"state", "order", "label"}}``."""
    return await page.evaluate("""(v) => Object.fromEntries([...document.querySelectorAll(
        `.stop-label[data-vehicle="${v}"]`)].map((n) => [n.dataset.stop,
        {state: n.dataset.state, order: n.dataset.order, label: n.textContent}]))""", vehicle_id)


async def field_shown(page: Any, vehicle_id: str, name: str) -> str:
    return await page.inner_text(f'.vehicle[data-vehicle="{vehicle_id}"] [data-field="{name}"]')


def zone_ahead(spec: Any, plan: dict[str, Any], vehicle_xy: tuple[float, float], zone_id: str
               ) -> list[tuple[float, float]] | None:
    """A zone across a leg the vehicle has not started, clear of every stop, home and the vehicle."""
    import shapely

    from umca.modules.scenarios import zone_across

    stops = [w.at for w in spec.waypoints] + [t.at for t in spec.targets] + [spec.home]
    stops += [tuple(t["at"]) for t in (plan.get("map") or {}).get("targets", [])]
    keepouts = [shapely.Polygon(o.polygon).buffer(spec.safety_margin_m) for o in spec.obstacles]
    legs = [leg for leg in plan["route"]["legs"] if len(leg["path"]) >= 2]
    for leg in legs[1:]:
        for a, b in zip(leg["path"], leg["path"][1:], strict=False):
            if ((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5 < 70:
                continue
            zone = zone_across(spec, tuple(a), tuple(b), zone_id, half_width_m=15.0, half_length_m=6.0)
            grown = shapely.Polygon(zone.polygon).buffer(spec.safety_margin_m + 8)
            if any(grown.contains(shapely.Point(p)) for p in stops) or grown.distance(shapely.Point(vehicle_xy)) < 50:
                continue
            if any(grown.intersects(k) for k in keepouts):
                continue
            return [(round(x, 1), round(y, 1)) for x, y in zone.polygon]
    return None


def events_of(observer: Any, kind: str) -> list[dict[str, Any]]:
    """The events of one type the observer saw on the broker (parsed)."""
    import json

    out = []
    for raw in observer.events:
        try:
            data = json.loads(raw)
        except ValueError:
            continue
        if isinstance(data, dict) and data.get("type") == kind:
            out.append(data)
    return out
