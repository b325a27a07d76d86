"""`uav-ctl`'s side of the wire: one zenoh CLIENT session per `--connect` endpoint.

A client links to the one agent it dials and routes for no one, so the operator's tool never
bridges a partition (as sim_harness/observer.py). One session per endpoint, not one session
for all: with TLS each agent's ACL lets it forward only what it may send itself (its own
status, token and plan replies), so a UAV is heard, and a command reaches it, only through a
session linked to it. Without TLS one endpoint is enough: that agent routes the fleet's
keys to us. Callbacks only enqueue (DESIGN.md 8); `pump` decodes on the caller's thread.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from agent.ctl.core import Seen
from agent.identity import Opener, Sealer
from agent.zenoh_transport import (
    SessionError,
    SessionSpec,
    TlsSpec,
    ZError,
    close_within,
    open_session,
    payload_bytes,
)
from shared_state.keys import Keys
from shared_state.links import OpsCommand
from shared_state.merge import merge_all
from shared_state.messages import PlanMsg, StateReply, Status
from shared_state.model import FleetState
from shared_state.wire import DecodeError, decode, encode

M = TypeVar("M", PlanMsg, StateReply)

CLOSE_DEADLINE_S = 1.0  # a client just cut off can block in close(): exit anyway (zenoh#2675)
QUERY_TIMEOUT_S = 2.0


class _Undeclared:
    """Closing it undeclares zenoh entities (subscribers, liveliness subscribers)."""

    def __init__(self, entities: list[Any]) -> None:
        self.entities = entities

    def close(self) -> None:
        for e in self.entities:
            with contextlib.suppress(ZError):
                e.undeclare()


class Link:
    """Client sessions to the given endpoints; what they hear accumulates in `seen`."""

    def __init__(self, fleet: str, endpoints: Sequence[str], tls: TlsSpec | None = None,
                 clock: Any = time.monotonic) -> None:
        self.keys = Keys(fleet)
        self.clock = clock
        self.inbox: queue.SimpleQueue[tuple[float, str, int, Any]] = queue.SimpleQueue()
        self.seen = Seen()
        self.sessions: list[Any] = []
        self.unreachable: list[str] = []  # endpoints no session could be opened to
        self.bad = 0  # payloads that failed to decode (or spoke for another UAV)
        # under TLS every UAV's payload is a signed envelope (agent.identity), checked here
        # as an agent checks it (a copy heard through a second session is a replay: dropped)
        self.opener = Opener.of(self.keys, tls.ca if tls is not None else None)
        self._crl: bytes | None = None
        self.sealer = Sealer.of(self.keys, tls.cert if tls is not None else None,
                                tls.key if tls is not None else None)
        self._tokens: list[set[str]] = []  # per session: a UAV is live if any session says so
        self._entities: list[Any] = []
        self._closed: bool | None = None
        for ep in endpoints:
            try:
                s = open_session(SessionSpec(connect=(ep,), mode="client", gossip=False, tls=tls))
            except SessionError:
                self.unreachable.append(ep)
                continue
            try:
                self._add(s)
            except ZError:  # declared nothing usable on it: as good as unreachable
                close_within([s], CLOSE_DEADLINE_S)
                self.unreachable.append(ep)
        self._sync_tokens()

    def _add(self, s: Any) -> None:
        i = len(self.sessions)
        put = self.inbox.put
        status = s.declare_subscriber(
            self.keys.any("status"), lambda smp: put((self.clock(), "status", i, smp)))
        alive = s.liveliness().declare_subscriber(
            self.keys.any("alive"), lambda smp: put((self.clock(), "alive", i, smp)),
            history=True)
        self.sessions.append(s)
        self._tokens.append(set())
        self._entities += [status, alive]

    def _sync_tokens(self, timeout_s: float = QUERY_TIMEOUT_S) -> None:
        """Ask each session for the tokens present now (all sessions at once), so that "every
        live UAV has reported" is never judged on a half-delivered token history."""
        pending = []
        for i, s in enumerate(self.sessions):
            with contextlib.suppress(ZError):
                pending.append((i, s.liveliness().get(self.keys.any("alive"), timeout=timeout_s)))
        for i, replies in pending:
            for r in replies:
                if r.ok is not None:
                    kind, ident = self.keys.split(str(r.ok.key_expr))
                    if kind == "alive" and ident:
                        self._tokens[i].add(ident)
        self.seen.tokens = set().union(*self._tokens)

    # --- what we hear --------------------------------------------------------------------
    def pump(self, timeout_s: float = 0.0) -> int:
        """Handle every queued sample (waiting up to `timeout_s` for the first); how many."""
        n = 0
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
            while True:
                self._handle(*item)
                n += 1
                item = self.inbox.get_nowait()
        except queue.Empty:
            self._fetch_certs()
            return n

    def _fetch_certs(self) -> None:
        """Ask `cert/<id>` of every UAV whose status named a certificate we lack (a status
        carries its certificate only now and then)."""
        wanted = sorted(self.opener.wanted)
        self.opener.wanted.clear()
        for ident in wanted:
            for s in self.sessions:
                with contextlib.suppress(ZError):
                    for r in s.get(self.keys.of("cert", ident), timeout=QUERY_TIMEOUT_S):
                        if r.ok is not None:
                            self.opener.learn(ident, payload_bytes(r.ok.payload))

    def _handle(self, t: float, part: str, i: int, smp: Any) -> None:
        kind, ident = self.keys.split(str(smp.key_expr))
        if part == "alive":
            if kind != "alive" or not ident:
                return
            if str(smp.kind).endswith("PUT"):
                self._tokens[i].add(ident)
            else:
                self._tokens[i].discard(ident)
            self.seen.tokens = set().union(*self._tokens)
            return
        body = self.opener.open(str(smp.key_expr), payload_bytes(smp.payload))
        if body is None:
            return
        try:
            st = decode(body, Status)
        except DecodeError:
            self.bad += 1
            return
        if st.uav != ident:  # a status travels on its sender's key (agents drop it too)
            self.bad += 1
            return
        self.seen.heard(t, st)

    def fetch_plans(self) -> None:
        """Fetch the contents of every plan a status names and we lack (the plan queryables)."""
        want = self.seen.wanted_digests()
        if not want:
            return
        for _, pm in self.plans():
            if pm.plan.digest in want:
                self.seen.plans[pm.plan.digest] = pm.plan

    def plans(self, timeout_s: float = QUERY_TIMEOUT_S) -> list[tuple[str, PlanMsg]]:
        """(uav, its adopted plan) from `plan/*` through every session, asked all at once."""
        out = dict(self._answers("plan", PlanMsg, lambda pm: pm.proposer, timeout_s))
        return sorted(out.items())

    def state(self, timeout_s: float = QUERY_TIMEOUT_S) -> FleetState | None:
        """The union (the CRDT join) of the full replicated state of every UAV that answers
        `state/*` through any session (sensor positions, removals); None if none answered."""
        got = [sr.state for _, sr in
               self._answers("state", StateReply, lambda sr: sr.sender, timeout_s)]
        return merge_all(got) if got else None

    def _answers(self, part: str, kind: type[M], speaker: Callable[[M], str],
                 timeout_s: float) -> list[tuple[str, M]]:
        """(uav, reply) to `<part>/*` through every session at once; a reply that does not
        decode as `kind` or speaks for another UAV than its key's is counted and dropped."""
        pending = []
        for s in self.sessions:
            with contextlib.suppress(ZError):
                pending.append(s.get(self.keys.any(part), timeout=timeout_s))
        out: list[tuple[str, M]] = []
        for replies in pending:
            for r in replies:
                if r.ok is None:
                    continue
                key = str(r.ok.key_expr)
                ident = self.keys.split(key)[1]
                body = self.opener.open(key, payload_bytes(r.ok.payload), reply=True)
                if body is None:
                    continue
                try:
                    msg = decode(body, kind)
                except DecodeError:
                    self.bad += 1
                    continue
                if speaker(msg) != ident:
                    self.bad += 1
                    continue
                out.append((ident, msg))
        return out

    # --- what we say ---------------------------------------------------------------------
    def send(self, cmd: OpsCommand, tls: bool) -> int:
        """Put `cmd` on `ops/<op>`: through one session, whose agent routes it to the others,
        or with TLS through every session (an agent forwards no operator put: its ACL keys
        on the sender's certificate). Agents drop a repeat of an op id, so extra copies are
        harmless. The number of sessions it was put through."""
        key = self.keys.of("ops", cmd.op)
        payload = self.sealer.seal(key, encode(cmd))
        targets = self.sessions if tls else self.sessions[:1]
        sent = 0
        for s in targets:
            try:
                s.put(key, payload)
                sent += 1
            except ZError:
                continue
        return sent

    # --- revocation ----------------------------------------------------------------------
    def take_crl(self, data: bytes) -> list[str]:
        """Check a CRL against the fleet CA and apply it to what we read (ValueError if it
        is not the CA's): statuses of revoked members are dropped from now on."""
        v = self.opener.verifier
        if v is None:
            raise ValueError("no TLS: nothing to revoke")
        gone = v.apply_crl(data)
        self._crl = v.crl_der
        for cn in gone or []:
            self.seen.statuses.pop(cn, None)
        return gone or []

    @property
    def revoked_cns(self) -> list[str]:
        """The members whose certificates we have seen and the CRL revokes."""
        v = self.opener.verifier
        if v is None:
            return []
        return sorted({m.cn for m in v.members() if v.is_revoked(m)})

    @property
    def crl_number(self) -> int:
        v = self.opener.verifier
        return -1 if v is None else v.crl_number

    def publish_crl(self) -> int:
        """Put the CRL we hold on `crl/<id>` through every session; how many took it."""
        from shared_state.keys import CRL_ID

        if self._crl is None:
            return 0
        sent = 0
        for s in self.sessions:
            try:
                s.put(self.keys.of("crl", CRL_ID), self._crl)
                sent += 1
            except ZError:
                continue
        return sent

    def close(self) -> bool:
        """Undeclare everything and close the sessions, bounded (True: all closed in time).

        The undeclares run on the bounded closing thread too, as the agent's do: one can
        wait on a subscriber callback still in flight, and nothing after the command may
        hold its exit past the deadline."""
        if self._closed is not None:
            return self._closed
        entities, self._entities = list(reversed(self._entities)), []
        self._closed = close_within([_Undeclared(entities), *self.sessions], CLOSE_DEADLINE_S)
        return self._closed

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
