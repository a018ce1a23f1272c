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

Everything read from the broker is held to the agent's own limits on what it reads
(:mod:`umca.modules.limits`: nesting, strings, numbers) and to sizes per kind of message before it
is kept; what breaks them is logged as unreadable, named, and kept nowhere. Memory is bounded by
the number of vehicles, the size of each retained message and the bytes of the log, whatever the
broker holds. A page may send only to a vehicle id the agent accepts (``[A-Za-z0-9_-]{1,64}``):
it can never make the console publish on a topic the broker would refuse (which would end the
console's session for every page); vehicles under other ids are shown, never sent to.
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

from umca.modules.contract import ERRORS, EVENTS, PAYLOAD_VERSION, PLAN, PREFIX, REPLY, STATUS, SUFFIXES, Topics
from umca.modules.limits import MAX_NESTING, LimitExceeded, check_document, json_nesting_depth

__all__ = ["ConsoleHub", "Outcome", "PageRequestError"]

LOG_SIZE = 300                  # log entries a page opened late is shown
LOG_BYTES = 4 * 1024 * 1024     # ... and their JSON, at most (the oldest go first)
MAX_PENDING = 1024              # events awaiting a reply whose send time is kept (for rtt_ms)
MAX_VEHICLES = 256              # vehicles kept; retained messages of more are logged, not kept
# The largest message of each kind kept (bytes): the agent's status is ~2 KB, a 100-stop plan
# with every leg's path ~150 KB, and the agent refuses events over 64 KiB.
MAX_BYTES = {"status": 64 * 1024, "plan": 1024 * 1024, "event": 64 * 1024, "reply": 64 * 1024,
             "error": 16 * 1024}
EXCERPT_CHARS = 200
# A vehicle id as the agent's configuration takes it (agent/config.py): one topic level by
# construction, printable ASCII, nothing a broker would refuse in a topic.
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_KIND = {STATUS: "status", PLAN: "plan", REPLY: "reply", ERRORS: "error", EVENTS: "event"}  # the page's names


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

    prefix: str = PREFIX
    clock: Callable[[], float] = field(default=lambda: 0.0)
    monotonic: Callable[[], float] = field(default=lambda: 0.0)
    new_id: Callable[[], str] = field(default=lambda: f"console-{uuid.uuid4().hex}")
    log_size: int = LOG_SIZE
    log_bytes: int = LOG_BYTES
    max_vehicles: int = MAX_VEHICLES
    vehicles: dict[str, _Vehicle] = field(default_factory=dict)
    _entries: collections.deque[tuple[dict[str, Any], int]] = field(init=False)  # the log: entry, its JSON size
    broker: dict[str, Any] = field(default_factory=lambda: {"kind": "broker", "connected": False, "error": None})
    _pending: collections.OrderedDict[str, float] = field(default_factory=collections.OrderedDict)
    _logged_bytes: int = 0
    _refused_vehicles: int = 0

    def __post_init__(self) -> None:
        self._entries = collections.deque()

    @property
    def log(self) -> list[dict[str, Any]]:
        """The log a page opened late is shown, oldest first."""
        return [entry for entry, _ in self._entries]

    # --- broker side ------------------------------------------------------------------------------

    def subscriptions(self) -> list[str]:
        """The topics the console reads: every vehicle's retained state, replies, errors, events."""
        return [Topics.every_vehicle(self.prefix, suffix) for suffix in SUFFIXES]

    def broker_state(self, connected: bool, error: str | None = None) -> dict[str, Any]:
        self.broker = {"kind": "broker", "connected": connected, "error": error}
        return self.broker

    def from_broker(self, topic: str, payload: bytes) -> dict[str, Any] | None:
        """The page message for one MQTT message (None: not a topic of ours, or our own event echoed).

        A payload that is not a JSON object becomes an ``error`` entry naming the topic: a broken
        publisher must show on the page, not break it.
        """
        parsed = Topics.split(topic, self.prefix)
        if parsed is None:
            return None
        vehicle, suffix = parsed
        kind = _KIND[suffix]
        if not payload and kind in ("status", "plan"):
            return self._cleared(vehicle, kind) if vehicle in self.vehicles else None
        problem = _unreadable_because(payload, MAX_BYTES[kind])
        if problem is not None:
            return self._logged(self._unreadable(vehicle, suffix, payload, problem))
        data = _strict_json(payload)
        message: dict[str, Any] = {"kind": kind, "vehicle": vehicle, "data": data, "rx_t": self.clock()}
        if kind in ("status", "plan"):
            if vehicle not in self.vehicles and len(self.vehicles) >= self.max_vehicles:
                self._refused_vehicles += 1
                return self._logged(self._unreadable(vehicle, suffix, payload[:0],
                                                     f"one vehicle too many (the console keeps {self.max_vehicles})"))
            setattr(self._vehicle(vehicle), kind, message)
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
                "log": self.log}

    def snapshot_text(self, extra: dict[str, Any] | None = None) -> str:
        """The snapshot as the one JSON frame a page gets, each record serialised on its own: a
        record that cannot be (a bug, whatever a broker held) is left out and named in the log
        that goes with it, never the page's whole snapshot."""
        parts: list[str] = []
        left_out: list[str] = []
        for vid, v in sorted(self.vehicles.items()):
            try:
                parts.append(f"{_dumps(vid)}:{_dumps({'status': v.status, 'plan': v.plan})}")
            except (ValueError, TypeError, RecursionError):
                left_out.append(vid)
        log = []
        for entry, _ in self._entries:
            try:
                log.append(_dumps(entry))
            except (ValueError, TypeError, RecursionError):
                left_out.append(f"a log entry of {_safe_id(str(entry.get('vehicle', '?')))}")
        log += [_dumps({"kind": "error", "vehicle": None, "rx_t": self.clock(),
                        "data": {"source": "console", "error": f"{what}: left out of this page, unreadable"}})
                for what in left_out]
        head = {"kind": "snapshot", "broker": self.broker, **(extra or {})}
        return (_dumps(head)[:-1] + f',"vehicles":{{{",".join(parts)}}},"log":[{",".join(log)}]}}')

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
                       publish=(Topics.for_vehicle(self.prefix, vehicle).events, payload), event=wire,
                       vehicle=vehicle)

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
        """Into the bounded log: at most ``log_size`` entries and ``log_bytes`` of their JSON."""
        size = len(_dumps(message))
        self._entries.append((message, size))
        self._logged_bytes += size
        while len(self._entries) > self.log_size or (self._logged_bytes > self.log_bytes and len(self._entries) > 1):
            _, gone = self._entries.popleft()
            self._logged_bytes -= gone
        return message

    def kept_bytes(self) -> int:
        """The JSON bytes the hub holds (log and retained messages): what its memory follows."""
        retained = sum(len(_dumps(m)) for v in self.vehicles.values() for m in (v.status, v.plan) if m)
        return self._logged_bytes + retained


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _safe_id(text: str) -> str:
    """A vehicle id as a page may show it: printable, short (the page renders it as text)."""
    shown = "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in text[:64])
    return shown + ("…" if len(text) > 64 else "")


def _unreadable_because(payload: bytes, max_bytes: int) -> str | None:
    """Why a payload is not kept (too large, not strict JSON, not an object, beyond the limits), or None."""
    if len(payload) > max_bytes:
        return f"of {len(payload)} bytes, over the {max_bytes} kept for this topic"
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        return f"not UTF-8 (byte {exc.start})"
    if json_nesting_depth(text) > MAX_NESTING:
        return f"nested deeper than {MAX_NESTING} levels"
    try:
        data = _strict_json(text)
    except (ValueError, RecursionError) as exc:
        return f"not JSON: {exc}"
    if not isinstance(data, dict):
        return "not a JSON object"
    try:
        check_document(data)
    except LimitExceeded as exc:
        return f"beyond the limits: {exc}"
    return None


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
    if not isinstance(vehicle, str) or not _VEHICLE_ID.fullmatch(vehicle):
        raise PageRequestError(f"vehicle: expected a vehicle id ([A-Za-z0-9_-], at most 64), got {_shown(vehicle)}")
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
