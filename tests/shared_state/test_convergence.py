"""Many replicas, random writes and random pairwise merges: each equals a simple model of what it saw."""

from __future__ import annotations

from hypothesis import HealthCheck, event, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from shared_state.canonical import canonical_bytes
from shared_state.merge import apply, merge
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord, tick
from shared_state.sync import delta_since, state_digest, version_vector

N = 4
SENSORS = ["a", "b", "c"]
Write = SensorRecord | UavRecord


def model_view(writes: list[Write], seen: set[int]) -> dict[str, dict[str, tuple[object, ...]]]:
    """The simple model: per id, the seen write with the greatest (version, row bytes)."""
    best: dict[tuple[str, str], tuple[tuple[object, ...], Write]] = {}
    for i in sorted(seen):
        w = writes[i]
        if isinstance(w, SensorRecord):
            key = ("s", w.id)
            rank: tuple[object, ...] = (w.stamp.wall_ms, w.stamp.counter, w.stamp.node,
                                        canonical_bytes(w.to_row()))
        else:
            key = ("u", w.id)
            rank = (w.incarnation, w.seq, canonical_bytes(w.to_row()))
        if key not in best or rank > best[key][0]:
            best[key] = (rank, w)
    out: dict[str, dict[str, tuple[object, ...]]] = {"s": {}, "u": {}}
    for (kind, k), (_, w) in best.items():
        out[kind][k] = tuple(w.to_row())
    return out


def view_of(s: FleetState) -> dict[str, dict[str, tuple[object, ...]]]:
    return {"s": {k: tuple(r.to_row()) for k, r in s.sensors.items()},
            "u": {k: tuple(r.to_row()) for k, r in s.uavs.items()}}


class Fleet(RuleBasedStateMachine):
    """N replicas: uav-i writes sensors under its HLC and its own UAV record."""

    def __init__(self) -> None:
        super().__init__()
        self.states = [FleetState() for _ in range(N)]
        self.clocks = [Hlc(0, 0, f"uav-{i}") for i in range(N)]
        self.seqs = [0] * N
        self.now = 0
        self.writes: list[Write] = []
        self.seen: list[set[int]] = [set() for _ in range(N)]

    def _write(self, i: int, w: Write) -> None:
        self.writes.append(w)
        self.seen[i].add(len(self.writes) - 1)
        self.states[i] = apply(self.states[i], w)

    @rule(i=st.integers(0, N - 1), sensor=st.sampled_from(SENSORS), present=st.booleans(),
          x=st.sampled_from([0.0, 1.0]), advance=st.integers(0, 2))
    def write_sensor(self, i: int, sensor: str, present: bool, x: float, advance: int) -> None:
        self.now += advance  # clocks may stand still: counters and node ids then decide
        self.clocks[i] = tick(self.clocks[i], self.now)
        self._write(i, SensorRecord(sensor, x, 0.0, present, self.clocks[i], f"uav-{i}"))

    @rule(i=st.integers(0, N - 1), status=st.sampled_from(["active", "leaving", "gone"]))
    def write_uav(self, i: int, status: str) -> None:
        self.seqs[i] += 1
        self._write(i, UavRecord(f"uav-{i}", status, 0.0, 0.0, 0.5, 1, self.seqs[i], self.now))

    @precondition(lambda self: bool(self.writes))
    @rule(i=st.integers(0, N - 1), which=st.integers(0, 10**6), x=st.sampled_from([5.0, 6.0]))
    def forge_same_stamp(self, i: int, which: int, x: float) -> None:
        # A buggy or hostile writer reuses a stamp with other content: the order stays total.
        w = self.writes[which % len(self.writes)]
        if isinstance(w, SensorRecord):
            self._write(i, SensorRecord(w.id, x, w.y, not w.present, w.stamp, w.reporter))
        else:
            self._write(i, UavRecord(w.id, w.status, x, w.y, w.fuel, w.incarnation, w.seq))

    @rule(i=st.integers(0, N - 1), j=st.integers(0, N - 1))
    def merge_pair(self, i: int, j: int) -> None:
        self.states[i] = merge(self.states[i], self.states[j])
        self.seen[i] |= self.seen[j]

    @rule(i=st.integers(0, N - 1), j=st.integers(0, N - 1), keep=st.lists(st.booleans()))
    def lossy_gossip(self, i: int, j: int, keep: list[bool]) -> None:
        # Only some of j's rows arrive: i may now hold a later write of a writer and miss an
        # earlier one, the case where a version vector alone under-sends.
        rows: list[Write] = [*self.states[j].sensors.values(), *self.states[j].uavs.values()]
        got = [r for r, k in zip(rows, keep, strict=False) if k]
        for r in got:
            self.states[i] = apply(self.states[i], r)
            self.seen[i].add(next(n for n in sorted(self.seen[j]) if self.writes[n] == r))

    @rule(i=st.integers(0, N - 1), j=st.integers(0, N - 1))
    def pull_delta(self, i: int, j: int) -> None:
        # Anti-entropy as the protocol runs it: a delta, then full state if digests differ.
        mine, peer = self.states[i], self.states[j]
        got = merge(mine, delta_since(peer, version_vector(mine)))
        if merge(got, peer) != got:
            event("the delta under-sent")  # see: pytest --hypothesis-show-statistics
        if state_digest(got) != state_digest(peer):
            got = merge(got, peer)  # digests differ after the delta: the full-state fallback
        self.states[i] = got
        self.seen[i] |= self.seen[j]

    @invariant()
    def every_replica_equals_the_model_of_what_it_saw(self) -> None:
        for i in range(N):
            assert view_of(self.states[i]) == model_view(self.writes, self.seen[i])
            # sorted-id iteration survives every merge (the digest depends on it)
            assert list(self.states[i].sensors) == sorted(self.states[i].sensors)
            assert list(self.states[i].uavs) == sorted(self.states[i].uavs)

    def teardown(self) -> None:
        # Full exchange (a ring, twice): every replica ends equal to the model of all writes.
        for _ in range(2):
            for i in range(N):
                self.merge_pair((i + 1) % N, i)
        everything = set(range(len(self.writes)))
        digests = {state_digest(s) for s in self.states}
        assert len(digests) == 1
        for s in self.states:
            assert view_of(s) == model_view(self.writes, everything)


Fleet.TestCase.settings = settings(max_examples=150, stateful_step_count=30, deadline=None,
                                  suppress_health_check=[HealthCheck.too_slow])
TestFleetConvergence = Fleet.TestCase
