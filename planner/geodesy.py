"""WGS84 latitude/longitude to and from a local East-North-Up frame in metres (pure arithmetic).

The projection behind every geographic input and output: geodetic -> ECEF -> ENU at an origin,
at height 0. Sensor files in degrees are projected with `to_enu` (planner.fileio); mission files
(planner.export) and the autopilot link (agent) turn metres back into degrees with `from_enu`.
"""

from __future__ import annotations

import math

Point = tuple[float, float]
WGS84_A = 6378137.0  # semi-major axis, metres
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def _ecef(lat: float, lon: float) -> tuple[float, float, float]:
    phi, lam = math.radians(lat), math.radians(lon)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
    return (n * math.cos(phi) * math.cos(lam), n * math.cos(phi) * math.sin(lam),
            n * (1.0 - WGS84_E2) * math.sin(phi))


def to_enu(lat: float, lon: float, origin: Point) -> Point:
    """East and north metres of (lat, lon) in the tangent plane at `origin` (lat0, lon0)."""
    x, y, z = _ecef(lat, lon)
    x0, y0, z0 = _ecef(*origin)
    dx, dy, dz = x - x0, y - y0, z - z0
    phi, lam = math.radians(origin[0]), math.radians(origin[1])
    east = -math.sin(lam) * dx + math.cos(lam) * dy
    north = (-math.sin(phi) * math.cos(lam) * dx - math.sin(phi) * math.sin(lam) * dy
             + math.cos(phi) * dz)
    return (east, north)


def from_enu(east: float, north: float, origin: Point) -> Point:
    """The (lat, lon) at height 0 whose `to_enu` is (east, north): the inverse, by Newton steps."""
    lat, lon = origin
    # the local radii of curvature (meridian, prime vertical) turn the residual metres into
    # degrees; each step shrinks it by the tilt between the two tangent planes, so a field of
    # tens of km converges to 0.1 um in 2-4 steps (not at the poles: a degree of longitude is 0 m)
    for _ in range(20):
        e, n = to_enu(lat, lon, origin)
        de, dn = east - e, north - n
        if abs(de) < 1e-7 and abs(dn) < 1e-7:
            break
        phi = math.radians(lat)
        w = math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
        lat += math.degrees(dn * w**3 / (WGS84_A * (1.0 - WGS84_E2)))
        lon += math.degrees(de * w / (WGS84_A * math.cos(phi)))
    return (lat, (lon + 180.0) % 360.0 - 180.0)  # back into [-180, 180) across the antimeridian
