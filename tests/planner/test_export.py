"""`uav-plan export`: each mission format checked against what its consumers read.

QGroundControl .plan against a schema written from QGC's plan-file format and its loader
(MissionController::_loadJsonMissionFileV2, MissionItem::load, SimpleMissionItem::load,
PlanMasterController: required keys and types); WPL 110 by the column layout QGC's text loader
splits; GeoJSON by RFC 7946; KML as well-formed KML 2.2. Round trips go back through the
planner's own readers and projection: within 1 cm of the plan's sensors.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import pytest

from planner import PlannerParams, plan
from planner.cli import main
from planner.export import (
    KML_NS,
    MAV_CMD_DO_JUMP,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MissionParams,
    geojson,
    kml,
    qgc_plan,
    routes,
    wpl,
)
from planner.fileio import from_enu, plan_json, read_field, read_sensors
from planner.params import FAST
from planner.record import to_record
from tests.conftest import FIELD124

ORIGIN = (46.5, 6.6)
NUMBER: dict[str, Any] = {"type": "number"}
NUMBER_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}

# QGroundControl's plan file, as its loader reads it. Required keys and types from
# PlanMasterController (fileType "Plan", version 1, groundStation, mission, geoFence,
# rallyPoints objects), _loadJsonMissionFileV2 (plannedHomePosition [lat, lon, alt], items,
# firmwareType required; vehicleType, cruiseSpeed, hoverSpeed, globalPlanAltitudeMode optional),
# MissionItem::load (type "SimpleItem", frame, command, params of 7, params 1-4 a number or null,
# autoContinue; doJumpId optional) and SimpleMissionItem::load (AltitudeMode, Altitude and
# AMSLAltAboveTerrain all or none, a number or null: JsonHelper reads null as NaN), the fence and
# rally point loaders (version 2 with circles and polygons, points).
QGC_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"],
    "properties": {
        "fileType": {"const": "Plan"},
        "version": {"const": 1},
        "groundStation": {"type": "string"},
        "mission": {
            "type": "object",
            "required": ["version", "firmwareType", "plannedHomePosition", "items"],
            "properties": {
                "version": {"const": 2},
                "firmwareType": {"type": "integer"},
                "vehicleType": {"type": "integer"},
                "cruiseSpeed": NUMBER,
                "hoverSpeed": NUMBER,
                "globalPlanAltitudeMode": {"type": "integer"},
                "plannedHomePosition": {"type": "array", "minItems": 3, "maxItems": 3,
                                        "items": NUMBER},
                "items": {"type": "array", "minItems": 1, "items": {
                    "type": "object",
                    "required": ["type", "frame", "command", "params", "autoContinue"],
                    "dependentRequired": {
                        k: ["AltitudeMode", "Altitude", "AMSLAltAboveTerrain"]
                        for k in ("AltitudeMode", "Altitude", "AMSLAltAboveTerrain")},
                    "properties": {
                        "type": {"const": "SimpleItem"},
                        "frame": {"type": "integer"},
                        "command": {"type": "integer"},
                        "params": {"type": "array", "minItems": 7, "maxItems": 7,
                                   "items": NUMBER_OR_NULL},
                        "autoContinue": {"type": "boolean"},
                        "doJumpId": {"type": "integer"},
                        "AltitudeMode": {"type": "integer"},
                        "Altitude": NUMBER_OR_NULL,
                        "AMSLAltAboveTerrain": NUMBER_OR_NULL,
                    },
                }},
            },
        },
        "geoFence": {"type": "object", "required": ["version", "circles", "polygons"],
                     "properties": {"version": {"const": 2}, "circles": {"type": "array"},
                                    "polygons": {"type": "array"}}},
        "rallyPoints": {"type": "object", "required": ["version", "points"],
                        "properties": {"version": {"const": 2}, "points": {"type": "array"}}},
    },
}

TYPES: dict[str, Any] = {
    "object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
    "integer": int, "number": (int, float),
}


def violations(value: Any, schema: Mapping[str, Any], where: str = "$") -> list[str]:
    """A tiny JSON Schema validator: type, const, required, dependentRequired, properties,
    items, minItems, maxItems (what QGC_SCHEMA uses). Booleans are not numbers."""
    bad: list[str] = []
    if "type" in schema:
        kinds = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        ok = any(isinstance(value, TYPES[k]) and not (isinstance(value, bool) and k != "boolean")
                 for k in kinds)
        if not ok:
            return [f"{where}: {value!r} is not {kinds}"]
    if "const" in schema and (value != schema["const"] or type(value) is not type(schema["const"])):
        bad.append(f"{where}: {value!r} != {schema['const']!r}")
    if isinstance(value, dict):
        bad += [f"{where}: missing {k!r}" for k in schema.get("required", []) if k not in value]
        for k, needs in schema.get("dependentRequired", {}).items():
            if k in value:
                bad += [f"{where}: {k!r} without {n!r}" for n in needs if n not in value]
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                bad += violations(value[k], sub, f"{where}.{k}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            bad.append(f"{where}: fewer than {schema['minItems']} items")
        if len(value) > schema.get("maxItems", math.inf):
            bad.append(f"{where}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, v in enumerate(value):
                bad += violations(v, schema["items"], f"{where}[{i}]")
    return bad


def test_the_validator_catches_what_qgc_refuses() -> None:
    sensors = {"a": (0.0, 0.0), "b": (100.0, 0.0)}
    good = qgc_plan(routes(to_record(plan(sensors, ["u"])), sensors, ORIGIN)[0])
    assert violations(good, QGC_SCHEMA) == []
    broken = json.loads(json.dumps(good))
    del broken["rallyPoints"]
    broken["mission"]["items"][1]["params"] = [0, 0, 0, 0, 1, 2]
    del broken["mission"]["items"][2]["Altitude"]
    broken["mission"]["items"][0]["autoContinue"] = 1
    found = violations(broken, QGC_SCHEMA)
    for where in ("$: missing 'rallyPoints'", "items[0].autoContinue", "items[1].params: fewer",
                  "items[2]: 'AltitudeMode' without 'Altitude'"):
        assert any(where in v for v in found), (where, found)


@pytest.fixture
def field(tmp_path: Path) -> tuple[Path, dict[str, tuple[float, float]]]:
    """field124 in degrees around ORIGIN (id,lat,lon CSV) and its metres in the plan's frame."""
    sensors, _ = read_sensors(FIELD124)
    rows = [f"{s},{lat:.10f},{lon:.10f}" for s, (x, y) in sorted(sensors.items())
            for lat, lon in [from_enu(x - 5000.0, y - 5000.0, ORIGIN)]]
    path = tmp_path / "field.csv"
    path.write_text("id,lat,lon\n" + "\n".join(rows) + "\n")
    return path, read_field(path).sensors


