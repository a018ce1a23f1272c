"""The MQTT link: one aiomqtt client kept connected for as long as the agent runs.

aiomqtt deliberately never reconnects; reconnection is the application's policy, and this is
ours. ``MqttLink`` is an async context manager that owns one ``asyncio.TaskGroup`` with two
tasks: the connection loop (connect, subscribe to the events topic, read messages; after a drop,
back off exponentially from ``reconnect_min_s`` to ``reconnect_max_s`` and start again) and the
outbox pump (publish queued messages whenever connected). A broker that goes away is logged and
reported in :attr:`MqttLink.state`, never raised to the caller: an MQTT outage must not take
flight supervision down with it.

Both directions are bounded queues with a declared overflow policy: the oldest message is
dropped, with a warning and a count. Retained messages (status, plan) describe state, not
history, so only the newest one per topic is kept while disconnected.

The broker publishes the retained last will ``{"v": 1, "state": "offline"}`` on the status topic
if the agent dies without a clean disconnect; on a clean exit the link publishes the same
payload itself before it disconnects (a clean DISCONNECT suppresses the will).
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import socket
import ssl
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import aiomqtt

from umca.agent.config import MqttConfig, TlsConfig
from umca.agent.errors import LinkTimeout
from umca.modules.contract import Topics, offline_payload

__all__ = ["MqttLink", "MqttLinkState", "tls_context"]

_GOODBYE_TIMEOUT_S = 2.0


@dataclass(frozen=True, slots=True)
class MqttLinkState:
    """A snapshot of the link for the status payload and the logs."""

    status: str                 # "connected" | "disconnected"
    since_t: float              # when it entered that status (seconds since the Unix epoch)
    reconnects: int             # successful connections after the first
    last_error: str | None      # why the last connection attempt or connection ended
    queued: int                 # outbound messages waiting for the broker
    dropped_outgoing: int       # outbound messages lost to the queue bound
    dropped_incoming: int       # inbound events lost to the queue bound

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "since_t": self.since_t, "reconnects": self.reconnects,
                "last_error": self.last_error, "queued": self.queued,
                "dropped_outgoing": self.dropped_outgoing, "dropped_incoming": self.dropped_incoming}


@dataclass(frozen=True, slots=True)
class _Outgoing:
    topic: str
    payload: bytes
    qos: int
    retain: bool


class _LateSubackFilter(logging.Filter):
    """aiomqtt logs a SUBACK whose subscribe was cancelled meanwhile (the client stopped, or gave up on
    a slow broker, while subscribing: aiomqtt issue #356) as an error with a KeyError traceback. That
    is the cancellation's echo, not a fault: it becomes one line at debug, without the traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str) and record.msg.startswith("Unexpected message ID") \
                and "on_subscribe" in record.msg:
            record.levelno, record.levelname = logging.DEBUG, "DEBUG"
            record.exc_info, record.exc_text = None, None
        return True


def client_logger(name: str) -> logging.Logger:
    """The logger to give an aiomqtt client (its ``logger=``): ``name``, with the late-SUBACK filter."""
    logger = logging.getLogger(name)
    if not any(isinstance(f, _LateSubackFilter) for f in logger.filters):
        logger.addFilter(_LateSubackFilter())
    return logger


def tls_context(tls: TlsConfig) -> ssl.SSLContext | None:
    """The client's TLS context (None when TLS is off): CA file or the system store, an optional
    client certificate, and with ``insecure`` no certificate or host-name check."""
    if not tls.enabled:
        return None
    context = ssl.create_default_context(cafile=None if tls.ca_file is None else str(tls.ca_file))
    if tls.cert_file is not None and tls.key_file is not None:
        context.load_cert_chain(str(tls.cert_file), str(tls.key_file))
    if tls.insecure:
        context.check_hostname = False
        context.verify_mode = ssl.CERT_NONE
    return context


class MqttLink:
    """The agent's broker connection for one vehicle; reusable, not reentrant.

    Example::

        async with MqttLink(config.mqtt, config.vehicle.id) as link:
            await link.wait_ready(timeout=10)
            async for payload in link.messages():
                ...
                await link.publish("events/reply", reply_payload(...))

    Args:
        config: the ``mqtt`` section of the agent configuration.
        vehicle_id: the vehicle's id in the topics.
        max_queued_outgoing: bound of the outbound queue (oldest dropped beyond it). Retained
            messages (status, plan) go out before the others, so a burst of replies never delays
            the status.
        max_incoming_bytes: bound of the inbound event queue, in payload bytes. The consumer is
            expected to take each event at once (the agent answers or queues it by itself);
            this bound only stops a broker flood from exhausting memory, and events lost to it
            are counted in ``state.dropped_incoming``.
        publish_timeout_s: how long one QoS 1 publish may wait for the broker's PUBACK before it
            is retried on the next connection.
        logger: defaults to ``logging.getLogger("umca.agent.mqtt")``.
        clock: wall-clock time for ``state.since_t`` and the goodbye message.
    """

    def __init__(self, config: MqttConfig, vehicle_id: str, *, max_queued_outgoing: int = 8192,
                 max_incoming_bytes: int = 64 * 1024 * 1024, publish_timeout_s: float = 5.0,
                 logger: logging.Logger | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self._config = config
        self.topics = Topics.for_vehicle(config.prefix, vehicle_id)
        self._base = f"{config.prefix}/{vehicle_id}"
        self._max_outgoing = max_queued_outgoing
        self._publish_timeout_s = publish_timeout_s
        self._log = logger or logging.getLogger("umca.agent.mqtt")
        self._clock = clock

        self._outbox: collections.deque[_Outgoing] = collections.deque()
        self._retained: collections.deque[_Outgoing] = collections.deque()  # sent first
        self._outbox_changed = asyncio.Event()
        self._incoming: asyncio.Queue[bytes] = asyncio.Queue()
        self._incoming_bytes = 0
        self._max_incoming_bytes = max_incoming_bytes
        self._ready = asyncio.Event()
        self._client: aiomqtt.Client | None = None
        self._task_group: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._closing = False

        self._status = "disconnected"
        self._since_t = clock()
        self._connections = 0
        self._last_error: str | None = None
        self._dropped_outgoing = 0
        self._dropped_incoming = 0

    # --- public surface -------------------------------------------------------------------------

    @property
    def state(self) -> MqttLinkState:
        return MqttLinkState(
            status=self._status, since_t=self._since_t, reconnects=max(0, self._connections - 1),
            last_error=self._last_error, queued=len(self._outbox) + len(self._retained),
            dropped_outgoing=self._dropped_outgoing, dropped_incoming=self._dropped_incoming)

    @property
    def is_ready(self) -> bool:
        """Connected and subscribed to the events topic."""
        return self._ready.is_set()

    async def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until connected and subscribed; raises LinkTimeout after ``timeout`` seconds."""
        try:
            async with asyncio.timeout(timeout):
                await self._ready.wait()
        except TimeoutError:
            raise LinkTimeout(f"MQTT broker {self._config.host}:{self._config.port} not reachable "
                              f"within {timeout:g} s (last error: {self._last_error})") from None

    async def messages(self) -> AsyncIterator[bytes]:
        """Inbound event payloads from ``{prefix}/VID/events``, across reconnections."""
        while True:
            payload = await self._incoming.get()
            self._incoming_bytes -= len(payload)
            yield payload

    async def publish(self, topic_suffix: str, payload: dict[str, Any], qos: int = 1,
                      retain: bool = False) -> None:
        """Queue ``payload`` (as compact JSON) for ``{prefix}/VID/{topic_suffix}``; never blocks on
        the broker. While disconnected it waits in the outbox; a retained message replaces any
        queued one for the same topic.

        Raises:
            ValueError: the payload is not JSON-serialisable (NaN included): a bug in the caller.
        """
        data = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
        self._enqueue(_Outgoing(f"{self._base}/{topic_suffix}", data, qos, retain))

    # --- lifecycle ------------------------------------------------------------------------------

    async def __aenter__(self) -> MqttLink:
        if self._task_group is not None:
            raise RuntimeError("MqttLink is reusable, but not reentrant")
        self._closing = False
        self._task_group = asyncio.TaskGroup()
        await self._task_group.__aenter__()
        self._tasks = [
            self._task_group.create_task(self._connection_loop(), name="mqtt-connection"),
            self._task_group.create_task(self._outbox_pump(), name="mqtt-outbox"),
        ]
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> bool | None:
        task_group, self._task_group = self._task_group, None
        assert task_group is not None, "__aexit__ without __aenter__"
        self._closing = True
        try:
            await self._say_goodbye()
        finally:
            for task in self._tasks:
                task.cancel()
            self._tasks = []
            result = await task_group.__aexit__(exc_type, exc, tb)
        return result

    async def _say_goodbye(self) -> None:
        """Flush what is queued, then publish the retained offline status ourselves."""
        if not self._ready.is_set():
            return
        try:
            async with asyncio.timeout(_GOODBYE_TIMEOUT_S):
                while (self._outbox or self._retained) and self._ready.is_set():
                    await asyncio.sleep(0.01)
                self._tasks[1].cancel()  # the pump: nothing may overwrite the offline status now
                client = self._client
                if client is not None:
                    goodbye = json.dumps(offline_payload(t=self._clock())).encode()
                    await client.publish(self.topics.status, goodbye, qos=1, retain=True)
        except (TimeoutError, aiomqtt.MqttError) as exc:
            self._log.warning("could not publish the offline status on exit: %s", exc or "timeout")
        if self._outbox or self._retained:
            self._log.warning("exiting with %d unsent MQTT messages", len(self._outbox) + len(self._retained))

    # --- internals ------------------------------------------------------------------------------

    def _make_client(self) -> aiomqtt.Client:
        cfg = self._config
        will = aiomqtt.Will(self.topics.status, json.dumps(offline_payload()), qos=1, retain=True)
        return aiomqtt.Client(
            cfg.host, cfg.port, username=cfg.username, password=cfg.password,
            identifier=cfg.client_id, will=will, keepalive=cfg.keepalive_s, clean_session=True,
            tls_context=tls_context(cfg.tls), tls_insecure=True if cfg.tls.insecure else None,
            timeout=10.0, logger=client_logger("umca.agent.mqtt.client"),
            # Replies are small and latency matters: do not let Nagle hold them for an ACK.
            socket_options=((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),))

    async def _connection_loop(self) -> None:
        cfg = self._config
        delay = cfg.reconnect_min_s
        while True:
            client = self._make_client()
            try:
                async with client:
                    await client.subscribe(self.topics.events, qos=1)
                    self._connected(client)
                    delay = cfg.reconnect_min_s
                    async for message in client.messages:
                        self._receive(message)
            except aiomqtt.MqttError as exc:
                self._disconnected(str(exc) or type(exc).__name__)
            finally:
                self._client = None
                self._ready.clear()
            self._log.info("MQTT reconnecting to %s:%d in %.1f s", cfg.host, cfg.port, delay)
            await asyncio.sleep(delay)
            delay = min(delay * 2, cfg.reconnect_max_s)

    def _connected(self, client: aiomqtt.Client) -> None:
        self._client = client
        self._connections += 1
        self._status, self._since_t = "connected", self._clock()
        self._ready.set()
        if self._connections == 1:
            self._log.info("MQTT connected to %s:%d as %s, subscribed to %s", self._config.host,
                           self._config.port, self._config.client_id, self.topics.events)
        else:
            self._log.warning("MQTT reconnected to %s:%d (reconnect #%d, %d messages queued)",
                              self._config.host, self._config.port, self._connections - 1,
                              len(self._outbox) + len(self._retained))

    def _disconnected(self, reason: str) -> None:
        was_connected = self._status == "connected"
        self._last_error = reason
        self._status, self._since_t = "disconnected", self._clock()
        if was_connected:
            self._log.warning("MQTT connection to %s:%d lost: %s", self._config.host,
                              self._config.port, reason)
        else:
            self._log.warning("MQTT cannot connect to %s:%d: %s", self._config.host,
                              self._config.port, reason)

    def _receive(self, message: aiomqtt.Message) -> None:
        if not message.topic.matches(self.topics.events):
            return
        payload = message.payload
        data = payload if isinstance(payload, bytes | bytearray) else str(payload or "").encode()
        if self._incoming_bytes + len(data) > self._max_incoming_bytes:
            self._dropped_incoming += 1
            self._log.warning("inbound event queue over %d bytes: event of %d bytes dropped unread",
                              self._max_incoming_bytes, len(data))
            return
        self._incoming_bytes += len(data)
        self._incoming.put_nowait(bytes(data))

    def _enqueue(self, item: _Outgoing) -> None:
        if self._closing:
            self._log.warning("MQTT link closing: not publishing to %s", item.topic)
            return
        if item.retain:
            # Only the latest retained message of a topic matters; it jumps the other messages.
            stale = [queued for queued in self._retained if queued.topic == item.topic]
            for queued in stale:
                self._retained.remove(queued)
            self._retained.append(item)
        else:
            if len(self._outbox) + len(self._retained) >= self._max_outgoing:
                dropped = self._outbox.popleft() if self._outbox else self._retained.popleft()
                self._dropped_outgoing += 1
                self._log.warning("MQTT outbox full (%d): dropped the oldest message, for %s",
                                  self._max_outgoing, dropped.topic)
            self._outbox.append(item)
        self._outbox_changed.set()

    async def _outbox_pump(self) -> None:
        while True:
            if not self._outbox and not self._retained:
                self._outbox_changed.clear()
                await self._outbox_changed.wait()
                continue
            await self._ready.wait()
            if not self._outbox and not self._retained:
                continue
            queue = self._retained if self._retained else self._outbox
            client, item = self._client, queue[0]
            if client is None:
                continue
            try:
                await client.publish(item.topic, item.payload, qos=item.qos, retain=item.retain,
                                     timeout=self._publish_timeout_s)
            except aiomqtt.MqttError as exc:
                # The connection loop sees the drop too; keep the message for the next connection.
                self._log.debug("publish to %s failed (%s); will retry", item.topic, exc)
                await asyncio.sleep(min(1.0, self._config.reconnect_min_s))
                continue
            if queue and queue[0] is item:
                queue.popleft()
