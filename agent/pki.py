"""Fleet PKI with the openssl CLI: a fleet CA and one certificate per member (docs/zenoh-notes.md 9).

`uav-pki DIR --uavs 'uav-{0..3}' --operator --observer --field --ground [--days 30]` (or
`python -m agent.pki DIR CN ...`) writes DIR/ca.pem, DIR/ca.key, DIR/<cn>.pem, DIR/<cn>.key
for every member and DIR/roster.txt ("<role> <cn>" per line). An existing CA in DIR is reused,
so members can be added later; the roster keeps the earlier lines.

The CN is the member's id and tells its role, which the ACLs key on: the reserved CNs
`operator`, `observer`, `field`, `ground` and `router` are those roles, any other CN is a UAV. The role
is also written as the subject's OU (`/OU=uav/CN=uav-3`) so that people and tools can read it
(`openssl x509 -noout -subject`). Each certificate has serverAuth + clientAuth (every UAV is
both a TLS server and client) and the SAN DNS:localhost, IP:127.0.0.1 plus any `--san`
entries (the name or address peers dial, since zenoh verifies it on connect).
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
from typing import NoReturn

CN_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")  # the UAV id syntax; safe in a file name too
DEFAULT_SAN = ("DNS:localhost", "IP:127.0.0.1")
# the non-UAV roles; each is also the one CN of that role (zenoh ACLs match exact CNs only)
ROLES = ("operator", "observer", "field", "ground", "router")
ROSTER = "roster.txt"


def role_of(cn: str) -> str:
    """The role a CN stands for: `operator`, `observer`, `field`, `ground`, else `uav`."""
    return cn if cn in ROLES else "uav"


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
    """`<cn>.pem` / `<cn>.key` in `directory`, signed by `ca`, for both TLS server and client;
    the subject is `/OU=<role>/CN=<cn>`."""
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
                 "-out", str(csr), "-subj", f"/OU={role_of(cn)}/CN={cn}")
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
    """A CA in `directory`, a certificate per CN (UAV ids and the roles of ROLES), and the
    roster updated."""
    for cn in cns:
        _check_cn(cn)
    ca = make_ca(directory, ca_cn, days)
    pairs = {cn: make_cert(directory, cn, ca, days, san) for cn in sorted(set(cns))}
    write_roster(directory, {**read_roster(directory), **{cn: role_of(cn) for cn in pairs}})
    return pairs


def read_roster(directory: Path) -> dict[str, str]:
    """The members listed in `directory`/roster.txt, CN -> role ({} without the file).

    ValueError on a line that is not `<role> <cn>` or names a role its CN does not have.
    """
    path = directory / ROSTER
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    out: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2 or not CN_RE.match(parts[1]) or role_of(parts[1]) != parts[0]:
            raise ValueError(f"{path}:{n}: expected '<role> <cn>', got {line[:80]!r}")
        out[parts[1]] = parts[0]
    return out


def write_roster(directory: Path, members: dict[str, str]) -> None:
    """roster.txt: one `<role> <cn>` line per member, sorted by role then CN."""
    lines = sorted(f"{role} {cn}" for cn, role in members.items())
    (directory / ROSTER).write_text(
        "# made by uav-pki: the members with a certificate in this folder\n"
        + "".join(f"{line}\n" for line in lines), encoding="ascii")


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


def _run(*args: str) -> subprocess.CompletedProcess[str] | None:
    exe = shutil.which("openssl")
    if exe is None:
        return None
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=30, check=False)


def check_member(ca: Path, cert: Path, key: Path, cn: str) -> None:
    """ValueError unless `cert` has CN `cn`, is signed by `ca` and goes with `key` (openssl;
    without it only the CN cannot be checked either, and nothing is refused)."""
    try:
        got = cert_cn(cert)
    except PkiError as e:
        raise ValueError(str(e)) from None
    if got is None:
        return
    if got != cn:
        raise ValueError(f"{cert} has CN {got!r}, expected {cn!r} (the ACL keys on it)")
    r = _run("verify", "-CAfile", str(ca), str(cert))
    if r is not None and r.returncode != 0:
        raise ValueError(f"{cert} is not signed by {ca} (a certificate of another fleet's CA?)")
    pub_cert = _run("x509", "-noout", "-pubkey", "-in", str(cert))
    pub_key = _run("pkey", "-pubout", "-in", str(key))
    if pub_key is not None and pub_key.returncode != 0:
        raise ValueError(f"{key} is not a PEM private key")
    if pub_cert is not None and pub_key is not None and pub_cert.stdout != pub_key.stdout:
        raise ValueError(f"{key} is not the key of {cert}")


def member_files(directory: Path, cn: str) -> KeyPair:
    """`directory`/<cn>.pem and <cn>.key, checked against `directory`/ca.pem (ValueError:
    a file missing or unreadable, another CN, another CA, a key of another certificate)."""
    ca, pair = directory / "ca.pem", KeyPair(directory / f"{cn}.pem", directory / f"{cn}.key")
    for path in (ca, pair.cert, pair.key):
        try:
            with path.open("rb") as fh:
                fh.read(1)
        except OSError as e:
            raise ValueError(f"--pki {directory}: cannot read {path.name}: "
                             f"{e.strerror or e} (make it with: uav-pki {directory} ...)") from None
    check_member(ca, pair.cert, pair.key, cn)
    return pair


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")  # one line, exit 2
        raise SystemExit(2)


def members(args: argparse.Namespace) -> list[str]:
    """The CNs the flags ask for (ValueError: none, or a UAV id that is a reserved role)."""
    from agent.credentials import parse_peers

    uavs = [u for text in args.uavs for u in parse_peers(text)]
    reserved = sorted(set(uavs) & set(ROLES))
    if reserved:
        raise ValueError(f"Expected UAV ids other than the roles {', '.join(reserved)}")
    cns = [*args.cns, *uavs, *(r for r in ROLES if getattr(args, r))]
    if not cns:
        raise ValueError("Expected members to certify: --uavs IDS, --operator, --observer, "
                         "--field, --ground or CNs")
    return cns


def main(argv: Sequence[str] | None = None) -> int:
    """`uav-pki DIR [--uavs IDS] [--operator] ...` or `python -m agent.pki DIR CN...`:
    exit 0, or 2 with one line on stderr."""
    p = _Parser(prog="uav-pki", description="A fleet CA and one certificate per member (openssl).")
    p.add_argument("directory", type=Path)
    p.add_argument("cns", nargs="*", metavar="CN",
                   help="more members by CN (a role name, or a UAV id)")
    p.add_argument("--uavs", action="append", default=[], metavar="IDS",
                   help="UAV ids: uav-0,uav-1 or 'uav-{0..3}' (repeatable)")
    for role in ROLES:
        p.add_argument(f"--{role}", action="store_true", help=f"a certificate for CN {role}")
    p.add_argument("--days", type=int, default=30, help="validity of new certificates (default 30)")
    p.add_argument("--ca-cn", default="fleet-ca")
    p.add_argument("--san", action="append", default=[],
                   help="extra subjectAltName, e.g. IP:10.0.0.3 or DNS:uav-3 (repeatable)")
    args = p.parse_args(argv)
    try:
        pairs = make_fleet(args.directory, members(args), args.days, args.ca_cn,
                           (*DEFAULT_SAN, *args.san))
    except (PkiError, ValueError, OSError) as e:
        sys.stderr.write(f"uav-pki: error: {e}\n")
        return 2
    for cn, pair in pairs.items():
        sys.stdout.write(f"{role_of(cn)} {cn} {pair.cert} {pair.key}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
