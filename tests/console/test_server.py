"""The console's web server in-process, against a real mosquitto, with a real HTTP/WebSocket client:
what a page receives, what reaches the broker, who is let in, and that bad input costs one line."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
from collections.abc import AsyncIterator
from typing import Any

import aiohttp
import aiomqtt
import pytest

from umca.agent.config import MqttConfig
from umca.ground.console.server import ConsoleServer, ConsoleSettings, is_loopback
from umca.sitl_scripts.broker import free_port


@contextlib.asynccontextmanager
async def console(host: str, port: int, **settings: Any) -> AsyncIterator[ConsoleServer]:
    async with ConsoleServer(ConsoleSettings(mqtt=MqttConfig(host=host, port=port), port=0, **settings)) as server:
        yield server


def basic(user: str, password: str) -> dict[str, str]:
    return {"Authorization": "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()}


async def receive(ws: aiohttp.ClientWebSocketResponse, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    """The next page message of ``kind`` (others skipped)."""
    async with asyncio.timeout(timeout):
        while True:
            message = json.loads(await ws.receive_str())
            if message["kind"] == kind:
                return message


async def connected(ws: aiohttp.ClientWebSocketResponse, snapshot: dict[str, Any]) -> None:
    if not snapshot["broker"]["connected"]:
        await receive(ws, "broker")


async def test_a_page_gets_the_retained_state_then_live_messages(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with aiomqtt.Client(host, port) as agent:
        await agent.publish("umca/uav1/status", b'{"v": 1, "state": "online", "mode": "hold"}', qos=1, retain=True)
        await agent.publish("umca/uav1/plan", b'{"v": 1, "plan": {"generation": 1}}', qos=1, retain=True)
        async with console(host, port, tiles="https://t.example/{z}/{x}/{y}.png") as server:
            await asyncio.sleep(0.5)  # the retained messages arrive on subscribe
            async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
                snapshot = await receive(ws, "snapshot")
                assert snapshot["config"] == {"prefix": "umca", "broker": f"{host}:{port}",
                                              "tiles": "https://t.example/{z}/{x}/{y}.png", "tiles_attribution": None}
                assert snapshot["vehicles"]["uav1"]["status"]["data"]["mode"] == "hold"
                assert snapshot["vehicles"]["uav1"]["plan"]["data"]["plan"] == {"generation": 1}
                await agent.publish("umca/uav1/status", b'{"v": 1, "state": "offline"}', qos=1, retain=True)
                status = await receive(ws, "status")
                assert status["vehicle"] == "uav1" and status["data"] == {"v": 1, "state": "offline"}
                await agent.publish("umca/uav1/status", b"", qos=1, retain=True)  # clear it for the next test


async def test_a_page_request_is_published_exactly_and_answered(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with console(host, port) as server, aiomqtt.Client(host, port) as agent, aiohttp.ClientSession() as http:
        await agent.subscribe("umca/uav7/events", qos=1)
        async with http.ws_connect(server.url + "ws") as ws, http.ws_connect(server.url + "ws") as other:
            await connected(ws, await receive(ws, "snapshot"))
            await receive(other, "snapshot")
            target = {"id": "T9", "at": [260, 280], "task": "photo", "priority": 2}
            await ws.send_str(json.dumps({"op": "send", "request": "r1", "vehicle": "uav7",
                                          "event": {"type": "add_target", "target": target}}))
            answer = await receive(ws, "answer")
            assert answer["ok"] and answer["request"] == "r1" and answer["vehicle"] == "uav7"
            async with asyncio.timeout(5):
                message = await anext(aiter(agent.messages))
            event = json.loads(message.payload)
            assert event == {"type": "add_target", "target": target, "v": 1, "id": answer["event_id"],
                             "t": pytest.approx(event["t"])}
            # Every open page logs it (an operator sees what the other one sent).
            logged = await receive(other, "event")
            assert logged["ours"] and logged["data"]["id"] == answer["event_id"]
            await agent.publish("umca/uav7/events/reply", json.dumps(
                {"v": 1, "id": answer["event_id"], "result": "replanned", "reason": None, "handled_ms": 4.2}), qos=1)
            reply = await receive(ws, "reply")
            assert reply["data"]["result"] == "replanned" and 0 < reply["rtt_ms"] < 5000


@pytest.mark.parametrize("frame", ["not json", "[]", '{"op": "send"}', "{" * 10_000,
                                   '{"op": "send", "vehicle": "a/b", "event": {}}', b"\xff\x00binary"])
async def test_malformed_page_frames_get_one_line_and_the_server_goes_on(mqtt_broker: tuple[str, int],
                                                                         frame: str | bytes) -> None:
    host, port = mqtt_broker
    async with console(host, port) as server, aiohttp.ClientSession() as http, \
            http.ws_connect(server.url + "ws") as ws:
        await connected(ws, await receive(ws, "snapshot"))
        await (ws.send_bytes(frame) if isinstance(frame, bytes) else ws.send_str(frame))
        answer = await receive(ws, "answer")
        assert answer["ok"] is False and "\n" not in answer["error"]
        await ws.send_str('{"op": "send", "request": 2, "vehicle": "uav1", "event": {"type": "pause"}}')
        assert (await receive(ws, "answer"))["ok"] is True


async def test_an_oversized_frame_closes_that_page_only(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with console(host, port) as server, aiohttp.ClientSession() as http, \
            http.ws_connect(server.url + "ws") as big, http.ws_connect(server.url + "ws") as fine:
        await receive(big, "snapshot")
        await receive(fine, "snapshot")
        await big.send_str("x" * (300 * 1024))
        async with asyncio.timeout(5):
            while (frame := await big.receive()).type == aiohttp.WSMsgType.TEXT:
                pass  # e.g. the broker's connection state, pushed to every page
        assert frame.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        assert frame.data == aiohttp.WSCloseCode.MESSAGE_TOO_BIG
        await fine.send_str("[]")
        assert (await receive(fine, "answer"))["error"] == "request is not a JSON object"


async def test_with_the_broker_down_a_page_is_told_and_nothing_is_lost_silently() -> None:
    async with console("127.0.0.1", free_port()) as server, aiohttp.ClientSession() as http, \
            http.ws_connect(server.url + "ws") as ws:
        snapshot = await receive(ws, "snapshot")
        assert snapshot["broker"]["connected"] is False
        await ws.send_str('{"op": "send", "request": 1, "vehicle": "uav1", "event": {"type": "pause"}}')
        answer = await receive(ws, "answer")
        assert answer == {"kind": "answer", "request": 1, "ok": False, "event_id": None, "vehicle": None,
                          "error": "not sent: the console is not connected to the broker"}


async def test_static_files_come_from_the_package(mqtt_broker: tuple[str, int]) -> None:
    async with console(*mqtt_broker) as server, aiohttp.ClientSession() as http:
        async with http.get(server.url) as page:
            assert page.status == 200 and "text/html" in page.content_type
            assert "/static/leaflet/leaflet.js" in await page.text()
        async with http.get(server.url + "static/leaflet/leaflet.js") as script:
            assert script.status == 200 and "javascript" in script.content_type
            assert "Leaflet 1.9.4" in (await script.text())[:200]
        for missing in ("static/nothing.js", "static/../server.py", "static/%2e%2e/server.py", "etc/passwd"):
            async with http.get(server.url + missing) as response:
                assert response.status == 404, missing


async def test_loopback_pages_refuse_other_host_names_and_other_origins(mqtt_broker: tuple[str, int]) -> None:
    """DNS rebinding (a page under another name) and cross-site WebSockets (another site open in the
    operator's browser) must not reach a console that has no password."""
    async with console(*mqtt_broker) as server, aiohttp.ClientSession() as http:
        async with http.get(server.url, headers={"Host": "evil.example:8080"}) as response:
            assert response.status == 403
        port = server.url.rsplit(":", 1)[1].strip("/")
        async with http.get(f"http://localhost:{port}/") as response:
            assert response.status == 200
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await http.ws_connect(server.url + "ws", headers={"Origin": "https://evil.example"})
        assert refused.value.status == 403
        async with http.ws_connect(server.url + "ws", headers={"Origin": server.url.rstrip("/")}) as ws:
            assert (await receive(ws, "snapshot"))["kind"] == "snapshot"


async def test_a_password_guards_the_page_and_the_socket(mqtt_broker: tuple[str, int]) -> None:
    async with console(*mqtt_broker, password="s3cret") as server:
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:  # cookies for 127.0.0.1
            async with http.get(server.url, allow_redirects=False) as response:
                assert response.status == 302 and response.headers["Location"] == "/login"
            async with http.get(server.url + "static/console.js") as response:
                assert response.status == 401
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await http.ws_connect(server.url + "ws")
            assert refused.value.status == 401
            async with http.post(server.url + "login", data={"password": "wrong"}, allow_redirects=False) as response:
                assert response.status == 302 and response.headers["Location"] == "/login?failed=1"
            async with http.post(server.url + "login", data={"password": "s3cret"}, allow_redirects=False) as response:
                assert response.status == 302 and response.headers["Location"] == "/"
            async with http.ws_connect(server.url + "ws") as ws:  # the session cookie
                assert (await receive(ws, "snapshot"))["kind"] == "snapshot"
        async with aiohttp.ClientSession(headers=basic("operator", "s3cret")) as http, \
                http.get(server.url) as response:  # scripts: basic authentication
            assert response.status == 200
        async with aiohttp.ClientSession(headers=basic("operator", "nope")) as http, \
                http.get(server.url + "ws") as response:
            assert response.status == 401


def test_only_loopback_listens_without_a_password() -> None:
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.0.2", "localhost", "::1", "[::1]"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "192.168.1.10", "console.example", "10.0.0.1"))
    with pytest.raises(ValueError, match="needs a console password"):
        ConsoleSettings(mqtt=MqttConfig(), host="0.0.0.0")
    for weak in ("a", " ", " " * 20, "aaaaaaaaaaaaaaaa", "abababababab", "short-pass1"):  # finding 3
        with pytest.raises(ValueError, match="too weak"):
            ConsoleSettings(mqtt=MqttConfig(), host="0.0.0.0", password=weak)
    ConsoleSettings(mqtt=MqttConfig(), host="0.0.0.0", password="correct horse battery")
    ConsoleSettings(mqtt=MqttConfig(), host="127.0.0.1", password="x")  # loopback: the operator's own


async def test_payloads_no_page_could_parse_cost_one_log_line(mqtt_broker: tuple[str, int]) -> None:
    """NaN, Infinity and 1e400 are not JSON for a browser: the console logs them and goes on."""
    host, port = mqtt_broker
    async with console(host, port) as server, aiomqtt.Client(host, port) as agent, aiohttp.ClientSession() as http, \
            http.ws_connect(server.url + "ws") as ws:
        await connected(ws, await receive(ws, "snapshot"))
        for bad in (b'{"v": 1, "state": "online", "t": NaN}', b'{"v": 1, "t": 1e400}', b'{"v": Infinity}'):
            await agent.publish("umca/uav3/status", bad, qos=1)
            error = await receive(ws, "error")
            assert error["data"]["source"] == "console" and error["data"]["error"].startswith("umca/uav3/status")
        await agent.publish("umca/uav3/status", b'{"v": 1, "state": "online"}', qos=1)
        assert (await receive(ws, "status"))["data"] == {"v": 1, "state": "online"}
