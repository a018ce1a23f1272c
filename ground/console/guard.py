"""What keeps the console up on an open network: a failure budget for its password, and a bound on
connections that have not yet sent a whole request.

:class:`LoginGuard` counts wrong passwords, from the login form and HTTP basic authentication
alike, per client address and over all clients. A client past its budget is locked out for a
while (doubling each time, up to a ceiling) and gets ``429`` with ``Retry-After`` before any
password is compared; past the global budget, every client is, so that guesses spread over many
addresses fare no better. The budget is reserved before the comparison, so a burst of attempts
sent at once counts in full.

:class:`ConnectionGuard` wraps the server's protocol factory. It keeps the number of open
connections below ``limit`` (below the process's file limit, so that the console can always
answer); when full, a new connection evicts the oldest one still waiting for its request's headers
(a real browser sends them at once; a slowloris never does), and a connection that has not sent
its headers within ``header_timeout_s`` (or since its last response, kept alive) is closed.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import resource
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ConnectionGuard", "LoginGuard", "connection_limit"]

CLIENT_FAILURES = 5          # wrong passwords a client may give in CLIENT_WINDOW_S ...
CLIENT_WINDOW_S = 600.0
LOCKOUT_S = 60.0             # ... then it is locked out this long, doubled at each lockout ...
LOCKOUT_MAX_S = 900.0        # ... up to this
GLOBAL_FAILURES = 50         # wrong passwords from all clients in CLIENT_WINDOW_S, then all are locked out
GLOBAL_LOCKOUT_S = 60.0
MAX_CLIENTS_TRACKED = 10_000  # client addresses remembered (the oldest forgotten first)


@dataclass
class _Client:
    failures: collections.deque[float] = field(default_factory=collections.deque)
    locked_until: float = 0.0
    lockouts: int = 0


@dataclass
class LoginGuard:
    """The password's failure budget. ``clock`` is monotonic seconds."""

    clock: Callable[[], float]
    clients: collections.OrderedDict[str, _Client] = field(default_factory=collections.OrderedDict)
    failures: collections.deque[float] = field(default_factory=collections.deque)
    global_locked_until: float = 0.0

    def retry_after(self, client: str) -> float:
        """Seconds until ``client`` may try a password again (0: now)."""
        now = self.clock()
        record = self.clients.get(client)
        locked = record.locked_until if record is not None else 0.0
        return max(0.0, locked - now, self.global_locked_until - now)

    def reserve(self, client: str) -> float:
        """Before comparing a password: 0 if ``client`` may try now (the attempt is counted as a
        failure until :meth:`succeeded` says otherwise), else the seconds to wait."""
        wait = self.retry_after(client)
        if wait > 0:
            return wait
        self._fail(client)
        return 0.0

    def succeeded(self, client: str) -> None:
        """The password was right: the client's reserved failure and record are forgotten."""
        record = self.clients.pop(client, None)
        if record is not None and record.failures:
            record.failures.pop()
        if self.failures:
            self.failures.pop()

    def _fail(self, client: str) -> None:
        now = self.clock()
        record = self.clients.pop(client, None) or _Client()
        self.clients[client] = record
        while len(self.clients) > MAX_CLIENTS_TRACKED:
            self.clients.popitem(last=False)
        _forget_before(record.failures, now - CLIENT_WINDOW_S)
        record.failures.append(now)
        if len(record.failures) >= CLIENT_FAILURES:
            record.locked_until = now + min(LOCKOUT_MAX_S, LOCKOUT_S * 2 ** record.lockouts)
            record.lockouts += 1
            record.failures.clear()
        _forget_before(self.failures, now - CLIENT_WINDOW_S)
        self.failures.append(now)
        if len(self.failures) >= GLOBAL_FAILURES:
            self.global_locked_until = now + GLOBAL_LOCKOUT_S
            self.failures.clear()

    @staticmethod
    def guesses_per_hour() -> float:
        """The most wrong passwords one client gets through in an hour (the docs' figure)."""
        spent, t, lockouts, tries = 0.0, 0.0, 0, 0
        while t < 3600.0:
            tries += CLIENT_FAILURES
            t += min(LOCKOUT_MAX_S, LOCKOUT_S * 2 ** lockouts)
            lockouts += 1
            spent = t
        return tries * 3600.0 / spent if spent else math.inf


