"""Child processes: free ports, the uav-agent command line, a ready handshake, the stop ladder.

The one place that starts processes for the harness's runs, the tests' fleets and the
benchmarks: every child dies with its parent (PR_SET_PDEATHSIG), a watchdog enforces a hard
timeout, and every exit path stops and reaps it (SIGCONT, a polite stop, SIGTERM, SIGKILL).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from agent.config import AgentConfig, to_toml
from sim_harness.proc import read_jsonl

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
REPO = Path(__file__).resolve().parent.parent
AGENT_MODULE = "agent.cli"
# zenoh RX workers per agent: more than the peers one agent can lose at once (field notes 3.4)
RX_WORKERS = 16


def _ephemeral_low() -> int:
    """The lowest port the kernel hands to outgoing connections (ip_local_port_range)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


_PORTS = random.Random(os.getpid() ^ time.monotonic_ns())
_HANDED: set[int] = set()  # every port free_port returned in this process


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that was free a moment ago, never a fixed one, and never one
    this process was handed before.

    Drawn below the kernel's ephemeral range, so that no outgoing connection of the many
    processes a test runs takes it between this check and the listener's bind (a port from
    bind(0) is an ephemeral one, and was seen taken so: "Address already in use"); bind(0)
    when that range is full. The bind check runs in this process's namespace: a listener
    in a site's network namespace (sim_harness.sites) is invisible to it, so two agents of
    one site were once handed the same random port (26 draws per site from 22,768: about
    one run of 4 x 25 agents in 18); no port is handed out twice.
    """
    low = 10_000
    high = _ephemeral_low()
    for _ in range(200):
        port = _PORTS.randrange(low, high) if high > low else 0
        if port in _HANDED:
            continue
        with socket.socket() as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            got = int(s.getsockname()[1])
        _HANDED.add(got)
        return got
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def wait_tcp(endpoint: str, timeout_s: float) -> bool:
    """Poll until `tcp/host:port` (or `tls/`) accepts a connection (the agent is listening)."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:  # at least one try: timeout_s=0 asks "listening now?"
        with contextlib.suppress(OSError), socket.create_connection((host, int(port)), timeout=0.2):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Have the kernel kill this process when its parent dies (a `preexec_fn` for Popen)."""
    # the kernel kills the child if the test process or the harness dies, even by SIGKILL:
    # no orphans, even on a crash
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


@dataclass
class Child:
    """One spawned process, its name, log file and an optional JSON command pipe on stdin."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def send(self, cmd: dict[str, Any]) -> None:
        """Write one JSON command line to the child's stdin (ignored once it has exited)."""
        stdin = self.popen.stdin
        if stdin is None or not self.alive():
            return
        with contextlib.suppress(BrokenPipeError, OSError):
            stdin.write((json.dumps(cmd) + "\n").encode())
            stdin.flush()

    def wait_ready(self, timeout_s: float) -> dict[str, Any]:
        """Wait for the child's one-line JSON `ready` on stdout."""
        out: IO[bytes] | None = self.popen.stdout
        if out is None:
            return {}
        deadline = time.monotonic() + timeout_s
        buf = b""
        while time.monotonic() < deadline and self.alive():
            r, _, _ = select.select([out], [], [], 0.05)
            if r:
                chunk = os.read(out.fileno(), 4096)
                if not chunk:
                    break
                buf += chunk
                for line in buf.split(b"\n"):
                    with contextlib.suppress(ValueError):
                        msg = json.loads(line)
                        if isinstance(msg, dict) and msg.get("ready"):
                            self._drain(out)
                            return msg
        raise TimeoutError(f"{self.name} not ready after {timeout_s:.0f} s (log {self.log_path})")

    def _drain(self, out: IO[bytes]) -> None:
        # Past the handshake, stdout goes to the log so a chatty child never blocks on a pipe.
        def run() -> None:
            with self.log_path.open("ab") as log:
                for line in out:
                    log.write(line)
        threading.Thread(target=run, daemon=True).start()

    def signal(self, sig: int) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Stop this child with the ladder of `stop_all`; its exit code."""
        stop_all([self], timeout_s)
        return self.popen.returncode

    def _close_pipes(self) -> None:
        for f in (self.popen.stdin, self.popen.stdout):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()


def _wait_all(children: Sequence[Child], deadline: float) -> list[Child]:
    """Wait for `children` until `deadline` (monotonic); those still running."""
    for c in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.popen.wait(max(0.0, deadline - time.monotonic()))
    return [c for c in children if c.alive()]


def stop_all(children: Sequence[Child], timeout_s: float = 5.0) -> None:
    """SIGCONT, a polite stop, SIGTERM, SIGKILL, each given to all at once; always reap.

    The polite stop is a `stop` command for a child with a command pipe, else SIGTERM; half of
    `timeout_s` goes to it, half to a second SIGTERM, then SIGKILL and a reap of every child.
    """
    running = [c for c in children if c.alive()]
    for c in running:
        c.signal(signal.SIGCONT)  # a paused child cannot handle a stop or SIGTERM
        if c.popen.stdin is not None:
            c.send({"cmd": "stop"})
        else:
            c.signal(signal.SIGTERM)
    running = _wait_all(running, time.monotonic() + timeout_s / 2)
    for c in running:
        c.signal(signal.SIGTERM)
    for c in _wait_all(running, time.monotonic() + timeout_s / 2):
        c.signal(signal.SIGKILL)
    _wait_all(children, time.monotonic() + 5.0)  # SIGKILL cannot be refused: this reaps
    for c in children:
        c._close_pipes()


class Children:
    """Every process of one run; `close()` stops and reaps them all, also on failure.

    With `timeout_s` a watchdog thread closes everything once that much time has passed: a
    hard limit for every process, even when the test or harness that owns them hangs.
    """

    def __init__(self, log_dir: Path, timeout_s: float | None = None) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.all: dict[str, Child] = {}  # the latest process of each name
        self._every: list[Child] = []  # all of them, respawned names included: each is reaped
        self._lock = threading.Lock()
        self._closed = threading.Event()
        if timeout_s is not None:
            deadline = time.monotonic() + timeout_s
            threading.Thread(target=self._watch, args=(deadline,), daemon=True,
                             name="children-watchdog").start()

    def _watch(self, deadline: float) -> None:
        if not self._closed.wait(max(0.0, deadline - time.monotonic())):
            log.warning("hard timeout: stopping %d processes", len(self._every))
            self.close()

    def spawn(self, name: str, argv: Sequence[str], *, pipe: bool = True,
              netns: str | None = None, env: dict[str, str] | None = None,
              cwd: Path | None = None) -> Child:
        """Start `argv` (inside network namespace `netns` if given, in `cwd`), logging to
        log_dir/name.log."""
        cmd = list(argv)
        if netns is not None:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        log_path = self.log_dir / f"{name}.log"
        with self._lock:
            if self._closed.is_set():
                raise RuntimeError(f"Expected open Children, got closed ones (spawning {name})")
            with log_path.open("ab") as out:
                popen = subprocess.Popen(
                    cmd, stdin=subprocess.PIPE if pipe else subprocess.DEVNULL,
                    stdout=subprocess.PIPE if pipe else out, stderr=out,
                    env={**inherited_env(), **(env or {})}, start_new_session=True, cwd=cwd,
                    preexec_fn=die_with_parent)
            child = Child(name, popen, log_path)
            self.all[name] = child
            self._every.append(child)
        return child

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop every process at once (`stop_all`) and reap it; later spawns are refused."""
        with self._lock:
            self._closed.set()
            every = list(self._every)
        stop_all(every, timeout_s)


