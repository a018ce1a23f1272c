"""WGS84 <-> local ENU conversion, used only at the boundaries (reading missions, writing items).

pymap3d does the exact ellipsoidal conversion (no flat-earth approximation), vectorised over
numpy arrays, so a 500-item mission converts in one call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymap3d

from umca.modules.mission import GeoPoint, Point

EARTH_RADIUS_M = 6_371_000.0  # only seeds the height estimate; the correction makes it exact


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """The planar ENU frame about a mission origin."""

    origin: GeoPoint

    def to_local(self, lat_deg: float, lon_deg: float) -> Point:
        east, north, _ = pymap3d.geodetic2enu(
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
        _, _, height = pymap3d.enu2geodetic(xy[:, 0], xy[:, 1], up, o.lat_deg, o.lon_deg, o.alt_m)
        up = up - (np.asarray(height, dtype=np.float64) - o.alt_m)
        lat, lon, _ = pymap3d.enu2geodetic(xy[:, 0], xy[:, 1], up, o.lat_deg, o.lon_deg, o.alt_m)
        return np.column_stack([np.asarray(lat, dtype=np.float64).reshape(-1),
                                np.asarray(lon, dtype=np.float64).reshape(-1)])

    def to_local_many(self, lat_lon: np.ndarray) -> np.ndarray:
        """``(N, 2)`` array of local ``[x, y]`` for ``N`` ``[lat, lon]`` rows."""
        ll = np.asarray(lat_lon, dtype=np.float64).reshape(-1, 2)
        east, north, _ = pymap3d.geodetic2enu(
            ll[:, 0], ll[:, 1], np.full(len(ll), self.origin.alt_m),
            self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m,
        )
        return np.column_stack([east, north])
