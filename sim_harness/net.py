"""Where the processes of a run live: loopback with in-agent partitions, or network namespaces.

Namespaces (root only): every agent in its own namespace with `eth0` on a mesh bridge and
`eth1` on a field bridge; with `scheme="tls"` every endpoint is mutual TLS, and `san()` names
the addresses the run's certificates must carry. The mesh bridges (br0, and br1 for the split
side) live in one namespace, the field bridge with the field and ground station in another
that is never partitioned. A partition moves the split side's bridge ports to br1; heal moves
them back.
Every name carries the pid, and `close()` deletes every namespace it made, also on failure.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Sequence

from sim_harness.spawn import free_port

_PROBED: list[bool] = []
LOOPBACK_SAN = ("DNS:localhost", "IP:127.0.0.1")  # agent.pki's default subjectAltNames


def is_root() -> bool:
    """True when this process can create network namespaces (root, and `ip netns` works)."""
    if not _PROBED:
        ok = os.geteuid() == 0 and shutil.which("ip") is not None
        if ok:
            probe = f"uf{os.getpid()}-probe"
            try:
                _ip("netns", "add", probe)
                _ip("netns", "del", probe)
            except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError):
                ok = False  # root in a container without CAP_NET_ADMIN: use the filters
        _PROBED.append(ok)
    return _PROBED[0]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


class LoopbackNet:
    """Every process on 127.0.0.1; partitions are the agents' own filters (SimControl)."""

    netns = False

    def __init__(self, scheme: str = "tcp") -> None:
        self.scheme = scheme  # "tls": every endpoint mutual TLS (uav-sim's default)
        self.field_endpoint = f"{scheme}/127.0.0.1:{free_port()}"

    def san(self, agents: int) -> tuple[str, ...]:
        """The subjectAltNames every certificate of the run needs: where it is dialled."""
        return LOOPBACK_SAN

    def add_uav(self, index: int) -> str:
        """The listen endpoint of the agent with this fleet index."""
        return f"{self.scheme}/127.0.0.1:{free_port()}"

    def ns_of(self, index: int) -> str | None:
        return None

    field_ns: str | None = None

    def partition(self, side: Sequence[int]) -> None:
        raise NotImplementedError("loopback partitions are in-agent filters")

    def heal(self) -> None:
        raise NotImplementedError("loopback partitions are in-agent filters")

    def close(self) -> None:
        pass


class NetnsNet:
    """One namespace per agent, joined by bridges; the field network is never partitioned."""

    netns = True

    def __init__(self, tag: str | None = None, scheme: str = "tcp") -> None:
        if scheme not in ("tcp", "tls"):
            raise ValueError(f"Expected scheme tcp or tls, got {scheme!r}")
        if not is_root():
            raise PermissionError("Expected root to create network namespaces")
        self.tag = tag or f"uf{os.getpid()}"
        self.mesh_ns = f"{self.tag}-mesh"
        self.field_ns = f"{self.tag}-field"
        self.made: list[str] = []
        self.split: set[int] = set()
        self.port = free_port()  # one port number, each agent on its own address
        try:
            for ns in (self.mesh_ns, self.field_ns):
                _ip("netns", "add", ns)
                self.made.append(ns)
            for br in ("br0", "br1"):
                _ip("-n", self.mesh_ns, "link", "add", br, "type", "bridge")
                _ip("-n", self.mesh_ns, "link", "set", br, "up")
            _ip("-n", self.field_ns, "link", "add", "brf", "type", "bridge")
            _ip("-n", self.field_ns, "addr", "add", "10.99.0.1/16", "dev", "brf")
            _ip("-n", self.field_ns, "link", "set", "brf", "up")
            _ip("-n", self.field_ns, "link", "set", "lo", "up")
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            self.close()
            raise
        self.scheme = scheme  # "tls": every endpoint mutual TLS (uav-sim's default)
        self.field_endpoint = f"{scheme}/10.99.0.1:{free_port()}"

    def san(self, agents: int) -> tuple[str, ...]:
        """The subjectAltNames of every certificate of a run of up to `agents` agents: zenoh
        checks the dialled address against the server's SAN (verify_name_on_connect), and
        here peers dial agents at 10.98.0.<index + 1> and the ground and agents the field at
        10.99.0.1. One list for all members: the ACL keys on the CN, not the address."""
        if not 0 <= agents <= 250:
            raise ValueError(f"Expected 0 to 250 agents, got {agents}")
        return (*LOOPBACK_SAN, "IP:10.99.0.1", *(f"IP:10.98.0.{i + 1}" for i in range(agents)))

    def ns_of(self, index: int) -> str:
        return f"{self.tag}-u{index}"

    def add_uav(self, index: int) -> str:
        """Create the agent's namespace and links; return its listen endpoint."""
        if not 0 <= index < 250:
            raise ValueError(f"Expected index in [0, 250), got {index}")
        ns = self.ns_of(index)
        _ip("netns", "add", ns)
        self.made.append(ns)
        _ip("-n", self.mesh_ns, "link", "add", f"vu{index}", "type", "veth", "peer", "name", "eth0",
            "netns", ns)
        _ip("-n", self.mesh_ns, "link", "set", f"vu{index}", "master", "br0")
        _ip("-n", self.mesh_ns, "link", "set", f"vu{index}", "up")
        _ip("-n", self.field_ns, "link", "add", f"vf{index}", "type", "veth", "peer", "name",
            "eth1", "netns", ns)
        _ip("-n", self.field_ns, "link", "set", f"vf{index}", "master", "brf")
        _ip("-n", self.field_ns, "link", "set", f"vf{index}", "up")
        _ip("-n", ns, "addr", "add", f"10.98.0.{index + 1}/16", "dev", "eth0")
        _ip("-n", ns, "addr", "add", f"10.99.1.{index + 1}/16", "dev", "eth1")
        for dev in ("lo", "eth0", "eth1"):
            _ip("-n", ns, "link", "set", dev, "up")
        return f"{self.scheme}/10.98.0.{index + 1}:{self.port}"

    def partition(self, side: Sequence[int]) -> None:
        """Move the ports of `side` to the second bridge: the two sides cannot reach each other."""
        for i in sorted(side):
            _ip("-n", self.mesh_ns, "link", "set", f"vu{i}", "master", "br1")
            self.split.add(i)

    def heal(self) -> None:
        """Move every split port back to the first bridge."""
        for i in sorted(self.split):
            _ip("-n", self.mesh_ns, "link", "set", f"vu{i}", "master", "br0")
        self.split.clear()

    def close(self) -> None:
        """Delete every namespace this run made (their veths go with them)."""
        for ns in reversed(self.made):
            with contextlib.suppress(subprocess.CalledProcessError, subprocess.TimeoutExpired):
                _ip("netns", "del", ns)
        self.made.clear()