# systemd's notify variables name the supervisor of *this* process: a child that inherited them
# would report READY/STOPPING for it (agent/sd_notify.py). Passed only when given explicitly.
NOT_INHERITED = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


def inherited_env() -> dict[str, str]:
    """This process's environment for a child, without systemd's notify variables."""
    return {k: v for k, v in os.environ.items() if k not in NOT_INHERITED}


def python_module(module: str, *args: str) -> list[str]:
    """argv running `module` with this interpreter."""
    return [sys.executable, "-m", module, *args]


@dataclass(frozen=True, slots=True)
class AgentTls:
    """The TLS files of one agent (agent/README.md, Security) and the UAV ids of the ACL."""

    ca: Path
    cert: Path
    key: Path
    peers: str  # --tls-peers, e.g. "uav-{0..31}"
    pki: Path | None = None  # given: `--pki DIR` (a uav-pki folder) instead of the three files


@dataclass(frozen=True, slots=True)
class AgentSpec:
    """One uav-agent process: its identity, files and endpoints (its config is a TOML file)."""

    uav: str
    index: int
    fleet: str
    sensors: Path
    config: Path  # written by write_config: the whole AgentConfig
    listen: str
    connect: tuple[str, ...] = ()  # the lower-index peers only (field notes 3: no duplicate links)
    history: Path | None = None
    start: tuple[float, float] | None = None
    field_connect: str | None = None
    sim_control: bool = False
    service: bool = True  # False: --no-service, when no sensor field is running
    tls: AgentTls | None = None
    # no tls: the agent refuses to start unless this says --insecure (plain tcp/, no ACL);
    # every spec without tls must choose it
    insecure: bool = False
    extra: tuple[str, ...] = ()  # further flags, last: they override the ones above


