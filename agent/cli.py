"""`uav-agent`: one UAV as one process and one zenoh peer (flags in agent/README.md)."""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import logging
import math
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn

from agent.config import PRESETS, AgentConfig, load_toml
from shared_state.plan import ID_RE

if TYPE_CHECKING:
    from agent.mavlink import MavlinkVehicle

CLOSE_DEADLINE_S = 0.6  # SIGTERM -> exit within 1 s even when close() hangs (docs/zenoh-notes.md 4)
M_ARENA_MAX = -8  # glibc mallopt parameter (malloc.h)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, exit 2 (DESIGN.md 3), not argparse's usage block
        sys.stderr.write(f"uav-agent: error: {message}\n")
        raise SystemExit(2)


def _point(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}")
    try:
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y numbers, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected finite X,Y, got {text!r}")
    return (x, y)


def build_parser() -> argparse.ArgumentParser:
    """The flags of DESIGN.md 3 plus the harness's (documented in agent/README.md)."""
    p = _Parser(prog="uav-agent", description="One UAV of a uavfleet: a zenoh peer.")
    p.add_argument("--id", required=True, help="UAV id, e.g. uav-3")
    p.add_argument("--fleet", required=True, help="fleet name (the key prefix uavfleet/<fleet>)")
    p.add_argument("--sensors", required=True, type=Path, help="sensors file (CSV id,x,y, ...)")
    p.add_argument("--listen", action="append", default=[], help="zenoh listen endpoint")
    p.add_argument("--connect", action="append", default=[], help="zenoh connect endpoint")
    p.add_argument("--config", type=Path, help="agent.toml ([agent] keys of AgentConfig)")
    p.add_argument("--preset", choices=sorted(PRESETS), help="config preset (default: default)")
    p.add_argument("--index", type=int, help="fleet index: fixed zenoh id ordered like it")
    p.add_argument("--lease-ms", type=int, help="zenoh lease (the same on every UAV)")
    p.add_argument("--time-scale", type=float, help="mission time per wall second")
    p.add_argument("--speed", type=float, help="cruise speed, m/s")
    p.add_argument("--start", type=_point, help="start position X,Y (m)")
    p.add_argument("--fuel", type=float, help="seconds of flight on a full tank")
    p.add_argument("--history", type=Path, help="JSON-lines history file (appended)")
    p.add_argument("--field-connect", help="endpoint of the separate field/data network")
    p.add_argument("--sim-control", action="store_true",
                   help="obey uavfleet/<fleet>/sim/<id> (in-agent loss, delay, partitions)")
    p.add_argument("--no-service", action="store_true",
                   help="fly without querying the field (no sensor field is running)")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting")
    p.add_argument("--log-level", default="INFO", help="stderr log level")
    p.add_argument("--tls-ca", help="fleet CA certificate (PEM): mutual TLS and the ACL on")
    p.add_argument("--tls-cert", help="this UAV's certificate (PEM, CN = its id)")
    p.add_argument("--tls-key", help="this UAV's private key (PEM)")
    p.add_argument("--tls-peers", help="UAV ids the ACL lets speak for themselves: "
                   "uav-0,uav-1 or uav-{0..15} (this UAV's id is always added)")
    p.add_argument("--vehicle", choices=("sim", "mavlink"), default="sim",
                   help="sim: simulated kinematics; mavlink: a real autopilot (--mavlink URL)")
    p.add_argument("--mavlink", metavar="URL", help="MAVLink connection: udpin:HOST:PORT, "
                   "udpout:HOST:PORT, tcp:HOST:PORT or a serial DEVICE[,BAUD]")
    p.add_argument("--mavlink-origin", type=_point, metavar="LAT,LON",
                   help="lat/lon of the local frame's origin (sensor files in metres only)")
    p.add_argument("--mavlink-alt", type=float, help="flight altitude above home (m)")
    p.add_argument("--mavlink-takeoff-alt", type=float,
                   help="arm and take off to this height (m); default 0: already airborne")
    return p


@dataclass(frozen=True, slots=True)
class TlsOptions:
    """The TLS files and the ACL's UAV ids, from the flags or the TOML `[tls]` table."""

    ca: str
    cert: str
    key: str
    peers: tuple[str, ...]


_RANGE_RE = re.compile(r"^(.*)\{(\d+)\.\.(\d+)\}(.*)$")


