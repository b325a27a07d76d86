"""Fleet PKI with the `cryptography` library: a fleet CA, one certificate per member, a CRL.

`uav-pki DIR --uavs 'uav-{0..3}' --operator --observer --field --ground [--days 30]` (or
`python -m agent.pki DIR CN ...`) writes DIR/ca.pem, DIR/ca.key, DIR/<cn>.pem, DIR/<cn>.key
for every member and DIR/roster.txt ("<role> <cn>" per line, for people: admission is by
certificate). An existing CA in DIR is reused, so a UAV enrolled later (`uav-pki DIR --uavs
uav-9`) joins a running fleet with nothing restarted. `uav-pki DIR --revoke uav-3` writes
DIR/crl.pem, the CA's signed revocation list (`uav-ctl revoke` publishes it to a running
fleet; agents given `--pki DIR` also read the file when it changes).

Keys are Ed25519 (fast to make and to sign with: every fleet message is signed, see
agent/identity.py; zenoh's TLS takes them). The CN is the member's id and tells its role:
the reserved CNs `operator`, `observer`, `field`, `ground` and `router` are those roles, any
other CN is a UAV. The role is also the subject's OU (`/OU=uav/CN=uav-3`) so that people and
tools can read it. Each certificate has serverAuth + clientAuth (every UAV is both a TLS
server and client) and the SAN DNS:localhost, IP:127.0.0.1 plus any `--san` entries (the name
or address peers dial, since zenoh verifies it on connect).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

CN_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")  # the UAV id syntax; safe in a file name too
DEFAULT_SAN = ("DNS:localhost", "IP:127.0.0.1")
# the non-UAV roles; each is also the one CN of that role
ROLES = ("operator", "observer", "field", "ground", "router")
ROSTER = "roster.txt"
CRL = "crl.pem"
SKEW = dt.timedelta(minutes=5)  # notBefore this far back: clocks of a fleet disagree a little


def role_of(cn: str) -> str:
    """The role a CN stands for: `operator`, `observer`, `field`, `ground`, else `uav`."""
    return cn if cn in ROLES else "uav"


class PkiError(RuntimeError):
    """A certificate or key that cannot be made or read."""


@dataclass(frozen=True, slots=True)
class KeyPair:
    """A certificate and its private key (PEM files)."""

    cert: Path
    key: Path


def _check_cn(cn: str) -> None:
    if not CN_RE.match(cn):
        raise ValueError(f"Expected a CN matching {CN_RE.pattern}, got {cn!r}")


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_key(path: Path, key: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _write_pem(path: Path, obj: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(obj.public_bytes(serialization.Encoding.PEM))
    os.replace(tmp, path)  # a reader (an agent polling crl.pem) never sees half a file


def load_cert(path: Path) -> Any:
    """The x509 certificate of a PEM file (PkiError if it is not one)."""
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (ValueError, OSError) as e:
        raise PkiError(f"{path} is not a PEM certificate ({e})") from None


def load_key(path: Path) -> Any:
    """The private key of a PEM file (PkiError if it is not one)."""
    from cryptography.hazmat.primitives import serialization

    try:
        return serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (ValueError, TypeError, OSError) as e:
        raise PkiError(f"{path} is not a PEM private key ({e})") from None


def sign_algorithm(key: Any) -> Any:
    """The hash a key signs certificates with: None for Ed25519, SHA-256 for RSA and EC."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ed448, ed25519

    return None if isinstance(key, ed25519.Ed25519PrivateKey | ed448.Ed448PrivateKey) \
        else hashes.SHA256()


