"""Child-process helpers shared by the test fleet and the harness, on the standard library only."""

from __future__ import annotations

import ctypes
import signal
import socket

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