def origin_of(path: Path) -> tuple[float, float]:
    origin = read_field(path).origin
    assert origin is not None
    return origin


def flat(points: list[tuple[float, float]]) -> list[float]:
    return [c for q in points for c in q]


def write_plan(tmp_path: Path, sensors: Mapping[str, tuple[float, float]], k: int,
               origin: tuple[float, float] | None, **kw: Any) -> Path:
    p = plan(dict(sensors), [f"uav-{i}" for i in range(k)], replace(FAST, **kw))  # fast: ms
    out = tmp_path / "plan.json"
    out.write_text(plan_json(to_record(p, origin=origin)))
    return out


def export(tmp_path: Path, capsys: pytest.CaptureFixture[str], plan_file: Path, sensors: Path,
           fmt: str, out: str, *flags: str) -> tuple[int, str]:
    code = main(["export", str(plan_file), "--format", fmt, "--sensors", str(sensors),
                 "--out", str(tmp_path / out), *flags])
    return code, capsys.readouterr().err


def test_qgc_plans_one_per_uav_pass_the_schema_and_fly_the_closed_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
    field: tuple[Path, dict[str, tuple[float, float]]],
) -> None:
    path, metres = field
    origin = origin_of(path)
    plan_file = write_plan(tmp_path, metres, 3, origin)
    record = json.loads(plan_file.read_text())
    code, err = export(tmp_path, capsys, plan_file, path, "qgc", "m.plan", "--alt", "42",
                       "--repeat", "5")
    assert code == 0, err
    assert err.count("\n") == 1 and "one file per UAV next to" in err and "m-uav-2.plan" in err
    latlon = {s: from_enu(*xy, origin) for s, xy in metres.items()}
    for p in record["paths"]:
        doc = json.loads((tmp_path / f"m-{p['uav']}.plan").read_text())
        assert violations(doc, QGC_SCHEMA) == []
        items = doc["mission"]["items"]
        assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))  # seq numbers
        assert items[0]["command"] == MAV_CMD_NAV_TAKEOFF
        wps = items[1:-1]
        assert all(it["command"] == MAV_CMD_NAV_WAYPOINT and it["frame"] == 3 for it in wps)
        assert all(it["Altitude"] == 42.0 and it["params"][6] == 42.0 and it["AltitudeMode"] == 1
                   for it in [items[0], *wps])
        flown = [(it["params"][4], it["params"][5]) for it in wps]
        want = [latlon[s] for s in p["sensors"]]
        assert flat(flown) == pytest.approx(flat([*want, want[0]]), abs=1e-8)  # closed
        jump = items[-1]
        assert jump["command"] == MAV_CMD_DO_JUMP and jump["params"][:2] == [wps[0]["doJumpId"], 5]
        assert doc["mission"]["plannedHomePosition"] == pytest.approx([*want[0], 0.0], abs=1e-8)


