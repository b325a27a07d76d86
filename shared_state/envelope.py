"""The signed envelope every fleet message travels in under TLS (docs/PROTOCOL.md 10.1).

A msgpack array `[1, body, kid, seq, sig, cert]`:
- `body`: the message's own payload (shared_state.wire), unchanged;
- `kid`: the signer's key id, the first 8 bytes of SHA-256 over its certificate (DER);
- `seq`: the signer's counter (microseconds since the epoch at its start, then +1 per
  message), strictly rising per key expression: a replayed message is refused;
- `sig`: the signature over `signed_bytes(key, seq, body)` with the certificate's key;
- `cert`: the signer's certificate (DER) or nil: carried by the first and every few
  statuses and by rare messages, so that a receiver learns each signer's certificate
  without a round trip.

The signature covers the key expression and whether it is a put or a reply, so a message
signed for `status/uav-3` of one fleet cannot be replayed on another key or fleet, nor a
query's reply be put again as if just sent. This module only encodes and decodes
(pure); signing and checking are agent.identity's.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack

from shared_state.wire import MAX_PAYLOAD, DecodeError

VERSION = 1
KID_BYTES = 8
MAX_SIG = 512  # Ed25519: 64, ECDSA P-256: <= 72, RSA-4096: 512
MAX_CERT = 4096
MAX_SEQ = 2**63 - 1
MAX_BYTES = MAX_PAYLOAD + MAX_SIG + MAX_CERT + 64
DOMAIN = b"uavfleet-signed/1\x00"  # a put
REPLY_DOMAIN = b"uavfleet-reply/1\x00"  # a reply: never taken for a put, nor a put for one


@dataclass(frozen=True, slots=True)
class Envelope:
    """A signed message: its body, who signed it (kid, cert), its sequence and signature."""

    body: bytes
    kid: bytes
    seq: int
    sig: bytes
    cert: bytes | None = None

    def __post_init__(self) -> None:
        if len(self.kid) != KID_BYTES:
            raise ValueError(f"Expected a {KID_BYTES}-byte key id, got {len(self.kid)} bytes")
        if not 0 <= self.seq <= MAX_SEQ:
            raise ValueError(f"Expected 0 <= seq <= {MAX_SEQ}, got {self.seq}")
        if not 1 <= len(self.sig) <= MAX_SIG:
            raise ValueError(f"Expected a signature of 1..{MAX_SIG} bytes, got {len(self.sig)}")
        if self.cert is not None and not 1 <= len(self.cert) <= MAX_CERT:
            raise ValueError(f"Expected a certificate of 1..{MAX_CERT} bytes, got {len(self.cert)}")
        if len(self.body) > MAX_PAYLOAD:
            raise ValueError(f"Expected a body <= {MAX_PAYLOAD} bytes, got {len(self.body)}")


def signed_bytes(key: str, seq: int, body: bytes, reply: bool = False) -> bytes:
    """What the signature covers: a domain tag (put or reply), the key expression, the
    sequence, the body."""
    k = key.encode("utf-8")
    return b"".join((REPLY_DOMAIN if reply else DOMAIN, len(k).to_bytes(2, "big"), k,
                     seq.to_bytes(8, "big"), body))


def encode(env: Envelope) -> bytes:
    """The envelope's msgpack bytes."""
    data: bytes = msgpack.packb([VERSION, env.body, env.kid, env.seq, env.sig, env.cert],
                                use_bin_type=True)
    return data


def decode(data: bytes) -> Envelope:
    """An envelope from `data`; raises only DecodeError (size checked before unpacking)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DecodeError(f"Expected bytes, got {type(data).__name__}")
    if len(data) > MAX_BYTES:
        raise DecodeError(f"Expected an envelope <= {MAX_BYTES} bytes, got {len(data)}")
    try:
        # arrays only one level deep: no nesting to exhaust, no maps, bins stay bytes
        obj = msgpack.unpackb(data, raw=True, use_list=True, max_ext_len=0, max_map_len=0,
                              max_array_len=6)
    except (ValueError, TypeError, OverflowError, msgpack.UnpackException) as e:
        raise DecodeError(f"Expected a msgpack envelope, got {type(e).__name__}: {e}") from None
    if not isinstance(obj, list) or len(obj) != 6:
        raise DecodeError("Expected an envelope [1, body, kid, seq, sig, cert]")
    v, body, kid, seq, sig, cert = obj
    if isinstance(v, bool) or v != VERSION:
        raise DecodeError(f"Expected envelope version {VERSION}, got {v!r:.40}")
    if not (isinstance(body, bytes) and isinstance(kid, bytes) and isinstance(sig, bytes)
            and (cert is None or isinstance(cert, bytes))):
        raise DecodeError("Expected an envelope of bytes body, kid, sig and cert (or nil)")
    if isinstance(seq, bool) or not isinstance(seq, int):
        raise DecodeError("Expected an integer envelope seq")
    try:
        return Envelope(body, kid, seq, sig, cert)
    except ValueError as e:
        raise DecodeError(f"Invalid envelope: {e}") from None
