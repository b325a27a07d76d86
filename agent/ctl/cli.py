"""`uav-ctl`: the operator's command line (DESIGN.md 3; agent/README.md, uav-ctl).

    uav-ctl status  [--json] [--wait S]                     the fleet as one table
    uav-ctl watch   [--for S] [--interval S]                the table, refreshed, with events
    uav-ctl plan    [--out plan.json]                       the adopted plan, as uav-plan writes it
    uav-ctl sensors add ID X,Y ... | ID LAT,LON ... --latlon | --file F
    uav-ctl sensors remove ID ...
    uav-ctl home UAV
    uav-ctl revoke CN ... | --crl FILE                      revoke members at run time (TLS)
    uav-ctl view    [--http 127.0.0.1:8080] [--for S]       a live map in the browser
each with --fleet NAME --connect ENDPOINT ... and one of --pki DIR, --tls-ca --tls-cert
--tls-key or --insecure (without credentials it refuses to start). `--pki DIR` takes
DIR/ca.pem and, to command, DIR/operator.pem/.key; to watch, DIR/observer.pem/.key when DIR
has them (else the operator's). `--insecure` talks plain tcp/ to a fleet that runs so.

Exit codes: 0 done (status: every live UAV holds the same plan; view: stopped by --for,
Ctrl-C or SIGTERM); 1 the fleet disagrees, or a command was not reflected in an adopted plan
before --timeout; 2 bad flags or input (nothing sent), no agent reachable, or view's --http
address cannot be bound. Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, NoReturn, TextIO

from agent.config import DEFAULT
from agent.ctl import core
from agent.ctl.core import CtlError, Seen
from shared_state.links import OpsCommand
from shared_state.plan import ID_RE, PlanRecord

if TYPE_CHECKING:
    from agent.ctl.link import Link
    from agent.zenoh_transport import TlsSpec

PROG = "uav-ctl"
STATUS_WAIT_S = 2.0  # two heartbeats (0.5 s) and a margin: a live agent has reported by then
OPS_TIMEOUT_S = 30.0
FETCH_EVERY_S = 0.2  # plan contents named by a new status are asked for at most this often
HTTP_DEFAULT = "127.0.0.1:8080"  # loopback: the map is for this machine unless asked otherwise
OPERATOR_CN = "operator"  # the only certificate agents take ops from (agent/zenoh_transport.py)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, exit 2 (DESIGN.md 3), not argparse's usage block
        sys.stderr.write(f"{PROG}: error: {message}\n")
        raise SystemExit(2)


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (math.isfinite(v) and 0 < v <= 86400):
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 86400], got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The subcommands of DESIGN.md 3, each taking the agent's --fleet, --connect, TLS flags."""
    common = _Parser(add_help=False)
    common.add_argument("--fleet", required=True, help="fleet name (keys under uavfleet/<fleet>/)")
    common.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                        help="an agent's listen endpoint, repeatable (with TLS: every agent's)")
    common.add_argument("--pki", type=Path, metavar="DIR",
                        help="a uav-pki folder: ca.pem, operator.pem/.key (commands) or "
                             "observer.pem/.key (the rest), the roster's UAV ids")
    common.add_argument("--tls-ca", help="fleet CA certificate (PEM)")
    common.add_argument("--tls-cert", help="this tool's certificate (PEM; CN operator to command)")
    common.add_argument("--tls-key", help="its private key (PEM)")
    common.add_argument("--tls-peers", help="the UAV ids of the fleet's ACL, e.g. uav-{0..15}")
    common.add_argument("--insecure", action="store_true",
                        help="talk to agents without TLS (plain tcp/): only to a fleet that "
                             "runs --insecure itself")
    p = _Parser(prog=PROG, description="The operator's command line of a uavfleet.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND", parser_class=_Parser)
    st = sub.add_parser("status", parents=[common], help="the fleet as one table")
    st.add_argument("--json", action="store_true", help="the table and verdict as JSON")
    st.add_argument("--wait", type=_seconds, default=STATUS_WAIT_S,
                    help=f"gather statuses at most this long (default {STATUS_WAIT_S:g} s)")
    w = sub.add_parser("watch", parents=[common], help="the table, refreshed, with events")
    w.add_argument("--for", dest="duration", type=_seconds, help="stop after S seconds")
    w.add_argument("--interval", type=_seconds, default=0.5, help="refresh period (s)")
    v = sub.add_parser("view", parents=[common], help="a live map in the browser")
    v.add_argument("--http", default=HTTP_DEFAULT, metavar="HOST:PORT",
                   help=f"serve the page here, and only here (default {HTTP_DEFAULT}; port 0: any)")
    v.add_argument("--for", dest="duration", type=_seconds, help="stop after S seconds")
    v.add_argument("--wait", type=_seconds, default=STATUS_WAIT_S,
                   help="wait this long for a first status before giving up (s)")
    pl = sub.add_parser("plan", parents=[common], help="the adopted plan (uav-plan/1 JSON)")
    pl.add_argument("--out", type=Path, help="write it here (default: stdout)")
    pl.add_argument("--wait", type=_seconds, default=STATUS_WAIT_S, help="wait for replies (s)")
    sens = sub.add_parser("sensors", help="add or remove sensors")
    ssub = sens.add_subparsers(dest="action", required=True, metavar="add|remove",
                               parser_class=_Parser)
    add = ssub.add_parser("add", parents=[common], help="ID X,Y ... (metres, the plan's frame)")
    add.add_argument("items", nargs="*", metavar="ID X,Y")
    add.add_argument("--latlon", action="store_true", help="ID LAT,LON pairs (WGS84 degrees)")
    add.add_argument("--file", type=Path, help="a sensors file (CSV, GeoJSON, KML, TSPLIB)")
    rem = ssub.add_parser("remove", parents=[common], help="ID ...")
    rem.add_argument("items", nargs="+", metavar="ID")
    home = sub.add_parser("home", parents=[common], help="order one UAV home")
    home.add_argument("uav")
    rev = sub.add_parser("revoke", parents=[common],
                         help="revoke members' certificates at run time (a CRL)")
    rev.add_argument("ids", nargs="*", metavar="CN",
                     help="members to revoke (needs DIR/ca.key: the CA's folder); none: "
                          "publish DIR/crl.pem or --crl as it is")
    rev.add_argument("--crl", type=Path, help="publish this CRL file (PEM or DER)")
    for q in (add, rem, home, rev):
        q.add_argument("--json", action="store_true", help="the adopted epoch as JSON")
        q.add_argument("--timeout", type=_seconds, default=OPS_TIMEOUT_S,
                       help=f"wait this long for a plan that reflects it (default {OPS_TIMEOUT_S:g} s)")
        q.add_argument("--wait", type=_seconds, default=STATUS_WAIT_S,
                       help="gather statuses this long before checking the command (s)")
    return p


