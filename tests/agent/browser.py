"""A headless Chromium driven over the DevTools protocol on a pipe (stdlib only), for tests.

`--remote-debugging-pipe` makes Chromium read protocol commands on fd 3 and write replies on
fd 4, each one JSON text ended by a NUL byte: no port, no websocket library. The page stays
open and keeps its Server-Sent Events stream, so a test can watch it change (`--dump-dom`
prints the DOM once, at the load event, before any pushed scene arrives). Every browser
has a hard deadline (a watchdog kills it) and is reaped by `close()`.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

# fd 3 and 4 in the child whatever our pipe fds are: a tiny exec trampoline (a preexec_fn
# is unsafe in a process with threads, and the shell cannot name fds above 9)
_TRAMPOLINE = ("import os, sys; os.dup2(int(sys.argv[1]), 3); os.dup2(int(sys.argv[2]), 4); "
               "os.execv(sys.argv[3], sys.argv[3:])")


def chromium() -> str | None:
    """The Chromium executable on PATH (Debian's `chromium`), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


class BrowserError(RuntimeError):
    """The browser answered an error, closed its pipe, or did not answer in time."""


class Browser:
    """One headless Chromium with one page (call `open(url)`); close it, or use `with`."""

    def __init__(self, exe: str, profile: Path, timeout_s: float = 60.0,
                 size: tuple[int, int] = (1280, 800)) -> None:
        to_child, self._w = os.pipe()
        self._r, from_child = os.pipe()
        args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                "--disable-extensions", "--disable-background-networking",
                "--remote-debugging-pipe", f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}", "about:blank"]
        self._log = open(profile.parent / f"{profile.name}.log", "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _TRAMPOLINE, str(to_child), str(from_child), *args],
            pass_fds=(to_child, from_child), stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT, start_new_session=True)
        os.close(to_child)
        os.close(from_child)
        self._buf = b""
        self._id = 0
        self.session = ""
        self._done = threading.Event()
        threading.Thread(target=self._watchdog, args=(timeout_s,), daemon=True).start()

    def _watchdog(self, timeout_s: float) -> None:
        if not self._done.wait(timeout_s):
            self._kill()

    def _kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):  # it exited just now
                os.killpg(self.proc.pid, signal.SIGKILL)  # its renderer and GPU processes too

    def call(self, method: str, params: dict[str, Any] | None = None, *, page: bool = True,
             timeout_s: float = 10.0) -> dict[str, Any]:
        """Send one command (to the page's session unless `page` is false); its result."""
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if page and self.session:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise BrowserError(f"{method}: {reply['error']}")
                    result: dict[str, Any] = reply.get("result", {})
                    return result
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise BrowserError(f"{method}: no answer within {timeout_s:g} s")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise BrowserError(f"{method}: the browser closed its pipe")
            self._buf += chunk

    def open(self, url: str) -> None:
        """Open `url` in a new page and talk to that page from now on."""
        target = self.call("Target.createTarget", {"url": url}, page=False)["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True},
                                 page=False)["sessionId"]

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (JSON-able values only)."""
        r = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        return r.get("result", {}).get("value")

    def screenshot(self, path: Path) -> int:
        """A PNG of the page as it is drawn now, written to `path`; its size in bytes."""
        data = base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"})["data"])
        path.write_bytes(data)
        return len(data)

    def close(self) -> None:
        """Ask the browser to quit, then kill what is left; always reaped."""
        if self.proc.poll() is None:
            with contextlib.suppress(BrowserError, OSError):
                self.call("Browser.close", page=False, timeout_s=2.0)
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._kill()
        self._kill()
        self.proc.wait(timeout=10.0)
        self._done.set()
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._log.close()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
