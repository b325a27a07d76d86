"""Shared plumbing of the harness's child processes: JSON-lines output, a command queue, signals."""

from __future__ import annotations

import json
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TextIO


class JsonLines:
    """An append-only JSON-lines file, flushed per record so a killed run keeps its history."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: TextIO = path.open("a", encoding="utf-8")
        self._lock = threading.Lock()

    def write(self, kind: str, t: float | None = None, **fields: Any) -> None:
        """Append one event stamped `t` or now (wall time: shared by every process here)."""
        line = json.dumps({"t": time.time() if t is None else t, "kind": kind, **fields},
                          sort_keys=True)
        with self._lock:
            self._f.write(line + "\n")
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            self._f.close()


def records(lines: Iterable[str | bytes]) -> list[dict[str, Any]]:
    """The JSON objects among `lines` (torn or malformed lines and non-objects are skipped)."""
    out: list[dict[str, Any]] = []
    for line in lines:
        try:
            rec = json.loads(line)
        except ValueError:  # JSONDecodeError, or bytes that are not UTF-8
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every complete record of a JSON-lines file (a torn last line from a kill is skipped)."""
    if not path.exists():
        return []
    return records(path.read_text(encoding="utf-8").splitlines())


def command_queue() -> queue.Queue[dict[str, Any]]:
    """A queue fed with JSON commands from stdin; EOF, SIGTERM and SIGINT enqueue a stop."""
    q: queue.Queue[dict[str, Any]] = queue.Queue()

    def read_stdin() -> None:
        for line in sys.stdin:
            try:
                cmd = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(cmd, dict):
                q.put(cmd)
        q.put({"cmd": "stop"})  # the parent went away: never outlive it

    def on_signal(signum: int, frame: object) -> None:
        q.put({"cmd": "stop"})

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    threading.Thread(target=read_stdin, daemon=True).start()
    return q


def ready(**fields: Any) -> None:
    """Tell the parent this process is up (one JSON line on stdout)."""
    sys.stdout.write(json.dumps({"ready": True, **fields}) + "\n")
    sys.stdout.flush()