def test_wpl_columns_and_counts_as_qgc_splits_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
    field: tuple[Path, dict[str, tuple[float, float]]],
) -> None:
    path, metres = field
    origin = origin_of(path)
    plan_file = write_plan(tmp_path, metres, 4, origin)
    record = json.loads(plan_file.read_text())
    code, err = export(tmp_path, capsys, plan_file, path, "wpl", "one.waypoints", "--uav", "uav-1")
    assert code == 0, err
    assert "one.waypoints" in err and "one file per UAV" not in err
    lines = (tmp_path / "one.waypoints").read_text().split("\n")
    assert lines[0] == "QGC WPL 110" and lines[-1] == ""
    rows = [ln.split("\t") for ln in lines[1:-1]]
    assert all(len(r) == 12 for r in rows)  # MissionItem::load(QTextStream) needs exactly 12
    for i, r in enumerate(rows):
        assert int(r[0]) == i and int(r[11]) == 1  # INDEX, AUTOCONTINUE
        assert all(math.isfinite(float(c)) for c in r[4:11])
    assert [r[1] for r in rows] == ["1"] + ["0"] * (len(rows) - 1)  # home is the current item
    sensors = next(p["sensors"] for p in record["paths"] if p["uav"] == "uav-1")
    assert [r[3] for r in rows] == ["16", "22"] + ["16"] * (len(sensors) + 1) + ["177"]
    assert rows[0][2] == "0" and {r[2] for r in rows[1:-1]} == {"3"} and rows[-1][2] == "2"
    want = [from_enu(*metres[s], origin) for s in sensors]
    got = [(float(r[8]), float(r[9])) for r in rows[2:-1]]  # X/LAT, Y/LON
    assert flat(got) == pytest.approx(flat([*want, want[0]]), abs=2e-8)
    assert {float(r[10]) for r in rows[1:-1]} == {30.0} and float(rows[0][10]) == 0.0
    assert float(rows[-1][4]) == 2.0 and float(rows[-1][5]) == 1.0  # DO_JUMP to line 2, once more


