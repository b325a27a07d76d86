"""One contract for both transports (memory fake and zenoh), plus the fake's partitions."""

from __future__ import annotations

import queue
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from agent.transport import (
    FaultFilter,
    FilteredTransport,
    Inbound,
    MemoryNetwork,
    QueryIn,
    ReplyIn,
    SampleIn,
    TokenIn,
    Transport,
    key_matches,
)
from sim_harness.spawn import free_port
from tests.conftest import wait_until


@dataclass
class End:
    transport: Transport
    inbox: queue.SimpleQueue[Inbound]
    seen: list[Inbound]

    def pump(self) -> list[Inbound]:
        while True:
            try:
                self.seen.append(self.inbox.get_nowait())
            except queue.Empty:
                return self.seen


def _end(make: Any) -> End:
    q: queue.SimpleQueue[Inbound] = queue.SimpleQueue()
    return End(make(q.put), q, [])


@pytest.fixture(params=["memory", "zenoh"])
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[End, End]]:
    if request.param == "memory":
        net = MemoryNetwork()
        a = _end(lambda d: net.connect("a", d))
        b = _end(lambda d: net.connect("b", d))
        yield a, b
        return
    from agent.zenoh_transport import SessionSpec, ZenohTransport, open_session

    port = free_port()
    sa = open_session(SessionSpec(listen=(f"tcp/127.0.0.1:{port}",), index=1))
    sb = open_session(SessionSpec(connect=(f"tcp/127.0.0.1:{port}",), index=2))
    a = _end(lambda d: ZenohTransport(sa, d))
    b = _end(lambda d: ZenohTransport(sb, d))
    try:
        yield a, b
    finally:
        for e in (b, a):
            e.transport.close()


def test_put_reaches_a_matching_subscriber_only(pair: tuple[End, End]) -> None:
    a, b = pair
    b.transport.subscribe("uavfleet/f/status/*")

    def sent() -> bool:
        a.transport.put("uavfleet/f/status/a", b"hello")
        a.transport.put("uavfleet/f/other/a", b"no")
        return any(isinstance(i, SampleIn) for i in b.pump())

    wait_until(sent, 10.0, "a subscribed put to arrive")
    got = [i for i in b.seen if isinstance(i, SampleIn)]
    assert {i.key for i in got} == {"uavfleet/f/status/a"} and got[0].payload == b"hello"


def test_tokens_have_history_and_vanish_when_undeclared(pair: tuple[End, End]) -> None:
    a, b = pair
    a.transport.declare_token("uavfleet/f/alive/a")
    b.transport.subscribe_tokens("uavfleet/f/alive/*")

    def has(alive: bool) -> bool:
        return TokenIn("uavfleet/f/alive/a", alive) in b.pump()

    wait_until(lambda: has(True), 10.0, "the token (history) at b")
    a.transport.undeclare_token()
    wait_until(lambda: has(False), 10.0, "the token's deletion at b")


def test_query_reply_and_end_of_replies(pair: tuple[End, End]) -> None:
    a, b = pair
    b.transport.declare_queryable("uavfleet/f/plan/b")
    asked: list[int] = []

    def replies(tag: int) -> list[ReplyIn]:
        for q in [i for i in b.pump() if isinstance(i, QueryIn)]:  # b's worker answers
            b.seen.remove(q)
            assert q.payload == b"ask"
            b.transport.reply(q.handle, "uavfleet/f/plan/b", b"answer")
        return [i for i in a.pump() if isinstance(i, ReplyIn) and i.tag == tag]

    def answered() -> bool:
        # ask again only once the last query has ended without an answer: the first query
        # right after opening a session can miss replies (docs/zenoh-notes.md 7)
        if not asked or any(r.done for r in replies(asked[-1])):
            asked.append(len(asked) + 1)
            a.transport.query("uavfleet/f/plan/*", b"ask", asked[-1], 2.0)
        return any(r.payload == b"answer" for t in asked for r in replies(t))

    wait_until(answered, 20.0, "a reply to a query")
    tag = next(t for t in asked if any(r.payload == b"answer" for r in replies(t)))
    wait_until(lambda: any(r.done for r in replies(tag)), 5.0, "the end of replies")


def test_key_expressions() -> None:
    assert key_matches("a/*/c", "a/b/c") and not key_matches("a/*/c", "a/b/d/c")
    assert key_matches("a/**", "a/b/d/c") and key_matches("a/**", "a")
    assert not key_matches("a/b", "a/b/c")


def test_memory_partition_cuts_and_heal_restores() -> None:
    net = MemoryNetwork()
    ends = {n: _end(lambda d, n=n: net.connect(n, d)) for n in ("a", "b", "c")}
    for n, e in ends.items():
        e.transport.subscribe("k/*")
        e.transport.subscribe_tokens("alive/*")
        e.transport.declare_token(f"alive/{n}")
    net.partition({"a"}, {"b", "c"})
    assert TokenIn("alive/b", False) in ends["a"].pump()
    ends["b"].transport.put("k/b", b"x")
    assert SampleIn("k/b", b"x") not in ends["a"].pump()
    assert SampleIn("k/b", b"x") in ends["c"].pump()
    net.heal()
    assert ends["a"].pump()[-1] in (TokenIn("alive/b", True), TokenIn("alive/c", True))
    ends["b"].transport.put("k/b", b"y")
    assert SampleIn("k/b", b"y") in ends["a"].pump()


def test_fault_filter_blocks_peers_and_loses_seeded() -> None:
    net = MemoryNetwork()
    got: list[Inbound] = []
    inner = net.connect("a", lambda i: filt_in(i))
    ft = FilteredTransport(inner, lambda k: k.split("/")[-1], lambda d, f: f())
    filt_in = ft.wrap(got.append)
    other = net.connect("b", lambda i: None)
    ft.subscribe("k/*")
    ft.subscribe_tokens("alive/*")
    other.declare_token("alive/b")
    other.put("k/b", b"1")
    ft.set_filter(FaultFilter(blocked=frozenset({"b"})))
    other.put("k/b", b"2")
    ft.set_filter(FaultFilter())
    other.put("k/b", b"3")
    assert got == [TokenIn("alive/b", True), SampleIn("k/b", b"1"), TokenIn("alive/b", False),
                   TokenIn("alive/b", True), SampleIn("k/b", b"3")]
    ft.set_filter(FaultFilter(seed=7, loss=0.5))
    got.clear()
    for i in range(200):
        other.put("k/b", bytes([i % 256]))
    assert 60 < len(got) < 140, "about half lost"
    ft.set_filter(FaultFilter(seed=7, loss=0.5))
    again: list[Inbound] = []
    filt_in = ft.wrap(again.append)
    for i in range(200):
        other.put("k/b", bytes([i % 256]))
    assert again == got, "the loss is seeded: the same seed drops the same messages"
