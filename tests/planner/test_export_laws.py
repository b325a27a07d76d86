"""Codec laws of `uav-plan export` (hypothesis): every mission file reads back to the plan.

Each law goes through the command line, as a user would, on a random field in metres, a random
origin anywhere but the poles (the antimeridian included), random K, with or without a depot:
the positions a consumer reads (GeoJSON and KML through planner.fileio, the one sensor reader;
WPL and QGC .plan by their columns and keys), projected back with planner.geodesy.to_enu, are
the plan's metres within TOL_M, in the plan's order, closed. Degrees carry 8 decimals (1.1 mm
of latitude), so the error is about a millimetre.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from hypothesis import given, settings
from hypothesis import strategies as st

from planner import plan
from planner.cli import main, per_uav_path
from planner.export import KML_NS, MAV_CMD_DO_JUMP, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT
from planner.fileio import plan_json, read_field
from planner.geodesy import to_enu
from planner.params import FAST
from planner.record import to_record
from shared_state.plan import PlanRecord

Point = tuple[float, float]
TOL_M = 0.005  # 8 decimals of a degree are <= 1.1 mm on each axis: 5 mm leaves room, not slack

# quarter metres: duplicates and collinear sets come up, subnormal noise does not
metres = st.integers(-60_000, 60_000).map(lambda v: v / 4.0)
origins = st.tuples(st.floats(-75.0, 75.0), st.floats(-180.0, 180.0))


@dataclass(frozen=True, slots=True)
class Case:
    """A plan over a field in metres, the origin of its frame and the export flags."""

    sensors: dict[str, Point]
    record: PlanRecord
    origin: Point
    origin_in_plan: bool  # else given with --origin (a plan made from a file in metres)
    alt_m: float
    repeat: int

    def loops(self) -> dict[str, list[Point]]:
        """UAV -> the closed loop in metres, as the missions fly it (depot or first sensor)."""
        out: dict[str, list[Point]] = {}
        for p in self.record.paths:
            pts = [self.sensors[s] for s in p.sensors]
            d = self.record.depot
            if pts:
                out[p.uav] = [d, *pts, d] if d is not None else [*pts, pts[0]]
        return out


@st.composite
def cases(draw: st.DrawFn) -> Case:
    n = draw(st.integers(1, 10))
    sensors = {f"s{i:02d}": (draw(metres), draw(metres)) for i in range(n)}
    k = draw(st.integers(1, 4))
    depot = draw(st.none() | st.tuples(metres, metres))
    origin = draw(origins)
    in_plan = draw(st.booleans())
    p = plan(sensors, [f"uav-{i}" for i in range(k)], replace(FAST, depot=depot))
    record = to_record(p, epoch=draw(st.integers(0, 1000)), origin=origin if in_plan else None)
    alt = draw(st.integers(1, 4000).map(lambda v: v / 8.0))
    repeat = draw(st.sampled_from([-1, 1, 2, 7]))
    return Case(sensors, record, origin, in_plan, alt, repeat)


@contextlib.contextmanager
def exported(case: Case, fmt: str, suffix: str) -> Iterator[tuple[Path, Path]]:
    """Run `uav-plan export` on the case in a fresh folder; yield the folder and --out."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "plan.json").write_text(plan_json(case.record))
        (d / "field.csv").write_text(
            "id,x,y\n" + "".join(f"{s},{x!r},{y!r}\n" for s, (x, y) in case.sensors.items()))
        out = d / f"m{suffix}"
        flags = [] if case.origin_in_plan else [f"--origin={case.origin[0]!r},{case.origin[1]!r}"]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(["export", str(d / "plan.json"), "--format", fmt, "--sensors",
                         str(d / "field.csv"), "--out", str(out), "--alt", repr(case.alt_m),
                         "--repeat", str(case.repeat), *flags])
        assert code == 0, err.getvalue()
        yield d, out


def metres_of(lat: float, lon: float, case: Case) -> Point:
    return to_enu(lat, lon, case.origin)


def assert_same_loop(got: list[Point], want: list[Point]) -> None:
    assert len(got) == len(want)
    worst = max(math.dist(a, b) for a, b in zip(got, want, strict=True))
    assert worst < TOL_M, f"{worst * 1000:.2f} mm off"


def mission_files(case: Case, out: Path) -> dict[str, Path]:
    """UAV -> its mission file: F itself for one flying path, else F-<uav>.suffix each."""
    flying = list(case.loops())
    if len(case.record.paths) == 1:
        return {flying[0]: out}
    return {u: per_uav_path(out, u) for u in flying}


# derandomize: the same examples on every run (trio: tests pass deterministically); 6000
# random examples (1500 per law) passed once when the laws were written
LAW = settings(max_examples=80, deadline=None, derandomize=True)