def tls_spec(args: argparse.Namespace, commanding: bool) -> TlsSpec | None:
    """The TLS of our sessions, or None: all three files or none, and the ACL's UAV ids."""
    from agent.credentials import check_readable, parse_peers
    from agent.zenoh_transport import TlsSpec

    files = {n: getattr(args, f"tls_{n}") for n in ("ca", "cert", "key")}
    if args.pki is not None:
        if any(files.values()):
            raise CtlError("give --pki DIR or --tls-ca/--tls-cert/--tls-key, not both")
        return pki_spec(args, commanding)
    if not any(files.values()):
        if args.tls_peers is not None:
            raise CtlError("--tls-peers needs --pki DIR or --tls-ca, --tls-cert and --tls-key")
        return None
    missing = [f"--tls-{n}" for n, v in files.items() if not v]
    if missing:
        raise CtlError(f"--tls-ca, --tls-cert and --tls-key go together; missing {', '.join(missing)}")
    try:
        check_readable({n: str(v) for n, v in files.items()})
    except ValueError as e:
        raise CtlError(str(e)) from None
    if commanding:
        from agent.pki import PkiError, cert_cn

        try:
            cn = cert_cn(Path(files["cert"]))
        except PkiError as e:
            raise CtlError(f"--tls-cert: {e}") from None
        if cn is not None and cn != OPERATOR_CN:
            raise CtlError(f"--tls-cert has CN {cn!r}: agents take commands only from CN "
                           f"{OPERATOR_CN!r}")
    try:
        return TlsSpec(files["ca"], files["cert"], files["key"], args.fleet,
                       parse_peers(args.tls_peers or ""))
    except ValueError as e:
        raise CtlError(str(e)) from None


