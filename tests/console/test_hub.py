"""The console's message handling alone (no sockets): broker messages in, page messages out, page
requests turned into exactly the events of docs/mqtt.md, and one-line errors for everything else."""

from __future__ import annotations

import itertools
import json
from typing import Any

import pytest

from umca.ground.console.hub import ConsoleHub
from umca.modules.contract import validate_event


class Clock:
    def __init__(self) -> None:
        self.wall, self.mono = 1_800_000_000.0, 100.0

    def advance(self, seconds: float) -> None:
        self.wall += seconds
        self.mono += seconds


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def hub(clock: Clock) -> ConsoleHub:
    ids = itertools.count(1)
    return ConsoleHub(prefix="fleet/umca", clock=lambda: clock.wall, monotonic=lambda: clock.mono,
                      new_id=lambda: f"console-{next(ids)}")


def send(hub: ConsoleHub, event: Any, vehicle: Any = "uav1", **extra: Any) -> Any:
    return hub.from_page(json.dumps({"op": "send", "request": "r1", "vehicle": vehicle, "event": event, **extra}))


def test_subscribes_to_every_vehicle_topic_a_map_needs(hub: ConsoleHub) -> None:
    assert hub.subscriptions() == ["fleet/umca/+/status", "fleet/umca/+/plan", "fleet/umca/+/events/reply",
                                   "fleet/umca/+/errors", "fleet/umca/+/events"]


def test_retained_status_and_plan_are_kept_for_pages_that_open_later(hub: ConsoleHub) -> None:
    status = {"v": 1, "state": "online", "mode": "mission"}
    message = hub.from_broker("fleet/umca/uav1/status", json.dumps(status).encode())
    assert message == {"kind": "status", "vehicle": "uav1", "data": status, "rx_t": 1_800_000_000.0}
    hub.from_broker("fleet/umca/uav2/plan", b'{"v": 1, "plan": {"generation": 3}}')
    hub.from_broker("fleet/umca/uav1/status", b'{"v": 1, "state": "offline"}')  # the last will replaces it
    snapshot = hub.snapshot()
    assert snapshot["kind"] == "snapshot" and list(snapshot["vehicles"]) == ["uav1", "uav2"]
    assert snapshot["vehicles"]["uav1"]["status"]["data"] == {"v": 1, "state": "offline"}
    assert snapshot["vehicles"]["uav2"]["plan"]["data"]["plan"]["generation"] == 3
    assert snapshot["log"] == []  # state is not history


def test_a_deleted_retained_message_forgets_the_vehicle(hub: ConsoleHub) -> None:
    hub.from_broker("fleet/umca/uav1/status", b'{"v": 1, "state": "offline"}')
    hub.from_broker("fleet/umca/uav1/plan", b'{"v": 1, "plan": {}}')
    assert hub.from_broker("fleet/umca/uav1/plan", b"")["data"] is None
    assert hub.snapshot()["vehicles"]["uav1"]["plan"] is None
    message = hub.from_broker("fleet/umca/uav1/status", b"")
    assert message["kind"] == "status" and message["data"] is None
    assert hub.snapshot()["vehicles"] == {} and list(hub.log) == []


@pytest.mark.parametrize("topic", ["umca/uav1/status", "fleet/umca/status", "fleet/umca/uav1/telemetry",
                                   "fleet/umca//status", "fleet/umca/uav1/events/reply/x"])
def test_other_topics_are_ignored(hub: ConsoleHub, topic: str) -> None:
    assert hub.from_broker(topic, b"{}") is None


@pytest.mark.parametrize("payload,problem", [(b"\xff\xfe", "not UTF-8"), (b"[1, 2]", "not a JSON object"),
                                             (b"NaN-ish", "not JSON"), (b"[" * 100_000, "of 100000 bytes"),
                                             (b"[" * 1000, "nested deeper than 32 levels"),
                                             (b'{"x": NaN}', "NaN is not JSON"), (b'{"x": -Infinity}', "not JSON"),
                                             (b'{"x": 1e400}', "number out of range: 1e400")])
