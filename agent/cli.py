"""`uav-agent`: one UAV as one process and one zenoh peer (flags in agent/README.md)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn

from agent.bookkeeping import open_history
from agent.config import PRESETS, AgentConfig, load_toml
from agent.credentials import tls_from
from agent.pki import CRL as CRL_FILE
from agent.sd_notify import Notifier
from agent.tuning import before_numpy, freeze_heap, limit_arenas, reexec_optimized
from agent.zenoh_config import EMPTY, ZenohSettings, leaves, settings
from agent.zenoh_config import load as load_zenoh
from shared_state.keys import Keys
from shared_state.plan import ID_RE

if TYPE_CHECKING:
    from agent.mavlink import MavlinkVehicle
    from agent.runtime import Runtime
    from agent.transport import Transport
    from agent.vehicle import Vehicle
    from agent.zenoh_transport import SessionSpec

log = logging.getLogger("agent.cli")
CLOSE_DEADLINE_S = 0.6  # SIGTERM -> exit within 1 s even when close() hangs (docs/zenoh-notes.md 4)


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
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh settings (JSON5) merged into the mesh session's config, over "
                        "the TOML's [zenoh]; the fleet's own keys are refused (docs/DEPLOY.md)")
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
    p.add_argument("--site", action="store_true",
                   help="a member of a site: --connect names the site's uav-router (and peers "
                        "of this site); other sites are reached only through routers")
    p.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"),
                   help="stderr log level")
    p.add_argument("--pki", metavar="DIR", help="mutual TLS and the ACL from a uav-pki folder: "
                   "DIR/ca.pem, DIR/<id>.pem, DIR/<id>.key (and the roster's UAV ids)")
    p.add_argument("--tls-ca", help="fleet CA certificate (PEM): mutual TLS and the ACL on")
    p.add_argument("--tls-cert", help="this UAV's certificate (PEM, CN = its id)")
    p.add_argument("--tls-key", help="this UAV's private key (PEM)")
    p.add_argument("--tls-peers", help="UAV ids the ACL lets speak for themselves: "
                   "uav-0,uav-1 or uav-{0..15} (this UAV's id is always added)")
    p.add_argument("--insecure", action="store_true",
                   help="run without TLS (plain tcp/, no ACL; or [agent] insecure = true): any "
                        "peer on the network then joins and steers the fleet")
    p.add_argument("--vehicle", choices=("sim", "mavlink"), default="sim",
                   help="sim: simulated kinematics; mavlink: a real autopilot (--mavlink URL)")
    p.add_argument("--mavlink", metavar="URL", help="MAVLink connection: udpin:HOST:PORT, "
                   "udpout:HOST:PORT, tcp:HOST:PORT or a serial DEVICE[,BAUD]")
    p.add_argument("--mavlink-origin", type=_point, metavar="LAT,LON",
                   help="lat/lon of the local frame's origin (sensor files in metres only)")
    p.add_argument("--mavlink-alt", type=float,
                   help="altitude above home of the lowest layer (m), default 30")
    p.add_argument("--mavlink-alt-step", type=float,
                   help="between two UAVs' layers (m), default 5; 0: one altitude for all")
    p.add_argument("--mavlink-alt-max", type=float,
                   help="no layer above this (m above home), default 120")
    p.add_argument("--mavlink-set-failsafe", action="store_true", default=None,
                   help="set ArduPilot's GCS failsafe to act when this agent's heartbeat stops "
                        "(FS_GCS_ENABLE, MAV_GCS_SYSID / SYSID_MYGCS); default: check and warn")
    p.add_argument("--mavlink-takeoff-alt", type=float,
                   help="arm and take off to this height (m); default 0: already airborne")
    return p


def read_sensors(path: Path) -> dict[str, tuple[float, float]]:
    """Sensors from a file, with the planner's reader (CSV, GeoJSON, KML, TSPLIB)."""
    return read_field(path)[0]