def pki_spec(args: argparse.Namespace, commanding: bool) -> TlsSpec:
    """`--pki DIR`: the operator's certificate to command, else the observer's if DIR has it."""
    from agent.credentials import pki_options
    from agent.zenoh_transport import OBSERVER_CN, TlsSpec

    me = OPERATOR_CN
    if not commanding and (args.pki / f"{OBSERVER_CN}.pem").exists():
        me = OBSERVER_CN
    try:
        o = pki_options(args.pki, me, args.tls_peers)
        return TlsSpec(o.ca, o.cert, o.key, args.fleet, o.peers)
    except ValueError as e:
        raise CtlError(str(e)) from None


def checked(args: argparse.Namespace) -> TlsSpec | None:
    """Everything the flags alone decide, before any session is opened (CtlError)."""
    if not ID_RE.match(args.fleet):
        raise CtlError(f"bad --fleet {args.fleet!r} (must match {ID_RE.pattern})")
    from agent.insecure import TOOL_RISK, decide

    given = [f for f in ("pki", "tls_ca", "tls_cert", "tls_key", "tls_peers")
             if getattr(args, f) is not None]
    try:  # secure unless told otherwise: credentials or --insecure, not both, nor neither
        decide(bool(given), args.insecure, TOOL_RISK, flags="--pki or --tls-*")
    except ValueError as e:
        raise CtlError(str(e)) from None
    tls = tls_spec(args, commanding=args.cmd in ("sensors", "home", "revoke"))
    if args.cmd == "revoke":
        if tls is None:
            raise CtlError("revoke needs TLS (--pki DIR): without it nothing is signed to revoke")
        if args.crl is not None and args.ids:
            raise CtlError("give members to revoke or --crl FILE, not both")
        if args.crl is None and not args.ids and args.pki is None:
            raise CtlError("give members to revoke (with --pki DIR) or --crl FILE")
    for ep in args.connect:
        scheme, sep, rest = ep.partition("/")
        if not sep or not rest or scheme not in ("tcp", "tls", "udp", "quic", "ws", "unixsock-stream"):
            raise CtlError(f"expected an endpoint like tcp/127.0.0.1:7447, got {ep!r}")
        if tls is not None and scheme != "tls":
            raise CtlError(f"expected tls/ endpoints with TLS on, got {ep!r}")
    if args.cmd == "view":
        from agent.ctl.view import parse_http

        parse_http(args.http)
    if args.cmd == "sensors" and args.action == "add":
        if args.file is not None and args.items:
            raise CtlError("give either --file F or ID X,Y pairs, not both")
        if args.file is None:
            core.sensor_args(args.items, (0.0, 0.0), args.latlon)  # syntax only; origin later
        elif args.latlon:
            raise CtlError("--latlon is for ID LAT,LON pairs; a file says its own frame")
    return tls


# --- gathering ---------------------------------------------------------------------------


