"""`uav-sim run` reads every sensor format `uav-plan` reads (one reader: planner.fileio)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from planner.fileio import from_enu, read_sensors, to_enu
from sim_harness.field import load_field
from sim_harness.proc import read_jsonl
from sim_harness.scenario import load_scenario
from tests.conftest import FIELD124, REPO
from tests.planner.test_export import QGC_SCHEMA, violations

ORIGIN = (46.5, 6.6)


def first_sensors(n: int) -> list[tuple[str, float, float, float, float]]:
    """The first n sensors of field124: id, x, y and their (lat, lon) around ORIGIN."""
    sensors, _ = read_sensors(FIELD124)
    return [(s, x, y, *from_enu(x, y, ORIGIN)) for s, (x, y) in sorted(sensors.items())[:n]]


def latlon_csv(path: Path, n: int) -> Path:
    # lon before lat, an extra column, upper case: the reader takes any of them
    rows = [f"{s},{lon:.9f},{lat:.9f},{i}" for i, (s, _, _, lat, lon) in enumerate(first_sensors(n))]
    path.write_text("ID,Lon,Lat,alt\n" + "\n".join(rows) + "\n")
    return path


def geojson(path: Path, n: int) -> Path:
    feats = [{"type": "Feature", "id": s, "geometry": {"type": "Point", "coordinates": [lon, lat]},
              "properties": {}} for s, _, _, lat, lon in first_sensors(n)]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return path


def kml(path: Path, n: int) -> Path:
    marks = "".join(f"<Placemark><name>{s}</name><Point><coordinates>{lon:.9f},{lat:.9f},0"
                    "</coordinates></Point></Placemark>" for s, _, _, lat, lon in first_sensors(n))
    path.write_text(f'<kml xmlns="http://www.opengis.net/kml/2.2"><Document>{marks}</Document></kml>')
    return path


@pytest.mark.parametrize("write", [geojson, kml])
def test_the_harness_projects_a_field_in_degrees_and_keeps_the_origin(
        tmp_path: Path, write: Callable[[Path, int], Path]) -> None:
    rows, origin = load_field(latlon_csv(tmp_path / "f.csv", 5))
    assert origin is not None
    again, same = load_field(write(tmp_path / f"f.{write.__name__}", 5))
    assert same == pytest.approx(origin, abs=1e-8)  # the CSV has 9 decimals
    assert [r[0] for r in rows] == [r[0] for r in again] == [s[0] for s in first_sensors(5)]
    for (_, x, y), (_, gx, gy) in zip(rows, again, strict=True):
        assert (x, y) == pytest.approx((gx, gy), abs=1e-3)
    # projected around the file's own mean, the distances between sensors are field124's
    orig = first_sensors(5)
    for (_, x0, y0), (_, x1, y1), a, b in zip(rows, rows[1:], orig, orig[1:], strict=False):
        assert math.dist((x0, y0), (x1, y1)) == pytest.approx(math.dist(a[1:3], b[1:3]), abs=0.05)


def scenario(path: Path, field: Path, fault: str = "") -> Path:
    path.write_text(f'name = "{path.stem}"\nuavs = 3\nfield = "{field}"\nsensors = 12\n'
                    f"recovery_s = 12.0\nconverge_timeout_s = 30.0\n{fault}")
    return path


def uav_sim_run(sc: Path, out: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    # A hard timeout; the harness's children die with it (PR_SET_PDEATHSIG) if it is killed.
    return subprocess.run([sys.executable, "-m", "sim_harness.cli", "run", str(sc), "--out",
                           str(out), "--netns", "off", "--quiet", *flags],
                          capture_output=True, text=True, timeout=240, cwd=REPO)


@pytest.mark.integration
def test_uav_sim_runs_a_lat_lon_csv_field(tmp_path: Path) -> None:
    field = latlon_csv(tmp_path / "latlon.csv", 12)
    kill = '[[fault]]\nt_s = 1.0\nkind = "kill9"\ntarget = "uav-2"\n'
    out = tmp_path / "out"
    r = uav_sim_run(scenario(tmp_path / "latlon.toml", field, kill), out)
    assert r.returncode == 0, r.stdout + r.stderr
    # the reader's note, once, as uav-plan prints it
    assert r.stderr.count("uav-sim: note: ignored the CSV column alt of 'latlon.csv'") == 1, r.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["scenario"]["sensors"] == 12 and results["summary"]["valid"] is True
    assert "timeline.png" in results["figures"]  # drawn with latitude/longitude ticks
    # the survivors' plan becomes one QGroundControl mission per UAV that QGC's schema accepts
    plan_file = newest_plan(out, tmp_path / "fleet-plan.json")
    lat0, lon0 = results["scenario"]["origin"]
    r = export(plan_file, "qgc", out / "sensors.csv", (lat0, lon0), tmp_path / "fleet.plan")
    assert r.returncode == 0, r.stderr
    missions = sorted(tmp_path.glob("fleet-*.plan"))
    assert [m.name for m in missions] == ["fleet-uav-0.plan", "fleet-uav-1.plan"]  # uav-2 died
    for m in missions:
        assert violations(json.loads(m.read_text()), QGC_SCHEMA) == []


def newest_plan(out: Path, path: Path) -> Path:
    """The newest plan the run's observer saw (by the plan order), written to `path`."""
    records = [e["record"] for e in read_jsonl(out / "history.jsonl")
               if e.get("kind") == "plan" and "record" in e]
    path.write_text(json.dumps(max(records, key=lambda m: (m["epoch"], m["digest"]))))
    return path


