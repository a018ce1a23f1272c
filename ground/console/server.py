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
required, and at least ``MIN_PASSWORD_CHARS`` long, for any other address — every request needs it:
a login form sets a session cookie (``Secure`` over TLS), and scripts may use HTTP basic
authentication (any user name). Both share one failure budget (:class:`~.guard.LoginGuard`). With
a certificate pair (``--tls-cert``/``--tls-key``) the console serves HTTPS and WSS itself.

What an open network may send it is bounded: headers within ``HEADER_TIMEOUT_S`` and a body within
``BODY_TIMEOUT_S``, connections below the file limit (:class:`~.guard.ConnectionGuard`), each
page's queue of unsent frames in bytes; every request error is a one-line 4xx, never a traceback.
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
import socket as socketlib
import ssl
import struct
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
from umca.agent.mqtt import client_logger, tls_context
from umca.ground.console.guard import ConnectionGuard, LoginGuard, connection_limit
from umca.ground.console.hub import ConsoleHub

__all__ = ["MIN_PASSWORD_CHARS", "ConsoleServer", "ConsoleSettings", "is_loopback"]

SESSION_COOKIE = "umca_console_session"
MAX_PAGE_MESSAGE_BYTES = 256 * 1024  # the agent refuses events over 64 KiB anyway
CLIENT_QUEUE = 1024                  # messages a slow page may fall behind before it is dropped ...
CLIENT_QUEUE_BYTES = 8 * 1024 * 1024  # ... or this many bytes of them
MIN_PASSWORD_CHARS = 12              # a console on the network flies vehicles: no short password
HEADER_TIMEOUT_S = 10.0              # a request's headers, from its connection (or its last response)
BODY_TIMEOUT_S = 10.0                # the login form's body
KEEPALIVE_S = 15.0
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
    tls_cert: str | None = None  # with tls_key: serve HTTPS/WSS
    tls_key: str | None = None

    def __post_init__(self) -> None:
        if not is_loopback(self.host) and not self.password:
            raise ValueError(f"listening on {self.host} needs a console password (UMCA_CONSOLE_PASSWORD)")
        if not is_loopback(self.host) and self.password is not None and weak(self.password):
            raise ValueError(f"listening on {self.host}: UMCA_CONSOLE_PASSWORD is too weak (at least "
                             f"{MIN_PASSWORD_CHARS} characters, not all blanks or one repeated)")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS needs both a certificate and its key (--tls-cert and --tls-key)")


def weak(password: str) -> bool:
    """Too short, blank, or one character repeated: guessed in a few tries whatever the budget."""
    return len(password) < MIN_PASSWORD_CHARS or not password.strip() or len(set(password)) < 3


