"""Who said it: every fleet message signed by its sender's certificate, checked end to end.

Under TLS, zenoh admits any peer whose certificate the fleet CA signed, and its ACL can only
key on exact CNs fixed at start. Who may speak for which id is therefore decided here, per
message, from the certificate itself (docs/SECURITY.md, "Identity"):

- a sender seals each payload it puts or replies on a fleet key in a signed envelope
  (shared_state.envelope), carrying its certificate now and then;
- a receiver opens it: the certificate must chain to the fleet CA, be valid now and not be
  revoked, its role (by CN) must be allowed to write that key kind (a UAV only its own
  `status/`, `gossip/`, `plan/`, `state/` keys; the operator `ops/`), the signature must
  verify over the key expression, and the sequence must rise per key (no replays);
- the CA's signed revocation list (X.509 CRL) revokes certificates at run time: their
  messages are refused from then on.

So a UAV enrolled after the fleet started is admitted by its certificate alone, a router or
relay cannot forge what it forwards, and a revoked member is out without a restart.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from agent.ed25519 import SODIUM
from shared_state import envelope
from shared_state.envelope import KID_BYTES, Envelope
from shared_state.keys import Keys
from shared_state.wire import DecodeError

log = logging.getLogger(__name__)

ROLES = ("operator", "observer", "field", "ground", "router")  # agent.pki.ROLES
# which role may sign a message on a key of each kind; "uav" also needs CN == the key's id
SIGNED_KINDS: dict[str, str] = {"status": "uav", "gossip": "uav", "plan": "uav",
                                "state": "uav", "ops": "operator"}
MAX_CERTS = 4096  # certificates kept (by key id): the fleet's, far more than any fleet has
MAX_SEQS = 65_536  # (key id, key) pairs whose last sequence is kept


def role_of(cn: str) -> str:
    """The role a CN stands for (agent.pki.role_of)."""
    return cn if cn in ROLES else "uav"


def kid_of(der: bytes) -> bytes:
    """A certificate's key id: the first 8 bytes of SHA-256 over its DER."""
    return hashlib.sha256(der).digest()[:KID_BYTES]


class IdentityError(ValueError):
    """A certificate, key or CRL that cannot be used (one line, for the operator)."""


@dataclass(frozen=True, slots=True)
class Member:
    """A certificate the fleet CA signed: its CN, role, serial, key id and validity."""

    cn: str
    role: str
    serial: int
    kid: bytes
    not_before: float
    not_after: float
    public_key: Any = field(repr=False, compare=False)
    der: bytes = field(default=b"", repr=False, compare=False)  # the certificate itself
    # the raw Ed25519 public key, for libsodium (agent.ed25519); None for other key types
    ed25519: bytes | None = field(default=None, repr=False, compare=False)


def _raw_public(public_key: Any) -> bytes | None:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ed25519

    if not isinstance(public_key, ed25519.Ed25519PublicKey):
        return None
    return public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def _verify_by(m: Member, sig: bytes, data: bytes) -> bool:
    """Whether `sig` is `m`'s signature of `data`: by libsodium keeping the GIL where it is
    there and the key is Ed25519 (agent.ed25519), else by cryptography."""
    if SODIUM is not None and m.ed25519 is not None:
        return SODIUM.verify(m.ed25519, sig, data)
    return _verify(m.public_key, sig, data)


def _verify(public_key: Any, sig: bytes, data: bytes) -> bool:
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec, ed448, ed25519, padding, rsa

    try:
        if isinstance(public_key, ed25519.Ed25519PublicKey | ed448.Ed448PublicKey):
            public_key.verify(sig, data)
        elif isinstance(public_key, ec.EllipticCurvePublicKey):
            public_key.verify(sig, data, ec.ECDSA(hashes.SHA256()))
        elif isinstance(public_key, rsa.RSAPublicKey):
            public_key.verify(sig, data, padding.PKCS1v15(), hashes.SHA256())
        else:
            return False
    except (InvalidSignature, ValueError, TypeError):
        return False
    return True


