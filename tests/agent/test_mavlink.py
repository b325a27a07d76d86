"""MAVLink vehicle: the lat/lon <-> local frame, message handling, and real processes over UDP."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from planner.fileio import from_enu, to_enu

lats = st.floats(-80.0, 80.0)
lons = st.floats(-180.0, 180.0)
metres = st.floats(-50_000.0, 50_000.0)


@settings(max_examples=300, deadline=None)
@given(lats, lons, metres, metres)
def test_from_enu_inverts_to_enu(lat0: float, lon0: float, east: float, north: float) -> None:
    lat, lon = from_enu(east, north, (lat0, lon0))
    assert -90.0 <= lat <= 90.0 and -180.0 <= lon < 180.0
    e, n = to_enu(lat, lon, (lat0, lon0))
    assert abs(e - east) < 1e-6 and abs(n - north) < 1e-6


@settings(max_examples=300, deadline=None)
@given(lats, lons, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_to_enu_then_from_enu_is_the_identity(lat0: float, lon0: float, dlat: float,
                                              dlon: float) -> None:
    lat, lon = lat0 + dlat, (lon0 + dlon + 180.0) % 360.0 - 180.0
    back = from_enu(*to_enu(lat, lon, (lat0, lon0)), (lat0, lon0))
    assert abs(back[0] - lat) < 1e-9
    # compare longitudes on the circle (the antimeridian wraps)
    assert abs(math.remainder(back[1] - lon, 360.0)) < 1e-9


def test_from_enu_by_hand() -> None:
    # on the equator a point 1 degree east lies a*sin(1 deg) east of the origin's tangent plane
    # (a chord, 111311.9 m, not the 111319.5 m arc), at north 0
    lat, lon = from_enu(6378137.0 * math.sin(math.radians(1.0)), 0.0, (0.0, 0.0))
    assert abs(lat) < 1e-12 and abs(lon - 1.0) < 1e-12
    assert from_enu(0.0, 0.0, (45.0, 7.0)) == (45.0, 7.0)
