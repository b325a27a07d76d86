"""Zenoh sessions of the harness processes: explicit endpoints, no multicast, bounded shutdown."""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Sequence
from typing import Any

# More receive workers than links that can die at once (docs/zenoh-notes.md 3.2); set before
# zenoh is imported.
os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 16))")

import zenoh

ZError = zenoh.ZError


def config(mode: str, listen: Sequence[str] = (), connect: Sequence[str] = (),
           lease_ms: int = 1000) -> Any:
    """A zenoh Config for a harness process (peer or client) on explicit endpoints only."""
    if mode not in ("peer", "client"):
        raise ValueError(f"Expected mode peer or client, got {mode!r}")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    # A client follows only its one peer: it must never learn of, or bridge, other peers.
    c.insert_json5("scouting/gossip/enabled", "false" if mode == "client" else "true")
    c.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}))
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    return c


def open_session(conf: Any) -> Any:
    """Open a zenoh session (logs from zenoh only on error)."""
    zenoh.init_log_from_env_or("error")
    return zenoh.open(conf)


def close_within(sessions: Sequence[Any], deadline_s: float = 2.0) -> None:
    """Close sessions in a daemon thread: a cut-off one can block 10-18 s (docs/zenoh-notes.md 4)."""
    def run() -> None:
        for s in sessions:
            # A close that timed out on a dead link raises; the process exits anyway.
            with contextlib.suppress(ZError):
                s.close()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(deadline_s)


def payload(z: Any) -> bytes:
    """The bytes of a zenoh payload (b"" when absent)."""
    return bytes(z.to_bytes()) if z is not None else b""
