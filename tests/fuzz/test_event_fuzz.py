"""Total parsing of events: every byte string ends as a typed event or an EventError with one line.

Thousands of cases a run: the named cases that once killed the agent, a seeded corpus of
mutations of the example events, and hypothesis-generated payloads. Only the two outcomes are
allowed; any other exception fails the test with the payload that raised it.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from hostile import NAMED_EVENT_CASES, event_examples, hostile_events
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umca.agent.errors import EventError
from umca.modules.contract import EVENT_TYPES, Event, parse_event, peek_envelope, validate_event
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint

FRAME = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))
MAX = 65536


def outcome(payload: bytes, frame: LocalFrame | None = FRAME) -> Event | EventError:
    try:
        return parse_event(payload, max_bytes=MAX, frame=frame)
    except EventError as exc:
        return exc


def assert_one_line(exc: EventError) -> None:
    assert exc.reason and "\n" not in exc.reason and "\r" not in exc.reason
    assert exc.reason.isprintable(), exc.reason
    assert len(exc.reason) <= 400
    exc.reason.encode("utf-8")  # loggable and publishable
    if exc.event_id is not None:
        exc.event_id.encode("utf-8")
        assert exc.event_id.isprintable() and len(exc.event_id) <= 128


@pytest.mark.parametrize("payload", NAMED_EVENT_CASES, ids=range(len(NAMED_EVENT_CASES)))
def test_named_cases_are_rejected_with_a_reason(payload: bytes) -> None:
    result = outcome(payload)
    assert isinstance(result, EventError), result
    assert_one_line(result)


@pytest.mark.parametrize("case, reason", [
    (b'{"v":1,"id":"a","type":"add_target","target":{"id":"T9","at":[1' + b"0" * 400 + b',10],"task":"photo"}}',
     "target.at[0]: number out of range"),
    (b'{"v":1,"id":"a","type":[]}', "type: unknown event type []"),
    (b'{"v":1,"id":"a","type":"pause","x":' + b"[" * 40 + b"]" * 40 + b"}", "nested deeper than 32 levels"),
    (b'{"v":1,"id":"\\ud800","type":"pause"}', "id: invalid Unicode: lone surrogate"),
    (b'{"v":1,"id":"a","type":"start_mission","mission":{"version":true,"origin":{"lat":47,"lon":8},'
     b'"targets":[{"id":"T1","at":[10,10],"task":"photo"}]}}', "mission.version: unsupported"),
    (b'{"v":1,"id":"a","type":"pause","t":1e400}', "t: must be finite"),
    (b'{"v":1,"id":"a","type":"add_no_fly_zone","zone":{"id":"Z","polygon":' + json.dumps(
        [[i, i % 2] for i in range(1001)]).encode() + b"}}", "zone.polygon: too many vertices (1001 > 1000)"),
])
def test_each_named_case_gets_its_reason(case: bytes, reason: str) -> None:
    result = outcome(case)
    assert isinstance(result, EventError)
    assert reason in result.reason


def test_a_seeded_corpus_of_thousands() -> None:
    kinds: dict[str, int] = {}
    for payload in hostile_events(seed=11, count=4000):
        result = outcome(payload)
        if isinstance(result, EventError):
            assert_one_line(result)
            kinds["error"] = kinds.get("error", 0) + 1
        else:
            kinds[result.type] = kinds.get(result.type, 0) + 1
        # The intake's peek never raises anything but EventError either.
        try:
            peek_envelope(payload, max_bytes=MAX)
        except EventError as exc:
            assert_one_line(exc)
    # The corpus exercises both outcomes: a fuzzer that only makes garbage tests little.
    assert kinds["error"] > 1000 and sum(v for k, v in kinds.items() if k != "error") > 100


JSON_LEAF = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
             | st.text(max_size=20))
JSON_VALUES = st.recursive(JSON_LEAF, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=20)


@st.composite
def mutated_events(draw: st.DrawFn) -> bytes:
    doc: dict[str, Any] = dict(draw(st.sampled_from(event_examples())))
    key = draw(st.sampled_from(sorted(doc)))
    doc[key] = draw(JSON_VALUES)
    if draw(st.booleans()):
        doc[draw(st.sampled_from(["id", "type", "v", "t", "target", "zone", "x"]))] = draw(JSON_VALUES)
    return json.dumps(doc).encode()


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_events())
def test_mutated_events_parse_or_fail_cleanly(payload: bytes) -> None:
    for frame in (FRAME, None):
        result = outcome(payload, frame)
        if isinstance(result, EventError):
            assert_one_line(result)
        else:
            assert result.type in EVENT_TYPES


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=300) | JSON_VALUES.map(lambda v: json.dumps(v).encode()))
def test_any_bytes_parse_or_fail_cleanly(payload: bytes) -> None:
    result = outcome(payload)
    if isinstance(result, EventError):
        assert_one_line(result)
    try:
        validate_event(payload)  # the injector's side
    except EventError as exc:
        assert_one_line(exc)