class _Page:
    """One open page: its socket and a queue bounded in frames and bytes, so that one slow page (or one
    that never reads) never holds up the rest, nor holds the console's memory: it is dropped."""

    def __init__(self, socket: web.WebSocketResponse, transport: asyncio.BaseTransport | None = None,
                 log: logging.Logger | None = None) -> None:
        self.socket = socket
        self.transport = transport
        self.log = log
        self.queue: asyncio.Queue[str] = asyncio.Queue(CLIENT_QUEUE)
        self.queued_bytes = 0
        self.too_slow = asyncio.Event()

    def put(self, text: str) -> None:
        if self.too_slow.is_set():
            return
        if self.queued_bytes + len(text) > CLIENT_QUEUE_BYTES:
            self._drop()
            return
        try:
            self.queue.put_nowait(text)
        except asyncio.QueueFull:
            self._drop()
            return
        self.queued_bytes += len(text)

    def _drop(self) -> None:
        if self.log is not None:
            peer = self.transport.get_extra_info("peername") if self.transport is not None else None
            self.log.warning("console: page %s dropped: %d frames (%d bytes) it did not read", peer,
                             self.queue.qsize(), self.queued_bytes)
        self.too_slow.set()
        while not self.queue.empty():  # the frames go now, not when the socket would have taken them
            self.queue.get_nowait()
        self.queued_bytes = 0
        if self.transport is not None:
            # A page that does not read would keep its send blocked (and its handler open) for ever:
            # the connection goes; a real page reconnects and gets a fresh snapshot. Reset, not
            # closed: a plain close leaves the frames in the kernel's send buffer (megabytes, measured:
            # still trickling to a page with a small window 20 s later); a reset frees them at once.
            sock = self.transport.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socketlib.SOL_SOCKET, socketlib.SO_LINGER, struct.pack("ii", 1, 0))
            self.transport.abort()  # type: ignore[attr-defined]

    async def pump(self) -> None:
        while not self.too_slow.is_set():
            text = await self.queue.get()
            self.queued_bytes -= len(text)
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
        self.logins = LoginGuard(time.monotonic)
        self.connections: ConnectionGuard | None = None
        self._sweeper: asyncio.Task[None] | None = None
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
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=_SHUTDOWN_S,
                                     keepalive_timeout=KEEPALIVE_S)
        await self._runner.setup()
        ssl_context = _server_tls(self.settings)
        site = _GuardedSite(self, self._runner, self.settings.host, self.settings.port, ssl_context=ssl_context)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise OSError(f"cannot listen on {self.settings.host}:{self.settings.port}: {exc.strerror}") from None
        port = self._runner.addresses[0][1]
        host = f"[{self.settings.host}]" if ":" in self.settings.host else self.settings.host
        self.url = f"{'https' if ssl_context else 'http'}://{host}:{port}/"
        loop = asyncio.get_running_loop()
        self._mqtt_task = loop.create_task(self._mqtt_loop(), name="console-mqtt")
        self._sweeper = loop.create_task(self._sweep(), name="console-sweeper")
        if not is_loopback(self.settings.host) and ssl_context is None:
            self.log.warning("console: serving %s without TLS: the password crosses the network in the clear "
                             "(give --tls-cert/--tls-key, or put it behind a TLS proxy: docs/console.md)", self.url)
        return self

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            if self.connections is not None:
                self.connections.sweep()

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._sweeper is not None:
            self._sweeper.cancel()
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
            tls_context=tls_context(cfg.tls), tls_insecure=True if cfg.tls.insecure else None, timeout=10.0,
            logger=client_logger("umca.console.mqtt"))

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
        """Send one message to every open page (serialised once; one that cannot be is logged, dropped)."""
        if not self.pages:
            return
        try:
            text = json.dumps(message, separators=(",", ":"), allow_nan=False)
        except (ValueError, TypeError, RecursionError) as exc:
            self.log.error("console: a %s message could not be sent to the pages: %s", message.get("kind"), exc)
            return
        for page in self.pages:
            page.put(text)

    async def _socket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            return web.Response(status=403, text="console: WebSocket from another origin refused\n")
        socket = web.WebSocketResponse(heartbeat=20.0, max_msg_size=MAX_PAGE_MESSAGE_BYTES)
        if self.connections is not None:
            self.connections.upgraded(request.transport)
        await socket.prepare(request)
        page = _Page(socket, request.transport, self.log)
        page.put(self.hub.snapshot_text({"config": self._page_config()}))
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
        try:
            async with asyncio.timeout(BODY_TIMEOUT_S):
                form = await request.post()
        except TimeoutError:
            return _refusal(408, f"the login form did not arrive within {BODY_TIMEOUT_S:g} s")
        except (ValueError, UnicodeDecodeError, aiohttp.ClientError, web.HTTPException) as exc:
            return _refusal(400, f"the login form is not readable ({type(exc).__name__})")
        given = form.get("password")
        if not isinstance(given, str):
            return _refusal(400, "the login form has no password field")
        client = request.remote or "?"
        wait = self.logins.reserve(client)
        if wait > 0:
            return _locked_out(wait)
        if not self._password_ok(given):
            await asyncio.sleep(_LOGIN_FAILURE_DELAY_S)
            raise web.HTTPFound("/login?failed=1")
        self.logins.succeeded(client)
        token = secrets.token_urlsafe(32)
        self._sessions.add(token)
        response = web.HTTPFound("/")
        response.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="Strict", path="/",
                            secure=request.secure or _proxied_https(request, self.settings))
        raise response

    def _password_ok(self, given: str) -> bool:
        wanted = self.settings.password or ""
        return hmac.compare_digest(given.encode("utf-8", "surrogatepass"), wanted.encode("utf-8", "surrogatepass"))

    def _authorised(self, request: web.Request) -> bool | float:
        """True (a session, or the right password by basic auth), False, or the seconds a client
        locked out by the failure budget must wait."""
        if request.cookies.get(SESSION_COOKIE) in self._sessions:
            return True
        scheme, _, credentials = request.headers.get("Authorization", "").partition(" ")
        if scheme.lower() != "basic":
            return False
        try:
            _user, _, password = base64.b64decode(credentials, validate=True).decode().partition(":")
        except (ValueError, UnicodeDecodeError):
            return False
        client = request.remote or "?"
        wait = self.logins.reserve(client)
        if wait > 0:
            return wait
        if self._password_ok(password):
            self.logins.succeeded(client)
            return True
        return False

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if self.connections is not None:
            self.connections.request_started(request.transport)
        try:
            return await self._admit(request, handler)
        except web.HTTPException:
            raise  # redirects and aiohttp's own 4xx: already one line
        except (ValueError, UnicodeDecodeError) as exc:  # a request no handler could read
            return _refusal(400, f"the request is not readable ({type(exc).__name__})")
        finally:
            if self.connections is not None:
                self.connections.request_done(request.transport)

    async def _admit(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if self.settings.password is None:
            # Loopback without a password: refuse pages reached under another name (DNS rebinding).
            if request.host.rsplit(":", 1)[0] not in (*_LOOPBACK_NAMES, self.settings.host):
                return web.Response(status=403, text="console: unexpected Host header\n")
            return await handler(request)
        if request.path == "/login" or request.path.startswith("/static/login"):
            return await handler(request)
        authorised = self._authorised(request)
        if authorised is True:
            return await handler(request)
        if authorised:  # a float: locked out
            return _locked_out(float(authorised))
        if request.path == "/":
            raise web.HTTPFound("/login")
        return web.Response(status=401, text="console: log in first\n",
                            headers={"WWW-Authenticate": 'Basic realm="umca console"'})


class _GuardedSite(web.TCPSite):
    """aiohttp's TCP site with every connection through the console's :class:`ConnectionGuard`."""

    def __init__(self, console: ConsoleServer, runner: web.AppRunner, host: str, port: int, **kw: Any) -> None:
        super().__init__(runner, host, port, **kw)
        self.console = console

    async def start(self) -> None:  # TCPSite.start, with the guard as the protocol factory
        await web.BaseSite.start(self)
        server = self._runner.server
        assert server is not None
        guard = ConnectionGuard(server, connection_limit(), HEADER_TIMEOUT_S, time.monotonic)
        self.console.connections = guard
        self._server = await asyncio.get_running_loop().create_server(
            guard, self._host, self._port, ssl=self._ssl_context, backlog=self._backlog)
        self._bound_port = self._server.sockets[0].getsockname()[1] if self._server.sockets else self._port


def _server_tls(settings: ConsoleSettings) -> ssl.SSLContext | None:
    if settings.tls_cert is None or settings.tls_key is None:
        return None
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        context.load_cert_chain(settings.tls_cert, settings.tls_key)
    except (OSError, ssl.SSLError) as exc:
        raise OSError(f"TLS certificate {settings.tls_cert} / key {settings.tls_key}: {exc}") from None
    return context


def _proxied_https(request: web.Request, settings: ConsoleSettings) -> bool:
    """Behind a TLS proxy on the same host (the console on loopback), the proxy says so."""
    return is_loopback(settings.host) and request.headers.get("X-Forwarded-Proto", "").lower() == "https"


def _refusal(status: int, reason: str) -> web.Response:
    return web.Response(status=status, text=f"console: {reason}\n")


def _locked_out(wait_s: float) -> web.Response:
    seconds = max(1, int(wait_s + 0.999))
    return web.Response(status=429, text=f"console: too many wrong passwords; try again in {seconds} s\n",
                        headers={"Retry-After": str(seconds)})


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
    root = resources.files("umca.ground.console").joinpath("static")

    def walk(folder: Traversable, prefix: str) -> Iterator[tuple[str, tuple[bytes, str]]]:
        for entry in folder.iterdir():
            name = f"{prefix}{entry.name}"
            if entry.is_dir():
                yield from walk(entry, f"{name}/")
            elif entry.is_file():
                content_type = mimetypes.guess_type(entry.name)[0] or "application/octet-stream"
                yield name, (entry.read_bytes(), content_type)

    yield from walk(root, "")