def export(plan_file: Path, fmt: str, sensors: Path, origin: tuple[float, float],
           out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "planner.cli", "export", str(plan_file),
                           "--format", fmt, "--sensors", str(sensors),
                           f"--origin={origin[0]!r},{origin[1]!r}", "--out", str(out)],
                          capture_output=True, text=True, timeout=60, cwd=REPO)


@pytest.mark.integration
def test_uav_sim_runs_a_geojson_field(tmp_path: Path) -> None:
    field = geojson(tmp_path / "field.geojson", 12)
    out = tmp_path / "out"
    # with the live map of the run's fleet (uav-ctl view) on any free loopback port
    r = uav_sim_run(scenario(tmp_path / "geo.toml", field), out, "--no-figures",
                    "--view", "127.0.0.1:0")
    assert r.returncode == 0, r.stdout + r.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["scenario"]["sensors"] == 12
    # The fleet's plan goes back to the map: the newest plan the observer saw, exported with
    # the run's sensors.csv (metres) and origin, puts every sensor where the field file has it.
    plan_file = newest_plan(out, tmp_path / "fleet-plan.json")
    lat0, lon0 = results["scenario"]["origin"]
    r = export(plan_file, "geojson", out / "sensors.csv", (lat0, lon0), tmp_path / "fleet.geojson")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "fleet.geojson").read_text())
    got = {f["properties"]["id"]: f["geometry"]["coordinates"] for f in doc["features"]
           if f["geometry"] and f["geometry"]["type"] == "Point"}
    want = {s: (lat, lon) for s, _, _, lat, lon in first_sensors(12)}
    assert sorted(got) == sorted(want)
    worst = max(math.dist(to_enu(lat, lon, (lat0, lon0)), to_enu(*want[s], (lat0, lon0)))
                for s, (lon, lat) in got.items())
    assert worst < 0.005, f"{worst * 1000:.2f} mm"
    view_log = (out / "logs" / "view.log").read_text()
    assert re.match(r"uav-ctl view: http://127\.0\.0\.1:\d+/ ", view_log), view_log
    assert "error" not in view_log and "Traceback" not in view_log


def test_a_bad_field_file_exits_2_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("id,lat,lon\na,1,1\na,2,2\n")
    r = uav_sim_run(scenario(tmp_path / "bad.toml", bad), tmp_path / "out")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "appears twice" in r.stderr and not (tmp_path / "out").exists()


def test_the_agent_reads_the_same_field_and_keeps_the_readers_note(tmp_path: Path) -> None:
    from agent.cli import build_parser, checked

    field = latlon_csv(tmp_path / "latlon.csv", 5)
    setup = checked(build_parser().parse_args(["--id", "uav-0", "--fleet", "f", "--sensors",
                                               str(field), "--insecure"]))
    rows, origin = load_field(field)
    assert setup.sensors == {s: (x, y) for s, x, y in rows} and setup.frame == origin
    assert setup.notes == ("ignored the CSV column alt of 'latlon.csv'",)  # logged at start


def test_the_field_started_by_hand_refuses_a_bad_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.geojson"
    bad.write_text('{"type": "FeatureCollection", "features": [{"type": "Feature"}]}')
    r = subprocess.run([sys.executable, "-m", "sim_harness.field", "--fleet", "f", "--sensors",
                        str(bad), "--listen", "tcp/127.0.0.1:0", "--history",
                        str(tmp_path / "field.jsonl"), "--insecure"],
                       capture_output=True, text=True, timeout=60, cwd=REPO, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and r.stderr == "uav-sim-field: Expected feature 0 to be a Point\n"
    assert not (tmp_path / "field.jsonl").exists()


def test_the_shipped_lat_lon_field_is_field124_in_degrees() -> None:
    sc = load_scenario(REPO / "scenarios" / "latlon.toml")
    rows, origin = load_field(sc.field_path())
    assert origin == pytest.approx((37.6906, -121.7063), abs=1e-3)  # its mean: Livermore
    metres, _ = read_sensors(FIELD124)
    assert [r[0] for r in rows] == sorted(metres)
    # the same field: every distance from s000 as in field124, to 1 mm over 10 km (0.13 mm
    # measured: a tangent plane at the mean, not at the centre the file was made around)
    (_, x0, y0), want0 = rows[0], metres[rows[0][0]]
    worst = max(abs(math.dist((x, y), (x0, y0)) - math.dist(metres[s], want0)) for s, x, y in rows)
    assert worst < 0.001, f"{worst * 1000:.2f} mm"
