"""MQTT brokers for tests and the demo: a real mosquitto on loopback, or amqtt in-process.

``mosquitto_broker()`` is what the tests use: the same broker as on a deployed vehicle,
started on a free loopback port with a throw-away configuration. ``MosquittoBroker`` is the
same thing as an object that can be stopped and started again on the same port, for tests
that take the broker away mid-flight. ``embedded_broker()`` runs amqtt inside the current event
loop, for ``umca demo`` on machines without mosquitto.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import pwd
import shutil
import socket
import tempfile
from collections.abc import AsyncIterator
from pathlib import Path

__all__ = ["BrokerError", "MosquittoBroker", "embedded_broker", "find_mosquitto", "free_port",
           "mosquitto_broker"]

LOOPBACK = "127.0.0.1"
_START_TIMEOUT_S = 10.0
_log = logging.getLogger(__name__)


class BrokerError(RuntimeError):
    """The broker could not be found or did not start (the message carries its log's tail)."""


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that was free a moment ago (the kernel's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def find_mosquitto() -> str | None:
    """``/usr/sbin/mosquitto`` (Debian puts it outside a user's PATH) or ``mosquitto`` on PATH."""
    if os.access("/usr/sbin/mosquitto", os.X_OK):
        return "/usr/sbin/mosquitto"
    return shutil.which("mosquitto")


async def _wait_accepting(host: str, port: int, process: asyncio.subprocess.Process,
                          timeout_s: float) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        try:
            _, writer = await asyncio.open_connection(host, port)
        except OSError:
            if process.returncode is not None:
                raise BrokerError(f"broker exited with code {process.returncode}") from None
            if loop.time() > deadline:
                raise BrokerError(f"broker not accepting on {host}:{port} after {timeout_s:g} s") \
                    from None
            await asyncio.sleep(0.02)
            continue
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()
        return


class MosquittoBroker:
    """A mosquitto process on ``127.0.0.1:port`` with its own temporary directory.

    Args:
        port: the port, or None for a free one (kept across ``stop``/``start``).
        config_extra: lines appended to the generated ``mosquitto.conf`` (e.g. ``persistence
            true``, ``password_file ...``); ``{dir}`` is replaced by the temporary directory.
        allow_anonymous: written as ``allow_anonymous``.
    """

    def __init__(self, port: int | None = None, *, config_extra: str = "",
                 allow_anonymous: bool = True) -> None:
        executable = find_mosquitto()
        if executable is None:
            raise BrokerError("mosquitto not found: apt-get install mosquitto (make test does it)")
        self.executable = executable
        self.host = LOOPBACK
        self.port = port if port is not None else free_port()
        self._dir = Path(tempfile.mkdtemp(prefix="umca-mosquitto-"))
        self.config_file = self._dir / "mosquitto.conf"
        self.log_file = self._dir / "mosquitto.log"
        extra = config_extra.replace("{dir}", str(self._dir))
        self.config_file.write_text(
            f"listener {self.port} {self.host}\n"
            # mosquitto started as root would switch to the 'mosquitto' user and lose access
            # to the private temporary directory; stay whoever started it.
            f"user {pwd.getpwuid(os.geteuid()).pw_name}\n"
            f"allow_anonymous {'true' if allow_anonymous else 'false'}\n"
            # Small control messages should not wait for a delayed ACK (Nagle).
            "set_tcp_nodelay true\n"
            # mosquitto queues at most 1000 QoS 1 messages per client by default and drops the
            # rest unseen: an event flood would lose events before the agent could answer them.
            "max_queued_messages 100000\n"
            f"persistence_location {self._dir}/\n"
            f"log_dest file {self.log_file}\n"
            "log_type error\nlog_type warning\nlog_type notice\nlog_type information\n"
            f"{extra}\n")
        self._process: asyncio.subprocess.Process | None = None

    @property
    def directory(self) -> Path:
        return self._dir

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.returncode is None

    async def start(self) -> None:
        """Start mosquitto and return once it accepts TCP connections."""
        if self.running:
            return
        self._process = await asyncio.create_subprocess_exec(
            self.executable, "-c", str(self.config_file),
            stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.DEVNULL)
        try:
            await _wait_accepting(self.host, self.port, self._process, _START_TIMEOUT_S)
        except BrokerError as exc:
            await self.stop()
            raise BrokerError(f"{exc}; log: {self.log_tail()}") from None
        _log.debug("mosquitto %d listening on %s:%d", self._process.pid, self.host, self.port)

    async def stop(self) -> None:
        """SIGTERM (mosquitto saves its persistence file), SIGKILL after 5 s."""
        process, self._process = self._process, None
        if process is None or process.returncode is not None:
            return
        process.terminate()
        try:
            async with asyncio.timeout(5):
                await process.wait()
        except TimeoutError:
            process.kill()
            await process.wait()

    async def restart(self) -> None:
        await self.stop()
        await self.start()

    def log_tail(self, lines: int = 10) -> str:
        try:
            return " | ".join(self.log_file.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def cleanup(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)

    async def __aenter__(self) -> MosquittoBroker:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()
        self.cleanup()


@contextlib.asynccontextmanager
async def mosquitto_broker(port: int | None = None, *, config_extra: str = "",
                           allow_anonymous: bool = True) -> AsyncIterator[tuple[str, int]]:
    """Run mosquitto on loopback for the duration of the block; yields ``(host, port)``."""
    async with MosquittoBroker(port, config_extra=config_extra,
                               allow_anonymous=allow_anonymous) as broker:
        yield broker.host, broker.port


@contextlib.asynccontextmanager
async def embedded_broker(port: int | None = None, host: str = LOOPBACK,
                          ) -> AsyncIterator[tuple[str, int]]:
    """Run an anonymous amqtt broker inside this event loop; yields ``(host, port)``.

    Good enough for the demo (QoS 1, retained messages, last will); deployments and the test
    suite use mosquitto.
    """
    from amqtt.broker import Broker  # imported here: only the demo needs it

    port = port if port is not None else free_port(host)
    broker = Broker({
        "listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    })
    await broker.start()  # returns once the listener is bound
    try:
        yield host, port
    finally:
        await broker.shutdown()