@LAW
@given(cases())
def test_geojson_reads_back_to_the_plans_metres(case: Case) -> None:
    with exported(case, "geojson", ".geojson") as (_, out):
        doc = json.loads(out.read_text())
        back = read_field(out, origin=case.origin)  # the file is a sensor field again
    assert doc["type"] == "FeatureCollection"
    lines = [f for f in doc["features"] if f["properties"].get("id") is None]
    assert [f["properties"]["uav"] for f in lines] == list(case.record.uavs())  # paths first
    loops = case.loops()
    for f, p in zip(lines, case.record.paths, strict=True):
        assert f["properties"]["length"] == p.length
        assert f["properties"]["epoch"] == case.record.epoch
        if p.uav not in loops:
            assert f["geometry"] is None
            continue
        coords = f["geometry"]["coordinates"]
        assert f["geometry"]["type"] == "LineString" and coords[0] == coords[-1]
        # RFC 7946: [lon, lat]; read the other way round, the loop would be metres off
        assert_same_loop([metres_of(lat, lon, case) for lon, lat in coords], loops[p.uav])
    assert sorted(back.sensors) == sorted(case.sensors)
    assert max(math.dist(back.sensors[s], case.sensors[s]) for s in case.sensors) < TOL_M


@LAW
@given(cases())
def test_kml_reads_back_to_the_plans_metres(case: Case) -> None:
    with exported(case, "kml", ".kml") as (_, out):
        root = ElementTree.fromstring(out.read_text())
        back = read_field(out, origin=case.origin)
    ns = {"k": KML_NS}
    loops = case.loops()
    paths = [m for m in root.findall(".//k:Placemark", ns) if m.find("k:Point", ns) is None]
    assert [m.findtext("k:name", namespaces=ns) for m in paths] == list(case.record.uavs())
    for m in paths:
        uav = m.findtext("k:name", namespaces=ns) or ""
        text = m.findtext("k:LineString/k:coordinates", namespaces=ns)
        if uav not in loops:
            assert text is None
            continue
        triples = [[float(v) for v in t.split(",")] for t in (text or "").split()]
        assert all(len(t) == 3 and t[2] == case.alt_m for t in triples)  # lon,lat,alt
        assert_same_loop([metres_of(lat, lon, case) for lon, lat, _ in triples], loops[uav])
    assert sorted(back.sensors) == sorted(case.sensors)
    assert max(math.dist(back.sensors[s], case.sensors[s]) for s in case.sensors) < TOL_M


def wpl_rows(path: Path) -> list[list[str]]:
    """The rows of a QGC WPL 110 file, split at tabs as QGroundControl splits them."""
    lines = path.read_text().split("\n")
    assert lines[0] == "QGC WPL 110" and lines[-1] == ""
    rows = [ln.split("\t") for ln in lines[1:-1]]
    assert all(len(r) == 12 for r in rows)
    return rows


@LAW
@given(cases())
def test_wpl_columns_read_back_to_the_plans_loop(case: Case) -> None:
    loops = case.loops()
    with exported(case, "wpl", ".waypoints") as (_, out):
        files = mission_files(case, out)
        rows = {u: wpl_rows(f) for u, f in files.items()}
    assert set(rows) == set(loops)
    for uav, r in rows.items():
        # INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE
        assert [int(c[0]) for c in r] == list(range(len(r))) and {c[11] for c in r} == {"1"}
        assert [int(c[3]) for c in r] == [MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF,
                                         *[MAV_CMD_NAV_WAYPOINT] * len(loops[uav]), MAV_CMD_DO_JUMP]
        home = metres_of(float(r[0][8]), float(r[0][9]), case)
        assert math.dist(home, loops[uav][0]) < TOL_M
        assert_same_loop([metres_of(float(c[8]), float(c[9]), case) for c in r[2:-1]], loops[uav])
        assert all(float(c[10]) == case.alt_m for c in r[1:-1])
        jump = r[-1]
        assert float(jump[4]) == 2.0 and float(jump[5]) == case.repeat  # to the first waypoint


def qgc_items(path: Path) -> tuple[Any, list[Any]]:
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and doc["mission"]["version"] == 2
    return doc, doc["mission"]["items"]


@LAW
@given(cases())
def test_qgc_items_read_back_to_the_plans_loop(case: Case) -> None:
    loops = case.loops()
    with exported(case, "qgc", ".plan") as (_, out):
        plans = {u: qgc_items(f) for u, f in mission_files(case, out).items()}
    assert set(plans) == set(loops)
    for uav, (doc, items) in plans.items():
        home = doc["mission"]["plannedHomePosition"]
        assert math.dist(metres_of(home[0], home[1], case), loops[uav][0]) < TOL_M
        assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
        assert all(it["type"] == "SimpleItem" and it["autoContinue"] is True for it in items)
        wps = items[1:-1]
        assert items[0]["command"] == MAV_CMD_NAV_TAKEOFF
        assert {it["command"] for it in wps} == {MAV_CMD_NAV_WAYPOINT}
        params = [it["params"] for it in wps]
        assert_same_loop([metres_of(q[4], q[5], case) for q in params], loops[uav])
        assert all(it["Altitude"] == case.alt_m for it in [items[0], *wps])
        jump = items[-1]
        assert jump["command"] == MAV_CMD_DO_JUMP
        target, repeat = jump["params"][:2]
        assert target == wps[0]["doJumpId"] and repeat == case.repeat