def make_ca(directory: Path, cn: str = "fleet-ca", days: int = 30,
            name: str = "ca") -> KeyPair:
    """A self-signed Ed25519 CA `<name>.pem` / `<name>.key` in `directory` (kept if it exists)."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ed25519
    from cryptography.x509.oid import NameOID

    _check_cn(cn)
    if days < 1:
        raise ValueError(f"Expected days >= 1, got {days}")
    directory.mkdir(parents=True, exist_ok=True)
    pair = KeyPair(directory / f"{name}.pem", directory / f"{name}.key")
    if pair.cert.exists() and pair.key.exists():
        return pair
    key = ed25519.Ed25519PrivateKey.generate()
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - SKEW).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, None))
    _write_key(pair.key, key)
    _write_pem(pair.cert, cert)
    return pair


def _san(entries: Sequence[str]) -> Any:
    from cryptography import x509

    names: list[Any] = []
    for e in entries:
        kind, _, value = e.partition(":")
        if kind == "DNS" and value:
            names.append(x509.DNSName(value))
        elif kind == "IP":
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(value)))
            except ValueError:
                raise ValueError(f"Expected a subjectAltName IP:<address>, got {e!r}") from None
        else:
            raise ValueError(f"Expected a subjectAltName DNS:<name> or IP:<address>, got {e!r}")
    return x509.SubjectAlternativeName(names)


def make_cert(directory: Path, cn: str, ca: KeyPair, days: int = 30,
              san: Sequence[str] = DEFAULT_SAN) -> KeyPair:
    """`<cn>.pem` / `<cn>.key` in `directory`, signed by `ca`, for both TLS server and client;
    the subject is `/OU=<role>/CN=<cn>`."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ed25519
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    _check_cn(cn)
    if days < 1:
        raise ValueError(f"Expected days >= 1, got {days}")
    if not san:
        raise ValueError("Expected at least one subjectAltName, got none")
    alt = _san(san)
    ca_cert, ca_key = load_cert(ca.cert), load_key(ca.key)
    directory.mkdir(parents=True, exist_ok=True)
    pair = KeyPair(directory / f"{cn}.pem", directory / f"{cn}.key")
    key = ed25519.Ed25519PrivateKey.generate()
    now = _now()
    end = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role_of(cn)),
                         x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - SKEW).not_valid_after(end)
            .add_extension(alt, critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=False,
                crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, sign_algorithm(ca_key)))
    _write_key(pair.key, key)
    _write_pem(pair.cert, cert)
    return pair


def make_fleet(directory: Path, cns: Sequence[str], days: int = 30,
               ca_cn: str = "fleet-ca", san: Sequence[str] = DEFAULT_SAN) -> dict[str, KeyPair]:
    """A CA in `directory` (reused), a certificate per CN (UAV ids and the roles of ROLES),
    and the roster updated."""
    for cn in cns:
        _check_cn(cn)
    ca = make_ca(directory, ca_cn, days)
    pairs = {cn: make_cert(directory, cn, ca, days, san) for cn in sorted(set(cns))}
    write_roster(directory, {**read_roster(directory), **{cn: role_of(cn) for cn in pairs}})
    return pairs


def revoke(directory: Path, cns: Sequence[str], days: int = 7) -> Path:
    """DIR/crl.pem revoking the current certificates of `cns` (DIR/<cn>.pem) and every one it
    revoked before, signed by DIR's CA, its CRL number one above the last (ValueError: no CA
    key here, a CN without a certificate). The list is valid `days` (agents refuse an
    expired one, so reissue it before then)."""
    from cryptography import x509

    for cn in cns:
        _check_cn(cn)
    if not cns:
        raise ValueError("Expected at least one CN to revoke")
    ca_pem, ca_key_path = directory / "ca.pem", directory / "ca.key"
    if not ca_key_path.exists():
        raise ValueError(f"{directory} holds no ca.key: revoke where the fleet CA is kept")
    ca_cert, ca_key = load_cert(ca_pem), load_key(ca_key_path)
    old = read_crl(directory)
    entries = {e.serial_number: e.revocation_date_utc for e in (old or [])}
    number = 0
    if old is not None:
        ext = old.extensions.get_extension_for_class(x509.CRLNumber)
        number = ext.value.crl_number
    now = _now()
    for cn in cns:
        path = directory / f"{cn}.pem"
        if not path.exists():
            raise ValueError(f"{directory} holds no {cn}.pem: nothing of {cn} to revoke")
        entries.setdefault(load_cert(path).serial_number, now)
    b = (x509.CertificateRevocationListBuilder().issuer_name(ca_cert.subject)
         .last_update(now - SKEW).next_update(now + dt.timedelta(days=days))
         .add_extension(x509.CRLNumber(number + 1), critical=False))
    for serial, when in sorted(entries.items()):
        b = b.add_revoked_certificate(x509.RevokedCertificateBuilder().serial_number(serial)
                                      .revocation_date(when).build())
    _write_pem(directory / CRL, b.sign(ca_key, sign_algorithm(ca_key)))
    return directory / CRL


