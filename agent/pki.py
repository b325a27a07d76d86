"""Fleet PKI with the openssl CLI: a fleet CA and one certificate per UAV (docs/zenoh-notes.md 9).

`python -m agent.pki DIR uav-0 uav-1 ... [--ca-cn fleet-ca] [--days 30]` writes DIR/ca.pem,
DIR/ca.key and DIR/<cn>.pem, DIR/<cn>.key for every CN (an existing CA in DIR is reused, so
certificates can be added later). Each certificate has CN = the id, serverAuth + clientAuth
(every UAV is both a TLS server and client) and the SAN DNS:localhost, IP:127.0.0.1 plus any
`--san` entries (the name or address peers dial, since zenoh verifies it on connect).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

CN_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")  # the UAV id syntax; safe in a file name too
DEFAULT_SAN = ("DNS:localhost", "IP:127.0.0.1")


class PkiError(RuntimeError):
    """openssl is missing or failed."""


@dataclass(frozen=True, slots=True)
class KeyPair:
    """A certificate and its private key (PEM files)."""

    cert: Path
    key: Path


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise PkiError("openssl not found on PATH (install it, e.g. apt-get install openssl)")
    r = subprocess.run([exe, *args], capture_output=True, text=True, timeout=60, check=False)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise PkiError(f"openssl {args[0]} failed: {last}")


def _check_cn(cn: str) -> None:
    if not CN_RE.match(cn):
        raise ValueError(f"Expected a CN matching {CN_RE.pattern}, got {cn!r}")


def make_ca(directory: Path, cn: str = "fleet-ca", days: int = 30,
            name: str = "ca") -> KeyPair:
    """A self-signed CA `<name>.pem` / `<name>.key` in `directory` (kept if it exists)."""
    _check_cn(cn)
    if days < 1:
        raise ValueError(f"Expected days >= 1, got {days}")
    directory.mkdir(parents=True, exist_ok=True)
    pair = KeyPair(directory / f"{name}.pem", directory / f"{name}.key")
    if pair.cert.exists() and pair.key.exists():
        return pair
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(pair.key),
             "-out", str(pair.cert), "-days", str(days), "-subj", f"/CN={cn}")
    os.chmod(pair.key, 0o600)
    return pair


def make_cert(directory: Path, cn: str, ca: KeyPair, days: int = 30,
              san: Sequence[str] = DEFAULT_SAN) -> KeyPair:
    """`<cn>.pem` / `<cn>.key` in `directory`, signed by `ca`, for both TLS server and client."""
    _check_cn(cn)
    if days < 1:
        raise ValueError(f"Expected days >= 1, got {days}")
    if not san:
        raise ValueError("Expected at least one subjectAltName, got none")
    directory.mkdir(parents=True, exist_ok=True)
    pair = KeyPair(directory / f"{cn}.pem", directory / f"{cn}.key")
    csr, ext = directory / f"{cn}.csr", directory / f"{cn}.ext"
    ext.write_text(f"subjectAltName={','.join(san)}\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n", encoding="ascii")
    try:
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(pair.key),
                 "-out", str(csr), "-subj", f"/CN={cn}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca.cert), "-CAkey", str(ca.key),
                 "-CAcreateserial", "-out", str(pair.cert), "-days", str(days),
                 "-extfile", str(ext))
    finally:
        csr.unlink(missing_ok=True)
        ext.unlink(missing_ok=True)
    os.chmod(pair.key, 0o600)
    return pair


def make_fleet(directory: Path, cns: Sequence[str], days: int = 30,
               ca_cn: str = "fleet-ca", san: Sequence[str] = DEFAULT_SAN) -> dict[str, KeyPair]:
    """A CA in `directory` and a certificate per CN (UAV ids, `operator`, `field`)."""
    ca = make_ca(directory, ca_cn, days)
    return {cn: make_cert(directory, cn, ca, days, san) for cn in sorted(set(cns))}


def cert_cn(path: Path) -> str | None:
    """The subject CN of a PEM certificate, or None without openssl; PkiError if unreadable."""
    exe = shutil.which("openssl")
    if exe is None:
        return None
    r = subprocess.run([exe, "x509", "-noout", "-subject", "-nameopt", "RFC2253", "-in", str(path)],
                       capture_output=True, text=True, timeout=30, check=False)
    if r.returncode != 0:
        raise PkiError(f"{path} is not a PEM certificate")
    # "subject=CN=uav-1" (RFC 2253 lists the most specific RDN first)
    for part in r.stdout.strip().removeprefix("subject=").split(","):
        if part.startswith("CN="):
            return part[3:]
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m agent.pki DIR CN...`: exit 0, or 2 with one line on stderr."""
    p = argparse.ArgumentParser(prog="python -m agent.pki",
                                description="A fleet CA and one certificate per UAV (openssl).")
    p.add_argument("directory", type=Path)
    p.add_argument("cns", nargs="+", metavar="CN", help="UAV ids, operator, field")
    p.add_argument("--days", type=int, default=30)
    p.add_argument("--ca-cn", default="fleet-ca")
    p.add_argument("--san", action="append", default=[],
                   help="extra subjectAltName, e.g. IP:10.0.0.3 or DNS:uav-3 (repeatable)")
    args = p.parse_args(argv)
    try:
        pairs = make_fleet(args.directory, args.cns, args.days, args.ca_cn,
                           (*DEFAULT_SAN, *args.san))
    except (PkiError, ValueError, OSError) as e:
        sys.stderr.write(f"agent.pki: error: {e}\n")
        return 2
    for cn, pair in pairs.items():
        sys.stdout.write(f"{cn} {pair.cert} {pair.key}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
