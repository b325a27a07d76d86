"""A fleet of real agent processes on loopback for tests and benchmarks, and an observer."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.config import FAST, AgentConfig
from agent.credentials import parse_peers
from agent.zenoh_transport import SessionSpec, TlsSpec, open_session
from shared_state import wire
from shared_state.keys import Keys
from shared_state.links import OpsCommand, SimControl
from shared_state.messages import Message, PlanMsg, StateReply, Status
from shared_state.plan import PlanRecord
from sim_harness.spawn import (
    RX_WORKERS,
    AgentProc,
    AgentSpec,
    AgentTls,
    Children,
    free_port,
    lower_peers,
    spawn_agent,
    write_config,
)


@dataclass
class Fleet:
    """N agent processes of one fleet on loopback; every one is stopped and reaped by `close()`."""

    workdir: Path
    sensors: Path
    name: str = field(default_factory=lambda: f"t{os.getpid()}x{time.monotonic_ns() % 10**9}")
    cfg: AgentConfig = FAST  # every agent's config (a TOML file in workdir), unless spawn(cfg=)
    timeout_s: float = 240.0  # hard limit of every process, enforced by a watchdog thread
    service: bool = False  # query the field at sensors: only when a sensor field runs
    sim_control: bool = False  # obey SimControl on sim/<uav> (in-agent loss, delay, partitions)
    rx_workers: int = RX_WORKERS  # raise it for fleets larger than 16
    # mutual TLS and the ACL (agent/README.md, Security): a directory made by agent.pki with
    # ca.pem and <uav>.pem / <uav>.key for every agent spawned; None keeps plain tcp/
    tls: Path | None = None
    tls_peers: str = "uav-{0..31}"  # the ACL's UAV ids (--tls-peers)
    agents: dict[str, AgentProc] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.children = Children(self.workdir, timeout_s=self.timeout_s)
        self.config = write_config(self.cfg, self.workdir / "agent.toml")

    def spawn(self, index: int, uav: str | None = None, extra: Sequence[str] = (),
              env: dict[str, str] | None = None, cfg: AgentConfig | None = None) -> AgentProc:
        """Start agent `index` (id uav-<index>), connected to every lower-index agent."""
        uav = uav or f"uav-{index}"
        # a UAV that comes back listens where it listened before: the higher-index peers
        # only dial lower ones, so their connect retries are how they find it again
        old = self.agents.get(uav)
        scheme = "tcp" if self.tls is None else "tls"
        listen = old.endpoint if old is not None else f"{scheme}/127.0.0.1:{free_port()}"
        config = self.config if cfg is None else write_config(cfg, self.workdir / f"{uav}.toml")
        tls = None if self.tls is None else AgentTls(
            self.tls / "ca.pem", self.tls / f"{uav}.pem", self.tls / f"{uav}.key", self.tls_peers)
        spec = AgentSpec(uav, index, self.name, self.sensors, config, listen,
                         connect=lower_peers(self.agents.values(), index),
                         history=self.workdir / f"{uav}.jsonl", sim_control=self.sim_control,
                         service=self.service, tls=tls, extra=tuple(extra))
        a = spawn_agent(self.children, spec, env=env, rx_workers=self.rx_workers)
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
        """Stop one agent with the stop ladder (SIGCONT, SIGTERM, SIGKILL); its exit code."""
        return self.agents[uav].child.stop(timeout_s)

    def close(self) -> None:
        """Stop every agent at once (SIGTERM, then SIGKILL after 2 s) and reap it."""
        self.children.close(timeout_s=2.0)

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
