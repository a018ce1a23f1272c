"""``umca demo --console``: the demo's flight on the same console, with the URL printed."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import aiohttp
import pytest

from umca.sitl_scripts.broker import free_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]


async def test_demo_serves_the_console_until_the_flight_ends(tmp_path: Path) -> None:
    port = free_port()
    demo = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "umca.agent.cli", "demo", "--console", "--console-listen", f"127.0.0.1:{port}",
        "--speedup", "20", "--linger", "2", "--out", str(tmp_path / "out"), stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT, cwd=tmp_path)
    assert demo.stdout is not None
    lines: list[str] = []
    try:
        async with asyncio.timeout(30):
            while not any(line.startswith("console  http://") for line in lines):
                lines.append((await demo.stdout.readline()).decode())
        assert f"console  http://127.0.0.1:{port}/" in lines[-1]
        seen: dict[str, set[str]] = {"kinds": set(), "results": set()}
        async with aiohttp.ClientSession() as http, http.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
            async with asyncio.timeout(60):
                async for frame in ws:
                    message = json.loads(frame.data)
                    seen["kinds"].add(message["kind"])
                    if message["kind"] == "reply" and message["vehicle"] == "demo1":
                        seen["results"].add(message["data"]["result"])
                        break  # the demo's operator script sent an event and the agent answered
        assert {"snapshot", "status"} <= seen["kinds"] and seen["results"] <= {"replanned", "replanned_with_drops"}
        async with asyncio.timeout(90):
            rest = (await demo.stdout.read()).decode()
        assert "the flight is over; everything stays up for 2 s" in rest
        assert await demo.wait() == 0, "".join(lines) + rest
    finally:
        if demo.returncode is None:
            demo.kill()
            await demo.wait()