def _sign(private_key: Any, data: bytes) -> bytes:
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec, ed448, ed25519, padding, rsa

    if isinstance(private_key, ed25519.Ed25519PrivateKey | ed448.Ed448PrivateKey):
        return bytes(private_key.sign(data))
    if isinstance(private_key, ec.EllipticCurvePrivateKey):
        return bytes(private_key.sign(data, ec.ECDSA(hashes.SHA256())))
    if isinstance(private_key, rsa.RSAPrivateKey):
        return bytes(private_key.sign(data, padding.PKCS1v15(), hashes.SHA256()))
    raise IdentityError(f"Expected an Ed25519, EC or RSA key, got {type(private_key).__name__}")


def _member(cert: Any, der: bytes) -> Member:
    from cryptography.x509.oid import NameOID

    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if len(cns) != 1:
        raise IdentityError("Expected a certificate with one CN")
    cn = str(cns[0].value)
    role = role_of(cn)
    ous = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    if ous and str(ous[0].value) != role:
        raise IdentityError(f"Expected OU {role} for CN {cn}, got {ous[0].value}")
    public_key = cert.public_key()
    return Member(cn, role, cert.serial_number, kid_of(der),
                  cert.not_valid_before_utc.timestamp(), cert.not_valid_after_utc.timestamp(),
                  public_key, der, _raw_public(public_key))


class Identity:
    """Our certificate and key: what we sign with."""

    def __init__(self, cert_pem: bytes, key_pem: bytes) -> None:
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization

        try:
            cert = x509.load_pem_x509_certificate(cert_pem)
            self._key = serialization.load_pem_private_key(key_pem, password=None)
        except (ValueError, TypeError) as e:
            raise IdentityError(f"Expected a PEM certificate and key, got: {e}") from None
        self.der = cert.public_bytes(serialization.Encoding.DER)
        self.member = _member(cert, self.der)
        self._secret: bytes | None = None  # libsodium's form of an Ed25519 key (agent.ed25519)
        if SODIUM is not None and self.member.ed25519 is not None:
            self._secret = SODIUM.secret_key(self._key.private_bytes(
                serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                serialization.NoEncryption()))

    @classmethod
    def load(cls, cert: str | Path, key: str | Path) -> Identity:
        """From PEM files (IdentityError if unreadable)."""
        try:
            return cls(Path(cert).read_bytes(), Path(key).read_bytes())
        except OSError as e:
            raise IdentityError(f"cannot read {e.filename}: {e.strerror or e}") from None

    def sign(self, data: bytes) -> bytes:
        """The signature of `data` with our key (the same bytes either way: Ed25519 is
        deterministic)."""
        if self._secret is not None and SODIUM is not None:
            return SODIUM.sign(self._secret, data)
        return _sign(self._key, data)


class Signer:
    """Seals payloads in signed envelopes; thread-safe (statuses go out from two threads)."""

    def __init__(self, identity: Identity, clock: Callable[[], float] = time.time) -> None:
        self.identity = identity
        self._lock = threading.Lock()
        # rising across restarts of the same identity: receivers refuse seq <= the last seen
        self._seq = int(clock() * 1e6)

    @property
    def cn(self) -> str:
        return self.identity.member.cn

    def seal(self, key: str, body: bytes, with_cert: bool = False, reply: bool = False) -> bytes:
        """`body` signed for a put (or, `reply`, a reply) on `key`, carrying our certificate
        if `with_cert`."""
        with self._lock:
            self._seq += 1
            seq = self._seq
        sig = self.identity.sign(envelope.signed_bytes(key, seq, body, reply))
        return envelope.encode(Envelope(body, self.identity.member.kid, seq, sig,
                                        self.identity.der if with_cert else None))


@dataclass
class Refused:
    """Why messages were refused, by reason (counted, never raised)."""

    malformed: int = 0
    unknown_signer: int = 0
    bad_cert: int = 0
    revoked: int = 0
    expired: int = 0
    not_allowed: int = 0
    bad_signature: int = 0
    replayed: int = 0

    def total(self) -> int:
        return sum(vars(self).values())


@dataclass(frozen=True, slots=True)
class Opened:
    """A verified message: its body, the member that signed it, and the envelope itself."""

    body: bytes
    signer: Member
    env: envelope.Envelope

    def witness(self) -> bytes:
        """The envelope with its signer's certificate attached: anyone may pass it on, and a
        receiver that never heard the signer can still check it (`Verifier.open` with
        `witness`)."""
        return envelope.encode(replace(self.env, cert=self.signer.der))


