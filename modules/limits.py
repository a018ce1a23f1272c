"""What any input may hold: the one place for the size and shape limits of missions and events.

Mission files and MQTT events come from people and programs we do not control. Before the
schema looks at a value, the whole decoded document is held to these limits, so every later
step can trust that numbers are finite floats or modest integers, strings are short valid
Unicode, keys are strings and nesting is shallow. Nesting is measured on the text, before the
recursive decoders run (``json_nesting_depth``, ``yaml_nesting_depth``), so a deep document is
refused with a reason instead of a ``RecursionError``. The walk itself is iterative and counts
values, which also stops YAML alias bombs and self-referencing anchors.

These numbers are part of the contract: docs/mqtt.md and the README list them.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np
import yaml

MAX_NESTING = 32            # containers inside containers (a GeoJSON MultiPolygon needs 8)
MAX_VALUES = 1_000_000      # values in one document, aliases counted each time they are used
MAX_STRING_CHARS = 4096     # any string (a description, say)
MAX_NAME_CHARS = 200        # a mission's name
MAX_ID_CHARS = 64           # ids of waypoints, targets, obstacles and zones
MAX_EVENT_ID_CHARS = 128    # the id of an MQTT event
MAX_POLYGON_VERTICES = 1000
MAX_INTEGER = 10**18        # larger integers are refused (no field needs them; floats cannot hold them)
SHOWN_CHARS = 60            # how much of an offending value an error message quotes

_JSON_STRING = re.compile(r'"(?:[^"\\]++|\\.)*+"', re.DOTALL)  # possessive: linear time
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class LimitExceeded(ValueError):
    """A document breaks one of the limits above: ``field`` names where, ``problem`` what."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = one_line(field, 120)
        self.problem = one_line(problem)
        super().__init__(f"{self.field}: {self.problem}" if self.field else self.problem)


def one_line(text: str, limit: int = 400) -> str:
    """``text`` as one printable line of valid UTF-8: control characters and lone surrogates
    escaped, cut at ``limit`` characters. Error messages quote user input; this keeps them
    one line, loggable and publishable whatever that input was."""
    safe = text.encode("utf-8", "backslashreplace").decode("utf-8")
    safe = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in safe)
    return safe if len(safe) <= limit else safe[: limit - 1] + "…"


