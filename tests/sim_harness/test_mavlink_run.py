"""`uav-sim run scenarios/mavlink.toml`: agents flying fake autopilots over real MAVLink.

One fake autopilot per UAV (sim_harness.autopilot, UDP loopback), real agents over real
zenoh, the field, the ground station and the observer; the faults are a kill -9, a pilot's
mode switch and a battery under the reserve. The verdict includes the minimum 3-D separation
between airborne copters, from the autopilots' own positions.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from sim_harness.proc import read_jsonl
from sim_harness.run import RunResult, run_scenario
from sim_harness.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
pytestmark = [pytest.mark.integration, pytest.mark.serial]


def explain(res: RunResult) -> str:
    return json.dumps([c.to_map() for c in res.checks], indent=1, default=str)[:4000]


def events(res: RunResult, kind: str, **match: Any) -> list[dict[str, Any]]:
    return [e for e in read_jsonl(res.out / "history.jsonl")
            if e["kind"] == kind and all(e.get(k) == v for k, v in match.items())]


def test_a_mavlink_fleet_survives_its_faults_and_keeps_its_copters_apart(tmp_path: Path) -> None:
    sc = replace(load_scenario(SCENARIOS / "mavlink.toml"), netns="off")
    t0 = time.monotonic()
    res = run_scenario(sc, tmp_path / "mavlink", draw=False)
    took = time.monotonic() - t0
    assert res.valid is True, explain(res)
    by = {c.name: c for c in res.checks}
    sep = by["separation"].detail
    # four copters tracked; each flies its own layer (30, 35, 40, 45 m), so two airborne
    # copters are at least one layer step (5 m) apart; at most their start spacing (10 m
    # apart over the base, one layer up: 11.2 m). Measured: 10.06 m, uav-1 leaving the base
    # past uav-2 still waiting there, twice
    assert sep["copters"] == ["uav-0", "uav-1", "uav-2", "uav-3"]
    assert 4.9 <= sep["min_m"] <= 12.0, sep
    assert res.summary["min_separation_m"] == sep["min_m"]
    assert res.summary["readings"]["lost"] == 0 and res.summary["readings"]["delivered"] > 0
    # kill -9 of uav-3: a survivor's autopilot was sent to one of its sensors
    kill = res.summary["kill9_to_new_target"][0]
    assert kill["uav"] == "uav-3" and kill["orphan_target_s"] is not None, kill
    # the pilot's LOITER on uav-1 was obeyed and not undone by the agent for its 2 s
    modes = [e["mode"] for e in events(res, "autopilot", uav="uav-1", event="mode")]
    assert modes[:2] == ["LOITER", "GUIDED"], modes
    # the drained battery: uav-2 left the fleet and its autopilot flew home (RTL)
    assert any(e["mode"] == "RTL" for e in events(res, "autopilot", uav="uav-2", event="mode"))
    leave = [h for h in read_jsonl(res.out / "agents" / "uav-2.jsonl") if h["kind"] == "leave"]
    assert leave, "uav-2 announced its leave"
    # the killed agent's copter: the GCS failsafe the agent had set took it home
    assert events(res, "autopilot", uav="uav-3", event="failsafe_gcs")
    print(f"mavlink run {took:.1f} s, min separation {sep['min_m']} m ({sep['pair']}), "
          f"kill -9 to a new target {kill['first_target_s']} s, to an orphan "
          f"{kill['orphan_target_s']} s")
