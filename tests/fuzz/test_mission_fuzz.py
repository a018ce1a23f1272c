"""Total parsing of missions: every document ends as a MissionSpec or one MissionError line, and
``umca plan`` answers every hostile file with exit 2 and one line, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hostile import hostile_mission_texts, hostile_missions, mission_examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umca.agent.mission_io import load_mission
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint, MissionSpec
from umca.modules.mission_schema import MissionError, parse_mission, zones_from_geojson

FRAME = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))


def outcome(document: Any) -> MissionSpec | MissionError:
    try:
        return parse_mission(document)
    except MissionError as exc:
        return exc


def assert_one_line(message: str) -> None:
    assert message and "\n" not in message and message.isprintable(), message
    assert len(message) <= 600
    message.encode("utf-8")


def test_a_seeded_corpus_of_thousands() -> None:
    valid = errors = 0
    for document in hostile_missions(seed=5, count=2500):
        result = outcome(document)
        if isinstance(result, MissionError):
            assert_one_line(str(result))
            errors += 1
        else:
            valid += 1
    assert errors > 500 and valid > 50


JSON_LEAF = (st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12))
JSON_VALUES = st.recursive(JSON_LEAF, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=16)


@st.composite
def mutated_missions(draw: st.DrawFn) -> dict[str, Any]:
    doc = dict(draw(st.sampled_from(mission_examples())))
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from([*sorted(doc), "finish", "vehicle", "name", "version"]))
        doc[key] = draw(JSON_VALUES)
    return doc


@pytest.mark.slow  # ~75 s: 1500 mutated missions, each loaded in full
@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_missions())
def test_mutated_missions_parse_or_fail_cleanly(document: dict[str, Any]) -> None:
    result = outcome(document)
    if isinstance(result, MissionError):
        assert_one_line(str(result))


@settings(max_examples=500, deadline=None)
@given(JSON_VALUES)
def test_any_geojson_parses_or_fails_cleanly(document: Any) -> None:
    for doc in (document, {"type": "FeatureCollection", "features": document},
                {"type": "Feature", "geometry": document, "properties": document}):
        try:
            zones_from_geojson(doc, FRAME)
        except MissionError as exc:
            assert_one_line(str(exc))


@pytest.mark.parametrize("name", sorted(hostile_mission_texts()))
def test_hostile_files_load_or_fail_cleanly(name: str, tmp_path: Path) -> None:
    suffix, text = hostile_mission_texts()[name]
    path = tmp_path / f"{name}{suffix}"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert_one_line(str(info.value))


CLI_CASES = ["finish-list", "finish-map", "lat-huge", "json-lat-huge", "json-deep", "yaml-deep-flow",
             "name-huge", "alias-bomb", "recursive-anchor", "surrogate"]


def test_umca_plan_answers_hostile_files_with_one_line(tmp_path: Path) -> None:
    texts = hostile_mission_texts()
    for name in CLI_CASES:
        suffix, text = texts[name]
        path = tmp_path / f"{name}{suffix}"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        run = subprocess.run([sys.executable, "-m", "umca.agent", "plan", str(path), "--out", str(tmp_path / "out"),
                              "--no-images"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 2, (name, run.stderr)
        assert "Traceback" not in run.stderr, (name, run.stderr[-2000:])
        assert len(run.stderr.strip().splitlines()) == 1, (name, run.stderr[:500])
