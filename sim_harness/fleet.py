"""A fleet of real agent processes on loopback, for tests and benchmarks."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agent.config import FAST, AgentConfig
from agent.credentials import parse_peers
from agent.zenoh_transport import TlsSpec
from sim_harness.observer import Observer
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
    pki: bool = False  # True: agents get `--pki <tls>` instead of the three --tls-* files
    # without tls the agents refuse to start unless the fleet says so: insecure=True runs
    # them with --insecure (plain tcp/, no ACL)
    insecure: bool = False
    agents: dict[str, AgentProc] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.tls is None) != self.insecure:
            raise ValueError("Expected a Fleet with tls=<pki directory> or insecure=True, not "
                             f"{'both' if self.insecure else 'neither'}")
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
            self.tls / "ca.pem", self.tls / f"{uav}.pem", self.tls / f"{uav}.key", self.tls_peers,
            pki=self.tls if self.pki else None)
        spec = AgentSpec(uav, index, self.name, self.sensors, config, listen,
                         connect=lower_peers(self.agents.values(), index),
                         history=self.workdir / f"{uav}.jsonl", sim_control=self.sim_control,
                         service=self.service, tls=tls, insecure=self.insecure,
                         extra=tuple(extra))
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

    def watchlist(self) -> dict[str, str]:
        """uav -> endpoint of every live agent: what an Observer dials, one client each."""
        return {u: a.endpoint for u, a in sorted(self.agents.items()) if a.alive()}

    def observe(self, tls: TlsSpec | None = None) -> Observer:
        """An outside Observer of every live agent (close it, or use it in a `with`)."""
        return Observer(self.name, self.watchlist(), tls=tls)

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
