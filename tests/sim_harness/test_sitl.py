"""Opt-in: the MAVLink fleet on ArduCopter SITL (`pytest -m sitl`, UAVFLEET_SITL=PATH/arducopter).

Each test runs a scenario through `uav-sim run --sitl`: one SITL instance per UAV, each in
its own network namespace (root), the agents taking off themselves. Skipped with a reason
when UAVFLEET_SITL does not name an executable arducopter or namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from sim_harness.net import is_root
from sim_harness.proc import read_jsonl
from sim_harness.run import RunResult, run_scenario
from sim_harness.scenario import Fault, Scenario

SITL = os.environ.get("UAVFLEET_SITL", "")


def _why_skip() -> str | None:
    if not SITL:
        return "set UAVFLEET_SITL to an arducopter SITL binary to fly on SITL"
    if not (Path(SITL).is_file() and os.access(SITL, os.X_OK)):
        return f"UAVFLEET_SITL={SITL} is not an executable file"
    if not is_root():
        return "SITL instances need a network namespace each (root)"
    return None


REASON = _why_skip()
pytestmark = [pytest.mark.integration, pytest.mark.serial, pytest.mark.timeout(900)]


def needs_sitl(test: Any) -> Any:
    """Marks a test `sitl` and skips it with the reason when SITL cannot be flown."""
    return pytest.mark.sitl(pytest.mark.skipif(REASON is not None, reason=REASON or "")(test))


def sitl_scenario(name: str, uavs: int, faults: tuple[Fault, ...] = (),
                  recovery_s: float = 120.0) -> Scenario:
    # SITL flies in real time at WPNAV_SPEED (10 m/s): a 12-sensor field of the small grid,
    # and GPS lock plus arming take tens of seconds before the first plan is flown
    return Scenario(name=name, uavs=uavs, field="grid16-latlon", sensors=12, vehicle="mavlink",
                    sitl=str(Path(SITL).resolve()), converge_timeout_s=180.0,
                    recovery_s=recovery_s, faults=faults)


def explain(res: RunResult) -> str:
    return json.dumps([c.to_map() for c in res.checks], indent=1, default=str)[:4000]


def agent_mavlink(res: RunResult, uav: str, event: str) -> list[dict[str, Any]]:
    return [h for h in read_jsonl(res.out / "agents" / f"{uav}.jsonl")
            if h["kind"] == "mavlink" and h.get("event") == event]


@needs_sitl
def test_one_agent_flies_a_lap(tmp_path: Path) -> None:
    # a lap of the 12 sensors is 12 legs of 50-85 m, each from rest to rest at WPNAV_SPEED
    # 10 m/s and WPNAV_ACCEL 2.5 m/s2 (d / v + v / a: 8-13 s a leg): the 12th sensor was
    # visited 136 s after the takeoff (the first at 18 s, after the climb to 30 m), more than
    # the 120 s this test gave; the run ends as soon as every sensor was visited
    res = run_scenario(sitl_scenario("sitl-lap", 1, recovery_s=180.0), tmp_path / "lap",
                       draw=False)
    by = {c.name: c for c in res.checks}
    assert by["revisits"].valid is True, explain(res)  # every sensor of its path visited
    assert by["coverage"].valid is True and by["nothing_lost"].valid is True, explain(res)


@needs_sitl
def test_three_agents_kill9_one_survivors_cover_its_sensors(tmp_path: Path) -> None:
    sc = sitl_scenario("sitl-kill", 3, (Fault(20.0, "kill9", "uav-2"),))
    res = run_scenario(sc, tmp_path / "kill", draw=False)
    assert res.valid is True, explain(res)
    kill = res.summary["kill9_to_new_target"][0]
    assert kill["orphan_target_s"] is not None, kill
    assert res.summary["min_separation_m"] >= sc.min_separation_m


@needs_sitl
def test_low_battery_leaves_and_rtls(tmp_path: Path) -> None:
    # after the leave uav-0 alone visits the 10-11 sensors not yet visited, 8-13 s a leg as
    # in the lap: 108 s measured, more than the 60 s this test gave (even at 10 m/s without
    # a stop, 10 legs of 68 m take 68 s); the run ends once every sensor was visited
    sc = sitl_scenario("sitl-battery", 2, (Fault(10.0, "battery", "uav-1", {"pct": 20.0}),),
                       recovery_s=180.0)
    res = run_scenario(sc, tmp_path / "battery", draw=False)
    assert res.valid is True, explain(res)
    assert agent_mavlink(res, "uav-1", "rtl"), "the RTL was confirmed before the link closed"
    modes = [e.get("mode") for e in read_jsonl(res.out / "history.jsonl")
             if e["kind"] == "autopilot" and e["uav"] == "uav-1" and e["event"] == "mode"]
    assert "RTL" in modes, modes


@needs_sitl
def test_sigterm_holds(tmp_path: Path) -> None:
    # the run ends every agent with SIGTERM: each holds where it is, confirmed by the echo
    res = run_scenario(sitl_scenario("sitl-hold", 1, recovery_s=10.0), tmp_path / "hold",
                       draw=False)
    assert agent_mavlink(res, "uav-0", "hold"), "the hold was confirmed before the link closed"
    assert not agent_mavlink(res, "uav-0", "hold_failed")


@pytest.mark.skipif(not is_root(), reason="SITL instances need a network namespace each (root)")
def test_a_sitl_that_never_answers_is_one_line_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # runs without SITL: /bin/true stands in for a binary that exits at once. The plumbing
    # (a namespace per UAV, SITL in its work directory, the tracker, the agent dialling
    # tcp:5760) runs, the tracker never gets a heartbeat, and the run ends with one line
    from sim_harness.cli import main
    from sim_harness.net import leftover_namespaces

    scenario = tmp_path / "sitl.toml"
    scenario.write_text('name = "sitl-none"\nuavs = 1\nvehicle = "mavlink"\n'
                        'field = "grid16-latlon"\nsensors = 4\nconverge_timeout_s = 3.0\n')
    assert main(["run", str(scenario), "--sitl", "/bin/true", "--out", str(tmp_path / "o"),
                 "--quiet", "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "track-uav-0 not ready after 3 s" in err, err
    assert (tmp_path / "o" / "sitl" / "uav-0").is_dir()
    assert not leftover_namespaces(f"uf{os.getpid()}-"), "every namespace was deleted"
