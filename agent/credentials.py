"""TLS flags and the TOML `[tls]` table merged into one validated record (mutual TLS + ACL)."""

from __future__ import annotations

import argparse
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.config import load_toml
from shared_state.plan import ID_RE

if TYPE_CHECKING:
    from agent.zenoh_transport import TlsSpec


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


def roster_uavs(directory: Path) -> tuple[str, ...]:
    """The UAV ids of `directory`/roster.txt (written by uav-pki); () without one."""
    from agent.pki import read_roster

    return tuple(sorted(cn for cn, role in read_roster(directory).items() if role == "uav"))


def pki_options(directory: Path, me: str, peers: str | None) -> TlsOptions:
    """`--pki DIR`: ca.pem and <me>.pem / <me>.key from DIR, checked (ValueError). `peers`
    (--tls-peers) or the roster uav-pki wrote in DIR are informational only: admission is by
    certificate (agent.identity)."""
    from agent.pki import member_files

    pair = member_files(directory, me)
    ids = parse_peers(peers) if peers is not None else roster_uavs(directory)
    return TlsOptions(str(directory / "ca.pem"), str(pair.cert), str(pair.key), ids)


def tls_from(args: argparse.Namespace) -> TlsOptions | None:
    """TLS options (flags win over `[tls]` in --config), or None: --pki DIR, or all three
    files, or nothing."""
    table: dict[str, Any] = {}
    if args.config is not None:
        _, doc = load_toml(args.config)
        raw = doc.get("tls", {})
        if not isinstance(raw, dict):
            raise ValueError(f"Expected a [tls] table in {args.config}, got {type(raw).__name__}")
        unknown = sorted(set(raw) - {"ca", "cert", "key", "peers", "pki"})
        if unknown:
            raise ValueError(f"Expected [tls] keys ca, cert, key, peers, pki, got {', '.join(unknown)}")
        table = raw
    files: dict[str, str] = {}
    for name in ("ca", "cert", "key"):
        v = getattr(args, f"tls_{name}") or table.get(name)
        if v is not None:
            if not isinstance(v, str) or not v:
                raise ValueError(f"Expected [tls] {name} a path, got {v!r}")
            files[name] = v
    peers_raw = args.tls_peers if args.tls_peers is not None else table.get("peers")
    if isinstance(peers_raw, list) and all(isinstance(x, str) for x in peers_raw):
        peers_raw = ",".join(peers_raw)
    if peers_raw is not None and not isinstance(peers_raw, str):
        raise ValueError(f"Expected [tls] peers a string or a list of ids, got {peers_raw!r}")
    pki = getattr(args, "pki", None) or table.get("pki")
    if pki is not None:
        if not isinstance(pki, str) or not pki:
            raise ValueError(f"Expected [tls] pki a folder, got {pki!r}")
        if files:
            raise ValueError("give --pki DIR or --tls-ca/--tls-cert/--tls-key, not both")
        opts = pki_options(Path(pki), args.id, peers_raw)
        return TlsOptions(opts.ca, opts.cert, opts.key, tuple(sorted({*opts.peers, args.id})))
    if not files:
        if peers_raw is not None:
            raise ValueError("--tls-peers needs --pki DIR or --tls-ca, --tls-cert and --tls-key")
        return None
    missing = [f"--tls-{n}" for n in ("ca", "cert", "key") if n not in files]
    if missing:
        raise ValueError(f"--tls-ca, --tls-cert and --tls-key go together; missing {', '.join(missing)}")
    check_readable(files)
    peers = tuple(sorted({*parse_peers(peers_raw or ""), args.id}))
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


def field_network_tls(directory: Path, me: str, fleet: str) -> TlsSpec:
    """`--pki DIR` of a field-network session (the field, the ground station): ca.pem and
    <me>.pem / <me>.key from DIR, checked, with the field network's ACL (ValueError)."""
    from agent.pki import member_files
    from agent.zenoh_transport import TlsSpec

    pair = member_files(directory, me)
    return TlsSpec(str(directory / "ca.pem"), str(pair.cert), str(pair.key), fleet, (),
                   network="field")


def check_readable(files: Mapping[str, str]) -> None:
    """Every TLS file (flag suffix -> path) can be opened and read; ValueError naming the
    flag and the reason if one cannot."""
    for name, path in files.items():
        try:
            with open(path, "rb") as fh:
                fh.read(1)
        except OSError as e:
            raise ValueError(f"cannot read --tls-{name} {path}: {e.strerror or e}") from None
