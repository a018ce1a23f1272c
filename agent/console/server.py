"""The console's web server: one aiohttp application and one MQTT client around a :class:`ConsoleHub`.

    async with ConsoleServer(settings) as server:
        print(server.url)
        await server.serve_forever()

The MQTT client (aiomqtt, reconnecting with backoff) reads every vehicle's topics under the prefix
and hands them to the hub; whatever the hub makes of them goes to every open page over its
WebSocket. The broker's address, credentials and TLS stay here: a page only ever talks to this
server. The page and its files are package data (``static/``), read through importlib.resources
so that an installed wheel serves them as a checkout does.

Who may use it: bound to loopback with no password, only pages served under a loopback host name
(a guard against DNS rebinding) and WebSockets whose ``Origin`` is this server (so another web
site open in the operator's browser cannot send events). With ``UMCA_CONSOLE_PASSWORD`` set —
required for any other address — every request needs it: a login form sets a session cookie,
and scripts may use HTTP basic authentication (any user name).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hmac
import ipaddress
import json
import logging
import mimetypes
import secrets
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from types import TracebackType
from typing import Any

import aiohttp
import aiomqtt
from aiohttp import web

from umca.agent.config import MqttConfig
from umca.agent.console.hub import ConsoleHub
from umca.agent.mqtt import tls_context

__all__ = ["ConsoleServer", "ConsoleSettings", "is_loopback"]

SESSION_COOKIE = "umca_console_session"
MAX_PAGE_MESSAGE_BYTES = 256 * 1024  # the agent refuses events over 64 KiB anyway
CLIENT_QUEUE = 1024                  # messages a slow page may fall behind before it is dropped
_RECONNECT_MIN_S, _RECONNECT_MAX_S = 0.5, 10.0
_LOGIN_FAILURE_DELAY_S = 0.5         # slows password guessing to two tries a second per connection
_LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")
_SHUTDOWN_S = 2.0                    # how long a stopping console waits for its pages


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1); any other name counts as open."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True, slots=True)
class ConsoleSettings:
    """What ``umca console`` was asked for. ``password`` None: no login (loopback only)."""

    mqtt: MqttConfig
    host: str = "127.0.0.1"
    port: int = 8080
    password: str | None = None
    tiles: str | None = None
    tiles_attribution: str | None = None

    def __post_init__(self) -> None:
        if not is_loopback(self.host) and not self.password:
            raise ValueError(f"listening on {self.host} needs a console password (UMCA_CONSOLE_PASSWORD)")


class _Page:
    """One open page: its socket and a bounded queue, so that one slow page never holds up the rest."""

    def __init__(self, socket: web.WebSocketResponse) -> None:
        self.socket = socket
        self.queue: asyncio.Queue[str] = asyncio.Queue(CLIENT_QUEUE)
        self.too_slow = False

    def put(self, text: str) -> None:
        try:
            self.queue.put_nowait(text)
        except asyncio.QueueFull:
            self.too_slow = True

    async def pump(self) -> None:
        while not self.too_slow:
            text = await self.queue.get()
            await self.socket.send_str(text)
        await self.socket.close(code=aiohttp.WSCloseCode.TRY_AGAIN_LATER, message=b"page too slow: reload it")


class ConsoleServer:
    """The console for one broker: HTTP + WebSocket for the pages, one MQTT client for the fleet."""

    def __init__(self, settings: ConsoleSettings, *, logger: logging.Logger | None = None) -> None:
        self.settings = settings
        self.log = logger or logging.getLogger("umca.console")
        self.hub = ConsoleHub(prefix=settings.mqtt.prefix, clock=time.time, monotonic=time.monotonic)
        self.pages: set[_Page] = set()
        self._files = dict(_static_files())
        self._sessions: set[str] = set()
        self._client: aiomqtt.Client | None = None
        self._runner: web.AppRunner | None = None
        self._mqtt_task: asyncio.Task[None] | None = None
        self.url = ""

    # --- lifecycle ------------------------------------------------------------------------------

    async def __aenter__(self) -> ConsoleServer:
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_PAGE_MESSAGE_BYTES)
        app.add_routes([web.get("/", self._index), web.get("/static/{path:.+}", self._static),
                        web.get("/ws", self._socket), web.get("/login", self._login_form),
                        web.post("/login", self._login)])
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=_SHUTDOWN_S)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.settings.host, self.settings.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise OSError(f"cannot listen on {self.settings.host}:{self.settings.port}: {exc.strerror}") from None
        port = self._runner.addresses[0][1]
        host = f"[{self.settings.host}]" if ":" in self.settings.host else self.settings.host
        self.url = f"http://{host}:{port}/"
        self._mqtt_task = asyncio.get_running_loop().create_task(self._mqtt_loop(), name="console-mqtt")
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._mqtt_task is not None:
            await _stop(self._mqtt_task)
        closing = [page.socket.close(code=aiohttp.WSCloseCode.GOING_AWAY, message=b"console stopped")
                   for page in list(self.pages)]
        with contextlib.suppress(Exception):  # a page that does not answer its close frame is not waited for
            async with asyncio.timeout(_SHUTDOWN_S):
                await asyncio.gather(*closing, return_exceptions=True)
        if self._runner is not None:
            await self._runner.cleanup()

    async def serve_forever(self) -> None:
        """Until cancelled; a failure of the MQTT task (a bug: broker errors are retried) ends it too."""
        assert self._mqtt_task is not None, "serve_forever outside `async with`"
        await self._mqtt_task

    # --- MQTT -----------------------------------------------------------------------------------

    def _make_client(self) -> aiomqtt.Client:
        cfg = self.settings.mqtt
        return aiomqtt.Client(
            cfg.host, cfg.port, username=cfg.username, password=cfg.password,
            identifier=f"umca-console-{uuid.uuid4().hex[:12]}", keepalive=cfg.keepalive_s, clean_session=True,
            tls_context=tls_context(cfg.tls), tls_insecure=True if cfg.tls.insecure else None, timeout=10.0)

    async def _mqtt_loop(self) -> None:
        cfg = self.settings.mqtt
        delay = _RECONNECT_MIN_S
        while True:
            try:
                async with self._make_client() as client:
                    for topic in self.hub.subscriptions():
                        await client.subscribe(topic, qos=1)
                    self._client = client
                    delay = _RECONNECT_MIN_S
                    self.log.info("MQTT connected to %s:%d, prefix %s", cfg.host, cfg.port, cfg.prefix)
                    self.broadcast(self.hub.broker_state(True))
                    async for message in client.messages:
                        self._from_broker(message)
            except aiomqtt.MqttError as exc:
                reason = str(exc) or type(exc).__name__
                self.log.warning("MQTT %s:%d: %s; retrying in %.1f s", cfg.host, cfg.port, reason, delay)
                self.broadcast(self.hub.broker_state(False, reason))
            finally:
                self._client = None
            await asyncio.sleep(delay)
            delay = min(delay * 2, _RECONNECT_MAX_S)

    def _from_broker(self, message: aiomqtt.Message) -> None:
        payload = message.payload
        data = bytes(payload) if isinstance(payload, bytes | bytearray) else str(payload or "").encode()
        try:
            page_message = self.hub.from_broker(str(message.topic), data)
            if page_message is not None:
                self.broadcast(page_message)
        except Exception:  # a bug must cost one message, never the console
            self.log.exception("console: message on %s not handled", message.topic)

    # --- pages ----------------------------------------------------------------------------------

    def broadcast(self, message: dict[str, Any]) -> None:
        """Send one message to every open page (serialised once)."""
        if not self.pages:
            return
        text = json.dumps(message, separators=(",", ":"), allow_nan=False)
        for page in self.pages:
            page.put(text)

    async def _socket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            return web.Response(status=403, text="console: WebSocket from another origin refused\n")
        socket = web.WebSocketResponse(heartbeat=20.0, max_msg_size=MAX_PAGE_MESSAGE_BYTES)
        await socket.prepare(request)
        page = _Page(socket)
        page.put(json.dumps({**self.hub.snapshot(), "config": self._page_config()}, separators=(",", ":")))
        self.pages.add(page)
        pump = asyncio.get_running_loop().create_task(page.pump())
        try:
            async for message in socket:
                if message.type in (aiohttp.WSMsgType.TEXT, aiohttp.WSMsgType.BINARY):
                    await self._page_request(page, message.data)
        finally:
            self.pages.discard(page)
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await pump
        return socket

    async def _page_request(self, page: _Page, data: str | bytes) -> None:
        outcome = self.hub.from_page(data)
        if outcome.publish is None:
            page.put(json.dumps(outcome.answer))
            return
        client = self._client
        if client is None:
            page.put(json.dumps(self.hub.not_sent(outcome, "the console is not connected to the broker")))
            return
        topic, payload = outcome.publish
        self.hub.sending(outcome)
        try:
            await client.publish(topic, payload, qos=1, timeout=5.0)
        except aiomqtt.MqttError as exc:
            page.put(json.dumps(self.hub.not_sent(outcome, f"broker: {exc}")))
            return
        self.broadcast(self.hub.sent(outcome))
        page.put(json.dumps(outcome.answer))

    def _page_config(self) -> dict[str, Any]:
        cfg = self.settings.mqtt
        return {"prefix": cfg.prefix, "broker": f"{cfg.host}:{cfg.port}", "tiles": self.settings.tiles,
                "tiles_attribution": self.settings.tiles_attribution}

    # --- HTTP -----------------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return self._file("index.html")

    async def _static(self, request: web.Request) -> web.StreamResponse:
        return self._file(request.match_info["path"])

    def _file(self, path: str) -> web.StreamResponse:
        found = self._files.get(path)
        if found is None:
            raise web.HTTPNotFound(text="console: no such file\n")
        body, content_type = found
        return web.Response(body=body, content_type=content_type, headers={"Cache-Control": "no-cache"})

    async def _login_form(self, request: web.Request) -> web.StreamResponse:
        return self._file("login.html")

    async def _login(self, request: web.Request) -> web.StreamResponse:
        form = await request.post()
        given = form.get("password")
        if not isinstance(given, str) or not self._password_ok(given):
            await asyncio.sleep(_LOGIN_FAILURE_DELAY_S)
            raise web.HTTPFound("/login?failed=1")
        token = secrets.token_urlsafe(32)
        self._sessions.add(token)
        response = web.HTTPFound("/")
        response.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="Strict", path="/")
        raise response

    def _password_ok(self, given: str) -> bool:
        wanted = self.settings.password or ""
        return hmac.compare_digest(given.encode(), wanted.encode())

    def _authorised(self, request: web.Request) -> bool:
        if request.cookies.get(SESSION_COOKIE) in self._sessions:
            return True
        scheme, _, credentials = request.headers.get("Authorization", "").partition(" ")
        if scheme.lower() == "basic":
            with contextlib.suppress(ValueError, UnicodeDecodeError):
                _user, _, password = base64.b64decode(credentials, validate=True).decode().partition(":")
                return self._password_ok(password)
        return False

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if self.settings.password is None:
            # Loopback without a password: refuse pages reached under another name (DNS rebinding).
            if request.host.rsplit(":", 1)[0] not in (*_LOOPBACK_NAMES, self.settings.host):
                return web.Response(status=403, text="console: unexpected Host header\n")
            return await handler(request)
        if request.path == "/login" or request.path.startswith("/static/login") or self._authorised(request):
            return await handler(request)
        if request.path == "/":
            raise web.HTTPFound("/login")
        return web.Response(status=401, text="console: log in first\n",
                            headers={"WWW-Authenticate": 'Basic realm="umca console"'})


async def _stop(task: asyncio.Task[None]) -> None:
    """Cancel the MQTT task and wait for it, cancelling again if it hangs on: aiomqtt's exit waits
    for the broker's goodbye without a timeout, which a connection cancelled half-way never gets."""
    for _ in range(5):
        task.cancel()
        done, _pending = await asyncio.wait({task}, timeout=_SHUTDOWN_S / 2)
        if done:
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                task.result()
            return


def _static_files() -> Iterator[tuple[str, tuple[bytes, str]]]:
    """Every file under the package's ``static/`` folder, read once: ``(relative path, (bytes, type))``."""
    root = resources.files("umca.agent.console").joinpath("static")

    def walk(folder: Traversable, prefix: str) -> Iterator[tuple[str, tuple[bytes, str]]]:
        for entry in folder.iterdir():
            name = f"{prefix}{entry.name}"
            if entry.is_dir():
                yield from walk(entry, f"{name}/")
            elif entry.is_file():
                content_type = mimetypes.guess_type(entry.name)[0] or "application/octet-stream"
                yield name, (entry.read_bytes(), content_type)

    yield from walk(root, "")
