"""Reading mission and domain files (YAML or JSON, plus GeoJSON zone files) at the edge.

Every failure becomes one :class:`~modules.mission_schema.MissionError` line naming the file and
the problem; the pure parsers in :mod:`modules` do the validation.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from umca.modules.domain import Domain, DomainError, parse_domain
from umca.modules.geodesy import LocalFrame
from umca.modules.limits import LimitExceeded, load_json, load_yaml
from umca.modules.mission import MissionSpec, NoFlyZone
from umca.modules.mission_schema import MissionError, parse_mission, parse_origin, zones_from_geojson

MAX_FILE_BYTES = 8 * 1024 * 1024


def _read_structured(path: Path) -> Any:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise MissionError(str(path), "no such file") from None
    except OSError as exc:
        raise MissionError(str(path), f"cannot read: {exc.strerror}") from None
    if path.is_dir():
        raise MissionError(str(path), "is a directory, not a mission file")
    if size > MAX_FILE_BYTES:
        raise MissionError(str(path), f"file larger than {MAX_FILE_BYTES // 1024 // 1024} MiB")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(str(path), f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise MissionError(str(path), f"cannot read: {exc.strerror}") from None
    try:
        if path.suffix.lower() in (".json", ".geojson"):
            return load_json(text)
        return load_yaml(text)
    except LimitExceeded as exc:
        raise MissionError(str(path), exc.problem) from None
    except json.JSONDecodeError as exc:
        raise MissionError(str(path), f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except ValueError as exc:  # a duplicate key, NaN or Infinity, an integer of over 4300 digits
        raise MissionError(str(path), f"invalid JSON: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise MissionError(str(path), f"invalid YAML{where}: {problem}") from None


def load_zones_file(path: Path, frame: LocalFrame) -> list[NoFlyZone]:
    data = _read_structured(path)
    try:
        return zones_from_geojson(data, frame, field=path.name)
    except MissionError as exc:
        raise MissionError(f"{path}: {exc.field}", exc.problem) from None


def load_mission(path: str | Path, *, zones_files: tuple[str | Path, ...] = ()) -> MissionSpec:
    """Read and validate a mission file; ``zones_file`` inside it and ``zones_files`` add zones."""
    path = Path(path)
    data = _read_structured(path)
    if not isinstance(data, dict):
        raise MissionError(str(path), "a mission file must hold a mapping at the top level")
    extra: list[NoFlyZone] = []
    files = [Path(p) for p in zones_files]
    if isinstance(data.get("zones_file"), str):
        files.insert(0, path.parent / data["zones_file"])
    elif "zones_file" in data:
        raise MissionError(f"{path}: zones_file", "expected a path to a GeoJSON file")
    if files:
        try:
            frame = LocalFrame(parse_origin(data.get("origin")))
        except MissionError as exc:
            raise MissionError(f"{path}: {exc.field}", exc.problem) from None
        for f in files:
            extra.extend(load_zones_file(f, frame))
    try:
        return parse_mission(data, extra_zones=extra)
    except MissionError as exc:
        raise MissionError(f"{path}: {exc.field}" if exc.field else str(path), exc.problem) from None


def default_domain_path() -> Path:
    return Path(str(resources.files("umca.config").joinpath("domain.yaml")))


def load_domain(path: str | Path | None = None) -> Domain:
    path = Path(path) if path is not None else default_domain_path()
    try:
        data = _read_structured(path)
    except MissionError as exc:
        raise DomainError(str(exc)) from None
    try:
        return parse_domain(data)
    except DomainError as exc:
        raise DomainError(f"{path}: {exc}") from None
