"""``make wheel-check``: the console from an installed wheel serves its page, its script and the vendored
Leaflet (package data found through importlib.resources, not the checkout). Run from an empty directory."""

from __future__ import annotations

import asyncio
import sys

import aiohttp

from umca.agent.config import MqttConfig
from umca.ground.console.server import ConsoleServer, ConsoleSettings
from umca.sitl_scripts.broker import free_port

FILES = ("", "static/console.js", "static/console.css", "static/leaflet/leaflet.js", "static/leaflet/leaflet.css",
         "static/leaflet/LICENSE", "static/leaflet/images/marker-icon.png", "login", "static/login.css")


async def main() -> int:
    settings = ConsoleSettings(mqtt=MqttConfig(host="127.0.0.1", port=free_port()), port=0)
    async with ConsoleServer(settings) as server, aiohttp.ClientSession() as http:
        for path in FILES:
            async with http.get(server.url + path) as response:
                if response.status != 200 or not await response.read():
                    print(f"wheel-check: console {path or '/'}: HTTP {response.status}", file=sys.stderr)
                    return 1
    print(f"wheel-check: console serves its page and the vendored Leaflet ({len(FILES)} files) from the wheel")
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
