"""The console's message handling, without a socket: broker messages in, page messages out, and
page requests turned into the operator events of docs/mqtt.md.

The server (``server.py``) is wiring around one :class:`ConsoleHub`: every MQTT message goes
through :meth:`ConsoleHub.from_broker`, every WebSocket text frame through
:meth:`ConsoleHub.from_page`, and a page that connects is sent :meth:`ConsoleHub.snapshot`. The
hub keeps the last status and plan of every vehicle (so a page opened late shows at once what the
retained messages say) and a bounded log of events, replies and errors.

The hub judges nothing the agent would judge: an event from the page goes out as the page wrote
it, with the envelope (``v``, a fresh ``id``, ``t``) added, and the agent's reply says whether it
was any good. The hub checks only its own protocol with the page (a JSON object, a known ``op``,
a vehicle id that is one MQTT topic level, an ``event`` object) and answers anything else with a
one-line error, never an exception.

Page messages (server → page), one JSON object per WebSocket frame:

- ``{"kind": "snapshot", "broker": {...}, "vehicles": {VID: {"status", "plan"}}, "log": [...]}``
- ``{"kind": "status" | "plan", "vehicle", "data", "rx_t"}``: a vehicle's retained topics (``data``
  null: the retained message was deleted; without status and plan the vehicle is gone)
- ``{"kind": "event", "vehicle", "data", "ours", "request", "rx_t"}``: an event on the broker
  (``ours``: sent by this console, ``request``: the page request that made it)
- ``{"kind": "reply", "vehicle", "data", "rtt_ms", "rx_t"}``: ``rtt_ms`` is publish → reply as
  measured by this console (events it did not send: null); the agent's own ``handled_ms`` is in
  ``data``
- ``{"kind": "error", "vehicle", "data", "rx_t"}``: the agent's ``errors`` topic, or (with
  ``"source": "console"``) a payload the console could not read
- ``{"kind": "broker", "connected", "error"}``; ``{"kind": "answer", "request", "ok", "error",
  "event_id", "vehicle"}``: the answer to one page request

Page requests (page → server): ``{"op": "send", "request": ANY, "vehicle": VID, "event": {...}}``.
"""

from __future__ import annotations

import collections
import json
import math
import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ConsoleHub", "Outcome", "PageRequestError"]

PAYLOAD_VERSION = 1
LOG_SIZE = 300                  # log entries a page opened late is shown
MAX_PENDING = 1024              # events awaiting a reply whose send time is kept (for rtt_ms)
EXCERPT_CHARS = 200
# One MQTT topic level: no wildcard, no separator, no white space (and the agent's ids are shorter).
_TOPIC_LEVEL = re.compile(r"[^/#+\s]{1,128}")
_SUFFIXES = ("status", "plan", "events/reply", "errors", "events")
_KIND = {"status": "status", "plan": "plan", "events/reply": "reply", "errors": "error", "events": "event"}


class PageRequestError(ValueError):
    """A page request the console cannot act on; the message is one line for the page."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one page request leads to: maybe a message to publish, always an answer to the page.

    ``publish`` is ``(topic, payload)``; the server calls :meth:`ConsoleHub.sending`, publishes it,
    then :meth:`ConsoleHub.sent` (or :meth:`ConsoleHub.not_sent` when the broker refused it).
    """

    answer: dict[str, Any]
    publish: tuple[str, bytes] | None = None
    event: dict[str, Any] | None = None
    vehicle: str | None = None


@dataclass
class _Vehicle:
    status: dict[str, Any] | None = None
    plan: dict[str, Any] | None = None


