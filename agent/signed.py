"""A Transport that signs what it sends and checks what it receives (agent.identity).

Wraps the zenoh transport under TLS. Outbound, every put and reply on a signed kind
(status, gossip, plan, state, ops) is sealed; statuses carry our certificate for the first
few seconds, every few beats after, and right after a peer's token appears (so a joiner or a
healed side learns it at once); plans and replies always carry it. Inbound, every sample and
reply of a signed kind is opened by `check` (the runtime calls it between its rate gates)
and handed on with its plain body (a gossip also with its proof, which state replies pass
on so a joiner learns a dead UAV's row: `open_witness`), or counted and dropped; CRLs pass
through for the runtime to apply. A revoked member's tokens are
dropped, and `revoke_ids` reports it gone to the node at once.
"""

from __future__ import annotations

import threading

from agent.identity import SIGNED_KINDS, Signer, Verifier
from agent.transport import (
    Forwarding,
    Inbound,
    QueryIn,
    ReplyIn,
    SampleIn,
    TokenIn,
    Transport,
)
from shared_state.keys import Keys

CERT_FIRST = 10  # statuses that carry our certificate after start
CERT_EVERY = 8  # then one status in this many carries it


class SignedTransport(Forwarding):
    """Signs outbound payloads of the signed kinds and verifies inbound ones."""

    def __init__(self, signer: Signer, verifier: Verifier, keys: Keys) -> None:
        self.signer, self.verifier, self.keys = signer, verifier, keys
        self._statuses = 0
        self._urgent = threading.Lock()
        self._greet = threading.Event()  # a peer appeared: our next status carries the cert
        self.revoked_ids: set[str] = set()  # CNs whose certificates the CRL revoked

    def bind(self, inner: Transport) -> None:
        """The transport underneath (made after us: it delivers to the runtime, which calls
        `check`)."""
        self.inner = inner

    # ---- inbound -------------------------------------------------------------------

    def check(self, item: Inbound) -> Inbound | None:
        """`item` with a verified body, or None when it is refused."""
        if isinstance(item, TokenIn):
            kind, ident = self.keys.split(item.key)
            if kind == "alive" and ident in self.revoked_ids:
                return None
            if item.alive:
                self._greet.set()
            return item
        if isinstance(item, QueryIn):
            return item  # queries are reads; what we answer is signed
        kind, _ = self.keys.split(item.key)
        if kind not in SIGNED_KINDS or item.payload is None:
            return item
        opened = self.verifier.open(item.key, item.payload, isinstance(item, ReplyIn))
        if opened is None:
            return None
        if isinstance(item, SampleIn):
            return SampleIn(item.key, opened.body, opened.witness() if kind == "gossip" else None)
        return ReplyIn(item.tag, item.key, opened.body, item.done)

    def open_witness(self, uav: str, proof: bytes) -> bytes | None:
        """The body of `uav`'s own gossip `proof` passed on by another (a state reply's
        witness), or None (counted as the verifier's refusals): signed by `uav`'s certificate
        (carried), which the CA signed, not revoked, not expired."""
        opened = self.verifier.open(self.keys.of("gossip", uav), proof, witness=True)
        return None if opened is None else opened.body

    def revoke_ids(self, ids: list[str]) -> list[str]:
        """Mark `ids` revoked: their tokens are dropped from now on; the ones not already
        revoked, for the caller to report lost."""
        new = sorted(set(ids) - self.revoked_ids)
        self.revoked_ids.update(new)
        return new

    # ---- outbound ------------------------------------------------------------------

    def _seal(self, key: str, payload: bytes, reply: bool = False) -> bytes:
        kind, _ = self.keys.split(key)
        if kind not in SIGNED_KINDS:
            return payload
        with_cert = True
        if kind == "gossip":
            with_cert = False
        elif kind == "status":
            self._statuses += 1
            with_cert = (self._statuses <= CERT_FIRST or self._statuses % CERT_EVERY == 0
                         or self._greet.is_set())
            self._greet.clear()
        return self.signer.seal(key, payload, with_cert, reply)

    def put(self, key: str, payload: bytes, *, block: bool = False, urgent: bool = False) -> None:
        if urgent:  # statuses go out from the loop and the watchdog: keep seq in send order
            with self._urgent:
                self.inner.put(key, self._seal(key, payload), block=block, urgent=urgent)
            return
        self.inner.put(key, self._seal(key, payload), block=block, urgent=urgent)

    def reply(self, handle: object, key: str, payload: bytes | None) -> None:
        self.inner.reply(handle, key,
                         None if payload is None else self._seal(key, payload, reply=True))
