"""Hostile inputs, seeded: what anyone allowed to publish events, or to hand us a mission file, may send.

The named cases are the ones found against a flying agent (issue: "One bad message must never stop
the agent"); the rest are mutations of the valid examples in ``config/events`` and
``config/missions``: one value replaced by something hostile, a key added or removed, the text cut,
bytes flipped. The same seed always gives the same payloads, so a failure can be replayed.
"""

from __future__ import annotations

import copy
import json
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parent.parent
EVENT_EXAMPLES = sorted((REPO / "config" / "events").glob("*.json"))
MISSION_EXAMPLES = sorted((REPO / "config" / "missions").glob("*.yaml"))
BIG = 10**400

# Values that broke, or could break, a parser that trusts its input. (json text, python value)
HOSTILE_VALUES: list[Any] = [
    BIG, -BIG, 10**18, 2**63, 1e308, -0.0, [], {}, [[]], {"": {}}, None, True, False, "", " ", "\x00",
    "a" * 5000, "\ud800", "x\udfffy", "\n", "\u202e", "💥", [BIG, 10], {"lat": BIG, "lon": 0},
    [1, 2, 3], ["a", "b"], {"a": [1, {"b": []}]}, 0, -1, 1.5, "photo", "return_home", "pause",
]
# Literal JSON fragments that the encoder would never write.
HOSTILE_FRAGMENTS = ["1e400", "-1e400", "NaN", "Infinity", "1" * 400, "0." + "0" * 400 + "1",
                     '"\\ud800"', '"\\udc00x"', "[" * 40 + "]" * 40, "{" + '"a":{' * 40 + "}" * 41]

NAMED_EVENT_CASES: list[bytes] = [
    b'{"v":1,"id":"big-at","type":"add_target","target":{"id":"T9","at":[' + b"1" + b"0" * 400
    + b',10],"task":"photo"}}',
    b'{"v":1,"id":"big-duration","type":"add_target","target":{"id":"T9","at":[1,1],"task":"video","duration":1'
    + b"0" * 400 + b"}}",
    b'{"v":1,"id":"big-t","type":"pause","t":1' + b"0" * 400 + b"}",
    b'{"v":1,"id":"big-vertex","type":"add_no_fly_zone","zone":{"id":"Z9","polygon":[[0,0],[1' + b"0" * 400
    + b',0],[0,10]]}}',
    b'{"v":1,"id":"type-list","type":[]}',
    b'{"v":1,"id":"type-object","type":{}}',
    b'{"v":1,"id":"surrogate-id\\ud800","type":"pause"}',
    b'{"v":1,"id":"\\udfff","type":"pause"}',
    b'{"v":1,"id":"version-true","type":"start_mission","mission":{"version":true,"origin":{"lat":47,"lon":8},'
    b'"targets":[{"id":"T1","at":[10,10],"task":"photo"}]}}',
    b'{"v":1,"id":"deep","type":"pause","x":' + b"[" * 20000 + b"]" * 20000 + b"}",
    b'{"v":1,"id":"finish-list","type":"start_mission","mission":{"origin":{"lat":47,"lon":8},"finish":[],'
    b'"targets":[{"id":"T1","at":[10,10],"task":"photo"}]}}',
    b'{"v":1,"id":"nan","type":"pause","t":NaN}',
    b'{"v":1,"id":"inf","type":"pause","t":1e400}',
    b'{"v":1,"id":"dup","id":"dup2","type":"pause"}',
    b"\xff\xfe\x00garbage",
    b"",
    b"null",
    b"[]",
    b'"just a string"',
    b'{"v":1,"id":"name-long","type":"start_mission","mission":{"name":"' + b"n" * 60000
    + b'","origin":{"lat":47,"lon":8},"targets":[{"id":"T1","at":[10,10],"task":"photo"}]}}',
]


