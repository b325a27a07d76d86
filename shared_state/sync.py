"""Anti-entropy: a digest equal exactly when two views are, version vectors and deltas."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from shared_state.canonical import brief, digest
from shared_state.checks import MAX_COUNTER, MAX_TIME_MS, check_id, check_int, check_len
from shared_state.model import MAX_SENSORS, MAX_UAVS, FleetState, Hlc

MAX_WRITERS = MAX_SENSORS  # every sensor record could, in principle, come from its own writer


def state_digest(state: FleetState) -> str:
    """BLAKE2b of the canonical encoding of the whole view (same view <=> same digest)."""
    return digest(state.to_map())


def _pairs(m: Any, name: str, limit: int, hi_second: int) -> Mapping[str, tuple[int, int]]:
    if not isinstance(m, Mapping):
        raise ValueError(f"Expected {name} a mapping id -> (int, int), got {type(m).__name__}")
    if len(m) > limit:
        raise ValueError(f"Expected at most {limit} entries in {name}, got {len(m)}")
    out: dict[str, tuple[int, int]] = {}
    for k in sorted(m):
        check_id(k, f"{name} key")
        pair = check_len(m[k], f"{name}[{k}]", 2)
        if len(pair) != 2:
            raise ValueError(f"Expected {name}[{k}] a pair, got {brief(pair)}")
        out[k] = (check_int(pair[0], f"{name}[{k}][0]", 0, MAX_TIME_MS),
                  check_int(pair[1], f"{name}[{k}][1]", 0, hi_second))
    return MappingProxyType(out)


@dataclass(frozen=True, slots=True)
class VersionVector:
    """What a replica has seen, per writer: a compact summary to ask a peer for a delta.

    `writers`: sensor-record writer id (the stamp's node) -> the highest (wall_ms, counter)
    held from it. `uavs`: UAV id -> the highest (incarnation, seq) held. Both sorted by id.
    Beware: gossip is lossy, so a replica may hold a later write of w while missing an
    earlier one; a delta since this vector then under-sends. The protocol repairs it: when a
    digest still differs after a delta, ask for the full state (docs/PROTOCOL.md).
    """

    writers: Mapping[str, tuple[int, int]] = field(default_factory=lambda: MappingProxyType({}))
    uavs: Mapping[str, tuple[int, int]] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        object.__setattr__(self, "writers",
                           _pairs(self.writers, "writers", MAX_WRITERS, MAX_COUNTER))
        object.__setattr__(self, "uavs", _pairs(self.uavs, "uavs", MAX_UAVS, MAX_TIME_MS))

    def __hash__(self) -> int:
        return hash((tuple(self.writers.items()), tuple(self.uavs.items())))

    def to_map(self) -> dict[str, Any]:
        """The vector as a plain map: {"writers": {id: [wall, counter]}, "uavs": {id: [inc, seq]}}."""
        return {
            "writers": {k: list(v) for k, v in self.writers.items()},
            "uavs": {k: list(v) for k, v in self.uavs.items()},
        }


def version_vector(state: FleetState) -> VersionVector:
    """The version vector of a view (the highest version held per writer)."""
    writers: dict[str, tuple[int, int]] = {}
    for r in state.sensors.values():
        v = (r.stamp.wall_ms, r.stamp.counter)
        held = writers.get(r.stamp.node)
        if held is None or v > held:
            writers[r.stamp.node] = v
    return VersionVector(writers, {k: r.version for k, r in state.uavs.items()})


def delta_since(state: FleetState, vv: VersionVector) -> FleetState:
    """The records of `state` newer than `vv` (all of them for an empty vector).

    Merging the delta into a replica whose vector is `vv` gives merge(replica, state) when
    that replica holds every write up to its vector; otherwise see VersionVector.
    """
    sensors = {}
    for k, r in state.sensors.items():
        held = vv.writers.get(r.stamp.node)
        # >= because one write (an operator command) may stamp several sensors alike: the
        # peer holding one of them must still get the others.
        if held is None or (r.stamp.wall_ms, r.stamp.counter) >= held:
            sensors[k] = r
    uavs = {}
    for k, u in state.uavs.items():
        held = vv.uavs.get(k)
        # > suffices: a UAV writes one record per version (a hostile duplicate is repaired by
        # the full-state fallback).
        if held is None or u.version > held:
            uavs[k] = u
    return FleetState(sensors, uavs)


def latest_stamp(state: FleetState) -> Hlc | None:
    """The greatest sensor stamp in `state` (None if it has no sensor rows).

    An agent passes it to `model.observe` after merging received rows, so its next local
    write (a re-add after someone else's remove, say) is stamped above everything it has seen.
    """
    return max((r.stamp for r in state.sensors.values()), default=None)


def drop_future(state: FleetState, now_ms: int, max_skew_ms: int = 60_000) -> FleetState:
    """`state` without the sensor rows stamped more than `max_skew_ms` after `now_ms`.

    Last-writer-wins trusts clocks: one row stamped far in the future (a broken clock or a
    hostile peer) would beat every honest write of that sensor until then. Receivers filter
    incoming deltas with this before merging; the rows come back once their time is near.
    """
    check_int(now_ms, "now_ms", 0, MAX_TIME_MS)
    check_int(max_skew_ms, "max_skew_ms", 0, MAX_TIME_MS)
    limit = now_ms + max_skew_ms
    if all(r.stamp.wall_ms <= limit for r in state.sensors.values()):
        return state
    return FleetState({k: r for k, r in state.sensors.items() if r.stamp.wall_ms <= limit},
                      state.uavs)
