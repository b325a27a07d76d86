"""The fault-injection suite: real agents, field, ground station and observer over real zenoh.

Each test runs one scenario (small fleets, a high time scale) and asserts the checkers'
verdict from the outside history; the failure message carries every check's detail.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pytest

from sim_harness.net import is_root, leftover_namespaces
from sim_harness.run import RunResult, run_scenario
from sim_harness.scenario import load_scenario, random_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
pytestmark = pytest.mark.integration
# The scenarios fly 3 x faster here than their files say: leases, settle times, heartbeats and
# queries are wall time and unchanged, only flights (and so a dead sensor's two silent visits,
# and the revisits every check waits for) take a third as long. Measured: kill, sensors and a
# random schedule VALID at both scales, 15.7/15.0/35.2 s at 100, 7.9/9.0/21.7 s at 300.
TIME_SCALE = 300.0


def explain(res: RunResult) -> str:
    return json.dumps([c.to_map() for c in res.checks], indent=1, default=str)[:4000]


def run_file(name: str, tmp_path: Path, netns: str = "off") -> RunResult:
    sc = replace(load_scenario(SCENARIOS / f"{name}.toml"), netns=netns, time_scale=TIME_SCALE)
    return run_scenario(sc, tmp_path / name, draw=False)


@pytest.mark.parametrize("name", ["kill", "pause", "join-leave", "sensors", "hostile", "loss-delay"])
def test_scenario_recovers_and_loses_nothing(name: str, tmp_path: Path) -> None:
    res = run_file(name, tmp_path)
    assert res.valid is True, explain(res)
    assert res.summary["readings"]["lost"] == 0 and res.summary["readings"]["delivered"] > 0
    if name == "hostile":  # the junk arrived, was counted and dropped, and changed nothing
        assert res.summary["bad_messages_reported"] > 0


def test_partition_and_heal_with_in_agent_filters(tmp_path: Path) -> None:
    res = run_file("partition", tmp_path, netns="off")
    assert res.valid is True, explain(res)
    history = [json.loads(line) for line in (res.out / "history.jsonl").read_text().splitlines()]
    # both sides replanned on their own while split: at least two epochs above the first
    epochs = {e["epoch"] for e in history if e["kind"] == "plan"}
    assert len(epochs) >= 3, epochs


@pytest.mark.netns
@pytest.mark.skipif(not is_root(), reason="network namespaces need root")
def test_partition_and_heal_with_network_namespaces(tmp_path: Path) -> None:
    res = run_file("partition", tmp_path, netns="on")
    assert res.valid is True, explain(res)
    by = {c.name: c for c in res.checks}
    heal = [lat for kind, _, lat in by["convergence"].detail["by_change"] if kind == "heal"]
    assert heal, "the heal was measured"
    from sim_harness.checkers import check_partition_sides
    history = [json.loads(line) for line in (res.out / "history.jsonl").read_text().splitlines()]
    sides = check_partition_sides(history)
    assert sides.valid is True, sides.to_map()  # each side replanned on its own while split
    # this process's namespaces only (NetnsNet names them uf<pid>-...): another test run on the
    # same machine may hold its own at this moment
    assert not leftover_namespaces(f"uf{os.getpid()}-"), "every namespace of the run was deleted"


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_schedule(seed: int, tmp_path: Path) -> None:
    sc = replace(random_scenario(seed, 3, uavs=4, sensors=24), netns="off", time_scale=TIME_SCALE)
    res = run_scenario(sc, tmp_path / sc.name, draw=False)
    assert res.valid is True, f"{[f.to_map() for f in sc.faults]}\n{explain(res)}"


def processes_mentioning(text: str) -> list[int]:
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if text.encode() in (p / "cmdline").read_bytes():
                    pids.append(int(p.name))
            except OSError:
                continue
    return pids


@pytest.mark.netns
@pytest.mark.skipif(not is_root(), reason="network namespaces need root")
def test_a_failing_run_deletes_its_namespaces_and_reaps_its_processes(tmp_path: Path) -> None:
    from sim_harness.scenario import Scenario

    name = f"boom{os.getpid()}"
    sc = Scenario(name=name, uavs=2, sensors=6, netns="on")
    seen: list[str] = []

    def boom(line: str) -> None:
        seen.append(line)
        if "agents alive" in line:
            raise RuntimeError("the harness itself failed mid-run")

    with pytest.raises(RuntimeError, match="failed mid-run"):
        run_scenario(sc, tmp_path / name, progress=boom, draw=False)
    assert seen, "the run got as far as the fleet"
    assert not leftover_namespaces(f"uf{os.getpid()}"), "namespaces survived a failed run"
    assert processes_mentioning(name) == [], "processes survived a failed run"
