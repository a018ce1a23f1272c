"""WGS84 <-> local ENU conversion, used only at the boundaries (reading missions, writing items).

The exact ellipsoidal conversion (no flat-earth approximation) through ECEF, vectorised over numpy
arrays, so a 500-item mission converts in one call: the standard formulas (geodetic to ECEF in
closed form, the ENU rotation, ECEF to geodetic by Bowring's iteration, converged to the last
digit near the surface). pymap3d computed it before; it is kept as the tests' reference
(``tests/modules/test_geodesy.py``: the same to 1e-9 degree and 1e-6 m over the globe), not loaded
here: with its dependencies it took ~30 ms of every command's start (benchmarks/cli_bench.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from umca.modules.mission import GeoPoint, Point

EARTH_RADIUS_M = 6_371_000.0  # only seeds the height estimate; the correction makes it exact
WGS84_A = 6_378_137.0  # semi-major axis (m)
WGS84_F = 1 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2 - WGS84_F)  # first eccentricity squared
WGS84_B = WGS84_A * (1 - WGS84_F)  # semi-minor axis (m)

Array = np.ndarray | float


def _ecef(lat: Array, lon: Array, alt: Array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    phi, lam = np.radians(lat), np.radians(lon)
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)
    return ((n + alt) * np.cos(phi) * np.cos(lam), (n + alt) * np.cos(phi) * np.sin(lam),
            (n * (1 - WGS84_E2) + alt) * np.sin(phi))


def _geodetic(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF to latitude, longitude (degrees) and height: Bowring's iteration from his start value;
    the height as p cos(phi) + z sin(phi) - a^2/N, which holds at the poles too."""
    p = np.hypot(x, y)
    phi = np.arctan2(z * WGS84_A, p * WGS84_B)  # the reduced latitude, close already
    for _ in range(4):  # each step squares the error: ~1e-15 rad after three near the surface
        n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)
        h = p * np.cos(phi) + z * np.sin(phi) - WGS84_A ** 2 / n
        phi = np.arctan2(z, p * (1 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)
    h = p * np.cos(phi) + z * np.sin(phi) - WGS84_A ** 2 / n
    return np.degrees(phi), np.degrees(np.arctan2(y, x)), h


def geodetic_to_enu(lat: Array, lon: Array, alt: Array, lat0: float, lon0: float,
                    alt0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East, north, up (m) of WGS84 positions about the origin ``lat0, lon0, alt0`` (degrees, m)."""
    x, y, z = _ecef(lat, lon, alt)
    x0, y0, z0 = _ecef(lat0, lon0, alt0)
    dx, dy, dz = x - x0, y - y0, z - z0
    phi, lam = np.radians(lat0), np.radians(lon0)
    east = -np.sin(lam) * dx + np.cos(lam) * dy
    north = -np.sin(phi) * np.cos(lam) * dx - np.sin(phi) * np.sin(lam) * dy + np.cos(phi) * dz
    up = np.cos(phi) * np.cos(lam) * dx + np.cos(phi) * np.sin(lam) * dy + np.sin(phi) * dz
    return east, north, up


def enu_to_geodetic(east: Array, north: Array, up: Array, lat0: float, lon0: float,
                    alt0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """WGS84 latitude, longitude (degrees) and height of ENU positions about the origin."""
    phi, lam = np.radians(lat0), np.radians(lon0)
    x0, y0, z0 = _ecef(lat0, lon0, alt0)
    dx = -np.sin(lam) * east - np.sin(phi) * np.cos(lam) * north + np.cos(phi) * np.cos(lam) * up
    dy = np.cos(lam) * east - np.sin(phi) * np.sin(lam) * north + np.cos(phi) * np.sin(lam) * up
    dz = np.cos(phi) * north + np.sin(phi) * up
    return _geodetic(x0 + dx, y0 + dy, z0 + dz)


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """The planar ENU frame about a mission origin."""

    origin: GeoPoint

    def to_local(self, lat_deg: float, lon_deg: float) -> Point:
        east, north, _ = geodetic_to_enu(
            lat_deg, lon_deg, self.origin.alt_m,
            self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m,
        )
        return (float(east), float(north))

    def to_geodetic(self, point: Point) -> tuple[float, float]:
        lat, lon = self.to_geodetic_many([point])[0]
        return (float(lat), float(lon))

    def to_geodetic_many(self, points: Sequence[Point]) -> np.ndarray:
        """``(N, 2)`` array of ``[lat_deg, lon_deg]`` for ``N`` local points; inverse of :meth:`to_local`.

        A local point is the east/north of a position at the origin's height, not on the tangent
        plane (which rises about d^2/2R above it); a plain ``enu2geodetic(x, y, 0)`` would come back
        from :meth:`to_local` short by about d^3/2R^2 (1 mm at 4 km, 10 cm at 20 km). So the point
        is put at the tangent-plane height that lands on the origin's height: first the spherical
        estimate ``-d^2/2R``, then corrected once by the height error it leaves (sub-micrometre
        within 20 km, two vectorised calls).
        """
        if len(points) == 0:
            return np.zeros((0, 2))
        xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        o = self.origin
        up = -(xy[:, 0] ** 2 + xy[:, 1] ** 2) / (2 * EARTH_RADIUS_M)
        _, _, height = enu_to_geodetic(xy[:, 0], xy[:, 1], up, o.lat_deg, o.lon_deg, o.alt_m)
        up = up - (np.asarray(height, dtype=np.float64) - o.alt_m)
        lat, lon, _ = enu_to_geodetic(xy[:, 0], xy[:, 1], up, o.lat_deg, o.lon_deg, o.alt_m)
        return np.column_stack([np.asarray(lat, dtype=np.float64).reshape(-1),
                                np.asarray(lon, dtype=np.float64).reshape(-1)])

    def to_local_many(self, lat_lon: np.ndarray) -> np.ndarray:
        """``(N, 2)`` array of local ``[x, y]`` for ``N`` ``[lat, lon]`` rows."""
        ll = np.asarray(lat_lon, dtype=np.float64).reshape(-1, 2)
        east, north, _ = geodetic_to_enu(
            ll[:, 0], ll[:, 1], np.full(len(ll), self.origin.alt_m),
            self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m,
        )
        return np.column_stack([east, north])