def listen_s(wait_s: float, seen: Seen) -> float:
    """How long to gather statuses: `wait_s`, or two status periods of the fleet's size if
    longer (above 16 UAVs each beats every N/32 s, AgentConfig.status_period_s, and a large
    fleet would never be seen whole in 2 s). The size is the median of what the UAVs report,
    so one member that lies about it (up to 10,000) cannot hold the command for minutes."""
    sizes = sorted(st.live_n for _, st in seen.statuses.values())
    n = sizes[(len(sizes) - 1) // 2] if sizes else 0
    return max(wait_s, 2.0 * DEFAULT.status_period_s(n) + 0.5)


def gather(link: Link, wait_s: float) -> float:
    """Listen until every live UAV (a token) reported a status, at most `wait_s`; then fetch
    the contents of the plans they named. The time listening started (statuses since it)."""
    t0 = time.monotonic()
    deadline = t0 + wait_s
    while time.monotonic() < deadline:
        link.pump(0.05)
        live = link.seen.live()
        if live and all(u in link.seen.since(t0) for u in live):
            break
        deadline = t0 + listen_s(wait_s, link.seen)
    link.fetch_plans()
    return t0


def unanswered(link: Link, t0: float) -> bool:
    return not link.seen.tokens and not link.seen.since(t0)


def cmd_status(link: Link, args: argparse.Namespace, out: TextIO) -> int:
    t0 = gather(link, args.wait)
    if unanswered(link, t0):
        return fail(f"no agent of fleet {args.fleet!r} answered within {args.wait:g} s")
    v = core.verdict(link.seen, t0)
    if args.json:
        out.write(json.dumps(core.status_map(link.seen, t0, args.fleet), indent=1) + "\n")
        if v.agreed is None:
            sys.stderr.write(f"{PROG}: {v.line}\n")
    else:
        out.write(core.render(core.rows(link.seen, t0)) + "\n" + v.line + "\n")
    return 0 if v.agreed is not None else 1


def cmd_watch(link: Link, args: argparse.Namespace, out: TextIO) -> int:
    tty = out.isatty()
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    before = Seen()
    events: list[str] = []
    shown = ""
    next_fetch = 0.0
    started = False
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            tick = min(end, now + args.interval)
            while time.monotonic() < tick:
                link.pump(max(0.0, min(0.05, tick - time.monotonic())))
            if time.monotonic() >= next_fetch and link.seen.wanted_digests():
                link.fetch_plans()
                next_fetch = time.monotonic() + FETCH_EVERY_S
            seen = link.seen
            stamp = time.strftime("%H:%M:%S")
            # the first refresh is the baseline: what is there already did not just happen
            new = [f"{stamp} {e}" for e in core.watch_events(before, seen)] if started else []
            started = True
            before = Seen(dict(seen.statuses), set(seen.tokens), dict(seen.plans))
            recent = time.monotonic() - 2.0  # a UAV silent for 2 s shows as silent
            table = core.render(core.rows(seen, recent))
            line = core.verdict(seen, recent).line
            if tty:
                events = (events + new)[-8:]
                out.write("\x1b[H\x1b[2J" + f"uav-ctl watch {args.fleet}  {stamp}\n\n"
                          + table + "\n" + line + "\n\n" + "\n".join(events) + "\n")
            else:
                for e in new:
                    out.write(e + "\n")
                brief = "\n".join(f"{r.uav} {r.state} {r.plan} {r.sensors}"
                                  for r in core.rows(seen, recent))
                if brief != shown:  # line mode: the table again only when it says something new
                    out.write(table + "\n" + line + "\n")
                    shown = brief
            out.flush()
    except KeyboardInterrupt:
        pass
    return 0


def cmd_plan(link: Link, args: argparse.Namespace, out: TextIO) -> int:
    from planner.fileio import plan_json

    deadline = time.monotonic() + args.wait
    plans = link.plans(timeout_s=args.wait)
    while not plans and time.monotonic() < deadline:  # the first query can miss replies
        link.pump(0.1)
        plans = link.plans(timeout_s=max(0.1, deadline - time.monotonic()))
    if not plans:
        if link.seen.tokens:  # agents are there: they serve no plan before their first
            sys.stderr.write(f"{PROG}: the fleet ({', '.join(sorted(link.seen.tokens))}) "
                             "has no plan yet\n")
            return 1
        return fail(f"no agent of fleet {args.fleet!r} answered a plan query within {args.wait:g} s")
    keys = {pm.plan.key for _, pm in plans}
    best = max((pm.plan for _, pm in plans), key=lambda p: p.key)
    if len(keys) > 1:
        sys.stderr.write(f"{PROG}: note: the UAVs hold {len(keys)} plans; writing the highest, "
                         f"epoch {best.epoch}\n")
    text = plan_json(best)
    if args.out is None:
        out.write(text)
    else:
        try:
            args.out.write_text(text, encoding="utf-8")
        except OSError as e:
            return fail(f"cannot write {str(args.out)!r}: {e.strerror or e}")
    holders = sorted(u for u, pm in plans if pm.plan.key == best.key)
    n = sum(len(p.sensors) for p in best.paths)
    sys.stderr.write(f"{PROG} plan: epoch {best.epoch} {best.digest[:core.SHORT]}, "
                     f"{core.plural(len(best.paths), 'path')}, {core.plural(n, 'sensor')}, "
                     f"held by {', '.join(holders)}\n")
    return 0


def _current(link: Link, args: argparse.Namespace, t0: float) -> PlanRecord:
    """The plan the live fleet holds (its highest), fetched; CtlError if there is none."""
    if unanswered(link, t0):
        raise _Unreachable(f"no agent of fleet {args.fleet!r} answered within {args.wait:g} s")
    key = core.highest(link.seen, link.seen.live() or None)
    if key is None:
        raise CtlError("the fleet has no plan yet: nothing to check the command against")
    plan = link.seen.plans.get(key[1])
    if plan is None:
        link.fetch_plans()
        plan = link.seen.plans.get(key[1])
    if plan is None:
        raise _Unreachable(f"no agent served the contents of plan epoch {key[0]}")
    return plan


class _Unreachable(Exception):
    """The fleet did not answer: exit 2 with this line."""


def build_command(link: Link, args: argparse.Namespace, t0: float) -> OpsCommand:
    """The command of the flags, checked against the adopted plan (CtlError: nothing sent)."""
    plan = _current(link, args, t0)
    op = core.op_id("ctl", uuid.uuid4().hex[:16])
    now_ms = int(time.time() * 1000)  # agents refuse a command far from their clock
    if args.cmd == "home":
        return core.command(op, now_ms, home=core.check_home(args.uav, plan, link.seen.live()))
    if args.action == "remove":
        return core.command(op, now_ms, remove=core.check_remove(args.items, plan))
    if args.file is not None:
        from planner.fileio import InputError, read_field

        try:
            f = read_field(args.file, plan.origin)
        except InputError as e:
            raise CtlError(str(e)) from None
        if f.origin is not None and plan.origin is None:
            raise CtlError(f"{args.file.name} is in lat/lon but the adopted plan is in metres "
                           "(no origin to project it with)")
        sensors = f.sensors
    else:
        sensors = core.sensor_args(args.items, plan.origin, args.latlon)
    return core.command(op, now_ms, add=core.check_add(sensors, plan))


def cmd_ops(link: Link, args: argparse.Namespace, out: TextIO, tls: bool) -> int:
    t0 = gather(link, args.wait)
    try:
        cmd = build_command(link, args, t0)
    except _Unreachable as e:
        return fail(str(e))
    sent_at = time.monotonic()
    if link.send(cmd, tls) == 0:
        return fail("the command could not be put on any session")
    deadline = sent_at + args.timeout
    next_fetch = 0.0
    state = core.progress(link.seen, cmd, sent_at)
    while state.done is None and time.monotonic() < deadline:
        link.pump(0.05)
        if time.monotonic() >= next_fetch and link.seen.wanted_digests():
            link.fetch_plans()
            next_fetch = time.monotonic() + FETCH_EVERY_S
        state = core.progress(link.seen, cmd, sent_at)
    took = time.monotonic() - sent_at
    if state.done is None:
        # the contents of plans named before the deadline (no statuses after it), so that
        # the line says what they lack rather than "not fetched"
        link.fetch_plans()
        state = core.progress(link.seen, cmd, sent_at)
    if state.done is None:
        sys.stderr.write(f"{PROG}: timed out after {args.timeout:g} s ({cmd.action} {cmd.op}): "
                         f"{state.line}\n")
        return 1
    epoch, digest = state.done
    if args.json:
        out.write(json.dumps({"op": cmd.op, "action": cmd.action, "epoch": epoch,
                              "digest": digest, "seconds": round(took, 3)}) + "\n")
    else:
        out.write(f"epoch {epoch} {digest[:core.SHORT]}: {_what(cmd)} "
                  f"({state.line.split(' adopted by ')[-1]} adopted it in {took:.1f} s)\n")
    return 0


def revocation_list(args: argparse.Namespace) -> bytes:
    """The CRL to publish: made now in the CA's --pki folder for the ids given, else the
    folder's crl.pem or --crl (CtlError)."""
    from agent import pki

    try:
        if args.ids:
            path: Path = pki.revoke(args.pki, args.ids)
        else:
            path = args.crl if args.crl is not None else args.pki / pki.CRL
        return path.read_bytes()
    except (OSError, ValueError, pki.PkiError) as e:
        raise CtlError(str(e)) from None


def cmd_revoke(link: Link, args: argparse.Namespace, out: TextIO) -> int:
    """Publish a CRL, then wait until every member still live holds a plan without the
    revoked ones (0), or --timeout (1)."""
    data = revocation_list(args)
    try:
        link.take_crl(data)
    except ValueError as e:
        raise CtlError(f"not a CRL of this fleet's CA: {e}") from None
    gather(link, args.wait)
    sent_at = time.monotonic()
    if link.publish_crl() == 0:
        return fail("the CRL could not be put on any session")
    revoked = set(link.revoked_cns) | set(args.ids)
    deadline = sent_at + args.timeout
    line = "no status yet"
    while time.monotonic() < deadline:
        link.pump(0.05)
        link.fetch_plans()
        done, line = core.without(link.seen, revoked, sent_at)
        if done is not None:
            epoch, digest = done
            took = time.monotonic() - sent_at
            if args.json:
                out.write(json.dumps({"revoked": sorted(revoked), "epoch": epoch,
                                      "digest": digest, "seconds": round(took, 3),
                                      "crl": link.crl_number}) + "\n")
            else:
                out.write(f"epoch {epoch} {digest[:core.SHORT]}: without "
                          f"{', '.join(sorted(revoked))} (CRL {link.crl_number}; {line} in "
                          f"{took:.1f} s)\n")
            return 0
    sys.stderr.write(f"{PROG}: timed out after {args.timeout:g} s (revoke "
                     f"{', '.join(sorted(revoked))}): {line}\n")
    return 1


def _what(cmd: OpsCommand) -> str:
    if cmd.action == "add_sensors":
        return "added " + ", ".join(s.id for s in cmd.sensors)
    if cmd.action == "remove_sensors":
        return "removed " + ", ".join(cmd.ids)
    return f"{cmd.uav} went home"


def fail(message: str) -> int:
    sys.stderr.write(f"{PROG}: error: {' '.join(message.split())}\n")
    return 2


def run(argv: Sequence[str] | None, out: TextIO) -> tuple[int, bool]:
    """Parse, check, connect, run the command; (exit code, whether every session closed)."""
    args = build_parser().parse_args(argv)
    try:
        tls = checked(args)
    except CtlError as e:
        return fail(str(e)), True
    if args.insecure:
        from agent.insecure import TOOL_RISK, warning

        sys.stderr.write(f"{PROG}: WARNING: {warning(TOOL_RISK)}\n")
    from agent.ctl.link import Link
    from agent.zenoh_transport import ZError

    try:
        link = Link(args.fleet, args.connect, tls)
    except ZError as e:
        return fail(f"zenoh: {e}"), True
    closed = False
    try:
        code = _dispatch(link, args, tls, out)
    except ZError as e:  # a session failing mid-command: one line, not a traceback
        code = fail(f"zenoh: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    finally:
        closed = link.close()
    return code, closed


def _dispatch(link: Link, args: argparse.Namespace, tls: TlsSpec | None, out: TextIO) -> int:
    if not link.sessions:
        return fail(f"no agent reachable at {', '.join(link.unreachable)}")
    if args.cmd == "status":
        return cmd_status(link, args, out)
    if args.cmd == "watch":
        return cmd_watch(link, args, out)
    if args.cmd == "plan":
        return cmd_plan(link, args, out)
    if args.cmd == "view":
        from agent.ctl.view import serve

        return serve(link, args, out)
    try:
        if args.cmd == "revoke":
            return cmd_revoke(link, args, out)
        return cmd_ops(link, args, out, tls is not None)
    except CtlError as e:
        return fail(str(e))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `uav-ctl` console script."""

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt  # watch ends cleanly; the sessions are closed (bounded)

    signal.signal(signal.SIGTERM, on_term)
    # Ctrl-C ends watch and view even when we were started with SIGINT ignored (a shell
    # without job control ignores it in every background command and its children)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code, closed = run(argv, sys.stdout)
    except KeyboardInterrupt:
        code, closed = 130, False
    except BrokenPipeError:  # `uav-ctl watch | head`
        code, closed = 0, False
    with contextlib.suppress(BrokenPipeError):
        sys.stdout.flush()
    sys.stderr.flush()
    if not closed:
        os._exit(code)  # a session still closing in its daemon thread would hang exit
    return code


if __name__ == "__main__":
    sys.exit(main())
