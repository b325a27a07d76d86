"""The agent's status heartbeat, kept alive on its own thread when the loop is busy or stuck."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from shared_state.messages import Status

log = logging.getLogger(__name__)


class Heartbeat:
    """Sends statuses: `beat(status)` from the agent's loop, and a watchdog of its own.

    The loop beats every `interval_s` (the node's status timer). When it has not for
    `1.5 x interval_s` (a long plan, a flood of messages, a handler that failed) the watchdog
    thread repeats the last status with a fresh seq, time, position and fuel, so peers never
    mistake a busy UAV for a dead one (they drop a UAV whose statuses stop). One lock orders
    both senders, so seq numbers go out strictly increasing. `on_beat` runs after each of the
    loop's own beats, never the watchdog's: it is the proof that the loop is healthy (the
    systemd watchdog is fed from it, agent/sd_notify.py).
    """

    def __init__(self, send: Callable[[Status], None], interval_s: float,
                 fresh: Callable[[Status, int], Status], clock: Callable[[], float] = time.monotonic,
                 on_beat: Callable[[], object] | None = None) -> None:
        if not interval_s > 0:
            raise ValueError(f"Expected interval_s > 0, got {interval_s}")
        self._send, self._fresh, self._clock = send, fresh, clock
        self.on_beat = on_beat
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._last: Status | None = None
        self._last_at = clock()
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.watchdog_beats = 0  # statuses the watchdog sent because the loop did not

    def beat(self, build: Callable[[int], Status]) -> None:
        """Send the status `build(seq)` makes now (from the agent's loop); keep it for the watchdog."""
        with self._lock:
            self._seq += 1
            status = build(self._seq)
            self._send(status)
            self._last, self._last_at = status, self._clock()
        if self.on_beat is not None:
            self.on_beat()

    def start(self) -> None:
        """Start the watchdog thread (a daemon: it never holds the process up)."""
        self._thread = threading.Thread(target=self._watch, name="heartbeat", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the watchdog (it sends nothing after this returns)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2 * self.interval_s)
        with self._lock:
            self._last = None

    def _watch(self) -> None:
        while not self._stop.wait(self.interval_s / 2):
            with self._lock:
                last = self._last
                if last is None or self._stop.is_set():
                    continue
                if self._clock() - self._last_at < 1.5 * self.interval_s:
                    continue
                self._seq += 1
                try:
                    status = self._fresh(last, self._seq)
                    self._send(status)
                except Exception:  # the watchdog must outlive whatever one send raises
                    log.exception("heartbeat watchdog could not send")
                    continue
                self._last, self._last_at = status, self._clock()
                self.watchdog_beats += 1


def refreshed(status: Status, seq: int, time_ms: int, x: float, y: float, fuel: float,
              bad: int) -> Status:
    """`status` again with a new seq, time, position, fuel and bad-message count."""
    return replace(status, seq=seq, time_ms=time_ms, x=x, y=y, fuel=min(1.0, max(0.0, fuel)),
                   bad_messages=bad)
