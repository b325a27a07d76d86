"""Spawn real agent processes on loopback and watch them from outside (tests, harness, benches)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.credentials import parse_peers
from agent.zenoh_transport import SessionSpec, TlsSpec, open_session
from shared_state import wire
from shared_state.keys import Keys
from shared_state.links import OpsCommand, SimControl
from shared_state.messages import Message, PlanMsg, StateReply, Status
from shared_state.plan import PlanRecord
from sim_harness.spawn import die_with_parent, free_port

REPO = Path(__file__).resolve().parent.parent

@dataclass
class AgentProc:
    """One spawned agent: its id, fleet index, endpoint, process and files."""

    uav: str
    index: int
    port: int
    proc: subprocess.Popen[bytes]
    history: Path
    stderr: Path
    scheme: str = "tcp"  # "tls" when the fleet runs mutual TLS

    @property
    def endpoint(self) -> str:
        return f"{self.scheme}/127.0.0.1:{self.port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.proc.pid, sig)

    def history_lines(self) -> list[dict[str, Any]]:
        """The agent's JSON-lines history so far."""
        if not self.history.exists():
            return []
        out = []
        for line in self.history.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a line being written
        return out


@dataclass
class Fleet:
    """N agent processes of one fleet; every process is killed and reaped by `close()`."""

    workdir: Path
    sensors: Path
    name: str = field(default_factory=lambda: f"t{os.getpid()}x{time.monotonic_ns() % 10**9}")
    preset: str = "fast"
    extra: tuple[str, ...] = ()
    timeout_s: float = 240.0  # hard limit of every process, enforced by a watchdog thread
    service: bool = False  # query the field at sensors: only when a sensor field runs
    # zenoh RX workers per agent: more than the peers one agent can lose at once (field
    # notes 3.4); raise it for fleets larger than 16
    rx_workers: int = 16
    # mutual TLS and the ACL (agent/README.md, Security): a directory made by agent.pki with
    # ca.pem and <uav>.pem / <uav>.key for every agent spawned; None keeps plain tcp/
    tls: Path | None = None
    tls_peers: str = "uav-{0..31}"  # the ACL's UAV ids (--tls-peers)
    agents: dict[str, AgentProc] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._deadline = time.monotonic() + self.timeout_s
        self._closed = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, daemon=True, name="fleet-watchdog")
        self._watchdog.start()

    def _watch(self) -> None:
        while not self._closed.wait(0.5):
            if time.monotonic() > self._deadline:
                self.close()
                return

    def spawn(self, index: int, uav: str | None = None, extra: Sequence[str] = (),
              env: dict[str, str] | None = None) -> AgentProc:
        """Start agent `index` (id uav-<index>), connected to every lower-index agent."""
        uav = uav or f"uav-{index}"
        # a UAV that comes back listens where it listened before: the higher-index peers
        # only dial lower ones, so their connect retries are how they find it again
        old = self.agents.get(uav)
        port = old.port if old is not None else free_port()
        connects = [a.endpoint for a in sorted(self.agents.values(), key=lambda a: a.index)
                    if a.index < index]
        hist = self.workdir / f"{uav}.jsonl"
        err = self.workdir / f"{uav}.stderr"
        scheme = "tcp" if self.tls is None else "tls"
        cmd = [sys.executable, "-m", "agent.cli", "--id", uav, "--fleet", self.name,
               "--sensors", str(self.sensors), "--listen", f"{scheme}/127.0.0.1:{port}",
               "--index", str(index), "--history", str(hist), "--preset", self.preset]
        for c in connects:
            cmd += ["--connect", c]
        if not self.service:
            cmd.append("--no-service")
        if self.tls is not None:  # before `extra`, so a test can swap in other files
            cmd += ["--tls-ca", str(self.tls / "ca.pem"), "--tls-cert", str(self.tls / f"{uav}.pem"),
                    "--tls-key", str(self.tls / f"{uav}.key"), "--tls-peers", self.tls_peers]
        cmd += [*self.extra, *extra]
        full_env = {**os.environ, "PYTHONPATH": str(REPO),
                    "ZENOH_RUNTIME": f"(rx: (worker_threads: {self.rx_workers}))", **(env or {})}
        with err.open("ab") as fh:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh, env=full_env,
                                    cwd=str(REPO), start_new_session=True,
                                    preexec_fn=die_with_parent)
        a = AgentProc(uav, index, port, proc, hist, err, scheme)
        self.agents[uav] = a
        return a

    def start(self, n: int, extra: Sequence[str] = ()) -> list[AgentProc]:
        """Spawn agents 0..n-1."""
        return [self.spawn(i, extra=extra) for i in range(n)]

    def tls_spec(self, cn: str = "operator", directory: Path | None = None,
                 ca: Path | None = None) -> TlsSpec:
        """TLS for an outside session with certificate `cn` (from `directory`, default the
        fleet's) trusting `ca` (default the fleet CA), under this fleet's ACL."""
        if self.tls is None:
            raise ValueError("Expected a fleet started with tls=<pki directory>, got tls=None")
        d = directory or self.tls
        return TlsSpec(str(ca or self.tls / "ca.pem"), str(d / f"{cn}.pem"), str(d / f"{cn}.key"),
                       self.name, parse_peers(self.tls_peers))

    def endpoints(self) -> list[str]:
        return [a.endpoint for a in sorted(self.agents.values(), key=lambda a: a.index)]

    def live(self) -> list[str]:
        return sorted(u for u, a in self.agents.items() if a.alive())

    def kill(self, uav: str, sig: int = signal.SIGKILL) -> None:
        self.agents[uav].signal(sig)

    def terminate(self, uav: str, timeout_s: float = 3.0) -> int | None:
        """SIGTERM one agent and wait for it; SIGKILL after `timeout_s`."""
        a = self.agents[uav]
        a.signal(signal.SIGCONT)
        a.signal(signal.SIGTERM)
        try:
            return a.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            a.signal(signal.SIGKILL)
            return a.proc.wait(5)

    def close(self) -> None:
        """Stop every agent (SIGTERM, then SIGKILL) and reap it."""
        self._closed.set()
        for a in self.agents.values():
            if a.alive():
                a.signal(signal.SIGCONT)
                a.signal(signal.SIGTERM)
        deadline = time.monotonic() + 2.0
        for a in self.agents.values():
            try:
                a.proc.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                a.signal(signal.SIGKILL)
                a.proc.wait(5)

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def spawn_fleet(n: int, workdir: Path, sensors: Path, **kw: Any) -> Iterator[Fleet]:
    """A fleet of `n` agents that is always torn down (even when the test fails)."""
    fleet = Fleet(workdir, sensors, **kw)
    try:
        fleet.start(n)
        yield fleet
    finally:
        fleet.close()