def read_crl(directory: Path) -> Any:
    """The CRL of DIR/crl.pem, or None without one (PkiError if it is not a CRL)."""
    from cryptography import x509

    path = directory / CRL
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise PkiError(f"cannot read {path}: {e.strerror or e}") from None
    try:
        return x509.load_pem_x509_crl(data)
    except ValueError as e:
        raise PkiError(f"{path} is not a PEM CRL ({e})") from None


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
        "# made by uav-pki: the members certified in this folder (for people; any\n"
        "# certificate the fleet CA signed is admitted by its CN's role)\n"
        + "".join(f"{line}\n" for line in lines), encoding="ascii")


def cert_cn(path: Path) -> str:
    """The subject CN of a PEM certificate ("" without one); PkiError if unreadable."""
    from cryptography.x509.oid import NameOID

    names = load_cert(path).subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def check_member(ca: Path, cert: Path, key: Path, cn: str) -> None:
    """ValueError unless `cert` has CN `cn`, is signed by `ca`, is valid now and goes with
    `key`."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization

    try:
        ca_cert, c, k = load_cert(ca), load_cert(cert), load_key(key)
        got = cert_cn(cert)
    except PkiError as e:
        raise ValueError(str(e)) from None
    if got != cn:
        raise ValueError(f"{cert} has CN {got!r}, expected {cn!r} (its role and id)")
    try:
        c.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, InvalidSignature):
        raise ValueError(f"{cert} is not signed by {ca} (a certificate of another fleet's CA?)") \
            from None
    now = _now()
    if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
        raise ValueError(f"{cert} is valid {c.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                         f"{c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now: renew it with "
                         f"uav-pki")
    raw = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if k.public_key().public_bytes(*raw) != c.public_key().public_bytes(*raw):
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
    if not cns and not args.revoke:
        raise ValueError("Expected members to certify: --uavs IDS, --operator, --observer, "
                         "--field, --ground or CNs (or --revoke CN)")
    return cns


def main(argv: Sequence[str] | None = None) -> int:
    """`uav-pki DIR [--uavs IDS] [--operator] ... [--revoke CN]` or `python -m agent.pki DIR
    CN...`: exit 0, or 2 with one line on stderr."""
    from agent.credentials import parse_peers

    p = _Parser(prog="uav-pki", description="A fleet CA, one certificate per member, a CRL.")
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
    p.add_argument("--revoke", action="append", default=[], metavar="CNS",
                   help="revoke these members' certificates: write DIR/crl.pem (repeatable; "
                        "uav-ctl revoke publishes it)")
    args = p.parse_args(argv)
    try:
        cns = members(args)
        revoked = [cn for text in args.revoke for cn in parse_peers(text)]
        pairs = make_fleet(args.directory, cns, args.days, args.ca_cn,
                           (*DEFAULT_SAN, *args.san)) if cns else {}
        crl = revoke(args.directory, revoked) if revoked else None
    except (PkiError, ValueError, OSError) as e:
        sys.stderr.write(f"uav-pki: error: {e}\n")
        return 2
    for cn, pair in pairs.items():
        sys.stdout.write(f"{role_of(cn)} {cn} {pair.cert} {pair.key}\n")
    if crl is not None:
        sys.stdout.write(f"revoked {' '.join(sorted(set(revoked)))} {crl}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
