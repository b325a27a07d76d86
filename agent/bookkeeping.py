"""The runtime's bookkeeping: named one-shot timers, the agent's counters, its history file."""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO


@dataclass
class Timers:
    """Named one-shot timers on a heap; setting a name again replaces its earlier time."""

    heap: list[tuple[float, int, str]] = field(default_factory=list)
    due: dict[str, float] = field(default_factory=dict)
    seq: itertools.count[int] = field(default_factory=itertools.count)

    def set(self, name: str, at_s: float) -> None:
        """Fire `name` at `at_s` (replacing its earlier time)."""
        self.due[name] = at_s
        heapq.heappush(self.heap, (at_s, next(self.seq), name))

    def next_at(self) -> float | None:
        """The time of the next live timer, if any."""
        while self.heap and self.due.get(self.heap[0][2]) != self.heap[0][0]:
            heapq.heappop(self.heap)  # superseded
        return self.heap[0][0] if self.heap else None

    def pop_due(self, now_s: float) -> list[str]:
        """The names of the timers due at `now_s`, in time order (removed)."""
        out = []
        while (at := self.next_at()) is not None and at <= now_s:
            _, _, name = heapq.heappop(self.heap)
            del self.due[name]
            out.append(name)
        return out


@dataclass
class Counters:
    """What the agent counts for its status and for the benchmarks."""

    bad: int = 0  # payloads dropped by the decoder (or spoofed keys)
    unsent: int = 0  # our own messages over a wire cap, not sent
    sent: int = 0  # puts and queries sent
    received: int = 0  # samples, queries and replies received
    errors: int = 0  # events whose handling raised (logged with a traceback)
    dropped: int = 0  # items a rate gate or a full inbox turned away before decoding
    by_kind: dict[str, int] = field(default_factory=dict)

    def count_sent(self, kind: str) -> None:
        self.sent += 1
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1


def open_history(path: Path | None) -> IO[str] | None:
    """The JSON-lines history file (appended), or None."""
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.open("a", encoding="utf-8")