class Verifier:
    """Checks envelopes against the fleet CA and its CRL; thread-safe (zenoh callbacks)."""

    def __init__(self, ca_pem: bytes, keys: Keys, clock: Callable[[], float] = time.time) -> None:
        from cryptography import x509

        try:
            self._ca = x509.load_pem_x509_certificate(ca_pem)
        except ValueError as e:
            raise IdentityError(f"Expected a PEM CA certificate, got: {e}") from None
        self.keys, self.clock = keys, clock
        self._lock = threading.Lock()
        self._certs: OrderedDict[bytes, Member] = OrderedDict()
        self._seqs: OrderedDict[tuple[bytes, str], int] = OrderedDict()
        self.revoked_serials: frozenset[int] = frozenset()
        self.crl_number = -1
        self.crl_der: bytes | None = None
        self.refused = Refused()

    @classmethod
    def load(cls, ca: str | Path, keys: Keys, clock: Callable[[], float] = time.time) -> Verifier:
        try:
            return cls(Path(ca).read_bytes(), keys, clock)
        except OSError as e:
            raise IdentityError(f"cannot read {e.filename}: {e.strerror or e}") from None

    # ---- certificates --------------------------------------------------------------

    def learn(self, der: bytes, kid: bytes | None = None) -> Member | None:
        """The member of a certificate the fleet CA signed (cached), or None (counted);
        `kid` is its key id when the caller has already computed it."""
        kid = kid_of(der) if kid is None else kid
        with self._lock:
            known = self._certs.get(kid)
            if known is not None:
                self._certs.move_to_end(kid)
                return known
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature

        try:
            cert = x509.load_der_x509_certificate(der)
            cert.verify_directly_issued_by(self._ca)
            m = _member(cert, der)
        except (ValueError, TypeError, InvalidSignature):
            self.refused.bad_cert += 1
            return None
        with self._lock:
            self._certs[kid] = m
            while len(self._certs) > MAX_CERTS:
                self._certs.popitem(last=False)
        return m

    def members(self) -> list[Member]:
        with self._lock:
            return list(self._certs.values())

    def is_revoked(self, m: Member) -> bool:
        return m.serial in self.revoked_serials

    # ---- messages ------------------------------------------------------------------

    def open(self, key: str, data: bytes, reply: bool = False, witness: bool = False
             ) -> Opened | None:
        """The verified body of an envelope put (or, `reply`, replied) on `key`, or None
        (counted). Puts must rise in sequence per key (a replayed status could keep a dead
        UAV alive); replies answer our own queries and may arrive out of order with the
        sender's puts on the same key, and an old one replayed is harmless (plans are
        checked, state merges are idempotent). A `witness` is a put its signer made in the
        past, passed on by another (a dead UAV's last row, `Opened.witness`): checked like a
        put but outside the sequence (its merge is by the row's own version)."""
        try:
            env = envelope.decode(data)
        except DecodeError:
            self.refused.malformed += 1
            return None
        if env.cert is not None:
            if kid_of(env.cert) != env.kid:
                self.refused.bad_cert += 1
                return None
            m = self.learn(env.cert, env.kid)  # the kid was just checked to be the cert's
        else:
            with self._lock:
                m = self._certs.get(env.kid)
            if m is None:
                self.refused.unknown_signer += 1
        if m is None:
            return None
        if self.is_revoked(m):
            self.refused.revoked += 1
            return None
        now = self.clock()
        if not m.not_before <= now <= m.not_after:
            self.refused.expired += 1
            return None
        kind, ident = self.keys.split(key)
        if not allowed(kind, ident, m):
            self.refused.not_allowed += 1
            return None
        if not _verify_by(m, env.sig,
                       envelope.signed_bytes(key, env.seq, env.body, reply)):
            self.refused.bad_signature += 1
            return None
        if reply or witness:
            return Opened(env.body, m, env)
        with self._lock:
            last = self._seqs.get((env.kid, key))
            if last is not None and env.seq <= last:
                self.refused.replayed += 1
                return None
            self._seqs[(env.kid, key)] = env.seq
            self._seqs.move_to_end((env.kid, key))
            while len(self._seqs) > MAX_SEQS:
                self._seqs.popitem(last=False)
        return Opened(env.body, m, env)

    # ---- revocation ----------------------------------------------------------------

    def apply_crl(self, data: bytes) -> list[str] | None:
        """Take a CRL (DER or PEM) the CA signed if it is newer than the one held: the CNs
        of known certificates it newly revokes (sorted), or None when it is not taken
        (older, the same, not the CA's, expired: IdentityError for the last two)."""
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization

        try:
            crl = (x509.load_pem_x509_crl(data) if data.lstrip().startswith(b"-----")
                   else x509.load_der_x509_crl(data))
            number = crl.extensions.get_extension_for_class(x509.CRLNumber).value.crl_number
        except (ValueError, TypeError, x509.ExtensionNotFound) as e:
            raise IdentityError(f"Expected a CRL with a CRL number, got: {e}") from None
        if number <= self.crl_number:
            return None
        ca_key: Any = self._ca.public_key()
        if crl.issuer != self._ca.subject or not crl.is_signature_valid(ca_key):
            raise IdentityError("Expected a CRL signed by the fleet CA")
        nxt = crl.next_update_utc
        if nxt is not None and nxt < dt.datetime.fromtimestamp(self.clock(), dt.UTC):
            raise IdentityError(f"Expected a current CRL, got one that expired {nxt:%Y-%m-%d %H:%M}")
        serials = frozenset(r.serial_number for r in crl)
        with self._lock:
            newly = serials - self.revoked_serials
            self.revoked_serials = serials
            self.crl_number = number
            self.crl_der = crl.public_bytes(serialization.Encoding.DER)
            gone = sorted({m.cn for m in self._certs.values() if m.serial in newly})
        return gone


