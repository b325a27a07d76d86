"""`uav-router`: a zenoh router for one site of a fleet, with the fleet's link rules.

A site is a group of UAVs on one network (a launch site, one radio mesh); its router links it
to the other sites' routers over a backhaul. The router runs the agents' transport rules
(docs/DESIGN.md 8): explicit endpoints, no multicast, the fleet's 1 s lease and 4
keep-alives, so a cut backhaul is noticed as fast as a dead UAV, not after zenoh's default
10 s lease. It takes no part in planning; it only routes. Agents of a site are given their
router's endpoint and `--site` (agent/README.md, "Sites").
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, NoReturn

from agent.sd_notify import Notifier
from shared_state.plan import ID_RE

if TYPE_CHECKING:
    from agent.zenoh_transport import SessionSpec

CLOSE_DEADLINE_S = 0.6  # as the agent: a cut-off session's close() may hang (zenoh#2675)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"uav-router: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="uav-router", description="A zenoh router for one site of a uavfleet.")
    p.add_argument("--listen", action="append", default=[], required=True,
                   help="endpoint to listen on (the site's agents and the other routers dial "
                        "it), e.g. tcp/10.0.0.1:7447; repeat for several networks")
    p.add_argument("--connect", action="append", default=[],
                   help="another site's router endpoint (repeat); re-dialled after a cut")
    p.add_argument("--id", default="router", help="a name for the logs (default: router)")
    p.add_argument("--lease-ms", type=int, default=1000,
                   help="link lease in ms (default 1000, the agents' lease)")
    p.add_argument("--keep-alive", type=int, default=4, help="keep-alives per lease (default 4)")
    p.add_argument("--pki", type=Path, metavar="DIR",
                   help="mutual TLS and the fleet's ACL: DIR/ca.pem, DIR/router.pem/.key, the "
                        "roster's UAV ids (needs --fleet; tls/ endpoints only)")
    p.add_argument("--fleet", help="the fleet whose ACL the router enforces (with --pki)")
    p.add_argument("--tls-peers", help="the ACL's UAV ids instead of the roster's, e.g. uav-{0..15}")
    p.add_argument("--insecure", action="store_true",
                   help="route without TLS (plain tcp/, no ACL): any peer on the network then "
                        "joins and steers the fleet")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh settings (JSON5) merged into the router's config; the fleet's "
                        "own keys (mode, endpoints, scouting, lease, TLS, ACL) are refused")
    return p


def spec_from(args: argparse.Namespace) -> SessionSpec:
    """The SessionSpec of the router (ValueError on a bad flag)."""
    from agent.zenoh_transport import SessionSpec, make_config

    if not ID_RE.match(args.id):
        raise ValueError(f"bad --id (must match {ID_RE.pattern})")
    if not 100 <= args.lease_ms <= 600_000:
        raise ValueError(f"--lease-ms must be in [100, 600000], got {args.lease_ms}")
    if not 1 <= args.keep_alive <= 100:
        raise ValueError(f"--keep-alive must be in [1, 100], got {args.keep_alive}")
    from agent.zenoh_config import load

    zenoh = load(args.zenoh_config).to_json() if args.zenoh_config is not None else ""
    from agent.insecure import decide

    if args.insecure:  # refused before any file is read
        decide(args.pki is not None, True)
    tls = None
    if args.pki is not None:
        from agent.credentials import pki_options
        from agent.zenoh_transport import ROUTER_CN, TlsSpec

        if args.fleet is None or not ID_RE.match(args.fleet):
            raise ValueError(f"--pki needs --fleet NAME (matching {ID_RE.pattern})")
        o = pki_options(args.pki, ROUTER_CN, args.tls_peers)
        tls = TlsSpec(o.ca, o.cert, o.key, args.fleet, o.peers)
    elif args.fleet is not None or args.tls_peers is not None:
        raise ValueError("--fleet and --tls-peers go with --pki DIR")
    decide(tls is not None, args.insecure)  # secure unless told otherwise
    spec = SessionSpec(listen=tuple(args.listen), connect=tuple(args.connect), mode="router",
                       lease_ms=args.lease_ms, keep_alive=args.keep_alive, zenoh=zenoh, tls=tls)
    make_config(spec)  # a key zenoh refuses: one line and exit 2, nothing opened
    return spec


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        spec = spec_from(args)
    except ValueError as e:
        sys.stderr.write(f"uav-router: error: {e}\n")
        return 2
    if args.insecure:
        from agent.insecure import warning

        sys.stderr.write(f"uav-router {args.id} WARNING: {warning()}\n")
        sys.stderr.flush()
    from agent.zenoh_transport import SessionError, close_within, open_session

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        notifier = Notifier.from_env()  # systemd's Type=notify (nothing without NOTIFY_SOCKET)
    except ValueError as e:
        sys.stderr.write(f"uav-router: error: {e}\n")
        return 2
    try:
        session = open_session(spec)
    except SessionError as e:
        sys.stderr.write(f"uav-router: error: cannot open the router session: {e}\n")
        return 2
    # one line for the operator (and for launchers that wait for it)
    print(f"uav-router {args.id} listening on {' '.join(spec.listen)}", flush=True)
    notifier.ready(f"{args.id} routing on {' '.join(spec.listen)}")
    while not stop.wait(0.5):
        notifier.watchdog()  # zenoh routes on its own threads; this says the process lives
    notifier.stopping("stopping")
    close_within([session], CLOSE_DEADLINE_S)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