def _leaves(value: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield path
    if isinstance(value, dict):
        for key, sub in value.items():
            yield from _leaves(sub, (*path, key))
    elif isinstance(value, list):
        for i, sub in enumerate(value):
            yield from _leaves(sub, (*path, i))


def _set(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    holder = value
    for key in path[:-1]:
        holder = holder[key]
    holder[path[-1]] = new
    return value


def mutate(document: Any, rng: random.Random) -> Any:
    """One hostile change to a copy of ``document``."""
    doc = copy.deepcopy(document)
    paths = list(_leaves(doc))
    path = rng.choice(paths)
    choice = rng.random()
    if choice < 0.6:
        return _set(doc, path, copy.deepcopy(rng.choice(HOSTILE_VALUES)))
    if choice < 0.75 and path:
        holder = doc
        for key in path[:-1]:
            holder = holder[key]
        del holder[path[-1]]
        return doc
    if choice < 0.9:
        holder = doc
        for key in path:
            holder = holder[key]
        if isinstance(holder, dict):
            holder[rng.choice(["x", "id", "type", "at", "polygon", "", "\ud800"])] = rng.choice(HOSTILE_VALUES)
        elif isinstance(holder, list):
            holder.append(copy.deepcopy(rng.choice(HOSTILE_VALUES)))
        return doc
    depth = rng.randint(1, 60)
    return _set(doc, path, json.loads("[" * depth + "]" * depth))


def _encode(document: Any, rng: random.Random) -> bytes:
    text = json.dumps(document, ensure_ascii=rng.random() < 0.5)
    roll = rng.random()
    if roll < 0.1:
        # a literal the encoder would never write, in place of one number
        for i, ch in enumerate(text):
            if ch.isdigit():
                text = text[:i] + rng.choice(HOSTILE_FRAGMENTS) + text[i + 1:]
                break
    elif roll < 0.15:
        text = text[: rng.randint(0, len(text))]
    data = text.encode("utf-8", "surrogatepass")
    if rng.random() < 0.05 and data:
        i = rng.randrange(len(data))
        data = data[:i] + bytes([rng.randrange(256)]) + data[i + 1:]
    return data


def event_examples() -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in EVENT_EXAMPLES]


def mission_examples() -> list[dict[str, Any]]:
    return [yaml.safe_load(p.read_text()) for p in MISSION_EXAMPLES]


def _letters(n: int) -> str:
    return "".join("abcdefghij"[int(d)] for d in str(n))


def hostile_events(seed: int, count: int) -> list[bytes]:
    """``count`` hostile event payloads: the named cases first, then seeded mutations, each with
    a unique id where it still has one (so a test can check that each id is answered)."""
    rng = random.Random(seed)
    examples = event_examples()
    out = list(NAMED_EVENT_CASES[:count])
    while len(out) < count:
        doc = copy.deepcopy(rng.choice(examples))
        doc["id"] = f"fz-{_letters(seed)}-{_letters(len(out))}"  # no digits: the number mangling leaves it alone
        doc = mutate(doc, rng)
        if rng.random() < 0.3:
            doc = mutate(doc, rng)
        out.append(_encode(doc, rng))
    return out


def hostile_missions(seed: int, count: int) -> list[Any]:
    """``count`` hostile mission documents (decoded values, not text)."""
    rng = random.Random(seed)
    examples = mission_examples()
    out: list[Any] = []
    while len(out) < count:
        doc = mutate(rng.choice(examples), rng)
        for _ in range(rng.randint(0, 2)):
            doc = mutate(doc, rng)
        out.append(doc)
    return out


def hostile_mission_texts() -> dict[str, tuple[str, str]]:
    """Named hostile mission files: name -> (suffix, text)."""
    base = MISSION_EXAMPLES[0].read_text()
    deep = 100_000
    return {
        "finish-list": (".yaml", base + "\nfinish: []\n"),
        "finish-map": (".yaml", base + "\nfinish: {}\n"),
        "lat-huge": (".yaml", base.replace("lat: ", "lat: 1" + "0" * 400 + " #", 1)),
        "json-lat-huge": (".json", json.dumps(yaml.safe_load(base)).replace('"lat": ', '"lat": 1' + "0" * 400
                                                                            + ", \"x-old\": ", 1)),
        "json-deep": (".json", "[" * deep + "]" * deep),
        "yaml-deep-flow": (".yaml", "a: " + "[" * deep + "]" * deep + "\n"),
        "yaml-deep-block": (".yaml", "".join(" " * i + "- \n" for i in range(3000))),
        "name-huge": (".yaml", base + f"\nname: {'n' * 1_000_000}\n"),
        "alias-bomb": (".yaml", "a: &a ['x','x','x','x','x','x','x','x','x','x']\n"
                       + "".join(f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}" + f",*{chr(97 + i)}" * 9 + "]\n"
                                 for i in range(9)) + base),
        "recursive-anchor": (".yaml", "origin: &o {lat: 47, lon: 8, self: *o}\n"),
        "nan": (".json", '{"origin": {"lat": NaN, "lon": 8}}'),
        "inf-yaml": (".yaml", base + "\ncruise_speed: .inf\n"),
        "surrogate": (".json", '{"name": "\\ud800", "origin": {"lat": 47, "lon": 8}}'),
        "binary": (".yaml", "\x00\x01\x02"),
        "unhashable-key": (".yaml", "? [a, b]\n: 1\n"),
        "date": (".yaml", base + "\nx-when: 2026-12-15\nname: 2026-12-15\n"),
        "tab-indent": (".yaml", "origin:\n\tlat: 1\n"),
        "top-list": (".yaml", "- 1\n- 2\n"),
        "empty": (".yaml", ""),
    }