@dataclass
class ConsoleHub:
    """The console's state and protocol. ``clock`` is wall time (``t``, ``rx_t``), ``monotonic``
    measures round trips; ``new_id`` makes event ids (fresh for every event: QoS 1 redelivers)."""

    prefix: str = "umca"
    clock: Callable[[], float] = field(default=lambda: 0.0)
    monotonic: Callable[[], float] = field(default=lambda: 0.0)
    new_id: Callable[[], str] = field(default=lambda: f"console-{uuid.uuid4().hex}")
    log_size: int = LOG_SIZE
    vehicles: dict[str, _Vehicle] = field(default_factory=dict)
    log: collections.deque[dict[str, Any]] = field(init=False)
    broker: dict[str, Any] = field(default_factory=lambda: {"kind": "broker", "connected": False, "error": None})
    _pending: collections.OrderedDict[str, float] = field(default_factory=collections.OrderedDict)

    def __post_init__(self) -> None:
        self.log = collections.deque(maxlen=self.log_size)

    # --- broker side ------------------------------------------------------------------------------

    def subscriptions(self) -> list[str]:
        """The topics the console reads: every vehicle's retained state, replies, errors, events."""
        return [f"{self.prefix}/+/{suffix}" for suffix in _SUFFIXES]

    def broker_state(self, connected: bool, error: str | None = None) -> dict[str, Any]:
        self.broker = {"kind": "broker", "connected": connected, "error": error}
        return self.broker

    def from_broker(self, topic: str, payload: bytes) -> dict[str, Any] | None:
        """The page message for one MQTT message (None: not a topic of ours, or our own event echoed).

        A payload that is not a JSON object becomes an ``error`` entry naming the topic: a broken
        publisher must show on the page, not break it.
        """
        parsed = self._split(topic)
        if parsed is None:
            return None
        vehicle, suffix = parsed
        kind = _KIND[suffix]
        if not payload and kind in ("status", "plan"):
            return self._cleared(vehicle, kind)
        try:
            data = _strict_json(payload)
        except (ValueError, RecursionError) as exc:
            return self._logged(self._unreadable(vehicle, suffix, payload, f"not JSON: {exc}"))
        if not isinstance(data, dict):
            return self._logged(self._unreadable(vehicle, suffix, payload, "not a JSON object"))
        message: dict[str, Any] = {"kind": kind, "vehicle": vehicle, "data": data, "rx_t": self.clock()}
        if kind == "status":
            self._vehicle(vehicle).status = message
            return message
        if kind == "plan":
            self._vehicle(vehicle).plan = message
            return message
        if kind == "event":
            if data.get("id") in self._pending:
                return None  # ours: logged when it was sent
            message.update(ours=False, request=None)
        elif kind == "reply":
            sent = self._pending.pop(data.get("id"), None) if isinstance(data.get("id"), str) else None
            message["rtt_ms"] = None if sent is None else round((self.monotonic() - sent) * 1e3, 1)
        return self._logged(message)

    def _cleared(self, vehicle: str, kind: str) -> dict[str, Any]:
        """An empty retained payload deletes the retained message: the vehicle (or its plan) is gone
        from the broker, and from the pages once neither its status nor its plan is left."""
        state = self._vehicle(vehicle)
        setattr(state, kind, None)
        if state.status is None and state.plan is None:
            del self.vehicles[vehicle]
        return {"kind": kind, "vehicle": vehicle, "data": None, "rx_t": self.clock()}

    def _split(self, topic: str) -> tuple[str, str] | None:
        head = self.prefix + "/"
        if not topic.startswith(head):
            return None
        vehicle, _, suffix = topic[len(head):].partition("/")
        if not vehicle or suffix not in _KIND:
            return None
        return vehicle, suffix

    def _unreadable(self, vehicle: str, suffix: str, payload: bytes, problem: str) -> dict[str, Any]:
        excerpt = payload[: EXCERPT_CHARS * 4].decode("utf-8", errors="replace")[:EXCERPT_CHARS]
        return {"kind": "error", "vehicle": vehicle, "rx_t": self.clock(),
                "data": {"source": "console", "error": f"{self.prefix}/{vehicle}/{suffix}: payload {problem}",
                         "payload_excerpt": excerpt}}

    # --- page side --------------------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """Everything a page needs when it connects: broker state, each vehicle, the recent log."""
        return {"kind": "snapshot", "broker": self.broker,
                "vehicles": {vid: {"status": v.status, "plan": v.plan} for vid, v in sorted(self.vehicles.items())},
                "log": list(self.log)}

    def from_page(self, text: str | bytes) -> Outcome:
        """Turn one page request into the event to publish, or a one-line error for the page."""
        request_id: Any = None
        try:
            request = _page_request(text)
            request_id = request.get("request")
            vehicle, event = _send_request(request)
        except PageRequestError as exc:
            return Outcome(answer=_answer(request_id, error=str(exc)))
        event_id = self.new_id()
        # The console adds the envelope and nothing else: the agent is the only judge of an event.
        wire = {**event, "v": PAYLOAD_VERSION, "id": event_id, "t": round(self.clock(), 3)}
        try:
            payload = json.dumps(wire, allow_nan=False, separators=(",", ":")).encode()
        except ValueError as exc:  # unreachable from JSON text, but never let it escape
            return Outcome(answer=_answer(request_id, error=f"event: cannot be sent as JSON: {exc}"))
        return Outcome(answer=_answer(request_id, event_id=event_id, vehicle=vehicle),
                       publish=(f"{self.prefix}/{vehicle}/events", payload), event=wire, vehicle=vehicle)

    def sending(self, outcome: Outcome) -> None:
        """``outcome``'s event is about to be published: its round trip starts now."""
        assert outcome.event is not None
        self._pending[outcome.event["id"]] = self.monotonic()
        while len(self._pending) > MAX_PENDING:
            self._pending.popitem(last=False)

    def sent(self, outcome: Outcome) -> dict[str, Any]:
        """``outcome``'s event was published; returns its log entry for the pages."""
        assert outcome.event is not None and outcome.vehicle is not None
        return self._logged({"kind": "event", "vehicle": outcome.vehicle, "data": outcome.event, "ours": True,
                             "request": outcome.answer.get("request"), "rx_t": self.clock()})

    def not_sent(self, outcome: Outcome, reason: str) -> dict[str, Any]:
        """The answer to a request whose event could not be published (broker down)."""
        if outcome.event is not None:
            self._pending.pop(outcome.event["id"], None)
        return _answer(outcome.answer.get("request"), error=f"not sent: {reason}")

    # --- internals --------------------------------------------------------------------------------

    def _vehicle(self, vehicle: str) -> _Vehicle:
        return self.vehicles.setdefault(vehicle, _Vehicle())

    def _logged(self, message: dict[str, Any]) -> dict[str, Any]:
        self.log.append(message)
        return message


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number out of range: {text[:20]}")
    return value


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _strict_json(text: str | bytes) -> Any:
    """JSON as the standard says: no NaN, no Infinity, no 1e400 (the pages are sent strict JSON)."""
    return json.loads(text, parse_float=_finite, parse_constant=_no_constant)


