"""Reading sensor fields (CSV, GeoJSON, TSPLIB) and plan files; the planner's only disk access.

Geographic inputs (CSV `id,lat,lon` and GeoJSON) are projected to a local East-North-Up frame
in metres: WGS84 geodetic -> ECEF -> ENU at the origin, at height 0. The origin is the mean
latitude and longitude of the field (or the one given, e.g. a previous plan's), and it goes
into the plan, so the projection can be inverted.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from shared_state.canonical import brief
from shared_state.checks import MAX_COORD_M
from shared_state.model import MAX_SENSORS
from shared_state.plan import ID_RE, PlanError, PlanRecord, plan_from_map

Point = tuple[float, float]
WGS84_A = 6378137.0  # semi-major axis, metres
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


# A field of MAX_SENSORS sensors is a few MB in any of the formats: a bigger file is refused
# before it is read, so a mistaken or hostile file costs neither seconds nor gigabytes.
MAX_FILE_BYTES = 32 << 20


class InputError(ValueError):
    """A sensor or plan file that cannot be used; the message is one line for the user."""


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


def _number(text: object, what: str) -> float:
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"Expected a number for {what}, got {brief(text)}") from None
    if not math.isfinite(v):
        raise InputError(f"Expected a finite number for {what}, got {brief(text)}")
    return v


def _add(out: dict[str, Point], sid: str, point: Point) -> None:
    if not ID_RE.match(sid):
        raise InputError(f"Expected a sensor id matching {ID_RE.pattern}, got {brief(sid)}")
    if sid in out:
        raise InputError(f"Expected unique sensor ids, {sid!r} appears twice")
    if len(out) >= MAX_SENSORS:
        raise InputError(f"Expected at most {MAX_SENSORS} sensors, got more")
    out[sid] = point


def _geo(raw: dict[str, Point], origin: Point | None) -> tuple[dict[str, Point], Point]:
    for sid, (lat, lon) in raw.items():
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise InputError(f"Expected latitude in [-90, 90] and longitude in [-180, 180] for {sid!r}")
    if origin is None:
        lats = sorted(v[0] for v in raw.values())
        lons = sorted(v[1] for v in raw.values())
        origin = (math.fsum(lats) / len(lats), math.fsum(lons) / len(lons))
    return {sid: to_enu(lat, lon, origin) for sid, (lat, lon) in raw.items()}, origin


def _read_csv(text: str, origin: Point | None) -> tuple[dict[str, Point], Point | None]:
    rows = ((n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1)
            if any(c.strip() for c in r))
    raw: dict[str, Point] = {}
    try:
        first = next(rows, None)
        if first is None:
            raise InputError("Expected a CSV header id,x,y or id,lat,lon, got an empty file")
        header = [c.strip().lower() for c in first[1]]
        if header not in (["id", "x", "y"], ["id", "lat", "lon"]):
            raise InputError("Expected a CSV header id,x,y or id,lat,lon, got "
                             f"{brief(','.join(header))}")
        for line, r in rows:
            if len(r) != 3:
                raise InputError(f"Expected 3 fields on CSV line {line}, got {len(r)}")
            sid = r[0].strip()
            _add(raw, sid, (_number(r[1].strip(), f"{header[1]} of {brief(sid)}"),
                            _number(r[2].strip(), f"{header[2]} of {brief(sid)}")))
    except csv.Error as e:  # a field over the csv module's limit, a NUL byte
        raise InputError(f"Expected CSV, got {e}") from None
    if header[1] == "lat" and raw:
        return _geo(raw, origin)
    return raw, None


def _read_geojson(text: str, origin: Point | None) -> tuple[dict[str, Point], Point | None]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"Expected GeoJSON, got invalid JSON ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise InputError("Expected GeoJSON, got JSON nested too deep to read") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise InputError("Expected a GeoJSON FeatureCollection")
    features = doc.get("features")
    if not isinstance(features, list):
        raise InputError("Expected a list of features in the FeatureCollection")
    raw: dict[str, Point] = {}
    for i, f in enumerate(features):
        geom = f.get("geometry") if isinstance(f, dict) else None
        props = f.get("properties") if isinstance(f, dict) else None
        if not isinstance(geom, dict) or geom.get("type") != "Point":
            raise InputError(f"Expected feature {i} to be a Point")
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or len(coords) not in (2, 3):
            raise InputError(f"Expected [lon, lat] coordinates in feature {i}")
        sid = props.get("id") if isinstance(props, dict) else None
        if isinstance(sid, bool) or not isinstance(sid, str | int):
            raise InputError(f"Expected properties.id (a string) in feature {i}")
        sid = str(sid)
        lon = _number(coords[0], f"longitude of {sid!r}")
        lat = _number(coords[1], f"latitude of {sid!r}")
        _add(raw, sid, (lat, lon))
    if not raw:
        return raw, None
    return _geo(raw, origin)


def _read_tsp(text: str) -> dict[str, Point]:
    out: dict[str, Point] = {}
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.strip().upper().startswith("NODE_COORD_SECTION")), None)
    if start is None:
        raise InputError("Expected a NODE_COORD_SECTION in the TSPLIB file")
    for ln in lines[start + 1:]:
        parts = ln.split()
        if not parts:
            continue
        if parts[0].upper() == "EOF" or not parts[0].lstrip("-").isdigit():
            break
        if len(parts) < 3:
            raise InputError(f"Expected 'node x y' in NODE_COORD_SECTION, got {ln.strip()!r}")
        sid = parts[0]
        _add(out, sid, (_number(parts[1], f"x of node {sid}"), _number(parts[2], f"y of node {sid}")))
    return out


def read_sensors(path: str | Path, origin: Point | None = None) -> tuple[dict[str, Point], Point | None]:
    """Sensors of a field file: id -> (x, y) metres, and the (lat, lon) origin if projected."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".csv", ".geojson", ".json", ".tsp"):
        raise InputError(f"Expected a .csv, .geojson, .json or .tsp sensor file, got {p.name!r}")
    text = _read_text(p)
    if not text.strip():
        raise InputError(f"Expected sensors in {p.name!r}, got an empty file")
    if suffix == ".csv":
        sensors, used = _read_csv(text, origin)
    elif suffix == ".tsp":
        sensors, used = _read_tsp(text), None
    else:
        sensors, used = _read_geojson(text, origin)
    if not sensors:
        raise InputError(f"Expected at least one sensor in {p.name!r}, got none")
    for sid, (x, y) in sensors.items():
        # one bound for coordinates from files and from the wire (shared_state.checks)
        if abs(x) > MAX_COORD_M or abs(y) > MAX_COORD_M:
            raise InputError(f"Expected |x|, |y| <= {MAX_COORD_M:g} m for sensor {sid!r}, "
                             f"got ({x:g}, {y:g})")
    return sensors, used


def _read_text(p: Path) -> str:
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"Expected a file of at most {MAX_FILE_BYTES >> 20} MiB, "
                             f"{p.name!r} has {size / 2**20:.0f} MiB")
        return p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"Cannot read {str(p)!r}: {getattr(e, 'strerror', None) or e}") from None


def read_plan(path: str | Path) -> PlanRecord:
    """A plan file, validated against the plan contract."""
    p = Path(path)
    text = _read_text(p)
    try:
        return plan_from_map(json.loads(text))
    except json.JSONDecodeError as e:
        raise InputError(f"Expected plan JSON in {p.name!r} ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise InputError(f"Expected plan JSON in {p.name!r}, got JSON nested too deep") from None
    except PlanError as e:
        raise InputError(f"Bad plan {p.name!r}: {e}") from None


def plan_json(record: PlanRecord) -> str:
    """The plan file text: the contract map as JSON, one path per line, newline-terminated."""
    m = record.to_map()
    paths = m.pop("paths")
    head = json.dumps(m, allow_nan=False)[:-1]
    body = ",\n  ".join(json.dumps(p, allow_nan=False) for p in paths)
    return f'{head}, "paths": [\n  {body}\n]}}\n' if paths else f'{head}, "paths": []}}\n'