def leftover_namespaces(tag: str) -> list[str]:
    """Namespaces whose name starts with `tag` (a test asserts none survive a run)."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10)
    return sorted(line.split()[0] for line in out.stdout.splitlines()
                  if line.split() and line.split()[0].startswith(tag))


class SitesNet:
    """Sites joined by a backhaul (issue #25): one namespace per site, one for the backhaul.

    A site's namespace holds its router and its agents, which talk over the site's own
    loopback (every port unique across sites, so a locator gossiped from another site never
    reaches a process here by accident). The site's `eth0` sits on the backhaul bridge with
    address 10.97.0.<site + 1>; its router listens there for the other routers. Cutting a
    site sets its backhaul port down; healing sets it up. `close()` deletes every namespace.
    """

    def __init__(self, sites: int, tag: str | None = None) -> None:
        if not is_root():
            raise PermissionError("Expected root to create network namespaces")
        if not 1 <= sites <= 200:
            raise ValueError(f"Expected 1 to 200 sites, got {sites}")
        self.tag = tag or f"us{os.getpid()}"
        self.backhaul_ns = f"{self.tag}-bh"
        self.made: list[str] = []
        self.sites = sites
        self.backhaul_port = free_port()
        try:
            _ip("netns", "add", self.backhaul_ns)
            self.made.append(self.backhaul_ns)
            _ip("-n", self.backhaul_ns, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.backhaul_ns, "link", "set", "br0", "up")
            for s in range(sites):
                ns = self.ns_of(s)
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("-n", self.backhaul_ns, "link", "add", f"vs{s}", "type", "veth", "peer",
                    "name", "eth0", "netns", ns)
                _ip("-n", self.backhaul_ns, "link", "set", f"vs{s}", "master", "br0")
                _ip("-n", self.backhaul_ns, "link", "set", f"vs{s}", "up")
                _ip("-n", ns, "addr", "add", f"10.97.0.{s + 1}/24", "dev", "eth0")
                for dev in ("lo", "eth0"):
                    _ip("-n", ns, "link", "set", dev, "up")
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            self.close()
            raise

    def ns_of(self, site: int) -> str:
        return f"{self.tag}-s{site}"

    def backhaul_endpoint(self, site: int) -> str:
        """Where site `site`'s router listens for the other routers."""
        return f"tcp/10.97.0.{site + 1}:{self.backhaul_port}"

    def cut(self, site: int) -> None:
        """Cut site `site` off the backhaul (its own network goes on)."""
        _ip("-n", self.backhaul_ns, "link", "set", f"vs{site}", "down")

    def heal(self, site: int) -> None:
        _ip("-n", self.backhaul_ns, "link", "set", f"vs{site}", "up")

    def close(self) -> None:
        """Delete every namespace this run made (their veths go with them)."""
        for ns in reversed(self.made):
            with contextlib.suppress(subprocess.CalledProcessError, subprocess.TimeoutExpired):
                _ip("netns", "del", ns)
        self.made.clear()
