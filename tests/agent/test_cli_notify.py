"""systemd's notify protocol (deploy/uav-agent.service): READY=1 once joined, WATCHDOG=1 from the
loop's own heartbeats, STOPPING=1 at shutdown, over a datagram socket the test binds itself."""

from __future__ import annotations

import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.config import FAST
from agent.heartbeat import Heartbeat
from agent.sd_notify import Notifier, address
from shared_state.messages import EMPTY_VIEW, Status
from sim_harness.spawn import (
    AgentSpec,
    Children,
    free_port,
    python_module,
    spawn_agent,
    wait_tcp,
    write_config,
)
from tests.conftest import FIELD124, REPO, wait_until


def _bound(name: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address(name))
    s.settimeout(0.05)
    return s


@pytest.fixture
def abstract_name() -> Iterator[str]:
    yield f"@uavfleet-notify-{os.getpid()}-{time.monotonic_ns()}"


def _messages(sock: socket.socket) -> list[dict[str, str]]:
    """Every datagram waiting on `sock`, each as its KEY=VALUE fields."""
    out: list[dict[str, str]] = []
    while True:
        try:
            data = sock.recv(4096)
        except (TimeoutError, BlockingIOError):
            return out
        out.append(dict(line.split("=", 1) for line in data.decode().splitlines()))


def _gather(sock: socket.socket, n: int) -> list[dict[str, str]]:
    got: list[dict[str, str]] = []

    def enough() -> bool:
        got.extend(_messages(sock))
        return len(got) >= n

    wait_until(enough, 5.0, f"{n} datagrams")
    return got


