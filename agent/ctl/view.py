"""`uav-ctl view`: the live map, a page served from the package and pushed by Server-Sent Events.

The fleet side is `uav-ctl`'s own: the `Link` client sessions (never a bridge between
partitions), pumped on the main thread, which turns what it heard into a scene
(`agent.ctl.scene`, pure) a few times a second and publishes it when it says something new.
The HTTP side is a stdlib `ThreadingHTTPServer` bound to exactly the `--http` address: the
page and its two assets from `agent/ctl/static/` (no CDN, works offline), `/scene.json`
(the newest scene), and `/events`, an SSE stream that sends the newest scene on connect and
each new one after it. The page never asks the fleet anything; it only listens.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import TYPE_CHECKING, Any, TextIO

from agent.ctl.core import CtlError
from agent.ctl.scene import Tracker, changed

if TYPE_CHECKING:
    from agent.ctl.link import Link

log = logging.getLogger(__name__)

STEP_S = 0.2  # a scene at most this often: 5 Hz redraws, statuses come at 2 Hz per UAV
STATE_EVERY_S = 2.0  # the replicated state (sensor positions) asked again at least this often
STATE_TIMEOUT_S = 1.0  # a paused UAV must not stall the scenes longer than this
KEEPALIVE_S = 10.0  # an SSE comment this often, so proxies and browsers keep the stream
FETCH_EVERY_S = 0.2
ASSETS = {  # path -> (file in agent/ctl/static, content type)
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/view.js": ("view.js", "text/javascript; charset=utf-8"),
    "/view.css": ("view.css", "text/css; charset=utf-8"),
}
# the page may load only what this server serves: no CDN, no inline script
CSP = "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'"


def parse_http(text: str, flag: str = "--http") -> tuple[str, int]:
    """`HOST:PORT` (or `[v6]:PORT`) -> (host, port); CtlError naming `flag` otherwise."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise CtlError(f"expected {flag} HOST:PORT (e.g. 127.0.0.1:8080), got {text!r}")
    return host, int(port)


def asset(name: str) -> bytes:
    """A file of the page, from the installed package (package data)."""
    return (resources.files("agent.ctl") / "static" / name).read_bytes()


class Hub:
    """The newest scene as JSON bytes and its version; SSE streams wait on it."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.version = 0
        self.data = b"{}"
        self.closed = False

    def publish(self, data: bytes) -> None:
        with self.cond:
            self.data, self.version = data, self.version + 1
            self.cond.notify_all()

    def wait(self, after: int, timeout_s: float) -> tuple[int, bytes]:
        """The scene once its version is not `after` (or after `timeout_s`, or closed)."""
        with self.cond:
            self.cond.wait_for(lambda: self.version != after or self.closed, timeout_s)
            return self.version, self.data

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


def handler(hub: Hub) -> type[BaseHTTPRequestHandler]:
    """The request handler class serving `hub`'s scenes and the page."""

    class Handler(BaseHTTPRequestHandler):
        server_version = "uav-ctl-view"

        def _head(self, code: int, ctype: str, length: int | None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            if length is not None:
                self.send_header("Content-Length", str(length))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy", CSP)
            self.end_headers()

        def do_GET(self) -> None:
            path = self.path.split("?", 1)[0]
            if path == "/events":
                self._stream()
                return
            if path == "/scene.json":
                body = hub.wait(-1, 0.0)[1]
                self._head(HTTPStatus.OK, "application/json", len(body))
            elif path in ASSETS:
                name, ctype = ASSETS[path]
                body = asset(name)
                self._head(HTTPStatus.OK, ctype, len(body))
            else:
                body = b"not found\n"
                self._head(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", len(body))
            self.wfile.write(body)

        def _stream(self) -> None:
            self._head(HTTPStatus.OK, "text/event-stream", None)
            version = 0  # the placeholder: the first scene is published before we listen
            try:
                self.wfile.write(b"retry: 1000\n\n")
                while True:
                    v, data = hub.wait(version, KEEPALIVE_S)
                    if hub.closed:
                        return
                    self.wfile.write(b": keep-alive\n\n" if v == version
                                     else b"data: " + data + b"\n\n")
                    self.wfile.flush()
                    version = v
            except (BrokenPipeError, ConnectionResetError):  # the page went away
                return

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("%s %s", self.address_string(), format % args)

    return Handler


class _Server(ThreadingHTTPServer):
    """A ThreadingHTTPServer that binds an IPv6 address too (`--http [::1]:8080`)."""

    daemon_threads = True  # an open SSE stream does not hold up the exit

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler]) -> None:
        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        super().__init__(address, handler)


def serve(link: Link, args: argparse.Namespace, out: TextIO) -> int:
    """Run the map until --for elapses or Ctrl-C / SIGTERM (exit 0); 2 if --http cannot bind."""
    from agent.ctl.cli import fail, gather, unanswered

    host, port = parse_http(args.http)
    t0 = gather(link, args.wait)
    if unanswered(link, t0):
        return fail(f"no agent of fleet {args.fleet!r} answered within {args.wait:g} s")
    hub = Hub()
    try:
        server = _Server((host, port), handler(hub))
    except OSError as e:
        return fail(f"cannot listen on --http {args.http}: {e.strerror or e}")
    tracker = Tracker(args.fleet)
    link.fetch_plans()
    state = link.state(STATE_TIMEOUT_S)
    asked = set(link.seen.plans)
    last: dict[str, Any] | None = tracker.step(link.seen, state, time.monotonic(),
                                               int(time.time() * 1000))
    hub.publish(json.dumps(last, separators=(",", ":")).encode())
    next_state = time.monotonic() + STATE_EVERY_S
    next_fetch = 0.0
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2},
                              name="view-http", daemon=True)
    thread.start()
    bound = server.server_address[1]
    shown = f"[{host}]" if ":" in host else host
    out.write(f"uav-ctl view: http://{shown}:{bound}/ (fleet {args.fleet}; Ctrl-C stops)\n")
    out.flush()
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while end is None or time.monotonic() < end:
            tick = time.monotonic() + STEP_S
            while time.monotonic() < tick:
                link.pump(max(0.0, min(0.05, tick - time.monotonic())))
            now = time.monotonic()
            if now >= next_fetch and link.seen.wanted_digests():
                link.fetch_plans()
                next_fetch = now + FETCH_EVERY_S
            # a new plan usually means sensors came or went: their positions are in the state
            if now >= next_state or set(link.seen.plans) - asked:
                state = link.state(STATE_TIMEOUT_S) or state
                asked = set(link.seen.plans)
                next_state = time.monotonic() + STATE_EVERY_S
            scene = tracker.step(link.seen, state, time.monotonic(), int(time.time() * 1000))
            if changed(last, scene):
                hub.publish(json.dumps(scene, separators=(",", ":")).encode())
                last = scene
    except KeyboardInterrupt:
        pass
    finally:
        hub.close()
        server.shutdown()
        server.server_close()
    return 0