def parse_peers(text: str) -> tuple[str, ...]:
    """`uav-0,uav-1` or `uav-{0..15}` (ranges inclusive, mixable) -> sorted unique ids."""
    out: set[str] = set()
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        m = _RANGE_RE.match(item)
        if m is None:
            names = [item]
        else:
            lo, hi = int(m.group(2)), int(m.group(3))
            if hi < lo or hi - lo >= 10_000:
                raise ValueError(f"Expected a range {{lo..hi}} with lo <= hi, got {item!r}")
            names = [f"{m.group(1)}{i}{m.group(4)}" for i in range(lo, hi + 1)]
        for name in names:
            if not ID_RE.match(name):
                raise ValueError(f"Expected TLS peer ids matching {ID_RE.pattern}, got {name!r}")
            out.add(name)
    return tuple(sorted(out))


def tls_from(args: argparse.Namespace) -> TlsOptions | None:
    """TLS options (flags win over `[tls]` in --config), or None: all three files or none."""
    table: dict[str, Any] = {}
    if args.config is not None:
        _, doc = load_toml(args.config)
        raw = doc.get("tls", {})
        if not isinstance(raw, dict):
            raise ValueError(f"Expected a [tls] table in {args.config}, got {type(raw).__name__}")
        unknown = sorted(set(raw) - {"ca", "cert", "key", "peers"})
        if unknown:
            raise ValueError(f"Expected [tls] keys ca, cert, key, peers, got {', '.join(unknown)}")
        table = raw
    files: dict[str, str] = {}
    for name in ("ca", "cert", "key"):
        v = getattr(args, f"tls_{name}") or table.get(name)
        if v is not None:
            if not isinstance(v, str) or not v:
                raise ValueError(f"Expected [tls] {name} a path, got {v!r}")
            files[name] = v
    peers_raw = args.tls_peers if args.tls_peers is not None else table.get("peers")
    if not files:
        if peers_raw is not None:
            raise ValueError("--tls-peers needs --tls-ca, --tls-cert and --tls-key")
        return None
    missing = [f"--tls-{n}" for n in ("ca", "cert", "key") if n not in files]
    if missing:
        raise ValueError(f"--tls-ca, --tls-cert and --tls-key go together; missing {', '.join(missing)}")
    for name, path in files.items():
        try:
            with open(path, "rb") as fh:
                fh.read(1)
        except OSError as e:
            raise ValueError(f"cannot read --tls-{name} {path}: {e.strerror or e}") from None
    if isinstance(peers_raw, list) and all(isinstance(x, str) for x in peers_raw):
        peers_raw = ",".join(peers_raw)
    if not isinstance(peers_raw, str):
        raise ValueError("--tls-peers (or [tls] peers) is required with TLS: the ACL's UAV ids")
    peers = tuple(sorted({*parse_peers(peers_raw), args.id}))
    _check_cn(Path(files["cert"]), args.id)
    return TlsOptions(files["ca"], files["cert"], files["key"], peers)


def _check_cn(cert: Path, uav: str) -> None:
    """Refuse a certificate whose CN is not our id: every peer's ACL would drop all we send."""
    from agent.pki import PkiError, cert_cn

    try:
        cn = cert_cn(cert)
    except PkiError as e:
        raise ValueError(f"--tls-cert: {e}") from None
    if cn is not None and cn != uav:
        raise ValueError(f"--tls-cert has CN {cn!r}, expected the --id {uav!r} (the ACL keys on it)")


def read_sensors(path: Path) -> dict[str, tuple[float, float]]:
    """Sensors from a file, with the planner's reader (CSV, GeoJSON, TSPLIB)."""
    return read_field(path)[0]


def read_field(path: Path) -> tuple[dict[str, tuple[float, float]], tuple[float, float] | None]:
    """Sensors from a file and the (lat, lon) origin of its local frame (None: metres given)."""
    from planner.fileio import read_sensors as planner_read

    return planner_read(path)


def mavlink_origin(args: argparse.Namespace,
                   file_origin: tuple[float, float] | None) -> tuple[float, float]:
    """The local frame's (lat, lon): the lat/lon sensor file's, or --mavlink-origin for metres."""
    if file_origin is not None:
        if args.mavlink_origin is not None:
            raise ValueError("--mavlink-origin is for sensor files in metres; "
                             f"{args.sensors.name} is in lat/lon and fixes the origin")
        return file_origin
    if args.mavlink_origin is None:
        raise ValueError("--vehicle mavlink needs the frame's lat/lon: a sensors file with "
                         "id,lat,lon (or GeoJSON), or --mavlink-origin LAT,LON")
    lat, lon = args.mavlink_origin
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"Expected --mavlink-origin LAT in (-90, 90), LON in [-180, 180], got {lat},{lon}")
    return (lat, lon)


