"""The optional world file: obstacles in local metres about home, for onboard sensing later.

Format (YAML or JSON)::

    obstacles:
      - name: barn            # optional
        height_m: 12          # optional
        polygon: [[10, 20], [30, 20], [30, 40], [10, 40]]   # [east, north] metres

The simulator loads, validates and records the world in the trace; it does not yet collide.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path


class WorldError(ValueError):
    """The world file cannot be read or does not follow the schema."""


@dataclass(frozen=True)
class Obstacle:
    name: str
    polygon: tuple[tuple[float, float], ...]
    height_m: float | None = None


def load_world(path: str | Path) -> tuple[Obstacle, ...]:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise WorldError(f"cannot read world file {path}: {exc.strerror}") from exc
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:
        raise WorldError(f"world file {path} is not valid YAML/JSON: {exc}") from exc
    return parse_world(data, str(path))


def parse_world(data: object, where: str = "world") -> tuple[Obstacle, ...]:
    if not isinstance(data, dict) or not isinstance(data.get("obstacles", []), list):
        raise WorldError(f"{where}: expected a mapping with an 'obstacles' list")
    obstacles = []
    for i, raw in enumerate(data.get("obstacles", [])):
        if not isinstance(raw, dict) or "polygon" not in raw:
            raise WorldError(f"{where}: obstacle {i} needs a 'polygon'")
        try:
            polygon = tuple((float(p[0]), float(p[1])) for p in raw["polygon"])
        except (TypeError, ValueError, IndexError) as exc:
            raise WorldError(f"{where}: obstacle {i} polygon must be [[east, north], ...]") from exc
        if len(polygon) < 3:
            raise WorldError(f"{where}: obstacle {i} polygon needs at least 3 vertices")
        height = raw.get("height_m")
        if height is not None and not isinstance(height, int | float):
            raise WorldError(f"{where}: obstacle {i} height_m must be a number")
        obstacles.append(Obstacle(str(raw.get("name", f"obstacle{i}")), polygon,
                                  None if height is None else float(height)))
    return tuple(obstacles)