def test_unreadable_payloads_become_one_log_entry(hub: ConsoleHub, payload: bytes, problem: str) -> None:
    message = hub.from_broker("fleet/umca/uav1/status", payload)
    assert message is not None and message["kind"] == "error" and message["data"]["source"] == "console"
    error = message["data"]["error"]
    assert error.startswith("fleet/umca/uav1/status: payload ") and problem in error
    assert len(message["data"]["payload_excerpt"]) <= 200
    assert hub.vehicles == {} and list(hub.log) == [message]


def test_an_event_gets_the_envelope_and_nothing_else(hub: ConsoleHub, clock: Clock) -> None:
    zone = {"id": "Z1", "polygon": [[140, 80], [200, 80], [200, 140], [140, 140]]}
    outcome = send(hub, {"type": "add_no_fly_zone", "zone": zone})
    assert outcome.answer == {"kind": "answer", "request": "r1", "ok": True, "error": None,
                              "event_id": "console-1", "vehicle": "uav1"}
    topic, payload = outcome.publish
    assert topic == "fleet/umca/uav1/events"
    event = json.loads(payload)
    assert event == {"type": "add_no_fly_zone", "zone": zone, "v": 1, "id": "console-1", "t": 1_800_000_000.0}
    validate_event(payload)  # what docs/mqtt.md asks for, by the agent's own parser


def test_every_event_has_a_fresh_id_even_if_the_page_sets_one(hub: ConsoleHub) -> None:
    first = json.loads(send(hub, {"type": "pause", "id": "mine", "v": 7}).publish[1])
    second = json.loads(send(hub, {"type": "pause"}).publish[1])
    assert (first["id"], first["v"]) == ("console-1", 1)
    assert second["id"] == "console-2"


def test_the_console_judges_nothing_the_agent_would(hub: ConsoleHub) -> None:
    """A bad event goes out as written: the agent's reply (rejected, with its reason) is the verdict."""
    for event in ({"type": "dance"}, {}, {"type": "set_priority", "priorities": {"T1": "high"}},
                  {"type": "add_target", "target": {"id": "T9", "at": [1e9, 0], "task": "juggle"}}):
        outcome = send(hub, event)
        assert outcome.answer["ok"] and outcome.publish is not None
        assert {k: v for k, v in json.loads(outcome.publish[1]).items() if k not in ("v", "id", "t")} == event


@pytest.mark.parametrize("text,error", [
    ("", "request is not JSON: "),
    ("{not json", "request is not JSON: "),
    ("[1]", "request is not a JSON object"),
    ('{"op": "delete", "vehicle": "uav1", "event": {}}', 'op: unknown operation "delete" (expected send)'),
    ('{"vehicle": "uav1", "event": {}}', "op: unknown operation null (expected send)"),
    ('{"op": "send", "event": {}}', "vehicle: expected a vehicle id ([A-Za-z0-9_-], at most 64), got null"),
    ('{"op": "send", "vehicle": "uav1/events", "event": {}}', 'got "uav1/events"'),
    ('{"op": "send", "vehicle": "+", "event": {}}', 'got "+"'),
    ('{"op": "send", "vehicle": "#", "event": {}}', 'got "#"'),
    ('{"op": "send", "vehicle": "", "event": {}}', 'got ""'),
    ('{"op": "send", "vehicle": ["uav1"], "event": {}}', "got an array"),
    ('{"op": "send", "vehicle": "uav1"}', "event: expected a JSON object, got null"),
    ('{"op": "send", "vehicle": "uav1", "event": "pause"}', 'event: expected a JSON object, got "pause"'),
    ('{"op": "send", "vehicle": "uav1", "event": {}, "extra": 1}', "extra: unexpected field in a send request"),
    ("[" * 50_000 + "]" * 50_000, "request is not JSON"),
    ('{"op": "send", "vehicle": "uav1", "event": {"x": NaN}}', "request is not JSON: NaN is not JSON"),
    ('{"op": "send", "vehicle": "uav1", "event": {"x": 1e999}}', "request is not JSON: number out of range"),
])
def test_malformed_page_requests_get_one_line_and_publish_nothing(hub: ConsoleHub, text: str, error: str) -> None:
    outcome = hub.from_page(text)
    assert outcome.publish is None and outcome.answer["ok"] is False
    assert error in outcome.answer["error"] and "\n" not in outcome.answer["error"]
    assert len(outcome.answer["error"]) < 200
    assert list(hub.log) == []