def write_config(cfg: AgentConfig, path: Path) -> Path:
    """Write `cfg` as the TOML an agent reads with --config (every field, so no preset applies)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_toml(cfg), encoding="utf-8")
    return path


def agent_argv(spec: AgentSpec) -> list[str]:
    """The uav-agent command line of `spec` (the flags of agent/cli.py); ValueError unless
    the spec has exactly one of tls and insecure."""
    if (spec.tls is None) != spec.insecure:
        raise ValueError(f"Expected an AgentSpec with tls or insecure=True, not "
                         f"{'both' if spec.insecure else 'neither'} ({spec.uav})")
    argv = python_module(AGENT_MODULE, "--id", spec.uav, "--fleet", spec.fleet,
                         "--sensors", str(spec.sensors), "--config", str(spec.config),
                         "--listen", spec.listen, "--index", str(spec.index))
    for ep in spec.connect:
        argv += ["--connect", ep]
    if spec.history is not None:
        argv += ["--history", str(spec.history)]
    if spec.start is not None:
        # one token with "=": a field centred on its origin starts at "-1234.5,..." (not a flag)
        argv.append(f"--start={spec.start[0]:.1f},{spec.start[1]:.1f}")
    if spec.field_connect is not None:
        argv += ["--field-connect", spec.field_connect]
    if spec.sim_control:
        argv.append("--sim-control")
    if not spec.service:
        argv.append("--no-service")
    if spec.insecure:
        argv.append("--insecure")
    if spec.tls is not None:
        t = spec.tls
        if t.pki is not None:  # no peers: the roster of the folder
            argv += ["--pki", str(t.pki), *(["--tls-peers", t.peers] if t.peers else [])]
        else:
            argv += ["--tls-ca", str(t.ca), "--tls-cert", str(t.cert), "--tls-key", str(t.key),
                     "--tls-peers", t.peers]
    return argv + list(spec.extra)


@dataclass
class AgentProc:
    """One spawned agent: its id, fleet index, endpoint, process and history file."""

    uav: str
    index: int
    endpoint: str
    child: Child
    history: Path | None

    @property
    def proc(self) -> subprocess.Popen[bytes]:
        return self.child.popen

    @property
    def stderr(self) -> Path:
        return self.child.log_path

    def alive(self) -> bool:
        return self.child.alive()

    def signal(self, sig: int) -> None:
        self.child.signal(sig)

    def history_lines(self) -> list[dict[str, Any]]:
        """The agent's JSON-lines history so far (a line being written is skipped)."""
        return read_jsonl(self.history) if self.history is not None else []


def lower_peers(agents: Iterable[AgentProc], index: int) -> tuple[str, ...]:
    """The endpoints an agent with fleet index `index` dials: those of lower indexes, in order."""
    return tuple(a.endpoint for a in sorted(agents, key=lambda a: a.index) if a.index < index)


def spawn_agent(children: Children, spec: AgentSpec, *, netns: str | None = None,
                env: dict[str, str] | None = None, rx_workers: int = RX_WORKERS) -> AgentProc:
    """Start one uav-agent (logging to children.log_dir/<uav>.log); it is reaped with `children`."""
    full_env = {"PYTHONPATH": str(REPO),
                "ZENOH_RUNTIME": f"(rx: (worker_threads: {rx_workers}))", **(env or {})}
    child = children.spawn(spec.uav, agent_argv(spec), pipe=False, netns=netns, env=full_env)
    return AgentProc(spec.uav, spec.index, spec.listen, child, spec.history)
