"""Child processes of a run: free ports, a ready handshake, signals, and reaping on every exit."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

PR_SET_PDEATHSIG = 1


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that was free a moment ago (bind port 0: never a fixed port)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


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
        """Ask politely (stdin stop, SIGTERM), then SIGKILL; always reap."""
        if self.alive():
            self.signal(signal.SIGCONT)  # a paused child cannot handle SIGTERM
            self.send({"cmd": "stop"})
            if self.popen.stdin is None:
                self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s / 2)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGTERM)
                try:
                    self.popen.wait(timeout_s / 2)
                except subprocess.TimeoutExpired:
                    self.signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(5.0)
        for f in (self.popen.stdin, self.popen.stdout):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()
        return self.popen.returncode


class Children:
    """Every process of one run; `close()` stops and reaps them all, also on failure."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.all: dict[str, Child] = {}

    def spawn(self, name: str, argv: Sequence[str], *, pipe: bool = True,
              netns: str | None = None, env: dict[str, str] | None = None) -> Child:
        """Start `argv` (inside network namespace `netns` if given), logging to log_dir/name.log."""
        cmd = list(argv)
        if netns is not None:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        log_path = self.log_dir / f"{name}.log"
        with log_path.open("ab") as log:
            popen = subprocess.Popen(
                cmd, stdin=subprocess.PIPE if pipe else subprocess.DEVNULL,
                stdout=subprocess.PIPE if pipe else log, stderr=log,
                env={**os.environ, **(env or {})}, start_new_session=True,
                preexec_fn=die_with_parent)
        child = Child(name, popen, log_path)
        self.all[name] = child
        return child

    def close(self) -> None:
        for c in reversed(list(self.all.values())):
            c.stop()


def python_module(module: str, *args: str) -> list[str]:
    """argv running `module` with this interpreter."""
    return [sys.executable, "-m", module, *args]
