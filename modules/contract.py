"""The MQTT contract, version 1: topics, inbound operator events, results and the payloads the agent
publishes. The one place it is declared: the agent, the console, ``umca inject``, the simulator's
harnesses, the benchmarks and the tests import it (``tests/test_contract.py`` greps for a second
declaration of a topic or the version).

Topics, under a configurable prefix (default ``umca``) and the vehicle id ``VID``:

=============================  ====  ========  ==================================================
topic                          dir   QoS/ret.  payload
=============================  ====  ========  ==================================================
``{prefix}/VID/events``        in    1         an event: ``{"v": 1, "id", "type", ...}``
``{prefix}/VID/events/reply``  out   1         one reply per event, correlated by ``id``
``{prefix}/VID/errors``        out   1         payloads too broken to carry an id
``{prefix}/VID/status``        out   1, ret.   ~1 Hz while online; last will ``state: offline``
``{prefix}/VID/plan``          out   1, ret.   the current plan, whenever it changes
=============================  ====  ========  ==================================================

``parse_event`` turns a payload into one of the typed, frozen event classes below or raises
:class:`EventError`; target and zone entries are held to the mission file's own
rules (:mod:`umca.modules.mission_schema`), so an event can never carry what a file could not.
``config/schemas/events.v1.json`` is the same contract as a JSON Schema, for other tools.
The outbound builders are pure: they take the time ``t`` (seconds since the Unix epoch) from
the caller and return plain dicts ready for ``json.dumps``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar, TypeAlias

from umca.modules.geodesy import LocalFrame
from umca.modules.limits import (
    MAX_EVENT_ID_CHARS,
    LimitExceeded,
    check_document,
    load_json,
    one_line,
    scan_top_level_id,
    shown,
)
from umca.modules.mission import Area, GeoPoint, MissionSpec, NoFlyZone, Point, Target
from umca.modules.mission_schema import MissionError, parse_area, parse_mission, parse_target, parse_zone

__all__ = [
    "ERRORS",
    "EVENTS",
    "EVENT_TYPES",
    "PAYLOAD_VERSION",
    "PLAN",
    "PREFIX",
    "REPLY",
    "SAFETY_EVENT_TYPES",
    "STATUS",
    "SUFFIXES",
    "AddArea",
    "AddNoFlyZone",
    "AddTarget",
    "Event",
    "EventError",
    "Pause",
    "RemoveNoFlyZone",
    "RemoveTarget",
    "ReplyResult",
    "Result",
    "Resume",
    "ReturnHome",
    "SetPriority",
    "StartMission",
    "Topics",
    "envelope",
    "error_payload",
    "event_to_dict",
    "offline_payload",
    "parse_event",
    "peek_envelope",
    "plan_payload",
    "reply_payload",
    "resolve_in_frame",
    "status_payload",
    "validate_event",
]

PAYLOAD_VERSION = 1
MAX_ID_CHARS = MAX_EVENT_ID_CHARS
EXCERPT_CHARS = 200
PRIORITY_RANGE = (-1000, 1000)  # the mission file's range for targets[].priority

PREFIX = "umca"  # the default topic prefix (``mqtt.prefix``)
# Topic suffixes below {prefix}/{vehicle id}/
EVENTS = "events"
REPLY = "events/reply"
ERRORS = "errors"
STATUS = "status"
PLAN = "plan"
SUFFIXES = (STATUS, PLAN, REPLY, ERRORS, EVENTS)  # longest match first: "events/reply" before "events"


@dataclass(frozen=True, slots=True)
class Topics:
    """The full topic names for one vehicle."""

    events: str
    reply: str
    errors: str
    status: str
    plan: str

    @classmethod
    def for_vehicle(cls, prefix: str, vehicle_id: str) -> Topics:
        base = f"{prefix}/{vehicle_id}"
        return cls(events=f"{base}/{EVENTS}", reply=f"{base}/{REPLY}", errors=f"{base}/{ERRORS}",
                   status=f"{base}/{STATUS}", plan=f"{base}/{PLAN}")

    @staticmethod
    def every_vehicle(prefix: str, suffix: str) -> str:
        """The subscription to ``suffix`` of every vehicle under ``prefix`` (``umca/+/status``)."""
        return f"{prefix}/+/{suffix}"

    @staticmethod
    def split(topic: str, prefix: str) -> tuple[str, str] | None:
        """``(vehicle id, suffix)`` of a topic of this contract under ``prefix``, else None."""
        head = f"{prefix}/"
        if not topic.startswith(head):
            return None
        vehicle, sep, suffix = topic[len(head):].partition("/")
        return (vehicle, suffix) if sep and vehicle and suffix in SUFFIXES else None


class EventError(ValueError):
    """An inbound event that cannot be accepted.

    ``event_id`` is the event's id when it could be read from the payload, so the rejection can
    be sent as a reply the operator can correlate; it is None when the payload was too broken to
    carry one, and the rejection then goes to the errors topic instead.
    """

    def __init__(self, event_id: str | None, reason: str) -> None:
        self.event_id = event_id
        self.reason = one_line(reason)  # it quotes the payload: one printable line, whatever that held
        super().__init__(reason if event_id is None else f"event {event_id}: {reason}")


class Result(enum.StrEnum):
    """What became of an event: the ``result`` of its reply (docs/mqtt.md)."""

    REPLANNED = "replanned"                        # new plan uploaded, every target kept
    REPLANNED_WITH_DROPS = "replanned_with_drops"  # new plan uploaded; ``dropped`` names the rest
    ACCEPTED = "accepted"                          # done without a new plan (pause, resume, ...)
    REJECTED = "rejected"                          # not acted on: the event is invalid or unsafe
    FAILED = "failed"                              # valid, but carrying it out failed (``reason``)


# --- inbound events -------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class StartMission:
    """Plan and fly this mission, replacing any current one (``mission``: the file schema)."""

    type: ClassVar[str] = "start_mission"
    id: str
    mission: MissionSpec
    entry: Mapping[str, Any] = field(repr=False, compare=False)
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class AddTarget:
    """Add one target (an entry of the mission file's ``targets``) to the current mission."""

    type: ClassVar[str] = "add_target"
    id: str
    target: Target
    entry: Mapping[str, Any] = field(repr=False, compare=False)
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class AddArea:
    """Add one area (an entry of the mission file's ``areas``: survey, search or corridor)."""

    type: ClassVar[str] = "add_area"
    id: str
    area: Area
    entry: Mapping[str, Any] = field(repr=False, compare=False)
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class RemoveTarget:
    type: ClassVar[str] = "remove_target"
    id: str
    target_id: str
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class AddNoFlyZone:
    """Add one zone (an entry of the mission file's ``no_fly_zones``); the route must avoid it."""

    type: ClassVar[str] = "add_no_fly_zone"
    id: str
    zone: NoFlyZone
    entry: Mapping[str, Any] = field(repr=False, compare=False)
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class RemoveNoFlyZone:
    type: ClassVar[str] = "remove_no_fly_zone"
    id: str
    zone_id: str
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class SetPriority:
    """New priorities for named targets (higher first); targets not named keep theirs."""

    type: ClassVar[str] = "set_priority"
    id: str
    priorities: Mapping[str, int]
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class Pause:
    """Hold position; the mission stays loaded and ``resume`` continues it."""

    type: ClassVar[str] = "pause"
    id: str
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class Resume:
    type: ClassVar[str] = "resume"
    id: str
    sent_t: float | None = None


@dataclass(frozen=True, slots=True)
class ReturnHome:
    type: ClassVar[str] = "return_home"
    id: str
    sent_t: float | None = None


Event: TypeAlias = (StartMission | AddTarget | RemoveTarget | AddNoFlyZone | RemoveNoFlyZone
                    | SetPriority | Pause | Resume | ReturnHome | AddArea)

_EVENT_CLASSES: dict[str, type] = {cls.type: cls for cls in (
    StartMission, AddTarget, RemoveTarget, AddNoFlyZone, RemoveNoFlyZone, SetPriority,
    Pause, Resume, ReturnHome, AddArea)}
EVENT_TYPES = tuple(_EVENT_CLASSES)
SAFETY_EVENT_TYPES = frozenset({Pause.type, Resume.type, ReturnHome.type})  # their own lane, never refused

_ENVELOPE = frozenset({"v", "id", "type", "t"})
_BODY_FIELDS: dict[str, frozenset[str]] = {
    "start_mission": frozenset({"mission"}),
    "add_target": frozenset({"target"}),
    "remove_target": frozenset({"target_id"}),
    "add_no_fly_zone": frozenset({"zone"}),
    "remove_no_fly_zone": frozenset({"zone_id"}),
    "set_priority": frozenset({"priorities"}),
    "add_area": frozenset({"area"}),
    "pause": frozenset(),
    "resume": frozenset(),
    "return_home": frozenset(),
}


class _NoFrame:
    """Stands in for the mission frame before a mission exists: any lat/lon conversion fails.

    ``parse_event`` finds geodetic positions before parsing, so this is a guard against a
    position form it did not anticipate, never a silent conversion about a wrong origin.
    """

    def to_local(self, lat_deg: float, lon_deg: float) -> Point:
        raise MissionError("", "a lat/lon position needs the mission's frame: no mission loaded")


def _decode(payload: bytes, max_bytes: int) -> dict[str, Any]:
    if len(payload) > max_bytes:
        raise EventError(None, f"payload too large: {len(payload)} bytes > {max_bytes}")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise EventError(None, f"payload is not UTF-8: {exc.reason} at byte {exc.start}") from None
    try:
        data = load_json(text)
    except LimitExceeded as exc:
        raise EventError(_scanned_id(text), f"payload refused: {exc}") from None
    except ValueError as exc:
        raise EventError(_scanned_id(text), f"payload is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise EventError(None, f"payload is not a JSON object but {_json_type(data)}")
    event_id = _readable_id(data)
    try:
        check_document(data)
    except LimitExceeded as exc:
        raise EventError(event_id, str(exc)) from None
    return data


def _scanned_id(text: str) -> str | None:
    """The top-level id of a payload that cannot be decoded in full (too deep, broken further on),
    read by a bounded scan: the operator who sent it gets a reply, not silence."""
    return _readable_id({"id": scan_top_level_id(text)})


def _readable_id(data: Mapping[str, Any]) -> str | None:
    """The event's id if it is one we can reply under (a short, valid string), else None."""
    raw = data.get("id")
    if not isinstance(raw, str) or not raw.strip() or len(raw) > MAX_ID_CHARS or not raw.isprintable():
        return None
    try:
        raw.encode("utf-8")
    except UnicodeEncodeError:
        return None
    return raw


def _json_type(value: Any) -> str:
    names = {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
             int: "a number", float: "a number", type(None): "null"}
    return names.get(type(value), type(value).__name__)


def _string_id(value: Any, field_name: str, event_id: str | None, limit: int = 64) -> str:
    if not isinstance(value, str) or not value.strip():
        raise EventError(event_id, f"{field_name}: expected a non-empty string, got {_json_type(value)}")
    if len(value) > limit:
        raise EventError(event_id, f"{field_name}: longer than {limit} characters")
    if not value.isprintable():
        raise EventError(event_id, f"{field_name}: contains control characters")
    return value


def _first_geodetic(entry: Any, kind: str) -> str | None:
    """The field of the first {lat, lon} position in a target, zone or area entry, if any."""
    if not isinstance(entry, Mapping):
        return None
    if kind == "target":
        return "target.at" if isinstance(entry.get("at"), Mapping) else None
    if kind == "area":
        return _first_geodetic_in(entry, "area")
    polygon = entry.get("polygon")
    if isinstance(polygon, list):
        for i, vertex in enumerate(polygon):
            if isinstance(vertex, Mapping):
                return f"zone.polygon[{i}]"
    return None


def _first_geodetic_in(value: Any, where: str) -> str | None:
    """The first {lat, lon} mapping anywhere in ``value`` (an area's datum, polygon, holes, line)."""
    if isinstance(value, Mapping):
        if "lat" in value or "lon" in value:
            return where
        return next((f for k, v in value.items() if (f := _first_geodetic_in(v, f"{where}.{k}"))), None)
    if isinstance(value, list):
        return next((f for i, v in enumerate(value) if (f := _first_geodetic_in(v, f"{where}[{i}]"))), None)
    return None


def _entry(data: Mapping[str, Any], key: str, event_id: str) -> Mapping[str, Any]:
    value = data[key]
    if not isinstance(value, dict):
        raise EventError(event_id, f"{key}: expected an object, got {_json_type(value)}")
    return MappingProxyType(value)


def _priorities(value: Any, event_id: str) -> Mapping[str, int]:
    if not isinstance(value, dict) or not value:
        raise EventError(event_id, "priorities: expected a non-empty object {target id: integer}")
    low, high = PRIORITY_RANGE
    for target_id, priority in value.items():
        _string_id(target_id, "priorities", event_id)
        if isinstance(priority, bool) or not isinstance(priority, int) or not low <= priority <= high:
            raise EventError(event_id, f"priorities.{target_id}: expected an integer in "
                                       f"{low}..{high}, got {shown(priority)}")
    return MappingProxyType(dict(value))


def _build(kind: str, event_id: str, data: Mapping[str, Any], frame: LocalFrame | None,
           sent_t: float | None) -> Event:
    try:
        if kind == "start_mission":
            mission = _entry(data, "mission", event_id)
            return StartMission(event_id, _prefixed(parse_mission, mission, "mission"),
                                mission, sent_t)
        if kind in ("add_target", "add_no_fly_zone", "add_area"):
            key = {"add_target": "target", "add_no_fly_zone": "zone", "add_area": "area"}[kind]
            entry = _entry(data, key, event_id)
            geodetic = _first_geodetic(entry, key)
            if frame is None and geodetic is not None:
                raise EventError(event_id, f"{geodetic}: a lat/lon position needs the mission's "
                                           f"frame, and no mission is loaded")
            use_frame: Any = frame if frame is not None else _NoFrame()
            if kind == "add_target":
                return AddTarget(event_id, parse_target(entry, "target", use_frame), entry, sent_t)
            if kind == "add_area":
                return AddArea(event_id, parse_area(entry, "area", use_frame), entry, sent_t)
            return AddNoFlyZone(event_id, parse_zone(entry, "zone", use_frame), entry, sent_t)
    except MissionError as exc:
        raise EventError(event_id, str(exc)) from None
    if kind == "remove_target":
        return RemoveTarget(event_id, _string_id(data["target_id"], "target_id", event_id), sent_t)
    if kind == "remove_no_fly_zone":
        return RemoveNoFlyZone(event_id, _string_id(data["zone_id"], "zone_id", event_id), sent_t)
    if kind == "set_priority":
        return SetPriority(event_id, _priorities(data["priorities"], event_id), sent_t)
    return _EVENT_CLASSES[kind](event_id, sent_t)


def _prefixed(parse: Any, value: Mapping[str, Any], prefix: str) -> Any:
    """Run a mission-schema parser, naming fields from the event's root (``mission.targets[0]``)."""
    try:
        return parse(dict(value))
    except MissionError as exc:
        field_name = f"{prefix}.{exc.field}" if exc.field and exc.field != prefix else prefix
        raise MissionError(field_name, exc.problem) from None


def peek_envelope(payload: bytes, *, max_bytes: int) -> tuple[str, str | None]:
    """The id and type of an event, read without building it: enough to answer or queue it.

    Returns ``(id, type)`` (type None when it is not a string); the full check comes later, in
    :func:`parse_event`. Raises EventError (without an id) when the payload carries no id that
    a reply could use.
    """
    data = _decode(payload, max_bytes)
    if "id" not in data:
        raise EventError(None, "id: missing")
    event_id = _string_id(data["id"], "id", None, limit=MAX_ID_CHARS)
    kind = data.get("type")
    return event_id, kind if isinstance(kind, str) else None


def parse_event(payload: bytes, *, max_bytes: int, frame: LocalFrame | None) -> Event:
    """Validate one inbound payload and build its typed event.

    Args:
        payload: the raw MQTT payload.
        max_bytes: larger payloads are rejected before they are decoded.
        frame: the current mission's local frame, used to convert ``{lat, lon}`` positions of
            ``add_target`` / ``add_no_fly_zone``; None when no mission is loaded, in which case
            such positions are rejected (local-metre positions are still accepted).

    Raises:
        EventError: with ``event_id`` set when the payload carried a readable id (reply on
            ``events/reply``), or None when it did not (report on ``errors``). ``reason`` is one
            line naming the field and the problem.
    """
    data = _decode(payload, max_bytes)
    raw_id = data.get("id")
    if "id" not in data:
        raise EventError(None, "id: missing")
    event_id = _string_id(raw_id, "id", None, limit=MAX_ID_CHARS)
    if "v" not in data:
        raise EventError(event_id, f"v: missing (this agent speaks version {PAYLOAD_VERSION})")
    if isinstance(data["v"], bool) or data["v"] != PAYLOAD_VERSION:
        raise EventError(event_id, f"v: unsupported version {shown(data['v'])} "
                                   f"(this agent speaks {PAYLOAD_VERSION})")
    kind = data.get("type")
    if not isinstance(kind, str) or kind not in _BODY_FIELDS:
        what = shown(kind, json_strings=True) if "type" in data else "missing"
        raise EventError(event_id, f"type: unknown event type {what} "
                                   f"(expected one of {', '.join(EVENT_TYPES)})")
    sent_t = data.get("t")
    if sent_t is not None and (isinstance(sent_t, bool) or not isinstance(sent_t, int | float)
                               or not math.isfinite(sent_t)):
        raise EventError(event_id, "t: expected a number (seconds since the Unix epoch)")
    wanted = _BODY_FIELDS[kind]
    extra = sorted(set(data) - _ENVELOPE - wanted)
    if extra:
        raise EventError(event_id, f"{extra[0]}: unexpected field for a {kind} event")
    missing = sorted(wanted - set(data))
    if missing:
        raise EventError(event_id, f"{missing[0]}: missing (required for a {kind} event)")
    return _build(kind, event_id, data, frame, None if sent_t is None else float(sent_t))


def resolve_in_frame(event: Event, frame: LocalFrame) -> Event:
    """Re-parse an event's entry in ``frame``, e.g. one held back until a mission was loaded,
    or one to carry over into a new mission's frame. Other events come back unchanged.

    Raises:
        EventError: the entry does not fit the schema (with the event's id).
    """
    try:
        if isinstance(event, AddTarget):
            return AddTarget(event.id, parse_target(dict(event.entry), "target", frame),
                             event.entry, event.sent_t)
        if isinstance(event, AddNoFlyZone):
            return AddNoFlyZone(event.id, parse_zone(dict(event.entry), "zone", frame),
                                event.entry, event.sent_t)
        if isinstance(event, AddArea):
            return AddArea(event.id, parse_area(dict(event.entry), "area", frame), event.entry, event.sent_t)
    except MissionError as exc:
        raise EventError(event.id, str(exc)) from None
    return event


def validate_event(payload: bytes, *, max_bytes: int = 65536) -> Event:
    """Check an event where no mission frame is known (the ``umca inject`` side).

    Geodetic positions are converted in a frame about the entry's own first position, which is
    enough to check the shape (vertex count, self-intersection); the agent converts them again in
    its mission's frame.
    """
    data = _decode(payload, max_bytes)
    frame = None
    for key in ("target", "zone"):
        entry = data.get(key)
        if isinstance(entry, Mapping) and _first_geodetic(entry, key) is not None:
            point = entry["at"] if key == "target" else next(
                v for v in entry["polygon"] if isinstance(v, Mapping))
            lat, lon = point.get("lat"), point.get("lon")
            if all(isinstance(x, int | float) and not isinstance(x, bool) for x in (lat, lon)) \
                    and abs(lat) <= 90 and abs(lon) <= 180:
                frame = LocalFrame(GeoPoint(float(lat), float(lon), 0.0))
    return parse_event(payload, max_bytes=max_bytes, frame=frame)


def envelope(event_id: str, event_type: str, **body: Any) -> dict[str, Any]:
    """An operator event as a client sends it: the envelope (version, id, type) and its body fields,
    e.g. ``envelope("e1", "add_target", target={...})``. Nothing is checked: the agent judges."""
    return {"v": PAYLOAD_VERSION, "id": event_id, "type": event_type, **body}


def event_to_dict(event: Event) -> dict[str, Any]:
    """The wire form of an event (inverse of ``parse_event``, entries as they were received)."""
    data: dict[str, Any] = {"v": PAYLOAD_VERSION, "id": event.id, "type": event.type}
    if event.sent_t is not None:
        data["t"] = event.sent_t
    if isinstance(event, StartMission):
        data["mission"] = dict(event.entry)
    elif isinstance(event, AddTarget):
        data["target"] = dict(event.entry)
    elif isinstance(event, AddNoFlyZone):
        data["zone"] = dict(event.entry)
    elif isinstance(event, AddArea):
        data["area"] = dict(event.entry)
    elif isinstance(event, RemoveTarget):
        data["target_id"] = event.target_id
    elif isinstance(event, RemoveNoFlyZone):
        data["zone_id"] = event.zone_id
    elif isinstance(event, SetPriority):
        data["priorities"] = dict(event.priorities)
    return data


# --- outbound payloads ----------------------------------------------------------------------------

ReplyResult = Result  # the name the payload builders have always used


def reply_payload(event_id: str, result: ReplyResult | str, *, t: float, reason: str | None = None,
                  dropped: Mapping[str, str] | None = None,
                  plan: Mapping[str, Any] | None = None, handled_ms: float | None = None) -> dict[str, Any]:
    """The reply to one event, on ``{prefix}/VID/events/reply``. ``handled_ms``: from the agent's
    receipt of the event to this reply (queueing, planning and upload included).

    Raises:
        ValueError: an unknown result, a rejection or failure without a reason, or drops
            reported under a result other than ``replanned_with_drops``.
    """
    result = ReplyResult(result)
    if result in (ReplyResult.REJECTED, ReplyResult.FAILED) and not reason:
        raise ValueError(f"a {result} reply needs a reason")
    if (result is ReplyResult.REPLANNED_WITH_DROPS) != bool(dropped):
        raise ValueError("dropped targets go with result replanned_with_drops, and only there")
    data: dict[str, Any] = {"v": PAYLOAD_VERSION, "t": t, "id": event_id, "result": str(result),
                            "reason": reason}
    if dropped:
        data["dropped"] = dict(dropped)
    if handled_ms is not None:
        data["handled_ms"] = round(handled_ms, 1)
    if plan is not None:
        data["plan"] = dict(plan)
    return data


def error_payload(reason: str, payload: bytes, *, t: float) -> dict[str, Any]:
    """A payload that could not carry an id, on ``{prefix}/VID/errors``."""
    excerpt = payload[: EXCERPT_CHARS * 4].decode("utf-8", errors="replace")[:EXCERPT_CHARS]
    return {"v": PAYLOAD_VERSION, "t": t, "error": reason, "payload_excerpt": excerpt}


def status_payload(*, t: float, link: Mapping[str, Any], mode: str | None, armed: bool | None,
                   position: Mapping[str, Any] | None, battery: Mapping[str, Any] | None,
                   progress: Mapping[str, Any] | None,
                   plan: Mapping[str, Any] | None, control: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The retained ``{prefix}/VID/status`` message while the agent is online.

    ``position`` is ``{"lat": deg, "lon": deg, "rel_alt_m": m}``; ``link`` carries one entry
    per link (``{"vehicle": {...}, "mqtt": MqttLink.state.as_dict()}``); None = not known yet.
    """
    return {"v": PAYLOAD_VERSION, "t": t, "state": "online", "link": dict(link), "mode": mode,
            "armed": armed, "position": None if position is None else dict(position),
            "battery": None if battery is None else dict(battery),
            "progress": None if progress is None else dict(progress),
            "plan": None if plan is None else dict(plan), "control": None if control is None else dict(control)}


def offline_payload(*, t: float | None = None) -> dict[str, Any]:
    """The retained status when the agent is gone: the last will (no ``t``, the broker sends it
    when the agent dies) or the agent's own goodbye on a clean exit."""
    data: dict[str, Any] = {"v": PAYLOAD_VERSION, "state": "offline"}
    if t is not None:
        data["t"] = t
    return data


def plan_payload(plan: Mapping[str, Any], *, t: float) -> dict[str, Any]:
    """The retained ``{prefix}/VID/plan`` message: the plan as the core summarises it."""
    return {"v": PAYLOAD_VERSION, "t": t, "plan": dict(plan)}
