"""Reading sensor fields (CSV, GeoJSON, KML, TSPLIB) and plan files; the planner's only disk access.

Geographic inputs (CSV `id,lat,lon`, GeoJSON and KML) are projected to a local East-North-Up
frame in metres (planner.geodesy: WGS84 geodetic -> ECEF -> ENU at the origin, at height 0). The
origin is the mean latitude and longitude of the field (or the one given, e.g. a previous
plan's), and it goes into the plan, so the projection can be inverted. The planner, the agents
and the harness all read sensor files here.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

from planner.geodesy import from_enu, to_enu
from shared_state.canonical import brief
from shared_state.checks import MAX_COORD_M
from shared_state.model import MAX_SENSORS
from shared_state.plan import ID_RE, PlanError, PlanRecord, plan_from_map

Point = tuple[float, float]
__all__ = ["MAX_FILE_BYTES", "InputError", "SensorField", "from_enu", "plan_json", "read_field",
           "read_plan", "read_sensors", "to_enu"]

# A field of MAX_SENSORS sensors is a few MB in any of the formats: a bigger file is refused
# before it is read, so a mistaken or hostile file costs neither seconds nor gigabytes.
MAX_FILE_BYTES = 32 << 20


class InputError(ValueError):
    """A sensor or plan file that cannot be used; the message is one line for the user."""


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


# Column names a CSV header may use, in any order and any case; other columns are ignored.
_CSV_FRAMES = (("x", "y"), ("lat", "lon"))


def _csv_columns(first: list[str], name: str) -> tuple[int, int, int, bool, list[str]]:
    """Where id and the two coordinates are, whether they are degrees, and the ignored columns."""
    header = [c.strip().lower() for c in first]
    shown = brief(",".join(header))
    twice = sorted({c for c in header if c and header.count(c) > 1})
    if twice:
        raise InputError(f"Expected distinct CSV column names, got {twice[0]!r} twice in {name!r}")
    found = [pair for pair in _CSV_FRAMES if set(pair) <= set(header)]
    if "id" not in header or len(found) != 1:
        why = ", not both" if len(found) > 1 else ""
        raise InputError("Expected a CSV header with id and x,y or lat,lon (any order, any case"
                         f"{why}), got {shown}")
    a, b = found[0]
    extra = [c or "(unnamed)" for c in header if c not in ("id", a, b)]
    return header.index("id"), header.index(a), header.index(b), a == "lat", extra


def _read_csv(text: str, name: str, origin: Point | None,
              notes: list[str]) -> tuple[dict[str, Point], Point | None]:
    rows = ((n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1)
            if any(c.strip() for c in r))
    raw: dict[str, Point] = {}
    try:
        first = next(rows, None)
        if first is None:
            raise InputError("Expected a CSV header id,x,y or id,lat,lon, got an empty file")
        width = len(first[1])
        i_id, i_a, i_b, geo, extra = _csv_columns(first[1], name)
        a, b = ("lat", "lon") if geo else ("x", "y")
        for line, r in rows:
            if len(r) != width:
                raise InputError(f"Expected {width} fields on CSV line {line}, got {len(r)}")
            sid = r[i_id].strip()
            _add(raw, sid, (_number(r[i_a].strip(), f"{a} of {brief(sid)}"),
                            _number(r[i_b].strip(), f"{b} of {brief(sid)}")))
    except csv.Error as e:  # a field over the csv module's limit, a NUL byte
        raise InputError(f"Expected CSV, got {e}") from None
    if extra:
        notes.append(f"ignored the CSV column{'s' if len(extra) > 1 else ''} "
                     f"{', '.join(extra)} of {name!r}")
    if geo and raw:
        return _geo(raw, origin)
    return raw, None


def _feature_id(f: dict[str, object], i: int) -> str:
    """properties.id or the feature's own `id` (RFC 7946 3.2); both, if given, must agree."""
    props = f.get("properties")
    ids = [v for v in ((props.get("id") if isinstance(props, dict) else None), f.get("id"))
           if v is not None]
    for v in ids:
        if isinstance(v, bool) or not isinstance(v, str | int):
            raise InputError(f"Expected a string id in feature {i}, got {brief(v)}")
    if not ids:
        raise InputError(f"Expected properties.id or an id (a string) in feature {i}")
    if len({str(v) for v in ids}) > 1:
        raise InputError(f"Expected one id in feature {i}, got properties.id {brief(ids[0])} "
                         f"and id {brief(ids[1])}")
    return str(ids[0])