def test_the_notifier_speaks_to_paths_and_abstract_names(tmp_path: Path, abstract_name: str) -> None:
    for name in (str(tmp_path / "notify.sock"), abstract_name):
        sock = _bound(name)
        try:
            n = Notifier.from_env({"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "4000000"})
            assert n.enabled and n.watchdog_s == 4.0
            assert n.ready("up") and n.watchdog() and n.stopping("bye")
            got = _gather(sock, 3)
            assert got == [{"READY": "1", "STATUS": "up"}, {"WATCHDOG": "1"},
                           {"STOPPING": "1", "STATUS": "bye"}]
            assert n.sent == {"READY": 1, "WATCHDOG": 1, "STOPPING": 1}
            n.close()
        finally:
            sock.close()


def test_without_a_socket_nothing_is_sent_and_a_dead_one_costs_no_exception(tmp_path: Path) -> None:
    off = Notifier.from_env({})
    assert not off.enabled and not off.ready("x") and off.watchdog_s is None
    gone = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")})
    assert gone.enabled and not gone.watchdog()  # ENOENT: a warning, no raise
    other = Notifier.from_env({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "1000000",
                               "WATCHDOG_PID": "1"}, pid=2)
    assert other.watchdog_s is None  # the watchdog is another process's
    with pytest.raises(ValueError, match="Expected NOTIFY_SOCKET an absolute path or @name"):
        Notifier("relative.sock")


def _status(seq: int) -> Status:
    return Status("uav-0", 1, seq, 0, 0.0, 0.0, 1.0, "active", None, EMPTY_VIEW)


def test_only_the_loops_own_beats_feed_the_watchdog() -> None:
    fed: list[int] = []
    sent: list[Status] = []
    hb = Heartbeat(sent.append, 0.02, lambda last, seq: _status(seq),
                   on_beat=lambda: fed.append(1))
    hb.start()
    try:
        hb.beat(_status)  # the loop
        # then the loop stalls: the heartbeat thread covers for it, the watchdog is not fed
        wait_until(lambda: hb.watchdog_beats >= 3, 10.0, "three watchdog beats")
        assert fed == [1] and len(sent) >= 4
        hb.beat(_status)
        assert fed == [1, 1]
    finally:
        hb.stop()


@pytest.mark.integration
def test_a_real_agent_is_ready_once_joined_feeds_the_watchdog_and_says_stopping(
        tmp_path: Path, abstract_name: str) -> None:
    sock = _bound(abstract_name)
    children = Children(tmp_path / "logs", timeout_s=90.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    try:
        agent = spawn_agent(children, AgentSpec(
            "uav-0", 0, "sdn", FIELD124, write_config(FAST, tmp_path / "agent.toml"), ep,
            service=False, insecure=True),
            env={"NOTIFY_SOCKET": abstract_name, "WATCHDOG_USEC": "1000000"})
        got: list[dict[str, str]] = []

        def seen(key: str, n: int = 1) -> bool:
            got.extend(_messages(sock))
            return sum(key in m for m in got) >= n

        t0 = time.monotonic()
        wait_until(lambda: seen("READY"), 40.0, "READY=1 from the agent")
        ready_s = time.monotonic() - t0
        assert wait_tcp(ep, 0.0)  # it serves: its session listens
        ready = next(m for m in got if "READY" in m)
        assert ready["STATUS"] == "uav-0 joined fleet sdn"
        assert got.index(ready) == 0  # nothing before READY=1
        wait_until(lambda: seen("WATCHDOG", 3), 10.0, "three WATCHDOG=1 (2 Hz heartbeats)")
        assert not any("STOPPING" in m for m in got)
        agent.signal(signal.SIGTERM)
        wait_until(lambda: seen("STOPPING"), 10.0, "STOPPING=1 after SIGTERM")
        assert next(m for m in got if "STOPPING" in m)["STATUS"] == "stopping"
        wait_until(lambda: not agent.alive(), 10.0, "the agent's exit")
        assert agent.proc.returncode == 0
        log = agent.stderr.read_text()
        assert "systemd notify socket " + abstract_name + ", watchdog 1 s" in log
        # 1 s is under two heartbeats and a vehicle step (2 x (0.5 + 0.25) s): said once
        assert log.count("WatchdogSec=1 s is under two heartbeats (1.50 s at a 0.50 s") == 1
        print(f"sd_notify: READY {ready_s:.2f} s after spawn, "
              f"{sum('WATCHDOG' in m for m in got)} WATCHDOG=1 before SIGTERM")
    finally:
        children.close()
        sock.close()


@pytest.mark.integration
def test_a_real_router_is_ready_once_listening_and_says_stopping(
        tmp_path: Path, abstract_name: str) -> None:
    sock = _bound(abstract_name)
    children = Children(tmp_path / "logs", timeout_s=60.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    try:
        router = children.spawn("router", python_module("agent.router", "--listen", ep,
                                                         "--insecure"),
                                pipe=False, env={"PYTHONPATH": str(REPO),
                                                 "NOTIFY_SOCKET": abstract_name})
        got: list[dict[str, str]] = []

        def seen(key: str, n: int = 1) -> bool:
            got.extend(_messages(sock))
            return sum(key in m for m in got) >= n

        wait_until(lambda: seen("READY"), 30.0, "READY=1 from the router")
        assert wait_tcp(ep, 0.0) and got[0] == {"READY": "1", "STATUS": f"router routing on {ep}"}
        wait_until(lambda: seen("WATCHDOG", 2), 10.0, "two WATCHDOG=1 from the router")
        router.signal(signal.SIGTERM)
        wait_until(lambda: seen("STOPPING"), 10.0, "STOPPING=1 after SIGTERM")
        wait_until(lambda: not router.alive(), 10.0, "the router's exit")
        assert router.popen.returncode == 0
    finally:
        children.close()
        sock.close()


def test_spawned_children_do_not_inherit_the_notify_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    from sim_harness.spawn import inherited_env

    monkeypatch.setenv("NOTIFY_SOCKET", "@the-harness-own")
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")
    env = inherited_env()
    assert "NOTIFY_SOCKET" not in env and "WATCHDOG_USEC" not in env and "PATH" in env


@pytest.mark.parametrize("name", ["uav-agent", "uav-router"])
def test_the_unit_files_are_type_notify_with_a_watchdog(name: str) -> None:
    unit = (REPO / "deploy" / f"{name}.service").read_text()
    lines = {ln.split("=", 1)[0]: ln.split("=", 1)[1] for ln in unit.splitlines()
             if "=" in ln and not ln.startswith("#")}
    assert lines["Type"] == "notify" and lines["Restart"] == "on-failure"
    assert lines["NotifyAccess"] == "main" and float(lines["WatchdogSec"].rstrip("s")) >= 2.0
    assert lines["ExecStart"].startswith(f"/opt/uavfleet/venv/bin/{name} ")


def test_the_unit_file_is_type_notify_with_a_watchdog_and_the_agents_config() -> None:
    unit = (REPO / "deploy" / "uav-agent.service").read_text()
    lines = {ln.split("=", 1)[0]: ln.split("=", 1)[1] for ln in unit.splitlines()
             if "=" in ln and not ln.startswith("#")}
    assert lines["Type"] == "notify" and lines["Restart"] == "on-failure"
    assert lines["NotifyAccess"] == "main"
    assert float(lines["WatchdogSec"].rstrip("s")) >= 2 * (FAST.status_interval_s + FAST.step_s)
    assert "--config" in lines["ExecStart"] and "uav-agent" in lines["ExecStart"]