def _forget_before(times: collections.deque[float], horizon: float) -> None:
    while times and times[0] < horizon:
        times.popleft()


def connection_limit(reserve: int = 64, cap: int = 512) -> int:
    """Open connections allowed: below the soft file limit by ``reserve`` (files, the broker, logs)."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return cap
    return max(8, min(cap, soft - reserve))


class _Guarded(asyncio.Protocol):
    """A connection as the guard sees it: every call goes on to aiohttp's own protocol."""

    def __init__(self, guard: ConnectionGuard, inner: asyncio.Protocol) -> None:
        self.guard, self.inner = guard, inner
        self.transport: asyncio.BaseTransport | None = None
        self.waiting_since: float | None = None  # waiting for a request's headers since (None: busy)
        self.upgraded = False

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport
        self.waiting_since = self.guard.clock()
        self.guard.opened(self)
        self.inner.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        self.inner.data_received(data)

    def eof_received(self) -> bool | None:
        return self.inner.eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        self.guard.closed(self)
        self.inner.connection_lost(exc)

    def pause_writing(self) -> None:
        self.inner.pause_writing()

    def resume_writing(self) -> None:
        self.inner.resume_writing()

    def __getattr__(self, name: str) -> Any:  # aiohttp may ask its protocol for more
        return getattr(self.inner, name)


@dataclass
class ConnectionGuard:
    """Wraps a protocol factory (aiohttp's ``web.Server``); see the module docstring."""

    factory: Callable[[], asyncio.Protocol]
    limit: int
    header_timeout_s: float
    clock: Callable[[], float]
    open: dict[int, _Guarded] = field(default_factory=dict)  # id(transport) -> connection
    evicted: int = 0
    timed_out: int = 0

    def __call__(self) -> asyncio.Protocol:
        return _Guarded(self, self.factory())

    def opened(self, conn: _Guarded) -> None:
        assert conn.transport is not None
        while len(self.open) >= self.limit:
            waiting = [c for c in self.open.values() if c.waiting_since is not None and not c.upgraded]
            victim = min(waiting, key=lambda c: c.waiting_since or 0.0, default=None)
            if victim is None:
                conn.transport.close()  # every slot is a page at work: this one waits for a free one
                return
            self.evicted += 1
            self._drop(victim)
        self.open[id(conn.transport)] = conn

    def closed(self, conn: _Guarded) -> None:
        if conn.transport is not None:
            self.open.pop(id(conn.transport), None)

    def request_started(self, transport: object | None) -> None:
        conn = self.open.get(id(transport)) if transport is not None else None
        if conn is not None:
            conn.waiting_since = None

    def request_done(self, transport: object | None) -> None:
        conn = self.open.get(id(transport)) if transport is not None else None
        if conn is not None and not conn.upgraded:
            conn.waiting_since = self.clock()  # kept alive: the next request's headers are due

    def upgraded(self, transport: object | None) -> None:
        conn = self.open.get(id(transport)) if transport is not None else None
        if conn is not None:
            conn.upgraded, conn.waiting_since = True, None

    def sweep(self) -> None:
        """Close every connection that has waited for its headers longer than the timeout."""
        horizon = self.clock() - self.header_timeout_s
        for conn in [c for c in self.open.values() if c.waiting_since is not None and c.waiting_since < horizon]:
            self.timed_out += 1
            self._drop(conn)

    def _drop(self, conn: _Guarded) -> None:
        if conn.transport is not None:
            self.open.pop(id(conn.transport), None)
            with contextlib.suppress(Exception):
                conn.transport.abort()  # type: ignore[attr-defined]