def _page_request(text: str | bytes) -> dict[str, Any]:
    try:
        request = _strict_json(text)
    except (ValueError, RecursionError) as exc:
        raise PageRequestError(f"request is not JSON: {exc}") from None
    if not isinstance(request, dict):
        raise PageRequestError("request is not a JSON object")
    return request


def _send_request(request: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    op = request.get("op")
    if op != "send":
        raise PageRequestError(f"op: unknown operation {_shown(op)} (expected send)")
    vehicle = request.get("vehicle")
    if not isinstance(vehicle, str) or not _TOPIC_LEVEL.fullmatch(vehicle):
        raise PageRequestError(f"vehicle: expected a vehicle id (one MQTT topic level), got {_shown(vehicle)}")
    event = request.get("event")
    if not isinstance(event, dict):
        raise PageRequestError(f"event: expected a JSON object, got {_shown(event)}")
    extra = sorted(set(request) - {"op", "request", "vehicle", "event"})
    if extra:
        raise PageRequestError(f"{extra[0]}: unexpected field in a send request")
    return vehicle, event


def _answer(request: Any, *, error: str | None = None, event_id: str | None = None,
            vehicle: str | None = None) -> dict[str, Any]:
    return {"kind": "answer", "request": request if _plain(request) else None, "ok": error is None,
            "error": error, "event_id": event_id, "vehicle": vehicle}


def _plain(value: Any) -> bool:
    """A request id the page may use to match the answer: a short string or a number."""
    return (isinstance(value, str) and len(value) <= 128) or (
        isinstance(value, int | float) and not isinstance(value, bool))


def _shown(value: Any) -> str:
    """A value as a page would recognise it, short: ``"pause"``, ``42``, ``an object``, ``null``."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "an array"
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
