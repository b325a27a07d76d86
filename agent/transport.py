"""The one seam to the network: a Transport protocol, an in-memory fake and a fault filter."""

from __future__ import annotations

import random
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol


@dataclass(frozen=True, slots=True)
class SampleIn:
    """A put received on a subscribed key; `proof`, for a signed gossip, is its envelope
    with the signer's certificate (what a state reply passes on as a witness)."""

    key: str
    payload: bytes
    proof: bytes | None = None


@dataclass(frozen=True, slots=True)
class TokenIn:
    """A liveliness token appeared (alive) or vanished (not alive) on `key`."""

    key: str
    alive: bool


@dataclass(frozen=True, slots=True)
class QueryIn:
    """A query reached one of our queryables; answer it with `Transport.reply(handle, ...)`."""

    key: str
    payload: bytes | None
    parameters: str
    handle: object


@dataclass(frozen=True, slots=True)
class ReplyIn:
    """One reply (or, with `payload` None, the end of the replies) to our query `tag`."""

    tag: int
    key: str
    payload: bytes | None
    done: bool = False


Inbound = SampleIn | TokenIn | QueryIn | ReplyIn
Deliver = Callable[[Inbound], None]


class Transport(Protocol):
    """What the agent needs from the network; every method is called from one worker thread."""

    def subscribe(self, keyexpr: str) -> None:
        """Deliver a SampleIn for every put matching `keyexpr` (our own puts included)."""

    def subscribe_tokens(self, keyexpr: str) -> None:
        """Deliver TokenIn for tokens matching `keyexpr`: those present now, then changes."""

    def declare_queryable(self, keyexpr: str) -> None:
        """Deliver a QueryIn for every query reaching `keyexpr`; answer it with reply()."""

    def declare_token(self, key: str) -> None:
        """Hold one liveliness token on `key` until undeclared, closed or crashed."""

    def undeclare_token(self) -> None:
        """Drop our token: peers see it vanish at once (a graceful leave)."""

    def put(self, key: str, payload: bytes, *, block: bool = False, urgent: bool = False) -> None:
        """Publish `payload` on `key`; `block` waits for queue space instead of dropping;
        `urgent` goes ahead of other traffic (heartbeats: a UAV must never look dead)."""

    def query(self, selector: str, payload: bytes | None, tag: int, timeout_s: float) -> None:
        """Query `selector`; replies come as ReplyIn(tag, ...), then one with done=True."""

    def reply(self, handle: object, key: str, payload: bytes | None) -> None:
        """Answer the query `handle` (None: finish it without an answer)."""

    def close(self) -> None:
        """Undeclare everything and close (may block: callers bound it)."""