def read_field(path: Path) -> tuple[dict[str, tuple[float, float]], tuple[float, float] | None,
                                    tuple[str, ...]]:
    """Sensors from a file, the (lat, lon) origin of its local frame (None: metres given) and
    the reader's notes (columns or features it ignored)."""
    from planner.fileio import read_field as planner_read

    f = planner_read(path)
    return f.sensors, f.origin, f.notes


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
             "fuel_s": args.fuel}
    mav = {"alt_m": args.mavlink_alt, "takeoff_alt_m": args.mavlink_takeoff_alt,
           "alt_step_m": args.mavlink_alt_step, "alt_max_m": args.mavlink_alt_max,
           "set_failsafe": args.mavlink_set_failsafe}
    cfg = cfg.with_values(**{k: v for k, v in flags.items() if v is not None})
    cfg = cfg.with_values(mavlink=cfg.mavlink.with_values(
        **{k: v for k, v in mav.items() if v is not None}))
    if args.vehicle == "mavlink":
        # the runtime leaves at fuel <= fuel_reserve_s / fuel_s; a battery's fuel is already
        # a fraction, so a "tank" of 1 with the battery reserve is the same rule
        cfg = cfg.with_values(fuel_s=1.0, fuel_reserve_s=cfg.mavlink.battery_reserve)
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, open the zenoh session(s), run the agent until a signal or a leave."""
    if argv is None:
        reexec_optimized()
    args = build_parser().parse_args(argv)
    before_numpy()
    try:
        setup = checked(args)
        notifier = Notifier.from_env()  # systemd's Type=notify (a no-op without NOTIFY_SOCKET)
    except ImportError as e:
        return _fail(f"--vehicle mavlink needs pymavlink (pip install 'uavfleet[mavlink]'): {e}")
    except (OSError, ValueError) as e:
        return _fail(str(e))
    logging.basicConfig(
        stream=sys.stderr, level=args.log_level.upper(),
        format=f"%(asctime)s {args.id} %(levelname)s %(name)s: %(message)s")
    log_zenoh(setup.zenoh)
    log_notify(notifier)
    for note in setup.notes:
        logging.getLogger(__name__).info("note: %s", note)
    trim = limit_arenas()
    from agent.zenoh_transport import SessionError, ZenohTransport, close_within, open_session

    vehicle, mavlink, start = _vehicle(args, setup)
    if vehicle is None:
        return 2
    runtime = _runtime(args, setup, vehicle, start)
    if mavlink is not None:
        mavlink.attach(runtime.record)  # with the `connected` event of the start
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
        session = open_session(setup.session)
    except SessionError as e:
        return _fail(f"cannot open the zenoh session: {e}")
    try:
        field = open_session(setup.field) if setup.field is not None else None
    except SessionError as e:
        close_within([session], CLOSE_DEADLINE_S)
        sys.stderr.write(f"uav-agent: error: cannot open the field session: {e}\n")
        os._exit(2)
    keys = Keys(args.fleet)
    tls = setup.session.tls
    signed = None
    if tls is not None:  # every fleet message signed and checked end to end (agent.identity)
        from agent.identity import Identity, Signer, Verifier
        from agent.signed import SignedTransport

        try:
            signed = SignedTransport(Signer(Identity.load(tls.cert, tls.key)),
                                     Verifier.load(tls.ca, keys), keys)
        except ValueError as e:  # IdentityError: checked at start already, so hardly ever
            close_within([session, *([field] if field is not None else [])], CLOSE_DEADLINE_S)
            sys.stderr.write(f"uav-agent: error: {e}\n")
            os._exit(2)
        left_s = signed.signer.identity.member.not_after - time.time()
        if left_s < 86400:
            log.warning("our certificate expires in %.1f h: peers refuse our messages from "
                        "then on (renew it with uav-pki)", left_s / 3600)
        runtime.signed = signed  # the runtime checks each item between its rate gates
        runtime.crl_file = Path(tls.ca).with_name(CRL_FILE)
    zt = ZenohTransport(session, runtime.enqueue, field,
                        (keys.of("field", ""), keys.of("data", "")))
    transport: Transport = zt
    if signed is not None:
        signed.bind(zt)
        transport = signed
    freeze_heap()
    runtime.trim = trim
    runtime.notifier = notifier if notifier.enabled else None
    if trim is not None:
        trim()
    try:
        runtime.run(transport)
    finally:
        # at once: with a vehicle the RTL or hold below may take up to [mavlink] confirm_s
        notifier.stopping("left the fleet" if runtime.left else "stopping")
        c = runtime.counters
        extra: dict[str, Any] = {}
        if signed is not None:  # envelopes refused by the signature check, by reason
            extra["refused"] = vars(signed.verifier.refused).copy()
        if mavlink is not None:
            mavlink.finish(runtime.left)  # RTL after a leave, else hold; then close the link
            extra["mavlink"] = mavlink.counters.as_map()
        runtime.record("stop", {"left": runtime.left, "bad": c.bad, "dropped": c.dropped,
                                "errors": c.errors, "sent": c.sent,
                                "received": c.received, "sent_by_kind": c.by_kind, **extra})
        close_within([transport], CLOSE_DEADLINE_S)
    logging.shutdown()
    sys.stderr.flush()
    os._exit(0)


def log_notify(notifier: Notifier) -> None:
    """One line when systemd supervises us (the runtime checks WatchdogSec against its beats)."""
    if not notifier.enabled:
        return
    wd = notifier.watchdog_s
    log.info("systemd notify socket %s, watchdog %s", notifier.name,
             f"{wd:g} s" if wd is not None else "off")


def _fail(message: str) -> int:
    sys.stderr.write(f"uav-agent: error: {message}\n")
    return 2


@dataclass(frozen=True, slots=True)
class Setup:
    """Everything the flags decide, checked before any session or link is opened."""

    cfg: AgentConfig
    sensors: dict[str, tuple[float, float]]
    origin: tuple[float, float] | None  # the MAVLink frame's (lat, lon); None: simulated
    frame: tuple[float, float] | None  # the (lat, lon) of the sensors' frame, for the plans
    session: SessionSpec
    field: SessionSpec | None
    zenoh: ZenohSettings = EMPTY  # passed through to the mesh session (logged at start)
    notes: tuple[str, ...] = ()  # from the sensor file's reader, logged once logging is set up


def checked(args: argparse.Namespace) -> Setup:
    """The flags, the config file and the sensors file checked (ValueError or OSError)."""
    from agent.config import toml_insecure
    from agent.insecure import decide, warning
    from agent.zenoh_transport import SessionSpec, TlsSpec, fleet_salt, make_config

    if not ID_RE.match(args.id) or not ID_RE.match(args.fleet):
        raise ValueError(f"bad --id or --fleet (must match {ID_RE.pattern})")
    cfg = config_from(args)
    # secure unless told otherwise (agent/insecure.py): credentials, or --insecure, not both
    insecure = args.insecure or (args.config is not None and toml_insecure(args.config))
    if insecure:  # any TLS flag or [tls] table with it is refused before its files are read
        given = [f for f in ("pki", "tls_ca", "tls_cert", "tls_key", "tls_peers")
                 if getattr(args, f) is not None]
        decide(bool(given) or (args.config is not None and "tls" in load_toml(args.config)[1]),
               True, flags="--pki, --tls-* or [tls]")
        tls = None
    else:
        tls = tls_from(args)
        decide(tls is not None, False)
    zenoh = zenoh_settings(args)
    sensors, file_origin, notes = read_field(args.sensors)
    origin: tuple[float, float] | None = None
    if args.vehicle == "mavlink":
        if not args.mavlink:
            raise ValueError("--vehicle mavlink needs --mavlink URL")
        from agent.autopilot_link import check_url

        check_url(args.mavlink)
        origin = mavlink_origin(args, file_origin)
    elif args.mavlink is not None:
        raise ValueError("--mavlink needs --vehicle mavlink")
    tls_spec = (TlsSpec(tls.ca, tls.cert, tls.key, args.fleet, tls.peers)
                if tls is not None else None)
    spec = SessionSpec(listen=tuple(args.listen), connect=tuple(args.connect), index=args.index,
                       salt=fleet_salt(args.fleet), lease_ms=cfg.lease_ms,
                       keep_alive=cfg.keep_alive, multicast=args.multicast, tls=tls_spec,
                       site=args.site, zenoh=zenoh.to_json())
    make_config(spec)  # a key zenoh refuses: exit 2 now, before any link or session opens
    # the field/data link is a separate radio network (client mode); with TLS on it is
    # mutual TLS too, with the same certificate and the field network's ACL
    field = None
    if args.field_connect:
        if tls_spec is not None and not args.field_connect.startswith("tls/"):
            raise ValueError(f"--field-connect must be a tls/ endpoint with TLS on, got "
                             f"{args.field_connect!r} (the field network is mutual TLS too)")
        field = SessionSpec(connect=(args.field_connect,), mode="client",
                            tls=None if tls_spec is None else replace(tls_spec, network="field"))
        make_config(field)
    history = open_history(args.history)  # a folder we cannot write: exit 2 now, not later
    if history is not None:
        history.close()
    if insecure:
        # the first line of the log, once every check passed (bad input stays one line);
        # main() sets up the same logging right after, and its basicConfig is then a no-op
        logging.basicConfig(
            stream=sys.stderr, level=args.log_level.upper(),
            format=f"%(asctime)s {args.id} %(levelname)s %(name)s: %(message)s")
        log.warning("%s", warning())
    return Setup(cfg, sensors, origin, origin or file_origin, spec, field, zenoh, notes)


def zenoh_settings(args: argparse.Namespace) -> ZenohSettings:
    """The TOML's `[zenoh]` table, then the --zenoh-config file over it (checked, ValueError)."""
    found = EMPTY
    if args.config is not None:
        _, doc = load_toml(args.config)
        if "zenoh" in doc:
            found = settings(doc["zenoh"], f"the [zenoh] table of {args.config}")
    if args.zenoh_config is not None:
        found = found.merged(load_zenoh(args.zenoh_config))
    return found