def test_geojson_is_rfc7946_and_reads_back_to_the_plans_sensors_within_1_cm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
    field: tuple[Path, dict[str, tuple[float, float]]],
) -> None:
    path, metres = field
    origin = origin_of(path)
    plan_file = write_plan(tmp_path, metres, 5, origin)
    record = json.loads(plan_file.read_text())
    code, err = export(tmp_path, capsys, plan_file, path, "geojson", "m.geojson")
    assert code == 0, err
    doc = json.loads((tmp_path / "m.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc  # RFC 7946 has no crs
    lines = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    points = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    assert all(set(f) >= {"type", "geometry", "properties"} and f["type"] == "Feature"
               for f in doc["features"])
    assert [f["properties"]["uav"] for f in lines] == [p["uav"] for p in record["paths"]]
    for f, p in zip(lines, record["paths"], strict=True):
        coords = f["geometry"]["coordinates"]
        assert len(coords) >= 2 and coords[0] == coords[-1]  # closed
        assert all(5.0 < lon < 8.0 and 45.0 < lat < 48.0 for lon, lat in coords)  # [lon, lat]
        assert f["properties"]["length"] == p["length"] and f["properties"]["epoch"] == 0
    assert sorted(f["properties"]["id"] for f in points) == sorted(metres)
    assert all(f["properties"]["uav"] for f in points)
    # round trip: the file is a sensor field (its LineStrings are skipped with a note)
    back = read_field(tmp_path / "m.geojson", origin=origin)
    assert len(back.notes) == 1 and "LineString" in back.notes[0]
    assert max(math.dist(back.sensors[s], metres[s]) for s in metres) < 0.01


def test_kml_is_well_formed_with_lon_lat_alt_and_reads_back_within_1_cm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
    field: tuple[Path, dict[str, tuple[float, float]]],
) -> None:
    path, metres = field
    origin = origin_of(path)
    plan_file = write_plan(tmp_path, metres, 3, origin)
    record = json.loads(plan_file.read_text())
    code, err = export(tmp_path, capsys, plan_file, path, "kml", "m.kml", "--alt", "55")
    assert code == 0, err
    root = ElementTree.fromstring((tmp_path / "m.kml").read_text())
    ns = {"k": KML_NS}
    assert root.tag == f"{{{KML_NS}}}kml" and root.find("k:Document", ns) is not None
    marks = root.findall(".//k:Placemark", ns)
    lines = [m for m in marks if m.find("k:LineString", ns) is not None]
    points = [m for m in marks if m.find("k:Point", ns) is not None]
    assert [m.findtext("k:name", namespaces=ns) for m in lines] == [p["uav"] for p in record["paths"]]
    assert len(points) == len(metres)
    for m, p in zip(lines, record["paths"], strict=True):
        text = m.findtext("k:LineString/k:coordinates", namespaces=ns) or ""
        triples = [tuple(float(v) for v in t.split(",")) for t in text.split()]
        assert len(triples) == len(p["sensors"]) + 1 and triples[0] == triples[-1]
        assert all(len(t) == 3 and 5.0 < t[0] < 8.0 and 45.0 < t[1] < 48.0 and t[2] == 55.0
                   for t in triples)
    back = read_field(tmp_path / "m.kml", origin=origin)
    assert max(math.dist(back.sensors[s], metres[s]) for s in metres) < 0.01


def test_a_plan_in_metres_needs_origin_and_then_round_trips(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    metres, _ = read_sensors(FIELD124)
    plan_file = write_plan(tmp_path, metres, 2, None)
    code, err = export(tmp_path, capsys, plan_file, FIELD124, "geojson", "m.geojson")
    assert code == 2 and err.count("\n") == 1 and "--origin" in err
    assert not (tmp_path / "m.geojson").exists()
    code, err = export(tmp_path, capsys, plan_file, FIELD124, "geojson", "m.geojson",
                       "--origin=-33.86,151.21")
    assert code == 0, err
    back = read_field(tmp_path / "m.geojson", origin=(-33.86, 151.21))
    assert max(math.dist(back.sensors[s], metres[s]) for s in metres) < 0.01


def test_a_depot_path_starts_and_ends_at_the_depot(
    tmp_path: Path, square4: dict[str, tuple[float, float]]
) -> None:
    rec = to_record(plan(square4, ["u0", "u1"], PlannerParams(depot=(50.0, 50.0))))
    rts = routes(rec, square4, ORIGIN)
    depot = from_enu(50.0, 50.0, ORIGIN)
    for r in rts:
        assert r.loop()[0] == r.loop()[-1] == depot
        items = qgc_plan(r)["mission"]["items"]
        assert (items[1]["params"][4], items[1]["params"][5]) == pytest.approx(depot, abs=1e-8)
    coords = geojson(rts, 0)["features"][0]["geometry"]["coordinates"]
    assert coords[0] == coords[-1] == pytest.approx([depot[1], depot[0]], abs=1e-8)


def test_empty_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                     two_uavs_one_sensor: tuple[dict[str, tuple[float, float]], list[str]]) -> None:
    sensors, uavs = two_uavs_one_sensor
    rec = to_record(plan(sensors, uavs), origin=ORIGIN)
    (tmp_path / "p.json").write_text(plan_json(rec))
    (tmp_path / "s.csv").write_text("id,x,y\ns,1,2\n")
    idle = next(p.uav for p in rec.paths if not p.sensors)
    code, err = export(tmp_path, capsys, tmp_path / "p.json", tmp_path / "s.csv", "qgc", "m.plan")
    assert code == 0 and f"no mission for {idle}" in err
    assert sorted(p.name for p in tmp_path.glob("m*.plan")) == [
        f"m-{p.uav}.plan" for p in rec.paths if p.sensors]
    code, err = export(tmp_path, capsys, tmp_path / "p.json", tmp_path / "s.csv", "wpl", "x",
                       "--uav", idle)
    assert code == 2 and err.count("\n") == 1 and "empty" in err
    doc = geojson(routes(rec, sensors, ORIGIN), rec.epoch)
    by = {f["properties"]["uav"]: f["geometry"] for f in doc["features"] if "uav" in f["properties"]
          and "id" not in f["properties"]}
    assert by[idle] is None  # RFC 7946 3.2: an unlocated feature
    one = by[next(u for u in by if u != idle)]
    assert one["type"] == "LineString" and len(one["coordinates"]) == 2  # [p, p]: closed
    ElementTree.fromstring(kml(routes(rec, sensors, ORIGIN), 0))  # well formed without geometry


def test_the_converters_are_pure_and_deterministic(square4: dict[str, tuple[float, float]]) -> None:
    rec = to_record(plan(square4, ["u0"]))
    r = routes(rec, square4, ORIGIN)
    assert json.dumps(qgc_plan(r[0])) == json.dumps(qgc_plan(routes(rec, square4, ORIGIN)[0]))
    assert wpl(r[0]) == wpl(r[0]) and kml(r, 0) == kml(r, 0)
    with pytest.raises(ValueError, match="Expected coordinates for every sensor"):
        routes(rec, {"a": (0.0, 0.0)}, ORIGIN)
    for bad in ({"alt_m": 0.0}, {"alt_m": math.nan}, {"repeat": 0}, {"repeat": -2},
                {"cruise_speed_mps": -1.0}):
        with pytest.raises(ValueError, match="Expected"):
            MissionParams(**bad)


@pytest.mark.parametrize("flags", [
    ["--format", "qgc", "--uav", "uav-9"],
    ["--format", "qgc", "--alt", "-5"],
    ["--format", "qgc", "--alt", "nan"],
    ["--format", "wpl", "--repeat", "0"],
    ["--format", "kml", "--origin", "1,2"],  # the plan has its own origin
    ["--format", "gpx"],
    ["--format", "geojson", "--sensors", "MISSING.csv"],
    ["--format", "geojson", "--sensors", "SHORT"],  # a sensor of the plan is not in the file
    ["--format", "geojson", "--out", "PLAN"],  # would overwrite the plan
    ["--format", "qgc", "--plan-missing"],
])
def test_bad_export_arguments_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str],
    field: tuple[Path, dict[str, tuple[float, float]]],
) -> None:
    path, metres = field
    plan_file = write_plan(tmp_path, metres, 2, origin_of(path))
    short = tmp_path / "short.csv"
    short.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")
    args = ["export", str(plan_file), "--sensors", str(path), "--out", str(tmp_path / "o.x")]
    args += [{"SHORT": str(short), "PLAN": str(plan_file)}.get(f, f) for f in flags]
    if "--plan-missing" in args:
        args.remove("--plan-missing")
        args[1] = str(tmp_path / "missing.json")
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "o.x").exists() and not list(tmp_path.glob("o-*"))
