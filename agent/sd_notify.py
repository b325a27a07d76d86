"""systemd's notify protocol (sd_notify(3)) over a plain AF_UNIX datagram socket, no library.

Under a `Type=notify` unit systemd names a datagram socket in `$NOTIFY_SOCKET` (a path, or an
abstract name written with a leading '@'); the service sends `READY=1` once it serves,
`WATCHDOG=1` at least every `WatchdogSec` / 2 while healthy, and `STOPPING=1` when it shuts
down. Without `$NOTIFY_SOCKET` every call does nothing. A send never raises: a missing or
full socket costs a warning, never the UAV.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


def address(name: str) -> str | bytes:
    """The socket address of a `$NOTIFY_SOCKET` value ('@name' -> the abstract b'\\0name')."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    return name


class Notifier:
    """Sends sd_notify datagrams to one socket (None: notifications are off)."""

    def __init__(self, name: str | None, watchdog_s: float | None = None) -> None:
        self.name = name or None
        # the interval systemd expects WATCHDOG=1 in (None: no watchdog configured for us)
        self.watchdog_s = watchdog_s
        self.sent: dict[str, int] = {}  # first word of each message -> count, for the logs
        self._sock: socket.socket | None = None
        self._warned = False
        if self.name is not None:
            if not (self.name.startswith(("@", "/")) and len(self.name) > 1):
                raise ValueError(f"Expected NOTIFY_SOCKET an absolute path or @name, got {name!r}")
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)  # systemd reads at once; never stall the agent loop

    @classmethod
    def from_env(cls, env: Mapping[str, str] = os.environ, pid: int | None = None) -> Notifier:
        """From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (ignored when `$WATCHDOG_PID` is another pid)."""
        watchdog_s: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        for_pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (
                not for_pid or for_pid == str(os.getpid() if pid is None else pid)):
            watchdog_s = int(usec) / 1e6
        return cls(env.get("NOTIFY_SOCKET"), watchdog_s)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send `fields` ("READY=1", "STATUS=...") as one datagram; whether it went out."""
        if self._sock is None or self.name is None or not fields:
            return False
        text = "\n".join(f.replace("\n", " ") for f in fields)
        try:
            self._sock.sendto(text.encode(), address(self.name))
        except OSError as e:
            if not self._warned:  # once: a socket gone away must not flood the log
                log.warning("sd_notify to %s failed: %s", self.name, e)
                self._warned = True
            return False
        word = fields[0].split("=", 1)[0]
        self.sent[word] = self.sent.get(word, 0) + 1
        return True

    def ready(self, status: str) -> bool:
        return self.notify("READY=1", f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str) -> bool:
        return self.notify("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