def log_zenoh(zs: ZenohSettings) -> None:
    """One line naming the zenoh settings passed through, and which of the agent's own they replace."""
    if not zs.doc:
        return
    given = ", ".join(f"{p}={json.dumps(v)}" for p, v in leaves(zs.doc))
    tuned = f" (replacing the agent's own {', '.join(zs.tuned)})" if zs.tuned else ""
    log.info("zenoh settings passed through: %s%s", given, tuned)


def _vehicle(args: argparse.Namespace, setup: Setup
             ) -> tuple[Vehicle | None, MavlinkVehicle | None, tuple[float, float]]:
    """The simulated vehicle, or the autopilot link once it answered (None: it did not)."""
    from agent.vehicle import SimVehicle

    start = args.start if args.start is not None else (0.0, 0.0)
    if setup.origin is None:
        cfg = setup.cfg
        return SimVehicle(cfg.speed_mps, cfg.time_scale, cfg.fuel_s, start), None, start
    from agent.autopilot_link import MavlinkError
    from agent.mavlink import connect

    try:  # bounded by [mavlink] connect_timeout_s: a heartbeat and a position fix
        mavlink = connect(str(args.mavlink), setup.origin, setup.cfg.mavlink)
    except MavlinkError as e:
        _fail(str(e))
        return None, None, start
    from agent.failsafe import check

    check(mavlink, setup.cfg.mavlink.set_failsafe)  # bounded by [mavlink] param_timeout_s
    return mavlink, mavlink, mavlink.position


def _runtime(args: argparse.Namespace, setup: Setup, vehicle: Vehicle,
             start: tuple[float, float]) -> Runtime:
    from agent.node import Node, initial_state
    from agent.planning import PaperPlanner
    from agent.runtime import Runtime

    cfg = setup.cfg
    node = Node(args.id, cfg, initial_state(setup.sensors), incarnation=int(time.time() * 1000),
                position=start, service=not args.no_service,
                witnesses=setup.session.tls is not None)
    return Runtime(node, args.fleet, cfg, vehicle, PaperPlanner(cfg.exponent, origin=setup.frame),
                   open_history(args.history), sim_control=args.sim_control)


if __name__ == "__main__":
    sys.exit(main())
