"""Sites joined by routers (issue #25): agents and `uav-router`s in network namespaces.

A site is a namespace with one `uav-router` and its agents (`--site`, given only their
router and the lower-index peers of their own site); the routers are linked over a
backhaul bridge (`sim_harness.net.SitesNet`). `start_sites` spawns it all under one
`Children` (so every process is reaped); `Sites` judges agreement from the agents'
histories, since an outside observer cannot reach into the namespaces.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agent.config import AgentConfig
from sim_harness.net import SitesNet
from sim_harness.spawn import (
    AgentProc,
    AgentSpec,
    Children,
    free_port,
    python_module,
    spawn_agent,
    write_config,
)


@dataclass
class Sites:
    net: SitesNet
    children: Children
    agents: dict[str, AgentProc]
    site_of: dict[str, int]
    # per agent: bytes of its history read so far, and the last plan adopted in them
    _read: dict[str, tuple[int, tuple[int, str, tuple[str, ...]] | None]] = field(
        default_factory=dict, repr=False)

    def last_adopted(self, uav: str) -> tuple[int, str, tuple[str, ...]] | None:
        """(epoch, digest, UAVs) of the last plan `uav` adopted, from its history.

        Only the lines written since the last call are read: the predicates below poll
        every agent every 20 ms, and parsing 100 whole histories each time cost the
        observer about 0.1 s of CPU per poll, most of a core on a machine of two."""
        offset, last = self._read.get(uav, (0, None))
        path = self.agents[uav].history
        if path is None:
            return None
        try:
            with path.open("rb") as fh:
                fh.seek(offset)
                chunk = fh.read()
        except OSError:  # not written yet
            return last
        end = chunk.rfind(b"\n") + 1  # a line being written is read next time
        for line in chunk[:end].splitlines():
            if b'"kind": "adopt"' not in line:
                continue
            try:
                a = json.loads(line)
                last = (a["epoch"], a["digest"], tuple(a["uavs"]))
            except (ValueError, KeyError, TypeError):  # a torn line from a kill
                continue
        self._read[uav] = (offset + end, last)
        return last

    def agreed(self, uavs: list[str], planned: list[str]) -> bool:
        """Every agent of `uavs` holds the same plan, a plan for exactly `planned` (each
        agent adopts only a plan that covers its view of the sensors: docs/SECURITY.md)."""
        held = {self.last_adopted(u) for u in uavs}
        return len(held) == 1 and (h := held.pop()) is not None and h[2] == tuple(planned)

    def agreeing(self, *groups: list[str]) -> Callable[[], bool]:
        """A predicate: each group agrees on a plan of exactly its own UAVs."""
        frozen = [list(g) for g in groups]
        return lambda: all(self.agreed(g, g) for g in frozen)

    def links(self) -> dict[str, int]:
        """Established TCP connections (each counted at both ends) inside the sites, over
        the backhaul, and any other (a site dialling another site's agents would show here)."""
        out = {"site": 0, "backhaul": 0, "other": 0}
        for s in range(self.net.sites):
            ss = subprocess.run(["ip", "netns", "exec", self.net.ns_of(s), "ss", "-Htn",
                                 "state", "established"], capture_output=True, text=True,
                                timeout=10, check=False)
            for line in ss.stdout.splitlines():
                peer = line.split()[-1] if line.split() else ""
                key = ("site" if peer.startswith("127.0.0.1:") else
                       "backhaul" if peer.startswith("10.97.0.") else "other")
                out[key] += 1
        return out

    def side(self, site: int) -> list[str]:
        return sorted(u for u, s in self.site_of.items() if s == site and self.agents[u].alive())


def wait_for(pred: Callable[[], bool], timeout_s: float) -> float | None:
    """Seconds until `pred()` holds (polled every 20 ms), or None at the deadline."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(0.02)
    return None


def start_sites(net: SitesNet, children: Children, workdir: Path, per_site: int,
                cfg: AgentConfig, sensors: Path, fleet: str, rx_workers: int = 16, *,
                insecure: bool, router_nice: int = 0,
                router_zenoh: Path | None = None, dial_peers: bool = True) -> Sites:
    """A router and `per_site` agents in each site of `net` (agent i of site s is
    uav-<s * per_site + i>); each router dials the lower sites' routers. The routers run
    the agents' lease and keep-alives (`cfg.lease_ms`, `cfg.keep_alive`); `router_nice`
    runs them at that niceness (negative: ahead of the agents, as a router with a computer
    of its own would be); `router_zenoh` is a zenoh settings file for the routers
    (`uav-router --zenoh-config`). Each agent dials its router and, with `dial_peers`, the
    lower-index agents of its site (docs/DEPLOY.md advises both); without, only the router,
    and it finds its site's peers through the router's gossip.

    Plain tcp/ only, and the caller says so (`insecure=True`: every router and agent runs
    `--insecure`): these sites measure routing and cuts; routers over mutual TLS are tested
    on loopback (tests/agent/test_tls.py)."""
    if not insecure:
        raise ValueError("Expected insecure=True: start_sites runs plain tcp/ only")
    config = write_config(cfg, workdir / "agent.toml")
    agents: dict[str, AgentProc] = {}
    site_of: dict[str, int] = {}
    for s in range(net.sites):
        local = f"tcp/127.0.0.1:{free_port()}"
        argv = python_module("agent.router", "--id", f"router-{s}", "--listen", local,
                             "--listen", net.backhaul_endpoint(s), "--insecure",
                             "--lease-ms", str(cfg.lease_ms), "--keep-alive", str(cfg.keep_alive))
        for other in range(s):
            argv += ["--connect", net.backhaul_endpoint(other)]
        if router_zenoh is not None:
            argv += ["--zenoh-config", str(router_zenoh)]
        if router_nice:
            argv = ["nice", "-n", str(router_nice), *argv]
        children.spawn(f"router-{s}", argv, pipe=False, netns=net.ns_of(s))
        mine: list[str] = []
        for j in range(per_site):
            index = s * per_site + j
            uav = f"uav-{index}"
            listen = f"tcp/127.0.0.1:{free_port()}"
            peers = mine if dial_peers else []
            spec = AgentSpec(uav, index, fleet, sensors, config, listen, connect=(local, *peers),
                             history=workdir / f"{uav}.jsonl", service=False, insecure=True,
                             extra=("--site",))
            agents[uav] = spawn_agent(children, spec, netns=net.ns_of(s), rx_workers=rx_workers)
            site_of[uav] = s
            mine.append(listen)
    return Sites(net, children, agents, site_of)