def _read_geojson(text: str, name: str, origin: Point | None,
                  notes: list[str]) -> tuple[dict[str, Point], Point | None]:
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
    skipped: dict[str, int] = {}
    for i, f in enumerate(features):
        geom = f.get("geometry") if isinstance(f, dict) else None
        if isinstance(f, dict) and "geometry" in f and geom is None:
            # RFC 7946 3.2: an unlocated feature (what uav-plan export writes for an empty path)
            skipped["without geometry"] = skipped.get("without geometry", 0) + 1
            continue
        if not isinstance(f, dict) or not isinstance(geom, dict) \
                or not isinstance(geom.get("type"), str):
            raise InputError(f"Expected feature {i} to be a Point")
        if geom["type"] != "Point":  # paths, areas: what uav-plan export writes beside sensors
            skipped[geom["type"]] = skipped.get(geom["type"], 0) + 1
            continue
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or len(coords) not in (2, 3):
            raise InputError(f"Expected [lon, lat] coordinates in feature {i}")
        sid = _feature_id(f, i)
        lon = _number(coords[0], f"longitude of {sid!r}")
        lat = _number(coords[1], f"latitude of {sid!r}")
        _add(raw, sid, (lat, lon))
    if skipped:
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(skipped.items()))
        notes.append(f"ignored the features of {name!r} that are not Points ({kinds})")
    if not raw:
        return raw, None
    return _geo(raw, origin)


def _local(tag: object) -> str:
    """An XML tag without its namespace: KML 2.0, 2.1, 2.2 and none all name a Placemark alike."""
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _read_kml(text: str, name: str, origin: Point | None,
              notes: list[str]) -> tuple[dict[str, Point], Point | None]:
    # KML needs no DTD: refusing one refuses entity expansion (billion laughs) and external
    # entities outright, whatever the XML parser underneath would do with them.
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise InputError(f"Expected KML without a DOCTYPE or entities in {name!r}")
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as e:
        raise InputError(f"Expected KML, got invalid XML in {name!r} ({e})") from None
    if _local(root.tag) != "kml":
        raise InputError(f"Expected a <kml> document in {name!r}, got <{_local(root.tag)}>")
    raw: dict[str, Point] = {}
    skipped = 0
    for i, pm in enumerate(e for e in root.iter() if _local(e.tag) == "Placemark"):
        points = [e for e in pm.iter() if _local(e.tag) == "Point"]
        if not points:  # a path or an area (what uav-plan export writes beside the sensors)
            skipped += 1
            continue
        if len(points) > 1:
            raise InputError(f"Expected one Point in Placemark {i} of {name!r}, got {len(points)}")
        label = next((e.text for e in pm if _local(e.tag) == "name"), None)
        sid = (label or "").strip()
        if not sid:
            raise InputError(f"Expected a <name> (the sensor id) in Placemark {i} of {name!r}")
        coords = next((e.text for e in points[0] if _local(e.tag) == "coordinates"), None)
        parts = (coords or "").strip().split(",")
        if len(parts) not in (2, 3) or any(not p.strip() for p in parts):
            raise InputError(f"Expected <coordinates>lon,lat[,alt]</coordinates> for {brief(sid)}")
        lon = _number(parts[0].strip(), f"longitude of {brief(sid)}")
        lat = _number(parts[1].strip(), f"latitude of {brief(sid)}")
        _add(raw, sid, (lat, lon))
    if skipped:
        notes.append(f"ignored {skipped} Placemark{'s' if skipped > 1 else ''} of {name!r} "
                     "without a Point")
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


@dataclass(frozen=True, slots=True)
class SensorField:
    """A sensor file read: id -> (x, y) metres, the (lat, lon) origin if it was projected, and
    notes for the user (columns or features ignored); the caller decides whether to show them."""

    sensors: dict[str, Point]
    origin: Point | None
    notes: tuple[str, ...] = ()


SENSOR_SUFFIXES = (".csv", ".geojson", ".json", ".kml", ".tsp")


def read_field(path: str | Path, origin: Point | None = None) -> SensorField:
    """Sensors of a field file (CSV, GeoJSON, KML, TSPLIB), projected to metres if in degrees.

    `origin` fixes the (lat, lon) of the local frame (a previous plan's); without it a file in
    degrees is projected around its mean latitude and longitude. Bad input raises InputError.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SENSOR_SUFFIXES:
        raise InputError(f"Expected a .csv, .geojson, .json, .kml or .tsp sensor file, got {p.name!r}")
    text = _read_text(p)
    if not text.strip():
        raise InputError(f"Expected sensors in {p.name!r}, got an empty file")
    notes: list[str] = []
    if suffix == ".csv":
        sensors, used = _read_csv(text, p.name, origin, notes)
    elif suffix == ".tsp":
        sensors, used = _read_tsp(text), None
    elif suffix == ".kml":
        sensors, used = _read_kml(text, p.name, origin, notes)
    else:
        sensors, used = _read_geojson(text, p.name, origin, notes)
    if not sensors:
        raise InputError(f"Expected at least one sensor in {p.name!r}, got none")
    for sid, (x, y) in sensors.items():
        # one bound for coordinates from files and from the wire (shared_state.checks)
        if abs(x) > MAX_COORD_M or abs(y) > MAX_COORD_M:
            raise InputError(f"Expected |x|, |y| <= {MAX_COORD_M:g} m for sensor {sid!r}, "
                             f"got ({x:g}, {y:g})")
    return SensorField(sensors, used, tuple(notes))


def read_sensors(path: str | Path, origin: Point | None = None) -> tuple[dict[str, Point], Point | None]:
    """Sensors of a field file: id -> (x, y) metres, and the (lat, lon) origin if projected."""
    f = read_field(path, origin)
    return f.sensors, f.origin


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