def key_matches(keyexpr: str, key: str) -> bool:
    """Zenoh key-expression matching for the forms the agent uses: `*` one chunk, `**` any."""
    pat, ks = keyexpr.split("/"), key.split("/")

    def go(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(ks)
        if pat[i] == "**":
            return any(go(i + 1, jj) for jj in range(j, len(ks) + 1))
        if j == len(ks):
            return False
        return (pat[i] == "*" or pat[i] == ks[j]) and go(i + 1, j + 1)

    return go(0, 0)


class MemoryNetwork:
    """In-process peers; a partition is data: the set of node pairs that cannot talk."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.nodes: dict[str, MemoryTransport] = {}
        self.blocked: set[frozenset[str]] = set()

    def connect(self, name: str, deliver: Deliver) -> MemoryTransport:
        """A new transport named `name` on this network."""
        t = MemoryTransport(self, name, deliver)
        with self._lock:
            if name in self.nodes:
                raise ValueError(f"Expected a new node name, got {name!r} twice")
            self.nodes[name] = t
        return t

    def can_talk(self, a: str, b: str) -> bool:
        """Whether the link between `a` and `b` is up."""
        return a == b or frozenset((a, b)) not in self.blocked

    def _peers(self, of: str) -> list[MemoryTransport]:
        with self._lock:
            return [self.nodes[n] for n in sorted(self.nodes) if self.can_talk(of, n)]

    def partition(self, side_a: set[str], side_b: set[str]) -> None:
        """Cut every link between the two sides: each side sees the other's tokens vanish."""
        for a in sorted(side_a):
            for b in sorted(side_b):
                if a != b and self.can_talk(a, b):
                    self._token_flip(a, b, alive=False)
                    self.blocked.add(frozenset((a, b)))

    def heal(self) -> None:
        """Restore every link: tokens reappear on both sides."""
        pairs = sorted(tuple(sorted(p)) for p in self.blocked)
        self.blocked.clear()
        for a, b in pairs:
            self._token_flip(a, b, alive=True)

    def _token_flip(self, a: str, b: str, *, alive: bool) -> None:
        ta, tb = self.nodes.get(a), self.nodes.get(b)
        if ta is None or tb is None:
            return
        for src, dst in ((ta, tb), (tb, ta)):
            if src.token is not None:
                dst.token_event(src.token, alive)

    def remove(self, name: str) -> None:
        """The node crashed or closed: its token vanishes at every peer."""
        with self._lock:
            t = self.nodes.pop(name, None)
        if t is not None and t.token is not None:
            for peer in self._peers(name):
                peer.token_event(t.token, False)


class MemoryTransport:
    """A Transport over a MemoryNetwork: synchronous delivery into each peer's `deliver`."""

    def __init__(self, net: MemoryNetwork, name: str, deliver: Deliver) -> None:
        self.net, self.name, self.deliver = net, name, deliver
        self.subs: list[str] = []
        self.token_subs: list[str] = []
        self.queryables: list[str] = []
        self.token: str | None = None
        self.closed = False
        self.sent = 0
        self.open_queries: dict[int, tuple[str, int]] = {}  # tag -> (key, answers to come)

    def token_event(self, key: str, alive: bool) -> None:
        if any(key_matches(k, key) for k in self.token_subs):
            self.deliver(TokenIn(key, alive))

    def subscribe(self, keyexpr: str) -> None:
        self.subs.append(keyexpr)

    def subscribe_tokens(self, keyexpr: str) -> None:
        self.token_subs.append(keyexpr)
        # history: every token already present, like zenoh's `history=True`
        for peer in self.net._peers(self.name):
            if peer.token is not None and key_matches(keyexpr, peer.token):
                self.deliver(TokenIn(peer.token, True))

    def declare_queryable(self, keyexpr: str) -> None:
        self.queryables.append(keyexpr)

    def declare_token(self, key: str) -> None:
        self.token = key
        for peer in self.net._peers(self.name):
            if peer is not self:
                peer.token_event(key, True)

    def undeclare_token(self) -> None:
        if self.token is not None:
            key, self.token = self.token, None
            for peer in self.net._peers(self.name):
                if peer is not self:
                    peer.token_event(key, False)

    def put(self, key: str, payload: bytes, *, block: bool = False, urgent: bool = False) -> None:
        if self.closed:
            return
        self.sent += 1
        for peer in self.net._peers(self.name):
            if not peer.closed and any(key_matches(k, key) for k in peer.subs):
                peer.deliver(SampleIn(key, payload))

    def query(self, selector: str, payload: bytes | None, tag: int, timeout_s: float) -> None:
        key, _, params = selector.partition("?")
        self.sent += 1
        reached = [peer for peer in self.net._peers(self.name) if not peer.closed
                   and any(key_matches(key, qk) or key_matches(qk, key) for qk in peer.queryables)]
        if not reached:
            self.deliver(ReplyIn(tag, key, None, done=True))
            return
        # like zenoh, the end of replies comes once every queryable reached has finished
        self.open_queries[tag] = (key, len(reached))
        for peer in reached:
            peer.deliver(QueryIn(key, payload, params, (self, tag)))

    def _finished(self, tag: int) -> None:
        key, left = self.open_queries.pop(tag, ("", 0))
        if left > 1:
            self.open_queries[tag] = (key, left - 1)
        elif left == 1:
            self.deliver(ReplyIn(tag, key, None, done=True))

    def reply(self, handle: object, key: str, payload: bytes | None) -> None:
        if not isinstance(handle, tuple):
            return
        asker, tag = handle
        if not isinstance(asker, MemoryTransport):
            return
        if payload is not None and self.net.can_talk(self.name, asker.name):
            asker.deliver(ReplyIn(tag, key, payload))
        asker._finished(tag)

    def close(self) -> None:
        self.closed = True
        self.net.remove(self.name)


@dataclass
class FaultFilter:
    """Seeded in-agent faults (`--sim-control`): loss, delay and blocked peers (partitions)."""

    seed: int = 0
    loss: float = 0.0
    delay_s: float = 0.0
    blocked: frozenset[str] = frozenset()
    rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        self.rng.seed(self.seed)

    def drops(self) -> bool:
        """Whether the next message is lost (seeded, so a run can be replayed)."""
        return self.loss > 0 and self.rng.random() < self.loss


class Forwarding:
    """A Transport that hands every call to `inner`: the base of the wrappers below, which
    override only what they change."""

    inner: Transport

    def subscribe(self, keyexpr: str) -> None:
        self.inner.subscribe(keyexpr)

    def subscribe_tokens(self, keyexpr: str) -> None:
        self.inner.subscribe_tokens(keyexpr)

    def declare_queryable(self, keyexpr: str) -> None:
        self.inner.declare_queryable(keyexpr)

    def declare_token(self, key: str) -> None:
        self.inner.declare_token(key)

    def undeclare_token(self) -> None:
        self.inner.undeclare_token()

    def put(self, key: str, payload: bytes, *, block: bool = False, urgent: bool = False) -> None:
        self.inner.put(key, payload, block=block, urgent=urgent)

    def query(self, selector: str, payload: bytes | None, tag: int, timeout_s: float) -> None:
        self.inner.query(selector, payload, tag, timeout_s)

    def reply(self, handle: object, key: str, payload: bytes | None) -> None:
        self.inner.reply(handle, key, payload)

    def close(self) -> None:
        self.inner.close()


class FilteredTransport(Forwarding):
    """A Transport wrapper that applies a FaultFilter to peers identified by `peer_of(key)`."""

    def __init__(self, inner: Transport, peer_of: Callable[[str], str | None],
                 schedule: Callable[[float, Callable[[], None]], None]) -> None:
        self.inner, self.peer_of, self.schedule = inner, peer_of, schedule
        self.filter = FaultFilter()
        self.deliver: Deliver | None = None
        self.tokens: dict[str, str] = {}  # peer -> token key currently present (unfiltered)

    def wrap(self, deliver: Deliver) -> Deliver:
        """The inbound side: what the inner transport delivers goes through the filter first."""
        self.deliver = deliver

        def filtered(item: Inbound) -> None:
            peer = self.peer_of(item.key)
            if isinstance(item, TokenIn) and peer is not None:
                if item.alive:
                    self.tokens[peer] = item.key
                else:
                    self.tokens.pop(peer, None)
                if peer in self.filter.blocked:
                    return  # already reported gone when it was blocked
                deliver(item)
                return
            if peer is not None and peer in self.filter.blocked:
                return
            if isinstance(item, SampleIn) and self.filter.drops():
                return
            if isinstance(item, SampleIn) and self.filter.delay_s > 0:
                self.schedule(self.filter.delay_s, lambda: deliver(item))
                return
            deliver(item)

        return filtered

    def set_filter(self, new: FaultFilter) -> None:
        """Apply new faults: newly blocked peers vanish, unblocked ones reappear."""
        old = self.filter.blocked
        self.filter = new
        if self.deliver is None:
            return
        for peer in sorted(new.blocked - old):
            if peer in self.tokens:
                self.deliver(TokenIn(self.tokens[peer], False))
        for peer in sorted(old - new.blocked):
            if peer in self.tokens:
                self.deliver(TokenIn(self.tokens[peer], True))

    def _out_blocked(self, key: str) -> bool:
        peer = self.peer_of(key)
        return peer is not None and peer in self.filter.blocked

    # SimControl faults apply to incoming messages (PROTOCOL 4.9): our puts go out, and
    # blocked peers drop them on their side (a partition filters both ends)

    def query(self, selector: str, payload: bytes | None, tag: int, timeout_s: float) -> None:
        if self._out_blocked(selector.partition("?")[0]):
            if self.deliver is not None:
                self.deliver(ReplyIn(tag, selector, None, done=True))
            return
        self.inner.query(selector, payload, tag, timeout_s)