def config_from(args: argparse.Namespace) -> AgentConfig:
    """AgentConfig from the preset, the TOML file, then the flags (the last wins)."""
    cfg = PRESETS[args.preset or "default"]
    if args.config is not None:
        cfg, _ = load_toml(args.config, cfg)
    flags = {"lease_ms": args.lease_ms, "time_scale": args.time_scale, "speed_mps": args.speed,
             "fuel_s": args.fuel, "mavlink_alt_m": args.mavlink_alt,
             "mavlink_takeoff_alt_m": args.mavlink_takeoff_alt}
    cfg = cfg.with_values(**{k: v for k, v in flags.items() if v is not None})
    if args.vehicle == "mavlink":
        # the runtime leaves at fuel <= fuel_reserve_s / fuel_s; a battery's fuel is already
        # a fraction, so a "tank" of 1 with the battery reserve is the same rule
        cfg = cfg.with_values(fuel_s=1.0, fuel_reserve_s=cfg.mavlink_battery_reserve)
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, open the zenoh session(s), run the agent until a signal or a leave."""
    if argv is None:
        _reexec_optimized()
    args = build_parser().parse_args(argv)
    # before numpy loads (the sensors reader imports the planner): the planner's arrays are
    # tiny, so BLAS worker threads (numpy's and scipy's each) only cost memory and wake-ups
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if not ID_RE.match(args.id) or not ID_RE.match(args.fleet):
        sys.stderr.write(f"uav-agent: error: bad --id or --fleet (must match {ID_RE.pattern})\n")
        return 2
    origin: tuple[float, float] | None = None
    try:
        cfg = config_from(args)
        tls = tls_from(args)
        sensors, file_origin = read_field(args.sensors)
        if args.vehicle == "mavlink":
            if not args.mavlink:
                raise ValueError("--vehicle mavlink needs --mavlink URL")
            from agent.autopilot_link import check_url

            check_url(args.mavlink)
            origin = mavlink_origin(args, file_origin)
        elif args.mavlink is not None:
            raise ValueError("--mavlink needs --vehicle mavlink")
    except ImportError as e:
        sys.stderr.write(f"uav-agent: error: --vehicle mavlink needs pymavlink "
                         f"(pip install 'uavfleet[mavlink]'): {e}\n")
        return 2
    except (OSError, ValueError) as e:
        sys.stderr.write(f"uav-agent: error: {e}\n")
        return 2
    logging.basicConfig(
        stream=sys.stderr, level=args.log_level.upper(),
        format=f"%(asctime)s {args.id} %(levelname)s %(name)s: %(message)s")
    libc = _libc()
    if libc is not None:
        # zenoh's ~20 threads would each get a glibc malloc arena (up to 8 per core), each
        # keeping its own freed pages resident; two arenas serve an agent's few allocations
        libc.mallopt(M_ARENA_MAX, 2)
    from agent.bookkeeping import open_history
    from agent.node import Node, initial_state
    from agent.planning import PaperPlanner
    from agent.runtime import Runtime
    from agent.vehicle import SimVehicle, Vehicle
    from agent.zenoh_transport import (
        SessionError,
        SessionSpec,
        TlsSpec,
        ZenohTransport,
        fleet_salt,
        open_session,
    )

    try:
        tls_spec = (TlsSpec(tls.ca, tls.cert, tls.key, args.fleet, tls.peers)
                    if tls is not None else None)
        spec = SessionSpec(listen=tuple(args.listen), connect=tuple(args.connect),
                           index=args.index, salt=fleet_salt(args.fleet), lease_ms=cfg.lease_ms,
                           keep_alive=cfg.keep_alive, multicast=args.multicast, tls=tls_spec)
        # the field/data link is a separate radio network (client mode): it stays plain tcp
        field_spec = (SessionSpec(connect=(args.field_connect,), mode="client")
                      if args.field_connect else None)
    except ValueError as e:
        sys.stderr.write(f"uav-agent: error: {e}\n")
        return 2
    start = args.start if args.start is not None else (0.0, 0.0)
    vehicle: Vehicle
    mavlink: MavlinkVehicle | None = None
    if origin is not None:
        from agent.autopilot_link import MavlinkError
        from agent.mavlink import connect

        try:  # bounded by mavlink_connect_timeout_s: a heartbeat and a position fix
            mavlink = connect(str(args.mavlink), origin, cfg)
        except MavlinkError as e:
            sys.stderr.write(f"uav-agent: error: {e}\n")
            return 2
        vehicle = mavlink
        start = mavlink.position
    else:
        vehicle = SimVehicle(cfg.speed_mps, cfg.time_scale, cfg.fuel_s, start)
    node = Node(args.id, cfg, PaperPlanner(cfg.exponent), initial_state(sensors),
                incarnation=int(time.time() * 1000), position=start)
    runtime = Runtime(node, args.fleet, cfg, vehicle, open_history(args.history),
                      sim_control=args.sim_control, service=not args.no_service)
    if mavlink is not None:
        mavlink.on_event = runtime.record
        runtime.record("mavlink", {
            "event": "ready", "url": args.mavlink, "sysid": mavlink.target_system,
            "type": mavlink.mav_type, "mode": mavlink.mode_name(mavlink.mode),
            "origin": list(mavlink.origin), "x": round(start[0], 3), "y": round(start[1], 3)})

    def on_signal(signum: int, frame: FrameType | None) -> None:
        runtime.stop.set()
        runtime.enqueue(None)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        session = open_session(spec)
    except SessionError as e:
        sys.stderr.write(f"uav-agent: error: cannot open the zenoh session: {e}\n")
        return 2
    try:
        field = open_session(field_spec) if field_spec is not None else None
    except SessionError as e:
        sys.stderr.write(f"uav-agent: error: cannot open the field session: {e}\n")
        _bounded_close(session)
        os._exit(2)
    transport = ZenohTransport(session, runtime.enqueue, field,
                               (f"uavfleet/{args.fleet}/field/", f"uavfleet/{args.fleet}/data/"))
    code = 0
    # the imports and the initial state are long-lived: keep the cyclic GC from rescanning
    # them on every collection of an otherwise idle agent
    gc.collect()
    gc.freeze()
    if libc is not None:
        runtime.trim = lambda: libc.malloc_trim(0)  # hand freed heap pages back (planner runs)
        runtime.trim()
    try:
        runtime.run(transport)
    finally:
        c = runtime.counters
        extra: dict[str, Any] = {}
        if mavlink is not None:
            mavlink.finish(runtime.left)  # RTL after a leave, else hold; then close the link
            extra["mavlink"] = mavlink.counters.as_map()
        runtime.record("stop", {"left": runtime.left, "bad": c.bad, "sent": c.sent,
                                "received": c.received, "sent_by_kind": c.by_kind, **extra})
        _bounded_close(transport)
    logging.shutdown()
    sys.stderr.flush()
    os._exit(code)


def _reexec_optimized() -> None:
    """Become `python -OO <the same command line>` (same pid), unless already or opted out.

    Measured 5 MB less resident memory per running agent (numpy's and scipy's docstrings
    and what they pin), and nothing here reads a docstring; the asserts -OO drops are type
    narrowing only. The second interpreter start costs ~50 ms once the -OO bytecode is
    cached (under PYTHONDONTWRITEBYTECODE compile it once: agent/README.md).
    UAV_AGENT_OPTIMIZE=0 keeps the interpreter as launched (for debugging with asserts).
    """
    if sys.flags.optimize >= 2 or os.environ.get("UAV_AGENT_OPTIMIZE", "1") == "0":
        return
    orig = list(getattr(sys, "orig_argv", ()))
    if not orig or not os.path.isabs(sys.executable):
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-OO", *orig[1:]])


def _libc() -> ctypes.CDLL | None:
    """glibc, for its malloc tuning (None elsewhere: the agent runs without the tuning)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        libc.mallopt, libc.malloc_trim  # noqa: B018 - both exist in glibc only
    except (OSError, AttributeError):
        return None
    return libc


def _bounded_close(transport: object) -> None:
    """Close the session in a daemon thread; give up after CLOSE_DEADLINE_S (zenoh#2675)."""
    close = getattr(transport, "close", None)
    if close is None:
        return

    def run() -> None:
        try:
            close()
        except Exception as e:  # zenoh raises ZError('close operation timed out!'): log it
            logging.getLogger(__name__).warning("close failed: %s", e)

    t = threading.Thread(target=run, name="close", daemon=True)
    t.start()
    t.join(CLOSE_DEADLINE_S)


if __name__ == "__main__":
    sys.exit(main())