class Observer:
    """A zenoh session outside the fleet: statuses, plans, state, and ops/sim input."""

    def __init__(self, fleet: str, connect: Sequence[str], count_puts: bool = False,
                 tls: TlsSpec | None = None) -> None:
        self.fleet = fleet
        self.prefix = Keys(fleet).prefix
        self.lock = threading.Lock()
        self.statuses: dict[str, tuple[float, Status]] = {}
        self.log: list[tuple[float, str, tuple[int, str] | None]] = []  # (t, uav, plan key)
        self.bad = 0
        self.session = open_session(SessionSpec(connect=tuple(connect), tls=tls))
        self._sub = self.session.declare_subscriber(self.prefix + "status/*", self._on_status)
        self.puts: list[tuple[float, str]] = []  # (t, kind) of every put on the fleet's keys
        self._all = (self.session.declare_subscriber(self.prefix + "**", self._on_put)
                     if count_puts else None)

    def _on_put(self, sample: Any) -> None:
        kind = str(sample.key_expr)[len(self.prefix):].split("/", 1)[0]
        now = time.monotonic()
        with self.lock:
            self.puts.append((now, kind))

    def puts_between(self, t0: float, t1: float) -> dict[str, int]:
        """Puts seen on the fleet's keys in [t0, t1], by kind (status, plan, gossip, ...)."""
        out: dict[str, int] = {}
        with self.lock:
            for t, k in self.puts:
                if t0 <= t <= t1:
                    out[k] = out.get(k, 0) + 1
        return out

    def _on_status(self, sample: Any) -> None:
        try:
            st = wire.decode(bytes(sample.payload.to_bytes()), Status)
        except wire.DecodeError:
            with self.lock:
                self.bad += 1
            return
        now = time.monotonic()
        with self.lock:
            self.statuses[st.uav] = (now, st)
            self.log.append((now, st.uav, st.plan))

    def status(self, uav: str) -> Status | None:
        with self.lock:
            got = self.statuses.get(uav)
        return got[1] if got else None

    def status_since(self, uav: str, t: float) -> Status | None:
        """The latest status of `uav` received after monotonic time `t`."""
        with self.lock:
            got = self.statuses.get(uav)
        return got[1] if got and got[0] >= t else None

    def _get(self, selector: str, kind: type[Message], payload: bytes | None = None,
             timeout_s: float = 2.0) -> list[Any]:
        out = []
        for reply in self.session.get(selector, payload=payload, timeout=timeout_s):
            ok = reply.ok
            if ok is None:
                continue
            try:
                out.append(wire.decode(bytes(ok.payload.to_bytes()), kind))
            except wire.DecodeError:
                with self.lock:  # _on_status counts on a zenoh thread at the same time
                    self.bad += 1
        return out

    def plans(self, uav: str = "*") -> dict[str, PlanRecord]:
        """The adopted plan of each agent, by querying plan/<uav>."""
        return {m.proposer: m.plan for m in self._get(self.prefix + "plan/" + uav, PlanMsg)}

    def states(self, uav: str = "*") -> dict[str, StateReply]:
        """The full replicated state of each agent, by querying state/<uav>."""
        return {m.sender: m for m in self._get(self.prefix + "state/" + uav, StateReply)}

    def ops(self, cmd: OpsCommand) -> None:
        self.session.put(self.prefix + "ops/" + cmd.op, wire.encode(cmd))

    def sim(self, uav: str, ctl: SimControl) -> None:
        self.session.put(self.prefix + "sim/" + uav, wire.encode(ctl))

    def put_raw(self, key: str, payload: bytes) -> None:
        self.session.put(self.prefix + key, payload)

    def agreed(self, uavs: Sequence[str], since: float = 0.0) -> tuple[int, str] | None:
        """The plan key every one of `uavs` reports (in a status newer than `since`), if one."""
        keys = set()
        for u in uavs:
            st = self.status_since(u, since)
            if st is None or st.plan is None:
                return None
            keys.add(st.plan)
        return keys.pop() if len(keys) == 1 else None

    def first_agreement(self, uavs: Sequence[str], since: float,
                        target: tuple[int, str]) -> float | None:
        """The earliest time after `since` from which every one of `uavs` last reported plan
        `target`, replayed from the status log (None if that never happened)."""
        want = set(uavs)
        latest: dict[str, tuple[int, str] | None] = {}
        with self.lock:
            log = [e for e in self.log if e[0] >= since and e[1] in want]
        start: float | None = None
        for t, u, key in log:
            latest[u] = key
            agree = len(latest) == len(want) and all(k == target for k in latest.values())
            if agree and start is None:
                start = t
            elif not agree:
                start = None
        return start

    def close(self) -> None:
        try:
            self._sub.undeclare()
            if self._all is not None:
                self._all.undeclare()
        finally:
            self.session.close()

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def covers(plan: PlanRecord, sensors: Sequence[str], uavs: Sequence[str]) -> bool:
    """Every sensor on exactly one path, and paths for exactly `uavs`."""
    flat = [s for p in plan.paths for s in p.sensors]
    return sorted(flat) == sorted(sensors) and sorted(plan.uavs()) == sorted(uavs)
