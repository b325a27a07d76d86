"""`uav-sim run` reads every sensor format `uav-plan` reads (one reader: planner.fileio)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from planner.fileio import from_enu, read_sensors
from sim_harness.field import load_field
from tests.conftest import FIELD124, REPO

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


def test_the_harness_projects_a_field_in_degrees_and_keeps_the_origin(tmp_path: Path) -> None:
    rows, origin = load_field(latlon_csv(tmp_path / "f.csv", 5))
    assert origin is not None
    again, same = load_field(geojson(tmp_path / "f.geojson", 5))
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
    results = json.loads((out / "results.json").read_text())
    assert results["scenario"]["sensors"] == 12 and results["summary"]["valid"] is True
    assert "timeline.png" in results["figures"]  # drawn with latitude/longitude ticks


@pytest.mark.integration
def test_uav_sim_runs_a_geojson_field(tmp_path: Path) -> None:
    field = geojson(tmp_path / "field.geojson", 12)
    out = tmp_path / "out"
    # with the live map of the run's fleet (uav-ctl view) on any free loopback port
    r = uav_sim_run(scenario(tmp_path / "geo.toml", field), out, "--no-figures",
                    "--view", "127.0.0.1:0")
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads((out / "results.json").read_text())["scenario"]["sensors"] == 12
    view_log = (out / "logs" / "view.log").read_text()
    assert re.match(r"uav-ctl view: http://127\.0\.0\.1:\d+/ ", view_log), view_log
    assert "error" not in view_log and "Traceback" not in view_log


def test_a_bad_field_file_exits_2_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("id,lat,lon\na,1,1\na,2,2\n")
    r = uav_sim_run(scenario(tmp_path / "bad.toml", bad), tmp_path / "out")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "appears twice" in r.stderr and not (tmp_path / "out").exists()
