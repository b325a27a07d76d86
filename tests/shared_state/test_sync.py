"""Anti-entropy: the state digest, version vectors, deltas and the full-state fallback."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from shared_state.merge import apply_all, merge
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.sync import (
    VersionVector,
    delta_since,
    drop_future,
    latest_stamp,
    state_digest,
    version_vector,
)
from tests.shared_state.strategies import RELAXED, states


@RELAXED
@given(states(), states())
def test_digest_is_equal_exactly_when_views_are(a: FleetState, b: FleetState) -> None:
    assert (state_digest(a) == state_digest(b)) == (a == b)


@RELAXED
@given(states())
def test_digest_ignores_how_the_view_was_built(a: FleetState) -> None:
    rebuilt = FleetState(dict(reversed(list(a.sensors.items()))), dict(a.uavs))
    assert state_digest(rebuilt) == state_digest(a)


@RELAXED
@given(states(), st.integers(0, 6), st.integers(0, 4))
def test_delta_brings_a_gapless_replica_level(peer: FleetState, wall: int, seq: int) -> None:
    # A replica holding every write up to its vector (no gaps) catches up with one delta.
    mine = FleetState(
        {k: r for k, r in peer.sensors.items() if r.stamp.wall_ms <= wall},
        {k: u for k, u in peer.uavs.items() if u.seq <= seq})
    got = merge(mine, delta_since(peer, version_vector(mine)))
    assert got == peer
    assert state_digest(got) == state_digest(peer)


@RELAXED
@given(states())
def test_delta_since_the_empty_vector_is_everything(s: FleetState) -> None:
    assert delta_since(s, VersionVector()) == s


@RELAXED
@given(states(), states())
def test_delta_never_holds_records_the_asker_already_has(a: FleetState, b: FleetState) -> None:
    d = delta_since(b, version_vector(a))
    assert all(b.sensors[k] == r for k, r in d.sensors.items())
    assert all(a.uavs.get(k) != r for k, r in d.uavs.items())


def test_causally_complete_replica_catches_up_with_one_delta() -> None:
    w = "uav-0"
    recs = [SensorRecord(f"s{i}", i, 0, True, Hlc(i, 0, w), w) for i in range(5)]
    peer = apply_all(FleetState(), [*recs, UavRecord(w, "active", 0, 0, 1, 1, 7)])
    mine = apply_all(FleetState(), recs[:2])
    got = merge(mine, delta_since(peer, version_vector(mine)))
    assert got == peer
    assert len(delta_since(peer, version_vector(mine)).sensors) == 4  # s1 (same stamp) .. s4


def test_lossy_gossip_makes_the_vector_under_send_and_the_digest_repairs_it() -> None:
    # Replica "mine" got writer w's later write (s2) but lost the earlier one (s1).
    w = "uav-0"
    s1 = SensorRecord("s1", 1, 0, True, Hlc(1, 0, w), w)
    s2 = SensorRecord("s2", 2, 0, True, Hlc(2, 0, w), w)
    peer = apply_all(FleetState(), [s1, s2])
    mine = apply_all(FleetState(), [s2])
    reply_digest = state_digest(peer)
    got = merge(mine, delta_since(peer, version_vector(mine)))
    assert "s1" not in got.sensors  # the vector alone under-sends
    assert state_digest(got) != reply_digest  # ... which the digest in the reply reveals
    assert merge(got, peer) == peer  # and the full state repairs


def test_version_vector_takes_the_highest_version_per_writer() -> None:
    s = apply_all(FleetState(), [
        SensorRecord("a", 0, 0, True, Hlc(5, 1, "w1"), "w1"),
        SensorRecord("b", 0, 0, True, Hlc(3, 9, "w1"), "w1"),
        SensorRecord("c", 0, 0, False, Hlc(2, 0, "w2"), "w2"),
        UavRecord("w1", "active", 0, 0, 1, 4, 8),
    ])
    vv = version_vector(s)
    assert dict(vv.writers) == {"w1": (5, 1), "w2": (2, 0)}
    assert dict(vv.uavs) == {"w1": (4, 8)}
    assert vv.to_map() == {"writers": {"w1": [5, 1], "w2": [2, 0]}, "uavs": {"w1": [4, 8]}}


def test_latest_stamp_is_the_greatest_sensor_stamp() -> None:
    assert latest_stamp(FleetState()) is None
    s = apply_all(FleetState(), [
        SensorRecord("a", 0, 0, True, Hlc(5, 1, "w1"), "w1"),
        SensorRecord("b", 0, 0, True, Hlc(5, 1, "w2"), "w2"),
        SensorRecord("c", 0, 0, True, Hlc(4, 9, "w3"), "w3"),
    ])
    assert latest_stamp(s) == Hlc(5, 1, "w2")


def test_drop_future_keeps_a_far_future_stamp_from_winning() -> None:
    honest = SensorRecord("s", 1, 1, False, Hlc(1_000, 0, "uav-0"), "uav-0")
    forged = SensorRecord("s", 9, 9, True, Hlc(2**61, 0, "evil"), "evil")
    ok = SensorRecord("t", 1, 1, True, Hlc(1_050, 0, "uav-1"), "uav-1")
    incoming = FleetState.of([forged, ok])
    kept = drop_future(incoming, now_ms=1_000, max_skew_ms=60_000)
    assert list(kept.sensors) == ["t"]
    assert merge(FleetState.of([honest]), kept).sensors["s"] == honest
    assert drop_future(kept, 1_000) is kept  # nothing to drop: the same object back
