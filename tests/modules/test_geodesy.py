"""The WGS84 <-> ENU conversion against pymap3d (the reference it replaced, a test dependency only)."""

from __future__ import annotations

import numpy as np
import pymap3d
from hypothesis import given, settings
from hypothesis import strategies as st

from umca.modules.geodesy import LocalFrame, enu_to_geodetic, geodetic_to_enu
from umca.modules.mission import GeoPoint

LAT = st.floats(-89.9, 89.9)
LON = st.floats(-180.0, 180.0)
ALT = st.floats(-400.0, 9000.0)
OFFSET = st.floats(-30_000.0, 30_000.0)  # a mission's extent and then some


@settings(max_examples=400, deadline=None)
@given(LAT, LON, ALT, OFFSET, OFFSET, st.floats(-500.0, 3000.0))
def test_enu_both_ways_is_pymap3ds(lat0: float, lon0: float, alt0: float, east: float, north: float,
                                   up: float) -> None:
    lat, lon, alt = enu_to_geodetic(east, north, up, lat0, lon0, alt0)
    ref = pymap3d.enu2geodetic(east, north, up, lat0, lon0, alt0)
    assert abs(lat - ref[0]) < 1e-9 and abs(alt - ref[2]) < 1e-6
    assert abs((lon - ref[1] + 180.0) % 360.0 - 180.0) < 1e-9
    back = geodetic_to_enu(lat, lon, alt, lat0, lon0, alt0)
    ref_back = pymap3d.geodetic2enu(ref[0], ref[1], ref[2], lat0, lon0, alt0)
    assert np.allclose(back, ref_back, rtol=0, atol=1e-6)
    assert np.allclose(back, (east, north, up), rtol=0, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(LAT, LON, ALT, st.lists(st.tuples(OFFSET, OFFSET), min_size=1, max_size=20))
def test_a_local_frame_round_trips_at_the_origins_height(lat0: float, lon0: float, alt0: float,
                                                        points: list[tuple[float, float]]) -> None:
    frame = LocalFrame(GeoPoint(lat0, lon0, alt0))
    lat_lon = frame.to_geodetic_many(points)
    assert np.allclose(frame.to_local_many(lat_lon), np.asarray(points), rtol=0, atol=1e-6)
    for (x, y), (lat, lon) in zip(points, lat_lon, strict=True):
        e, n, _ = pymap3d.geodetic2enu(lat, lon, alt0, lat0, lon0, alt0)
        assert abs(e - x) < 1e-6 and abs(n - y) < 1e-6
