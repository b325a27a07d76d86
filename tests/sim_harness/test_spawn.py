"""The one spawner: the uav-agent command line, the stop ladder and the hard-timeout watchdog."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from agent.cli import build_parser, config_from
from agent.config import FAST
from sim_harness.spawn import (
    AgentSpec,
    AgentTls,
    Children,
    agent_argv,
    free_port,
    stop_all,
    write_config,
)
from tests.conftest import FIELD124, wait_until

# a child that ignores SIGTERM and says when it does (a ready line, as the harness's children)
STUBBORN = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('{\"ready\": true}', flush=True); time.sleep(60)")


def test_the_agent_command_line_parses_to_the_config_written(tmp_path: Path) -> None:
    cfg = FAST.with_values(lease_ms=1500, time_scale=40.0, speed_mps=25.0, fuel_s=1e9)
    tls = AgentTls(tmp_path / "ca.pem", tmp_path / "uav-2.pem", tmp_path / "uav-2.key",
                   "uav-{0..3}")
    spec = AgentSpec("uav-2", 2, "f", FIELD124, write_config(cfg, tmp_path / "agent.toml"),
                     "tls/127.0.0.1:7002", connect=("tls/127.0.0.1:7000", "tls/127.0.0.1:7001"),
                     history=tmp_path / "uav-2.jsonl", start=(12.34, -5.0),
                     field_connect="tcp/127.0.0.1:7100", sim_control=True, service=False,
                     tls=tls, extra=("--log-level", "DEBUG"))
    argv = agent_argv(spec)
    assert argv[:3] == [sys.executable, "-m", "agent.cli"]
    args = build_parser().parse_args(argv[3:])
    assert config_from(args) == cfg  # the TOML holds every field: no preset decides anything
    assert (args.id, args.fleet, args.index, args.listen) == ("uav-2", "f", 2, ["tls/127.0.0.1:7002"])
    assert args.connect == ["tls/127.0.0.1:7000", "tls/127.0.0.1:7001"]
    assert args.start == (12.3, -5.0) and args.field_connect == "tcp/127.0.0.1:7100"
    assert args.sim_control and args.no_service and args.log_level == "DEBUG"
    assert (args.tls_ca, args.tls_peers) == (str(tmp_path / "ca.pem"), "uav-{0..3}")


def test_free_port_never_hands_out_a_port_twice() -> None:
    """Its bind check cannot see listeners in a site's network namespace, so the ports it
    handed out before must never come back (two agents of one site got the same one)."""
    ports = [free_port() for _ in range(2000)]
    assert len(set(ports)) == len(ports)
    assert all(10_000 <= p < 65536 for p in ports)


def test_the_ladder_kills_what_ignores_sigterm_and_stops_a_paused_child(tmp_path: Path) -> None:
    children = Children(tmp_path / "logs", timeout_s=60.0)
    try:
        stubborn = children.spawn("stubborn", [sys.executable, "-c", STUBBORN])
        stubborn.wait_ready(20)
        paused = children.spawn("paused", [sys.executable, "-c", "import time; time.sleep(60)"],
                                pipe=False)
        paused.signal(signal.SIGSTOP)
        t = time.monotonic()
        stop_all([stubborn, paused], timeout_s=1.0)
        assert time.monotonic() - t < 5.0
        assert stubborn.popen.returncode == -signal.SIGKILL  # stop line, SIGTERM, then SIGKILL
        assert paused.popen.returncode == -signal.SIGTERM  # SIGCONT first, then SIGTERM
    finally:
        children.close()


def test_the_watchdog_stops_every_child_after_the_hard_timeout(tmp_path: Path) -> None:
    children = Children(tmp_path / "logs", timeout_s=0.5)
    sleeper = children.spawn("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"],
                             pipe=False)
    wait_until(lambda: not sleeper.alive(), 15.0, "the watchdog to stop the child")
    assert sleeper.popen.returncode == -signal.SIGTERM
    with pytest.raises(RuntimeError, match="closed"):
        children.spawn("late", [sys.executable, "-c", "pass"], pipe=False)
