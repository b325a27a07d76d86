"""The harness's hold on an autopilot: the fake one's stdin control and track, and the SITL
tracker (sim_harness.mavtrack) driving the fake one over MAVLink as it would drive SITL."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sim_harness.proc import read_jsonl
from sim_harness.spawn import REPO, Child, Children, python_module
from sim_harness.vehicles import free_udp_port
from tests.conftest import wait_until

pytestmark = pytest.mark.integration
HOME = "37.7,-121.8"


@pytest.fixture
def kids(tmp_path: Path) -> Iterator[Children]:
    children = Children(tmp_path / "logs", timeout_s=60.0)
    yield children
    children.close()


def fake(kids: Children, log: Path, port: int, *args: str) -> Child:
    return kids.spawn("autopilot", python_module(
        "sim_harness.autopilot", "--connect", f"udpout:127.0.0.1:{port}", "--home", HOME,
        "--alt", "30", "--armed", "--mode", "GUIDED", "--log", str(log), "--timeout", "50",
        *args), env={"PYTHONPATH": str(REPO)})


def logged(log: Path, event: str, **match: Any) -> list[dict[str, Any]]:
    return [e for e in read_jsonl(log)
            if e.get("event") == event and all(e.get(k) == v for k, v in match.items())]


def test_the_fake_autopilot_obeys_its_stdin_and_tracks_its_position(
        kids: Children, tmp_path: Path) -> None:
    log = tmp_path / "ap.jsonl"
    ap = fake(kids, log, free_udp_port(), "--stdin-control", "--track", "0.05")
    assert ap.wait_ready(20)["ready"] is True
    wait_until(lambda: len(logged(log, "pos")) >= 3, 10.0, "three pos lines")
    ts = [e["t"] for e in logged(log, "pos")]
    assert ts == sorted(ts) and {e["alt"] for e in logged(log, "pos")} == {30.0}
    ap.send({"cmd": "mode", "mode": "LOITER"})
    ap.send({"cmd": "battery", "pct": 20, "drain_pct_s": 0})
    ap.send({"cmd": "nonsense"})
    wait_until(lambda: bool(logged(log, "mode", mode="LOITER")), 10.0, "the pilot's LOITER")
    wait_until(lambda: bool(logged(log, "control_refused")), 10.0, "the unknown command refused")
    wait_until(lambda: bool(logged(log, "pos", battery=20.0, mode="LOITER")), 10.0,
               "a pos line with the new battery and mode")
    assert ap.stop(5.0) == 0  # the `stop` command of the stop ladder
    assert read_jsonl(log)[-1]["event"] == "stop"


def test_the_sitl_tracker_drives_an_autopilot_over_mavlink(kids: Children, tmp_path: Path) -> None:
    port = free_udp_port()
    ap_log, track_log = tmp_path / "ap.jsonl", tmp_path / "track.jsonl"
    track = kids.spawn("track", python_module(
        "sim_harness.mavtrack", "--connect", f"udpin:127.0.0.1:{port}", "--track", "0.05",
        "--log", str(track_log), "--timeout", "50"), env={"PYTHONPATH": str(REPO)})
    fake(kids, ap_log, port)
    assert track.wait_ready(20)["sysid"] == 1
    wait_until(lambda: len(logged(track_log, "pos")) >= 3, 10.0, "the tracker's pos lines")
    assert logged(track_log, "pos")[-1]["alt"] == 30.0
    assert logged(track_log, "mode", mode="GUIDED")
    track.send({"cmd": "mode", "mode": "LOITER"})  # DO_SET_MODE from system 255
    track.send({"cmd": "battery", "pct": 20})  # MAV_CMD_BATTERY_RESET
    wait_until(lambda: bool(logged(ap_log, "mode", mode="LOITER")), 10.0, "the autopilot in LOITER")
    wait_until(lambda: bool(logged(ap_log, "battery_reset", pct=20.0)), 10.0, "the battery set")
    wait_until(lambda: bool(logged(track_log, "mode", mode="LOITER")), 10.0,
               "the tracker seeing LOITER")
    assert track.stop(5.0) == 0


def test_a_copter_on_the_ground_flies_once_armed_and_up_at_its_takeoff_height(
        kids: Children, tmp_path: Path) -> None:
    # SITL's copters start on the ground and take 40-60 s to fly: a run's faults are timed
    # from a fleet that agrees and flies (Run.copters_flying), not from its first agreement
    from sim_harness.vehicles import flying

    log = tmp_path / "ap.jsonl"
    kids.spawn("autopilot", python_module(
        "sim_harness.autopilot", "--connect", f"udpout:127.0.0.1:{free_udp_port()}",
        "--home", HOME, "--track", "0.05", "--script", "1:takeoff:12", "--log", str(log),
        "--timeout", "30"), env={"PYTHONPATH": str(REPO)})
    wait_until(lambda: len(logged(log, "pos")) >= 3, 10.0, "three pos lines")
    assert not flying(logged(log, "pos")[:3], 10.8)  # on the ground, disarmed
    wait_until(lambda: flying(read_jsonl(log), 10.8), 10.0, "the copter up at 10.8 m")
    assert logged(log, "script", action="takeoff")
    assert not flying([{"event": "pos", "armed": False, "alt": 30.0}], 10.8)  # falling
    assert not flying([{"event": "start"}], 10.8)  # no position yet


def test_autopilot_logs_become_position_and_autopilot_events() -> None:
    from agent.config import MavlinkConfig
    from planner.fileio import from_enu
    from sim_harness.vehicles import autopilot_events, layer_altitude_m, nearest_sensor

    origin = (37.7, -121.8)
    lat, lon = from_enu(100.0, 50.0, origin)
    to_lat, to_lon = from_enu(10.0, 0.0, origin)
    records = [
        {"t": 1.0, "event": "pos", "lat": lat, "lon": lon, "alt": 35.0, "mode": "GUIDED",
         "armed": True},
        {"t": 2.0, "event": "target", "lat": lat, "lon": lon, "alt": 35.0, "to_lat": to_lat,
         "to_lon": to_lon, "to_alt": 35.0},
        {"t": 3.0, "event": "param_read", "lat": lat, "lon": lon, "alt": 35.0},  # not kept
        {"t": 4.0, "event": "start"},  # SITL's tracker before a fix: no position
    ]
    sensors = [("s1", 12.0, 1.0), ("s2", 200.0, 0.0)]
    out = autopilot_events("uav-1", records, origin, sensors)
    assert [e["kind"] for e in out] == ["position", "autopilot"]
    assert (out[0]["x"], out[0]["y"], out[0]["z"]) == (100.0, 50.0, 35.0)
    assert out[1]["event"] == "target" and out[1]["sensor"] == "s1"  # 2.2 m from it
    assert nearest_sensor(100.0, 100.0, sensors) is None
    cfg = MavlinkConfig()
    assert [layer_altitude_m(u, ["uav-0", "uav-3", "uav-7"], cfg)
            for u in ("uav-0", "uav-3", "uav-7")] == [30.0, 45.0, 65.0]
