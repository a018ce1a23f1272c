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
        if process.returncode is None:
            process.terminate()
            try:
                async with asyncio.timeout(10):
                    await process.wait()
            except TimeoutError:
                process.kill()
                await process.wait()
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
