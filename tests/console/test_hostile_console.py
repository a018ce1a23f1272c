"""The console against a hostile broker and an open network (issue 19): one test per finding, each of
which failed on the console of a6ce180. The console runs in-process (its guards' knobs small where a
test must reach them quickly), against a real mosquitto, with real HTTP and WebSocket clients; the
page's finding runs in headless Chromium.

1. a retained status nested ~980 deep took the console down for every page;
2. 47 bytes (``"mode": {"toString": 0}``) blanked the page; ids ``constructor``/``__proto__`` showed dropped;
3. the password fell to guessing (200 at once in 0.6 s; basic auth had no delay);
4. slow clients (partial requests) starved real ones;
5. memory followed the broker (huge retained messages, huge events, a page that never reads);
6. a page's vehicle id ``\\u0001`` made the console publish on an invalid topic: mosquitto dropped it;
7. a broken body on ``POST /login`` answered 500 with a traceback.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import logging
import socket
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import aiomqtt
import pytest

from umca.agent.config import MqttConfig
from umca.ground.console import guard as guard_module
from umca.ground.console import server as server_module
from umca.ground.console.server import ConsoleServer, ConsoleSettings

from .support import browser, open_console, running_console

PASSWORD = "correct horse battery staple"


@contextlib.asynccontextmanager
async def console(host: str, port: int, **settings: Any) -> AsyncIterator[ConsoleServer]:
    async with ConsoleServer(ConsoleSettings(mqtt=MqttConfig(host=host, port=port), port=0, **settings)) as server:
        yield server


async def receive(ws: aiohttp.ClientWebSocketResponse, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    async with asyncio.timeout(timeout):
        while True:
            message = json.loads(await ws.receive_str())
            if message["kind"] == kind:
                return message


def nested(depth: int) -> bytes:
    return b'{"v": 1, "state": "online", "mode": ' + b"[" * depth + b"]" * depth + b"}"


async def test_1_a_deeply_nested_retained_status_is_left_out_and_named_never_the_page(
        mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with aiomqtt.Client(host, port) as agent:
        assert len(nested(980)) < 2100
        await agent.publish("umca/evil/status", nested(980), qos=1, retain=True)
        await agent.publish("umca/uav1/status", b'{"v": 1, "state": "online", "mode": "mission"}', qos=1, retain=True)
        async with console(host, port) as server:
            await asyncio.sleep(0.5)
            for _ in range(3):  # every page, and again after a restart of the page
                async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
                    snapshot = await receive(ws, "snapshot")
                    assert list(snapshot["vehicles"]) == ["uav1"]
                    errors = [e["data"]["error"] for e in snapshot["log"] if e["kind"] == "error"]
                    assert any("umca/evil/status" in e and "nested deeper than 32" in e for e in errors), errors
                    await ws.send_str(json.dumps({"op": "send", "request": 1, "vehicle": "uav1",
                                                  "event": {"type": "pause"}}))
                    assert (await receive(ws, "answer"))["ok"] is True


async def test_2_a_status_of_the_wrong_shape_draws_as_unreadable_and_the_rest_draws(
        tmp_path: Path, mosquitto: Any, chromium: str) -> None:
    plan = {"v": 1, "plan": {"generation": 1, "route": {"order": ["constructor", "__proto__", "T1"],
                                                        "legs": [{"to": "constructor", "path": [[0, 0], [50, 0]]},
                                                                 {"to": "__proto__", "path": [[50, 0], [50, 50]]},
                                                                 {"to": "T1", "path": [[50, 50], [0, 50]]}]},
                             "dropped": {}, "zones": [],
                             "map": {"origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
                                     "safety_margin_m": 5, "waypoints": [], "obstacles": [],
                                     "targets": [{"id": i, "at": at, "task": "photo", "priority": 0}
                                                 for i, at in (("constructor", [50, 0]), ("__proto__", [50, 50]),
                                                               ("T1", [0, 50]))]}}}
    async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
        await client.publish("umca/evil/status", b'{"v":1,"state":"online","mode":{"toString":0}}', retain=True)
        await client.publish("umca/good/status", json.dumps({"v": 1, "state": "online", "mode": "mission",
                                                             "progress": {"done": [], "dropped": {}}}), retain=True)
        await client.publish("umca/good/plan", json.dumps(plan), retain=True)
        async with running_console(mosquitto.host, mosquitto.port, log_dir=tmp_path) as served, \
                browser(chromium) as context:
            page = await open_console(context, served.url)
            await page.wait_for_selector('.vehicle[data-vehicle="good"]')
            await page.wait_for_selector("path.route-good")
            labels = page.locator('.stop-label[data-vehicle="good"]')
            await labels.first.wait_for()
            states = {await label.get_attribute("data-stop"): await label.get_attribute("data-state")
                      for label in await labels.all()}
            assert states == {"constructor": "pending", "__proto__": "pending", "T1": "pending"}, states
            evil_mode = await page.inner_text('.vehicle[data-vehicle="evil"] [data-field="mode"]')
            assert evil_mode.startswith("\u2013"), evil_mode  # the page's dash for a missing field
            assert page.script_errors == [], page.script_errors


async def test_3_guessing_the_password_is_held_to_a_budget_shared_with_basic_auth(
        mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with console(host, port, password=PASSWORD) as server:
        server.logins.clock = lambda: 1000.0  # no time passes: the budget alone decides
        compared: list[str] = []
        original = server._password_ok
        server._password_ok = lambda given: (compared.append(given), original(given))[1]  # type: ignore[method-assign]
        async with aiohttp.ClientSession() as http:
            async def guess(k: int) -> int:
                async with http.post(server.url + "login", data={"password": f"guess-{k}"},
                                     allow_redirects=False) as r:
                    return r.status
            statuses = await asyncio.gather(*(guess(k) for k in range(200)))
            assert len(compared) == guard_module.CLIENT_FAILURES, len(compared)
            assert statuses.count(429) == 200 - guard_module.CLIENT_FAILURES
            async with http.get(server.url + "ws", headers=_basic(PASSWORD)) as r:
                assert r.status == 429 and int(r.headers["Retry-After"]) >= guard_module.LOCKOUT_S
                assert "too many wrong passwords" in await r.text()
        assert len(compared) == guard_module.CLIENT_FAILURES  # not compared while locked out


async def test_4_partial_requests_never_shut_real_pages_out(mqtt_broker: tuple[str, int],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    host, port = mqtt_broker
    monkeypatch.setattr(server_module, "connection_limit", lambda: 32)
    monkeypatch.setattr(server_module, "HEADER_TIMEOUT_S", 1.0)
    async with console(host, port) as server:
        where = server.url.split("//")[1].rstrip("/").rsplit(":", 1)
        partial = []
        for _ in range(100):  # three times the limit, each a request that never ends
            s = socket.create_connection((where[0], int(where[1])))
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
            partial.append(s)
        await asyncio.sleep(0.2)
        async with aiohttp.ClientSession() as http:
            for _ in range(5):
                async with http.get(server.url, timeout=aiohttp.ClientTimeout(total=5)) as r:
                    assert r.status == 200
        assert server.connections is not None and len(server.connections.open) <= 32
        await asyncio.sleep(2.5)  # past the header timeout: the idle partial requests are closed
        assert all(s.recv(1, socket.MSG_DONTWAIT) == b"" for s in _readable(partial[-10:]))
        for s in partial:
            s.close()


def _readable(sockets: list[socket.socket]) -> list[socket.socket]:
    out = []
    for s in sockets:
        s.setblocking(False)
        out.append(s)
    return out


@pytest.mark.slow  # ~18 s: megabytes through a real broker, a page that never reads
async def test_5_memory_follows_the_console_not_the_broker(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    huge_status = b'{"v": 1, "state": "online", "pad": "' + b"x" * (6_800_000 - 40) + b'"}'
    huge_event = b'{"v": 1, "id": "e", "type": "pause", "pad": "' + b"y" * 1_360_000 + b'"}'
    async with console(host, port) as server, aiomqtt.Client(host, port) as agent:
        await asyncio.sleep(0.3)
        for k in range(4):
            await agent.publish(f"umca/big{k}/status", huge_status, qos=1, retain=True)
        for _ in range(40):
            await agent.publish("umca/uav1/events", huge_event, qos=1)
        await asyncio.sleep(1.5)
        assert server.hub.vehicles == {}
        assert server.hub.kept_bytes() < 100_000, server.hub.kept_bytes()
        # A page that never reads while large (allowed) plans arrive is dropped, not buffered.
        legs = [{"to": f"T{i}", "path": [[k * 1.5, k * 2.5] for k in range(150)]} for i in range(400)]
        plan = json.dumps({"v": 1, "plan": {"generation": 1, "route": {"legs": legs}}}).encode()
        assert 600_000 < len(plan) < 1024 * 1024, len(plan)  # a 400-leg plan: kept (the limit is 1 MiB)
        stalled = await _never_reading_websocket(server.url)
        await asyncio.sleep(0.3)
        assert len(server.pages) == 1
        for _ in range(30):
            await agent.publish("umca/uav1/plan", plan, qos=1, retain=True)
        async with asyncio.timeout(15):
            while server.pages:
                await asyncio.sleep(0.1)
        # Reset, not closed: the megabytes in the kernel's send buffer go at once, not trickling on
        # to the page for tens of seconds through its small window.
        assert await asyncio.to_thread(_reset_soon, stalled), "the dropped page's connection was not reset"
        stalled.close()


def _reset_soon(s: socket.socket, within_s: float = 10.0) -> bool:
    import time

    s.settimeout(within_s)
    until = time.monotonic() + within_s
    try:
        while s.recv(1 << 20) and time.monotonic() < until:
            pass
    except ConnectionResetError:
        return True
    except OSError:
        return False
    return False


async def _never_reading_websocket(url: str) -> socket.socket:
    """A WebSocket that shakes hands and then never reads: its receive window fills."""
    host, port = url.split("//")[1].rstrip("/").rsplit(":", 1)
    s = socket.create_connection((host, int(port)))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(b"0123456789abcdef").decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    await asyncio.sleep(0.2)
    return s


@pytest.mark.parametrize("vehicle", ["\u0001", "\u0000", "\ufffe", "a\x7fb", "a/b", "+", "#", "a b", "x" * 65])
async def test_6_no_page_request_can_knock_the_console_off_the_broker(mqtt_broker: tuple[str, int],
                                                                     vehicle: str) -> None:
    host, port = mqtt_broker
    async with console(host, port) as server, aiomqtt.Client(host, port) as agent:
        await agent.subscribe("umca/+/events", qos=1)
        async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
            snapshot = await receive(ws, "snapshot")
            if not snapshot["broker"]["connected"]:
                await receive(ws, "broker")
            await ws.send_str(json.dumps({"op": "send", "request": 1, "vehicle": vehicle, "event": {"type": "pause"}}))
            answer = await receive(ws, "answer")
            assert answer["ok"] is False and "vehicle: expected a vehicle id" in answer["error"]
            await ws.send_str(json.dumps({"op": "send", "request": 2, "vehicle": "uav1", "event": {"type": "pause"}}))
            assert (await receive(ws, "answer"))["ok"] is True
            async with asyncio.timeout(5):
                message = await anext(agent.messages)
            assert str(message.topic) == "umca/uav1/events"
            assert server.hub.broker["connected"] is True


@pytest.mark.parametrize("body,content_type", [
    (b"--xx\r\nContent-Disposition: form-data; name=\"password\"\r\n\r\nabc", "multipart/form-data; boundary=xx"),
    (b"password=\xff\xfe\xfd", "application/x-www-form-urlencoded"),
    (b"\x00" * 100, "multipart/form-data"),
])
async def test_7_a_broken_login_body_is_a_one_line_400_never_a_traceback(
        mqtt_broker: tuple[str, int], caplog: pytest.LogCaptureFixture, body: bytes, content_type: str) -> None:
    host, port = mqtt_broker
    caplog.set_level(logging.DEBUG)
    async with console(host, port, password=PASSWORD) as server, aiohttp.ClientSession() as http, \
            http.post(server.url + "login", data=body, headers={"Content-Type": content_type},
                      allow_redirects=False) as r:
        text = await r.text()
        assert 400 <= r.status < 500, (r.status, text)
        assert text.count("\n") == 1 and text.startswith("console: "), text
    assert "Traceback" not in caplog.text


def _basic(password: str) -> dict[str, str]:
    return {"Authorization": "Basic " + base64.b64encode(f"op:{password}".encode()).decode()}


async def test_3_over_tls_the_session_cookie_is_secure_and_the_password_never_in_the_clear(
        mqtt_broker: tuple[str, int], tmp_path: Path) -> None:
    import shutil
    import ssl
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl not found")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    host, port = mqtt_broker
    async with console(host, port, password=PASSWORD, tls_cert=str(cert), tls_key=str(key)) as server:
        assert server.url.startswith("https://")
        trust = ssl.create_default_context(cafile=str(cert))
        trust.check_hostname = False
        async with aiohttp.ClientSession() as http:
            async with http.post(server.url + "login", data={"password": PASSWORD}, ssl=trust,
                                 allow_redirects=False) as r:
                assert r.status == 302
                cookie = r.headers["Set-Cookie"]
                assert "Secure" in cookie and "HttpOnly" in cookie and "SameSite=Strict" in cookie, cookie
            with pytest.raises(aiohttp.ClientError):  # plain HTTP on the TLS port gets nothing
                async with http.get(server.url.replace("https", "http")) as r:
                    await r.read()


@pytest.mark.parametrize("password", ["a", " ", "short"])
def test_3_a_weak_password_on_the_network_refuses_to_start(password: str) -> None:
    import os
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "umca.agent.cli", "console", "--listen", "0.0.0.0:0"],
                         env={**os.environ, "UMCA_CONSOLE_PASSWORD": password}, capture_output=True, text=True,
                         timeout=30)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.count("\n") == 1 and "too weak" in run.stderr, run.stderr
