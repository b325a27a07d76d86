"""Integration: real agent processes over real zenoh on loopback: joins, faults, ops, partitions."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared_state import wire
from shared_state.links import OpsCommand, SensorSpec, SimControl
from shared_state.messages import PlanMsg
from sim_harness.fleet import Fleet
from tests.agent.conftest import converged, observe
from tests.conftest import FIELD124, REPO, now_ms, wait_until

pytestmark = pytest.mark.integration


def test_five_agents_converge_on_one_covering_plan(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(5)
    with observe(fleet) as obs:
        plan = converged(obs, fleet.live(), field124_ids, 30.0)
        plans = obs.plans()
        assert {u: p.digest for u, p in plans.items()} == {u: plan.digest for u in fleet.live()}
        assert sorted(s for p in plan.paths for s in p.sensors) == field124_ids


def test_kill_then_sigstop_then_sigcont(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(5)
    with observe(fleet) as obs:
        first = converged(obs, fleet.live(), field124_ids, 30.0)
        t = time.monotonic()
        fleet.kill("uav-3")
        survivors = [u for u in fleet.live() if u != "uav-3"]
        after_kill = converged(obs, survivors, field124_ids, 10.0, t, "kill -9")
        assert after_kill.key > first.key
        t = time.monotonic()
        fleet.kill("uav-1", signal.SIGSTOP)
        rest = [u for u in survivors if u != "uav-1"]
        after_stop = converged(obs, rest, field124_ids, 10.0, t, "SIGSTOP")
        assert after_stop.key > after_kill.key
        t = time.monotonic()
        fleet.kill("uav-1", signal.SIGCONT)
        back = converged(obs, survivors, field124_ids, 15.0, t, "SIGCONT rejoin")
        path = next(p for p in back.paths if p.uav == "uav-1")
        assert path.sensors, "the rejoined UAV got a path back"


def test_sixth_agent_joins_and_gets_a_path(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(5)
    with observe(fleet) as obs:
        first = converged(obs, fleet.live(), field124_ids, 30.0)
        t = time.monotonic()
        newcomer = fleet.spawn(5)
        assert obs.watch(newcomer.uav, newcomer.endpoint), "uav-5 listens"
        plan = converged(obs, fleet.live(), field124_ids, 15.0, t, "join")
        assert plan.key > first.key
        assert next(p for p in plan.paths if p.uav == "uav-5").sensors


def test_ops_add_and_remove_sensors(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(3)
    with observe(fleet) as obs:
        converged(obs, fleet.live(), field124_ids, 30.0)
        t = time.monotonic()
        obs.ops(OpsCommand("op1", "add_sensors", time_ms=now_ms(), sensors=(
            SensorSpec("n1", 100.0, 200.0), SensorSpec("n2", 5000.0, 5000.0))))
        added = [*field124_ids, "n1", "n2"]
        converged(obs, fleet.live(), added, 10.0, t, "ops add (exception 4)")
        t = time.monotonic()
        obs.ops(OpsCommand("op2", "remove_sensors", ids=("n1", "s000", "s001"), time_ms=now_ms()))
        left = [s for s in added if s not in ("n1", "s000", "s001")]
        converged(obs, fleet.live(), left, 10.0, t, "ops remove (exception 3)")
        states = obs.states()
        assert len({s.digest for s in states.values()}) == 1, "replicated states agree"


def test_ops_go_home_is_a_graceful_leave(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(3)
    with observe(fleet) as obs:
        converged(obs, fleet.live(), field124_ids, 30.0)
        t = time.monotonic()
        obs.ops(OpsCommand("op3", "go_home", uav="uav-2", time_ms=now_ms()))
        converged(obs, ["uav-0", "uav-1"], field124_ids, 5.0, t, "go home")
        wait_until(lambda: not fleet.agents["uav-2"].alive(), 5.0, "uav-2 exits after leaving")
        assert fleet.agents["uav-2"].proc.returncode == 0
        kinds = [h["kind"] for h in fleet.agents["uav-2"].history_lines()]
        assert "leave" in kinds


def test_two_exceptions_at_once_seen_by_different_agents(
        sim_fleet: Fleet, field124_ids: list[str]) -> None:
    sim_fleet.start(5)
    with observe(sim_fleet) as obs:
        converged(obs, sim_fleet.live(), field124_ids, 30.0)
        # the operator reaches uav-0 only: the others block "ops" (an in-agent filter), so
        # uav-0 sees the new sensors first while the others see the kill first
        for u in ("uav-1", "uav-3", "uav-4"):
            obs.sim(u, SimControl(blocked=("ops",)))
        wait_until(lambda: all(any(h["kind"] == "sim_control" for h in
                                   sim_fleet.agents[u].history_lines())
                               for u in ("uav-1", "uav-3", "uav-4")), 5.0, "filters applied")
        t = time.monotonic()
        obs.ops(OpsCommand("op4", "add_sensors", (SensorSpec("z1", 3000.0, 3000.0),), time_ms=now_ms()))
        sim_fleet.kill("uav-2")
        survivors = [u for u in sim_fleet.live() if u != "uav-2"]
        plan = converged(obs, survivors, [*field124_ids, "z1"], 15.0, t, "both exceptions")
        assert "uav-2" not in plan.uavs()
        for u in ("uav-1", "uav-3", "uav-4"):
            kinds = [h["kind"] for h in sim_fleet.agents[u].history_lines()]
            assert "ops_add" not in kinds, f"{u} must learn the sensor by gossip, not from ops"


def test_junk_on_every_fleet_key_changes_nothing(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(4)
    with observe(fleet) as obs:
        first = converged(obs, fleet.live(), field124_ids, 30.0)
        t = time.monotonic()
        fleet.kill("uav-3")
        live = ["uav-0", "uav-1", "uav-2"]
        plan = converged(obs, live, field124_ids, 10.0, t, "kill before the junk")
        junk = [b"", b"\x00", b"\xff" * 64, os.urandom(512), b"\x81\xa1v\x01",
                b"\x83\xa1v\x01\xa1k\xa6status\xa3uav\xa5uav-0"]
        keys = [f"{k}/uav-{i}" for k in ("status", "gossip", "plan") for i in range(3)]
        keys += ["ops/x", "field/s000", "alive/uav-9", "status/uav-9", "plan/evil"]
        for k in keys:
            for j in junk:
                obs.put_raw(k, j)
        obs.put_raw("gossip/uav-1", b"\x00" * (2 << 20))  # oversized
        # a well-formed plan on another UAV's key is spoofing, and a replayed older plan,
        # even on its proposer's own key, cannot roll the fleet back
        obs.put_raw("plan/uav-1", wire.encode(PlanMsg("uav-0", plan)))
        obs.put_raw("plan/uav-0", wire.encode(PlanMsg("uav-0", first)))
        wait_until(lambda: all((st := obs.status(u)) is not None and st.bad_messages > 0
                               for u in live), 10.0, "every agent counted bad input")
        assert all(fleet.agents[u].alive() for u in live)
        converged(obs, live, field124_ids, 5.0, time.monotonic(), "unchanged plan")
        assert {u: p.key for u, p in obs.plans().items()} == {u: plan.key for u in live}


@pytest.mark.serial
def test_sigterm_exits_within_one_second(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(2)
    with observe(fleet) as obs:
        converged(obs, fleet.live(), field124_ids, 30.0)
    t = time.monotonic()
    code = fleet.terminate("uav-1", timeout_s=3.0)
    assert time.monotonic() - t < 1.0
    assert code == 0


def test_bad_flags_exit_2_with_one_line(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from agent.cli import main

    bad_toml = tmp_path / "agent.toml"
    bad_toml.write_text("[agent]\nsettle_s = -1\n")
    unknown_toml = tmp_path / "unknown.toml"
    unknown_toml.write_text("[agent]\nnope = 1\n")
    far = tmp_path / "far.csv"
    far.write_text("id,x,y\na,0,0\nb,1e9,0\n")  # beyond the wire's coordinate bound
    nested = tmp_path / "nested.geojson"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    base = ["--id", "u", "--fleet", "f", "--sensors", str(FIELD124), "--insecure"]
    for args in (["--id", "uav-0"], ["--id", "bad id!", "--fleet", "f", "--sensors", str(FIELD124)],
                 ["--id", "u", "--fleet", "f", "--sensors", "/nonexistent.csv", "--insecure"],
                 [*base, "--start", "1,x"], [*base, "--lease-ms", "5"],
                 [*base, "--config", str(bad_toml)], [*base, "--config", str(unknown_toml)],
                 [*base, "--connect", "nope"], [*base, "--log-level", "BOGUS"],
                 ["--id", "u", "--fleet", "f", "--sensors", str(far), "--insecure"],
                 ["--id", "u", "--fleet", "f", "--sensors", str(nested), "--insecure"],
                 [*base, "--history", str(tmp_path / "file.csv" / "sub" / "h.jsonl")],
                 [*base, "--config", str(tmp_path / "missing.toml")]):
        if args[-1].endswith("h.jsonl"):
            (tmp_path / "file.csv").write_text("not a folder")
        try:
            code = main(args)
        except SystemExit as e:  # argparse's own errors exit 2 from the parser
            code = e.code if isinstance(e.code, int) else 1
        err = capsys.readouterr().err
        assert code == 2, (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)


def test_a_listen_endpoint_in_use_exits_2_with_one_line() -> None:
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "agent", "--id", "u", "--fleet", "f",
                            "--sensors", str(FIELD124), "--listen", f"tcp/127.0.0.1:{port}",
                            "--insecure"],
                           capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO)},
                           timeout=30, text=True)
    # --insecure's warning, then the one line of the error
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 2 and "WARNING" in lines[0], r.stderr
    assert lines[1].startswith("uav-agent: error: cannot open the zenoh session"), r.stderr


def test_partition_by_filter_then_heal_merges_into_one_plan(
        sim_fleet: Fleet, field124_ids: list[str]) -> None:
    sim_fleet.start(4)
    a, b = ["uav-0", "uav-1"], ["uav-2", "uav-3"]
    with observe(sim_fleet) as obs:
        converged(obs, a + b, field124_ids, 30.0)
        t = time.monotonic()
        for side, other in ((a, b), (b, a)):
            for u in side:
                obs.sim(u, SimControl(blocked=tuple(other)))
        pa = converged(obs, a, field124_ids, 10.0, t, "side a alone")
        pb = converged(obs, b, field124_ids, 10.0, t, "side b alone")
        assert sorted(pa.uavs()) == a and sorted(pb.uavs()) == b
        t = time.monotonic()
        for u in a + b:
            obs.sim(u, SimControl())
        healed = converged(obs, a + b, field124_ids, 10.0, t, "heal")
        assert healed.epoch > max(pa.epoch, pb.epoch)


def test_low_fuel_is_a_graceful_leave(fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(2)
    # 100 s of fuel with a 60 s reserve at time scale 10: the reserve is hit after ~4 s
    fleet.spawn(2, extra=["--fuel", "100"])
    with observe(fleet) as obs:
        converged(obs, ["uav-0", "uav-1", "uav-2"], field124_ids, 30.0)
        wait_until(lambda: not fleet.agents["uav-2"].alive(), 20.0, "uav-2 leaves on low fuel")
        t = time.monotonic()
        converged(obs, ["uav-0", "uav-1"], field124_ids, 5.0, 0.0, "replan without uav-2")
        assert time.monotonic() - t < 5.0
        leave = [h for h in fleet.agents["uav-2"].history_lines() if h["kind"] == "leave"]
        assert leave and leave[0]["reason"] == "low fuel"
