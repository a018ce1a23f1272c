"""The v1 event contract: what parse_event accepts, what it rejects and why, and the outbound payloads."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from umca.agent.errors import EventError
from umca.modules.contract import (
    AddNoFlyZone,
    AddTarget,
    Pause,
    RemoveTarget,
    ReturnHome,
    SetPriority,
    StartMission,
    Topics,
    error_payload,
    event_to_dict,
    offline_payload,
    parse_event,
    plan_payload,
    reply_payload,
    resolve_in_frame,
    status_payload,
    validate_event,
)
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((REPO / "config" / "events").glob("*.json"))
SCHEMA = REPO / "config" / "schemas" / "events.v1.json"
FRAME = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))
MAX = 65536


def encode(data: Any) -> bytes:
    return data if isinstance(data, bytes) else json.dumps(data).encode()


def event(kind: str, **fields: Any) -> dict[str, Any]:
    return {"v": 1, "id": "ev-1", "type": kind, **fields}


TARGET = {"id": "T9", "at": [60, 140], "task": "photo"}
ZONE = {"id": "Z9", "polygon": [[0, 0], [10, 0], [10, 10], [0, 10]]}
GEO_TARGET = {"id": "T9", "at": {"lat": 47.3980, "lon": 8.5460}, "task": "photo"}
GEO_ZONE = {"id": "Z9", "polygon": [{"lat": 47.398, "lon": 8.546}, {"lat": 47.398, "lon": 8.547},
                                    {"lat": 47.399, "lon": 8.547}]}

ACCEPTED = [
    (event("add_target", target=TARGET), AddTarget),
    (event("add_target", target=GEO_TARGET), AddTarget),
    (event("add_no_fly_zone", zone=ZONE), AddNoFlyZone),
    (event("add_no_fly_zone", zone=GEO_ZONE), AddNoFlyZone),
    (event("remove_target", target_id="T1"), RemoveTarget),
    (event("set_priority", priorities={"T1": 3, "T2": -1}), SetPriority),
    (event("pause"), Pause),
    (event("return_home", t=1797000000.5), ReturnHome),
    (json.loads((REPO / "config/events/start_mission.json").read_text()), StartMission),
]


@pytest.mark.parametrize(("payload", "kind"), ACCEPTED, ids=lambda p: getattr(p, "__name__", ""))
def test_accepts(payload: dict[str, Any], kind: type) -> None:
    parsed = parse_event(encode(payload), max_bytes=MAX, frame=FRAME)
    assert isinstance(parsed, kind)
    assert parsed.id == payload["id"]
    assert event_to_dict(parsed) == payload  # the wire form survives a round trip


# (payload, id expected back in the error, words the reason must contain)
REJECTED: list[tuple[Any, str | None, str]] = [
    (b"x" * (MAX + 1), None, "too large"),
    (b"\xff\xfe{}", None, "not UTF-8"),
    (b"{not json", None, "not JSON"),
    (b'{"v": 1, "id": "a", "id": "b", "type": "pause"}', None, "duplicate key"),
    (b'{"v": 1, "id": "a", "type": "pause", "t": NaN}', "a", "NaN"),  # the id is readable: answered under it
    (b"[" * 5000, None, "nested deeper than 32 levels"),
    (b'{"v": 1, "id": "deep", "pad": ' + b"[" * 40 + b"]" * 40 + b"}", "deep", "nested deeper than 32 levels"),
    (b'["v", 1]', None, "not a JSON object"),
    (b'"pause"', None, "not a JSON object"),
    ({"v": 1, "type": "pause"}, None, "id: missing"),
    ({"v": 1, "id": 7, "type": "pause"}, None, "id: expected a non-empty string"),
    ({"v": 1, "id": "  ", "type": "pause"}, None, "id: expected a non-empty string"),
    ({"v": 1, "id": "x" * 129, "type": "pause"}, None, "id: longer than 128"),
    ({"id": "ev-1", "type": "pause"}, "ev-1", "v: missing"),
    (event("pause") | {"v": 2}, "ev-1", "v: unsupported version 2"),
    (event("pause") | {"v": True}, "ev-1", "v: unsupported version true"),
    ({"v": 1, "id": "ev-1"}, "ev-1", "type: unknown event type missing"),
    (event("fly_to_the_moon"), "ev-1", 'type: unknown event type "fly_to_the_moon"'),
    (event("pause", extra=1), "ev-1", "extra: unexpected field for a pause event"),
    (event("pause", t="yesterday"), "ev-1", "t: expected a number"),
    (event("add_target"), "ev-1", "target: missing"),
    (event("add_target", target=TARGET, zone=ZONE), "ev-1", "zone: unexpected field"),
    (event("add_target", target=[1, 2]), "ev-1", "target: expected an object"),
    (event("add_target", target=TARGET | {"task": "dance"}), "ev-1", "target.task: unknown task 'dance'"),
    (event("add_target", target=TARGET | {"at": [1]}), "ev-1", "target.at: expected [x_east, y_north]"),
    (event("add_target", target=TARGET | {"colour": "red"}), "ev-1", "target.colour: unknown key"),
    (event("add_target", target={"id": "T9", "at": [1, 1], "task": "video"}), "ev-1",
     "target.duration: required for a video task"),
    (event("add_target", target=TARGET | {"at": {"lat": 95, "lon": 8}}), "ev-1", "target.at.lat"),
    (event("add_no_fly_zone", zone=ZONE | {"polygon": [[0, 0], [1, 1]]}), "ev-1",
     "zone.polygon: a polygon needs at least 3 vertices"),
    (event("add_no_fly_zone", zone=ZONE | {"polygon": [[0, 0], [10, 10], [10, 0], [0, 10]]}),
     "ev-1", "zone.polygon: self-intersecting"),
    (event("add_no_fly_zone", zone={"polygon": ZONE["polygon"]}), "ev-1", "zone.id"),
    (event("remove_target", target_id=""), "ev-1", "target_id: expected a non-empty string"),
    (event("remove_no_fly_zone", zone_id=["Z1"]), "ev-1", "zone_id: expected a non-empty string"),
    (event("set_priority", priorities={}), "ev-1", "priorities: expected a non-empty object"),
    (event("set_priority", priorities={"T1": 1.5}), "ev-1", "priorities.T1: expected an integer"),
    (event("set_priority", priorities={"T1": 5000}), "ev-1", "priorities.T1: expected an integer"),
    (event("start_mission", mission={"targets": []}), "ev-1", "mission.origin: missing"),
    (event("start_mission", mission={"origin": {"lat": 47, "lon": 8},
                                     "targets": [TARGET | {"task": "x"}]}),
     "ev-1", "mission.targets[0].task: unknown task"),
    (event("start_mission", mission={"origin": {"lat": 47, "lon": 8}}), "ev-1",
     "mission: no waypoints, targets or areas"),
]


@pytest.mark.parametrize(("payload", "event_id", "reason"), REJECTED,
                         ids=[r[2][:40] for r in REJECTED])
def test_rejects_with_a_reason(payload: Any, event_id: str | None, reason: str) -> None:
    with pytest.raises(EventError) as caught:
        parse_event(encode(payload), max_bytes=MAX, frame=FRAME)
    assert caught.value.event_id == event_id
    assert reason in caught.value.reason
    assert "\n" not in caught.value.reason


@pytest.mark.parametrize("payload", [event("add_target", target=GEO_TARGET),
                                     event("add_no_fly_zone", zone=GEO_ZONE)])
def test_lat_lon_entries_need_a_mission(payload: dict[str, Any]) -> None:
    with pytest.raises(EventError) as caught:
        parse_event(encode(payload), max_bytes=MAX, frame=None)
    assert caught.value.event_id == "ev-1"
    assert "no mission is loaded" in caught.value.reason
    assert caught.value.reason.startswith(("target.at:", "zone.polygon[0]:"))


def test_local_entries_need_no_mission_and_resolve_later() -> None:
    parsed = parse_event(encode(event("add_target", target=TARGET)), max_bytes=MAX, frame=None)
    assert isinstance(parsed, AddTarget) and parsed.target.at == (60.0, 140.0)
    geo = validate_event(encode(event("add_target", target=GEO_TARGET)))
    resolved = resolve_in_frame(geo, FRAME)
    assert isinstance(resolved, AddTarget)
    x, y = resolved.target.at
    assert 30 < x < 40 and 25 < y < 35  # ~35 m east, ~29 m north of the origin


def test_examples_parse_and_match_the_json_schema() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    assert len(EXAMPLES) >= 9
    kinds = set()
    for path in EXAMPLES:
        data = json.loads(path.read_text())
        assert not list(validator.iter_errors(data)), path.name
        kinds.add(type(parse_event(path.read_bytes(), max_bytes=MAX, frame=FRAME)).__name__)
    assert len(kinds) == 9  # every event type has an example
    beyond_a_schema = ("self-intersecting", "mission")  # geometry and cross-entry rules
    for payload, event_id, reason in REJECTED:
        if event_id is not None and not any(word in reason for word in beyond_a_schema):
            assert list(validator.iter_errors(payload)), payload  # the schema is as strict


def test_outbound_payloads() -> None:
    topics = Topics.for_vehicle("fleet/umca", "uav7")
    assert topics.events == "fleet/umca/uav7/events"
    assert topics.reply == "fleet/umca/uav7/events/reply"
    assert (topics.errors, topics.status, topics.plan) == (
        "fleet/umca/uav7/errors", "fleet/umca/uav7/status", "fleet/umca/uav7/plan")

    assert reply_payload("e1", "replanned", t=5.0, plan={"items": 12}) == {
        "v": 1, "t": 5.0, "id": "e1", "result": "replanned", "reason": None, "plan": {"items": 12}}
    dropped = reply_payload("e2", "replanned_with_drops", t=5.0, reason="1 target unreachable",
                            dropped={"T4": "inside obstacle O1"})
    assert dropped["dropped"] == {"T4": "inside obstacle O1"}
    with pytest.raises(ValueError):
        reply_payload("e3", "rejected", t=5.0)  # a rejection says why
    with pytest.raises(ValueError):
        reply_payload("e3", "replanned", t=5.0, dropped={"T1": "x"})
    with pytest.raises(ValueError):
        reply_payload("e3", "done", t=5.0)

    error = error_payload("payload is not JSON", b"\xff" + b"a" * 500, t=1.0)
    assert error["v"] == 1 and len(error["payload_excerpt"]) == 200
    assert offline_payload() == {"v": 1, "state": "offline"}
    status = status_payload(t=1.0, link={}, mode=None, armed=None, position=None, battery=None,
                            progress=None, plan=None)
    assert status["state"] == "online" and status["v"] == 1
    assert plan_payload({"revision": 3}, t=2.0) == {"v": 1, "t": 2.0, "plan": {"revision": 3}}
    json.dumps([dropped, error, status])