def shown(value: Any, *, json_strings: bool = False) -> str:
    """A short, one-line rendering of an offending value for an error message (strings in
    Python's quotes, as the mission schema words them, or JSON's, as the MQTT contract does)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= MAX_INTEGER:
        return f"an integer of {len(str(abs(value)))} digits"
    if isinstance(value, str) and not json_strings:
        return one_line(repr(value[: SHOWN_CHARS * 2]), SHOWN_CHARS)
    try:
        text = json.dumps(value[: SHOWN_CHARS * 2] if isinstance(value, str) else value, ensure_ascii=True,
                          allow_nan=True, default=repr)
    except (ValueError, TypeError, RecursionError):
        text = type(value).__name__
    return one_line(text, SHOWN_CHARS)


def json_nesting_depth(text: str, limit: int = MAX_NESTING) -> int:
    """How deeply arrays and objects nest in JSON ``text`` (strings skipped), measured without
    decoding it. Stops counting past ``limit`` + 1. Malformed text gets some number; the
    decoder then reports the syntax error."""
    if "[" not in text and "{" not in text:
        return 0
    bare = _JSON_STRING.sub("", text).encode("utf-8", "surrogatepass")
    codes = np.frombuffer(bare, dtype=np.uint8)
    steps = np.zeros(len(codes), dtype=np.int32)
    steps[(codes == ord("[")) | (codes == ord("{"))] = 1
    steps[(codes == ord("]")) | (codes == ord("}"))] = -1
    return int(min(np.cumsum(steps).max(initial=0), limit + 1))


def scan_top_level_id(text: str, key: str = "id") -> str | None:
    """The string value of ``key`` at the top level of the JSON object ``text``, found without
    decoding the document (which may be too deep, too large or broken elsewhere): one linear pass,
    strings skipped, so a payload refused for its limits can still be answered under its id.
    None when the text is no object, the key is absent at the top level (or there twice: which
    would the sender mean?), or its value is no string."""
    depth, i, n = 0, 0, len(text)
    expect_key = False
    found: list[str | None] = []
    while i < n:
        c = text[i]
        if c == '"':
            match = _JSON_STRING.match(text, i)
            if match is None:
                return None
            token, i = match.group(), match.end()
            if depth == 1 and expect_key:
                expect_key = False
                j = _skip_blanks(text, i)
                if j < n and text[j] == ":" and _json_string_value(token) == key:
                    k = _skip_blanks(text, j + 1)
                    value = _JSON_STRING.match(text, k) if k < n and text[k] == '"' else None
                    found.append(_json_string_value(value.group()) if value is not None else None)
                    if len(found) > 1:
                        return None
            continue
        if c in "{[":
            depth += 1
            expect_key = depth == 1 and c == "{"
        elif c in "}]":
            depth -= 1
            if depth <= 0:
                break
        elif c == "," and depth == 1:
            expect_key = True
        i += 1
    return found[0] if len(found) == 1 else None


def _skip_blanks(text: str, i: int) -> int:
    while i < len(text) and text[i] in " \t\r\n":
        i += 1
    return i


def _json_string_value(token: str) -> str | None:
    try:
        value = json.loads(token)
    except ValueError:
        return None
    return value if isinstance(value, str) else None


def yaml_nesting_depth(text: str, limit: int = MAX_NESTING) -> int:
    """How deeply sequences and mappings nest in YAML ``text``, from the parser's event stream
    (the parser keeps its own stack; the composer that builds values recurses). Stops reading
    once past ``limit``. Raises ``yaml.YAMLError`` for text that is not YAML."""
    depth = deepest = 0
    for event in yaml.parse(text, Loader=_YAML_LOADER):
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            deepest = max(deepest, depth)
            if deepest > limit:
                break
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
    return deepest


def load_yaml(text: str) -> Any:
    """YAML ``text`` as plain values (the safe loader, in C where PyYAML has it), nesting checked
    first. Raises LimitExceeded or ``yaml.YAMLError``."""
    if yaml_nesting_depth(text) > MAX_NESTING:
        raise LimitExceeded("", f"nested deeper than {MAX_NESTING} levels")
    return yaml.load(text, Loader=_YAML_LOADER)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for key, value in pairs:
        if key in result:
            raise ValueError(f"duplicate key {shown(key)}")
        result[key] = value
    return result


def load_json(text: str) -> Any:
    """Strict JSON (no NaN or Infinity, no duplicate keys), nesting checked first.
    Raises LimitExceeded or ``ValueError`` (``json.JSONDecodeError`` for syntax)."""
    if json_nesting_depth(text) > MAX_NESTING:
        raise LimitExceeded("", f"nested deeper than {MAX_NESTING} levels")
    return json.loads(text, object_pairs_hook=_unique_keys, parse_constant=_reject_constant)


def check_document(value: Any, root: str = "") -> None:
    """Hold a decoded document to the limits, without recursion.

    Raises LimitExceeded naming the first offending place (``targets[2].at[0]``) and problem.
    """
    stack: list[tuple[Any, str, int]] = [(value, root, 0)]
    seen = 0
    while stack:
        item, where, depth = stack.pop()
        seen += 1
        if seen > MAX_VALUES:
            raise LimitExceeded(root, f"more than {MAX_VALUES} values (YAML aliases count each time used)")
        if isinstance(item, dict):
            _check_depth(where, depth)
            for key, sub in item.items():
                if not isinstance(key, str):
                    raise LimitExceeded(where, f"key {shown(key)} is not a string")
                _check_string(key, f"{where} key")
                stack.append((sub, f"{where}.{key}" if where else key, depth + 1))
        elif isinstance(item, list | tuple):
            _check_depth(where, depth)
            stack.extend((sub, f"{where}[{i}]", depth + 1) for i, sub in enumerate(item))
        elif isinstance(item, str):
            _check_string(item, where)
        elif isinstance(item, bool) or item is None:
            continue
        elif isinstance(item, int):
            if abs(item) >= MAX_INTEGER:
                raise LimitExceeded(where, f"number out of range ({shown(item)}; the limit is 1e18)")
        elif isinstance(item, float):
            if not math.isfinite(item):
                raise LimitExceeded(where, "must be finite (a number out of range)")
        else:
            # YAML can make dates, bytes and sets; no field takes them.
            raise LimitExceeded(where, f"unsupported value of type {type(item).__name__}")


def _check_depth(where: str, depth: int) -> None:
    if depth >= MAX_NESTING:
        raise LimitExceeded(where, f"nested deeper than {MAX_NESTING} levels")


def _check_string(text: str, where: str) -> None:
    if len(text) > MAX_STRING_CHARS:
        raise LimitExceeded(where, f"string longer than {MAX_STRING_CHARS} characters ({len(text)})")
    if not text.isascii():
        try:
            text.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise LimitExceeded(where, f"invalid Unicode: lone surrogate at character {exc.start}") from None
