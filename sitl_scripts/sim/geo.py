"""Local ENU metres about home <-> WGS84, and the planar geometry the fence needs.

An equirectangular projection about home is exact to centimetres over the few kilometres
a mini-UAV flies, and cheap enough to run every physics tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

EARTH_RADIUS_M = 6_378_137.0


def to_local(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """(east, north) metres of (lat, lon) about (lat0, lon0)."""
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return east, north


def to_global(lat0: float, lon0: float, east: float, north: float) -> tuple[float, float]:
    """(lat, lon) degrees of a local (east, north) offset about (lat0, lon0)."""
    lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon


def point_in_polygon(x: float, y: float, polygon: Sequence[tuple[float, float]]) -> bool:
    """Even-odd rule; ``polygon`` is a list of (x, y) vertices, not closed."""
    inside = False
    n = len(polygon)
    j = n - 1
    for i in range(n):
        xi, yi = polygon[i]
        xj, yj = polygon[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


def ip(value: float) -> int:
    """A MAVLink float parameter as an integer; NaN ("unset") reads as 0."""
    return int(value) if math.isfinite(value) else 0
