"""Scenario files parse into validated records; bad ones fail with one clear ValueError."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_harness.scenario import (
    FAULT_KINDS,
    ScenarioError,
    load_scenario,
    random_scenario,
    scenario_from_map,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"

KILL_ONE = """
name = "kill-one"
uavs = 3
sensors = 12
[[fault]]
t_s = 2.0
kind = "kill9"
target = "uav-2"
[[fault]]
t_s = 1.0
kind = "sensors_die"
args = { sensors = ["s001"] }
"""


def test_parse_sorts_faults_and_fills_defaults() -> None:
    s = scenario_from_map(tomllib.loads(KILL_ONE))
    assert (s.name, s.uavs, s.sensors, s.netns) == ("kill-one", 3, 12, "auto")
    assert [(f.t_s, f.kind, f.target) for f in s.faults] == [(1.0, "sensors_die", ""), (2.0, "kill9", "uav-2")]
    assert s.faults[0].args == {"sensors": ["s001"]}
    assert s.uav_ids() == ["uav-0", "uav-1", "uav-2"]
    assert s.field_path().name == "field124.csv" and s.field_path().exists()
    assert s.duration_s() == 2.0 + s.recovery_s


@pytest.mark.parametrize(("doc", "message"), [
    ('name = "x"', "Expected a scenario with name and uavs"),
    ('name = "x"\nuavs = 0', "Expected uavs in [1, 64], got 0"),
    ('name = "x"\nuavs = 2\nspeed = 3', "Expected scenario keys among"),
    ('name = "x"\nuavs = 2\nnetns = "maybe"', "Expected netns auto, on or off, got 'maybe'"),
    ('name = "x"\nuavs = 2\n[[fault]]\nt_s = 1\nkind = "nuke"', "Expected fault kind in"),
    ('name = "x"\nuavs = 2\n[[fault]]\nt_s = 1\nkind = "kill9"', "Expected a UAV id as target of kill9"),
    ('name = "x"\nuavs = 2\n[[fault]]\nt_s = -1\nkind = "heal"', "Expected fault t_s in [0, 3600), got -1.0"),
    ('name = "x"\nuavs = 2\n[[fault]]\nt_s = "soon"\nkind = "heal"', "Expected a number for fault t_s"),
    ('name = "x"\nuavs = 2\nvehicle = "boat"', "Expected vehicle in ('sim', 'mavlink'), got 'boat'"),
    ('name = "x"\nuavs = 2\nsitl = "/bin/arducopter"', 'Expected vehicle = "mavlink" with sitl'),
    ('name = "x"\nuavs = 2\nvehicle = "mavlink"\nsitl = 3', "Expected sitl a path string, got 3"),
    ('name = "x"\nuavs = 2\nmin_separation_m = -1.0', "Expected min_separation_m in [0, 1000), got -1.0"),
    ('name = "x"\nuavs = 2\n[[fault]]\nt_s = 1\nkind = "battery"\ntarget = "uav-1"',
     'Expected vehicle = "mavlink" for faults [\'battery\']'),
    ('name = "x"\nuavs = 2\nvehicle = "mavlink"\n[[fault]]\nt_s = 1\nkind = "pilot_mode"\n'
     'target = "uav-1"\nargs = { mode = "GUIDED" }', "Expected pilot_mode mode in"),
    ('name = "x"\nuavs = 2\nvehicle = "mavlink"\n[[fault]]\nt_s = 1\nkind = "battery"\n'
     'target = "uav-1"\nargs = { pct = 120 }', "Expected battery pct in [0, 100], got 120"),
    ('name = "x"\nuavs = 2\nvehicle = "mavlink"\n[[fault]]\nt_s = 1\nkind = "battery"',
     "Expected a UAV id as target of battery"),
])
def test_bad_scenarios_are_rejected(doc: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=re.escape(message)):
        scenario_from_map(tomllib.loads(doc))


def test_every_shipped_scenario_parses() -> None:
    files = sorted(SCENARIOS.glob("*.toml"))
    assert files, "scenarios/ must ship scenario files"
    kinds = {f.kind for p in files for f in load_scenario(p).faults}
    assert kinds == set(FAULT_KINDS), f"shipped scenarios miss {set(FAULT_KINDS) - kinds}"


def test_invalid_toml_is_a_scenario_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("name = ")
    with pytest.raises(ScenarioError, match="Expected valid TOML"):
        load_scenario(p)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 12))
def test_random_schedules_are_seeded_and_keep_two_uavs(seed: int, n: int) -> None:
    a, b = random_scenario(seed, n), random_scenario(seed, n)
    assert a == b
    live = set(a.uav_ids())
    for f in a.faults:
        if f.kind in ("kill9", "sigstop", "leave"):
            live.discard(f.target)
        elif f.kind in ("join", "sigcont"):
            live.add(f.target)
        assert len(live) >= 2
    partitions = [f for f in a.faults if f.kind == "partition"]
    assert len(partitions) == len([f for f in a.faults if f.kind == "heal"]) <= 1


def test_the_mavlink_scenario_flies_autopilots_with_a_separation_limit() -> None:
    s = load_scenario(SCENARIOS / "mavlink.toml")
    assert (s.vehicle, s.sitl, s.min_separation_m) == ("mavlink", "", 3.0)
    assert [f.kind for f in s.faults] == ["kill9", "pilot_mode", "battery"]
    assert len(s.field_path().read_text().splitlines()) == 1 + 16  # a header, 16 sensors