def allowed(kind: str, ident: str, m: Member) -> bool:
    """Whether member `m` may sign a message on a key `<kind>/<ident>`."""
    role = SIGNED_KINDS.get(kind)
    if role is None or m.role != role:
        return False
    return role != "uav" or m.cn == ident


class Opener:
    """How a tool reads fleet payloads: under TLS each envelope is checked and its body
    returned (None when refused); without TLS payloads are plain."""

    def __init__(self, keys: Keys, verifier: Verifier | None = None) -> None:
        self.keys, self.verifier = keys, verifier
        # ids whose envelopes named a certificate we lack: ask `cert/<id>` (learn())
        self.wanted: set[str] = set()

    @classmethod
    def of(cls, keys: Keys, ca: str | None) -> Opener:
        """An opener checking against the CA file `ca`, or a plain one when None."""
        return cls(keys, None if ca is None else Verifier.load(ca, keys))

    def open(self, key: str, data: bytes, reply: bool = False) -> bytes | None:
        kind, ident = self.keys.split(key)
        if self.verifier is None or kind not in SIGNED_KINDS:
            return data
        before = self.verifier.refused.unknown_signer
        opened = self.verifier.open(key, data, reply)
        if opened is None and self.verifier.refused.unknown_signer > before:
            self.wanted.add(ident)
        return None if opened is None else opened.body

    def learn(self, ident: str, der: bytes) -> bool:
        """Take the certificate a `cert/<ident>` query returned (True: a member of the CA)."""
        self.wanted.discard(ident)
        return self.verifier is not None and self.verifier.learn(der) is not None


class Sealer:
    """How a tool writes fleet payloads: signed (with our certificate) under TLS, plain
    without."""

    def __init__(self, keys: Keys, signer: Signer | None = None) -> None:
        self.keys, self.signer = keys, signer

    @classmethod
    def of(cls, keys: Keys, cert: str | None, key: str | None) -> Sealer:
        if cert is None or key is None:
            return cls(keys)
        return cls(keys, Signer(Identity.load(cert, key)))

    def seal(self, key: str, body: bytes) -> bytes:
        if self.signer is None or self.keys.split(key)[0] not in SIGNED_KINDS:
            return body
        return self.signer.seal(key, body, with_cert=True)
