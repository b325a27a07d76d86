"""`uav-plan` end to end: formats, the contract checker, determinism across processes, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from planner.check import check_plan
from planner.cli import main
from planner.fileio import read_sensors, to_enu
from tests.conftest import FIELD124, TSPLIB


def uav_plan(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None,
             ) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "planner.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=cwd)


class Ran:
    """What an in-process `uav-plan` run returned and printed."""

    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def in_process(capsys: pytest.CaptureFixture[str], *args: str) -> Ran:
    """`uav-plan` through main() in this process (the bad-input paths import nothing new)."""
    code = main(list(args))
    out, err = capsys.readouterr()
    return Ran(code, out, err)


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path: Path) -> None:
    f = tmp_path / "dup.csv"
    f.write_text("id,x,y\na,0,0\na,1,1\n")
    r = uav_plan("plan", "--sensors", str(f), "--uavs", "2", "--out", str(tmp_path / "o.json"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "o.json").exists()


def test_plan_then_adapt_pass_the_contract_checker(
    tmp_path: Path, field124: dict[str, tuple[float, float]]
) -> None:
    # field124 comes from the CSV by the csv module, not through the planner's own reader.
    out, png = tmp_path / "p.json", tmp_path / "p.png"
    r = uav_plan("plan", "--sensors", str(FIELD124), "--uavs", "16", "--out", str(out),
                 "--png", str(png))
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and "cost" in r.stderr and png.stat().st_size > 1000
    old = json.loads(out.read_text())
    assert check_plan(old, field124, [f"uav-{i}" for i in range(16)]) == []
    ids = [f"uav-{i}" for i in range(16) if i != 10]
    r2 = uav_plan("adapt", "--plan", str(out), "--sensors", str(FIELD124), "--uavs", ",".join(ids))
    assert r2.returncode == 0, r2.stderr
    assert "churn" in r2.stderr
    new = json.loads(r2.stdout)
    assert new["epoch"] == 1 and new["parent"] == old["digest"]
    assert check_plan(new, field124, ids) == []


def test_plan_json_is_byte_identical_across_processes(tmp_path: Path) -> None:
    outs = []
    for seed in ("1", "4242"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        r = uav_plan("plan", "--sensors", str(FIELD124), "--uavs", "10", "--exponent", "3",
                     env=env)
        assert r.returncode == 0, r.stderr
        outs.append(r.stdout)
        (tmp_path / f"p{seed}.json").write_text(r.stdout)
        a = uav_plan("adapt", "--plan", str(tmp_path / f"p{seed}.json"), "--sensors",
                     str(FIELD124), "--uavs",
                     "uav-0,uav-2,uav-3,uav-4,uav-5,uav-6,uav-7,uav-8,uav-9,uav-x", env=env)
        assert a.returncode == 0, a.stderr
        outs.append(a.stdout)
    assert outs[0] == outs[2] and outs[1] == outs[3]
    assert outs[0] != outs[1]


def test_depot_and_minmax_on_tsplib(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The first 16 nodes of eil51, as a TSPLIB file of its own (small: the test stays fast).
    lines = (TSPLIB / "eil51.tsp").read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("NODE_COORD_SECTION"))
    tsp = tmp_path / "eil16.tsp"
    tsp.write_text("\n".join([*lines[: start + 1], *lines[start + 1 : start + 17], "EOF"]) + "\n")
    r = in_process(capsys, "plan", "--sensors", str(tsp), "--uavs", "3", "--minmax",
                   "--depot", "37,52")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["depot"] == [37.0, 52.0] and len(m["paths"]) == 3
    assert sorted(s for p in m["paths"] for s in p["sensors"]) == sorted(str(i) for i in range(1, 17))
    assert m["cost"] == max(p["length"] for p in m["paths"])


def test_readers_csv_latlon_geojson_and_tsp(tmp_path: Path) -> None:
    ll = tmp_path / "f.csv"
    ll.write_text("id,lat,lon\na,37.0,-122.0\nb,37.001,-122.0\nc,37.0,-121.999\n")
    sensors, origin = read_sensors(ll)
    assert origin == pytest.approx((37.000333333, -121.999666667))
    # 0.001 degree of latitude is about 111 m north.
    assert sensors["b"][1] - sensors["a"][1] == pytest.approx(110.99, abs=0.1)
    assert to_enu(37.0, -122.0, (37.0, -122.0)) == pytest.approx((0.0, 0.0), abs=1e-6)
    gj = tmp_path / "f.geojson"
    gj.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [-122.0, 37.0]},
         "properties": {"id": "a"}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [-122.0, 37.001]},
         "properties": {"id": "b"}},
    ]}))
    g, gorigin = read_sensors(gj, origin=(37.0, -122.0))
    assert gorigin == (37.0, -122.0) and g["a"] == pytest.approx((0.0, 0.0), abs=1e-6)
    tsp = tmp_path / "t.tsp"
    tsp.write_text("NAME : t\nTYPE : TSP\nDIMENSION : 3\nNODE_COORD_SECTION\n1 0 0\n2 3 0\n3 0 4\n")
    bom = tmp_path / "bom.csv"
    bom.write_text("\ufeffid,x,y\na,1,2\n", encoding="utf-8")
    assert read_sensors(bom) == ({"a": (1.0, 2.0)}, None)
    t, none = read_sensors(tsp)
    assert t == {"1": (0.0, 0.0), "2": (3.0, 0.0), "3": (0.0, 4.0)} and none is None
    r = uav_plan("plan", "--sensors", str(ll), "--uavs", "a,b")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["origin"] == pytest.approx([37.000333333, -121.999666667])


BAD_CSV = {
    "dup.csv": "id,x,y\na,0,0\na,1,1\n",
    "nan.csv": "id,x,y\na,nan,0\n",
    "inf.csv": "id,x,y\na,0,inf\n",
    "empty.csv": "",
    "header.csv": "name,x,y\na,0,0\n",
    "short.csv": "id,x,y\na,0\n",
    "badid.csv": "id,x,y\na b,0,0\n",
    "kind.txt": "id,x,y\na,0,0\n",
    "onlyheader.csv": "id,x,y\n",
    "lat.csv": "id,lat,lon\na,91,0\n",
    "geo.geojson": '{"type": "FeatureCollection", "features": [{"type": "Feature"}]}',
    "bad.geojson": "{",
    "nocoords.tsp": "NAME : x\nDIMENSION : 1\n",
    "huge.csv": "id,x,y\na,0,0\nb,1e300,0\n",
    "far.csv": "id,x,y\na,0,0\nb,100000001,0\n",  # the wire's bound: files share it
    "onefield.csv": "id,x,y\n" + "x" * 200_000 + "\n",  # over the csv module's field limit
    "nested.geojson": "[" * 100_000 + "]" * 100_000,
    "nul.csv": "id,x,y\na,0,0\x00\n",
}


@pytest.mark.parametrize("name", sorted(BAD_CSV))
def test_bad_sensor_files_exit_2_with_one_line(
    tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / name
    f.write_text(BAD_CSV[name])
    out = tmp_path / "out.json"
    r = in_process(capsys, "plan", "--sensors", str(f), "--uavs", "2", "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not out.exists() and r.stdout == ""


@pytest.mark.parametrize(
    "args",
    [
        ["plan", "--sensors", "MISSING.csv", "--uavs", "2"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "0"],
        ["plan", "--sensors", str(FIELD124), "--uavs", ","],
        ["plan", "--sensors", str(FIELD124), "--uavs", "a,a"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--depot", "1,nan"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--exponent", "0"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--exponent", "3", "--minmax"],
        ["plan", "--uavs", "2"],
        ["adapt", "--plan", "MISSING.json", "--sensors", str(FIELD124), "--uavs", "2"],
        ["nonsense"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--png", "no/such/dir/p.png"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--effort", "heroic"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--budget", "0"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--budget", "many"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--starts", "0"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "2", "--starts", "100000"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "-1"],
        ["plan", "--sensors", str(FIELD124), "--uavs", "10001"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    tmp_path: Path, args: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out.json"
    r = in_process(capsys, *args, "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not out.exists() and r.stdout == ""


def test_a_field_file_too_big_to_be_one_is_refused_before_it_is_read(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner.fileio import MAX_FILE_BYTES

    big = tmp_path / "big.csv"
    with big.open("w") as fh:
        fh.write("id,x,y\n")
        fh.truncate(MAX_FILE_BYTES + 1)
    r = in_process(capsys, "plan", "--sensors", str(big), "--uavs", "2")
    assert r.returncode == 2 and "MiB" in r.stderr and r.stderr.count("\n") == 1


def test_effort_and_budget_bound_the_search(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    costs = {}
    for flags in (["--effort", "fast"], ["--effort", "fast", "--budget", "50"], []):
        out = tmp_path / "p.json"
        r = in_process(capsys, "plan", "--sensors", str(FIELD124), "--uavs", "6", *flags,
                       "--out", str(out))
        assert r.returncode == 0, r.stderr
        costs[" ".join(flags)] = json.loads(out.read_text())["cost"]
    # A 50-move budget stops the search early; the default effort finds the cheapest plan.
    assert costs["--effort fast --budget 50"] > costs["--effort fast"] > costs[""]
    r = in_process(capsys, "adapt", "--plan", str(tmp_path / "p.json"), "--sensors", str(FIELD124),
                   "--uavs", "5", "--effort", "fast")
    assert r.returncode == 0 and "churn" in r.stderr, r.stderr


@pytest.mark.parametrize(
    "text",
    [
        "{not json",
        "[]",
        '{"format": "uav-plan/1"}',
        '{"format": "uav-plan/1", "epoch": 0, "exponent": 4, "cost": 0, "paths": '
        '[{"uav": "u 1", "sensors": [], "length": 0}]}',
        '{"format": "uav-plan/1", "epoch": 0, "exponent": 4, "cost": 0, "paths": '
        '[{"uav": "u1", "sensors": ["s000", "s000"], "length": 0}]}',
        '{"format": "uav-plan/1", "epoch": 0, "exponent": 4, "cost": 0, "digest": "00", "paths": []}',
    ],
)
def test_bad_plan_files_exit_2(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> None:
    old, out = tmp_path / "old.json", tmp_path / "new.json"
    old.write_text(text)
    r = in_process(capsys, "adapt", "--plan", str(old), "--sensors", str(FIELD124), "--uavs", "3",
                 "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()