def test_answers_carry_the_page_request_id_only_when_it_is_plain(hub: ConsoleHub) -> None:
    assert hub.from_page('{"op": "x", "request": 7}').answer["request"] == 7
    assert hub.from_page('{"op": "x", "request": {"a": 1}}').answer["request"] is None
    assert hub.from_page('{"op": "x", "request": "' + "r" * 500 + '"}').answer["request"] is None


def test_reply_round_trip_is_measured_from_the_send(hub: ConsoleHub, clock: Clock) -> None:
    outcome = send(hub, {"type": "pause"})
    hub.sending(outcome)
    entry = hub.sent(outcome)
    assert entry["kind"] == "event" and entry["ours"] is True and entry["request"] == "r1"
    # Our own event echoed by the broker is not logged twice.
    assert hub.from_broker("fleet/umca/uav1/events", outcome.publish[1]) is None
    clock.advance(0.042)
    reply = {"v": 1, "id": "console-1", "result": "accepted", "reason": None, "handled_ms": 3.1}
    message = hub.from_broker("fleet/umca/uav1/events/reply", json.dumps(reply).encode())
    assert message["kind"] == "reply" and message["rtt_ms"] == pytest.approx(42.0, abs=0.1)
    assert message["data"]["handled_ms"] == 3.1
    again = hub.from_broker("fleet/umca/uav1/events/reply", json.dumps(reply).encode())
    assert again["rtt_ms"] is None  # a redelivered reply: the round trip was counted once


def test_events_and_replies_of_other_operators_are_logged(hub: ConsoleHub) -> None:
    event = hub.from_broker("fleet/umca/uav2/events", b'{"v": 1, "id": "inject-1", "type": "resume"}')
    assert event["kind"] == "event" and event["ours"] is False and event["vehicle"] == "uav2"
    reply = hub.from_broker("fleet/umca/uav2/events/reply", b'{"v": 1, "id": "inject-1", "result": "accepted"}')
    assert reply["rtt_ms"] is None
    error = hub.from_broker("fleet/umca/uav2/errors", b'{"v": 1, "error": "payload is not JSON"}')
    assert error["kind"] == "error" and error["data"]["error"] == "payload is not JSON"
    assert [m["kind"] for m in hub.snapshot()["log"]] == ["event", "reply", "error"]


def test_an_event_that_could_not_be_published_is_not_awaited(hub: ConsoleHub) -> None:
    outcome = send(hub, {"type": "pause"})
    hub.sending(outcome)
    answer = hub.not_sent(outcome, "the console is not connected to the broker")
    assert answer["ok"] is False and answer["error"] == "not sent: the console is not connected to the broker"
    message = hub.from_broker("fleet/umca/uav1/events/reply", b'{"v": 1, "id": "console-1", "result": "accepted"}')
    assert message["rtt_ms"] is None


def test_the_log_is_bounded(clock: Clock) -> None:
    hub = ConsoleHub(clock=lambda: clock.wall, log_size=5)
    for n in range(20):
        hub.from_broker("umca/uav1/errors", json.dumps({"v": 1, "error": f"e{n}"}).encode())
    assert [m["data"]["error"] for m in hub.snapshot()["log"]] == ["e15", "e16", "e17", "e18", "e19"]
