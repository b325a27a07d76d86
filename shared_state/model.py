"""The fleet's replicated vocabulary: a hybrid logical clock, sensor and UAV records, the fleet view."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from shared_state.canonical import brief
from shared_state.checks import (
    MAX_COUNTER,
    MAX_TIME_MS,
    check_bool,
    check_choice,
    check_coord,
    check_float,
    check_id,
    check_int,
    check_len,
)

MAX_SENSORS = 100_000  # sensor records (tombstones included) in one view
MAX_UAVS = 10_000  # UAV records in one view
UAV_STATUSES = ("active", "leaving", "gone")


@dataclass(frozen=True, slots=True, order=True)
class Hlc:
    """A hybrid logical clock reading, ordered by (wall_ms, counter, node).

    `wall_ms` is the largest physical time seen (ms), `counter` orders events within one
    millisecond, `node` (the writer id) breaks the remaining ties, so the order is total.
    """

    wall_ms: int
    counter: int
    node: str

    def __post_init__(self) -> None:
        check_int(self.wall_ms, "wall_ms", 0, MAX_TIME_MS)
        check_int(self.counter, "counter", 0, MAX_COUNTER)
        check_id(self.node, "node")


def tick(clock: Hlc, now_ms: int) -> Hlc:
    """The clock for a local event at physical time `now_ms`: strictly greater than `clock`."""
    check_int(now_ms, "now_ms", 0, MAX_TIME_MS)
    if now_ms > clock.wall_ms:
        return Hlc(now_ms, 0, clock.node)
    return _bump(clock.wall_ms, clock.counter + 1, clock.node)


def observe(clock: Hlc, remote: Hlc, now_ms: int) -> Hlc:
    """The clock after receiving `remote` at `now_ms`: greater than both `clock` and `remote`."""
    check_int(now_ms, "now_ms", 0, MAX_TIME_MS)
    wall = max(clock.wall_ms, remote.wall_ms, now_ms)
    if wall == clock.wall_ms == remote.wall_ms:
        return _bump(wall, max(clock.counter, remote.counter) + 1, clock.node)
    if wall == clock.wall_ms:
        return _bump(wall, clock.counter + 1, clock.node)
    if wall == remote.wall_ms:
        return _bump(wall, remote.counter + 1, clock.node)
    return Hlc(wall, 0, clock.node)


def _bump(wall_ms: int, counter: int, node: str) -> Hlc:
    # A counter overflow borrows the next millisecond rather than wrapping (which would go back).
    if counter >= MAX_COUNTER:
        return Hlc(wall_ms + 1, 0, node)
    return Hlc(wall_ms, counter, node)


@dataclass(frozen=True, slots=True)
class SensorRecord:
    """One sensor's registry entry; last-writer-wins under `stamp`.

    Order: the higher `stamp` (wall_ms, counter, writer id) wins; identical stamps with
    different content fall back to the canonical bytes of the row, so the order is total.
    A removal is a record with `present=False` (a tombstone): a newer add beats an older
    remove, so a sensor can come back. `reporter` says who observed it (a UAV id or "ops").
    Wire row: [id, x, y, present, wall_ms, counter, node, reporter].
    """

    id: str
    x: float
    y: float
    present: bool
    stamp: Hlc
    reporter: str

    def __post_init__(self) -> None:
        check_id(self.id, "sensor id")
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))
        check_bool(self.present, "present")
        if not isinstance(self.stamp, Hlc):
            raise ValueError(f"Expected stamp an Hlc, got {type(self.stamp).__name__}")
        check_id(self.reporter, "reporter")

    def to_row(self) -> list[Any]:
        """The record as its wire row (see the class docstring for the order)."""
        s = self.stamp
        return [self.id, self.x, self.y, self.present, s.wall_ms, s.counter, s.node, self.reporter]

    @classmethod
    def from_row(cls, row: Any) -> SensorRecord:
        """Validate a wire row and return the record (ValueError on anything wrong)."""
        r = check_len(row, "sensor row", 8)
        if len(r) != 8:
            raise ValueError(f"Expected a sensor row of 8 fields, got {len(r)}")
        return cls(r[0], r[1], r[2], r[3], Hlc(r[4], r[5], r[6]), r[7])


@dataclass(frozen=True, slots=True)
class UavRecord:
    """One UAV's self-description, written only by that UAV.

    Order: the higher (incarnation, seq) wins; a restarted UAV takes a higher incarnation
    (e.g. its start time in ms) so it beats its previous life; equal (incarnation, seq)
    with different content falls back to the canonical bytes of the row.
    `status` is "active", "leaving" (announced, e.g. low fuel) or "gone" (left for good).
    Wire row: [id, status, x, y, fuel, incarnation, seq, time_ms].
    """

    id: str
    status: str
    x: float
    y: float
    fuel: float
    incarnation: int
    seq: int
    time_ms: int = 0  # the writer's clock when written, for observers; not part of the order

    def __post_init__(self) -> None:
        check_id(self.id, "uav id")
        check_choice(self.status, "status", UAV_STATUSES)
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))
        object.__setattr__(self, "fuel", check_float(self.fuel, "fuel", 0.0, 1.0))
        check_int(self.incarnation, "incarnation", 0, MAX_TIME_MS)
        check_int(self.seq, "seq", 0, MAX_TIME_MS)
        check_int(self.time_ms, "time_ms", 0, MAX_TIME_MS)

    @property
    def version(self) -> tuple[int, int]:
        """(incarnation, seq): the writer's own version of this record."""
        return (self.incarnation, self.seq)

    def to_row(self) -> list[Any]:
        """The record as its wire row (see the class docstring for the order)."""
        return [self.id, self.status, self.x, self.y, self.fuel, self.incarnation, self.seq,
                self.time_ms]

    @classmethod
    def from_row(cls, row: Any) -> UavRecord:
        """Validate a wire row and return the record (ValueError on anything wrong)."""
        r = check_len(row, "uav row", 8)
        if len(r) != 8:
            raise ValueError(f"Expected a uav row of 8 fields, got {len(r)}")
        return cls(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7])


def _frozen_map(records: Any, kind: type, limit: int, name: str) -> Mapping[str, Any]:
    if not isinstance(records, Mapping):
        raise ValueError(f"Expected {name} a mapping id -> record, got {type(records).__name__}")
    if len(records) > limit:
        raise ValueError(f"Expected at most {limit} {name}, got {len(records)}")
    for key in records:
        rec = records[key]
        if not isinstance(rec, kind) or rec.id != key:  # type: ignore[attr-defined]
            raise ValueError(f"Expected {name}[{brief(key)}] a {kind.__name__} with that id")
    # Always a private copy: a caller's dict (even behind a proxy) must not mutate the view.
    return MappingProxyType({k: records[k] for k in sorted(records)})


@dataclass(frozen=True, slots=True)
class FleetState:
    """The replicated fleet view (a state-based CRDT; `shared_state.merge.merge` is its join).

    `sensors` and `uavs` are read-only mappings id -> record, iterated in sorted-id order.
    A delta (gossip, anti-entropy) is a FleetState holding a subset of the records.
    """

    sensors: Mapping[str, SensorRecord] = field(default_factory=lambda: MappingProxyType({}))
    uavs: Mapping[str, UavRecord] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "sensors", _frozen_map(self.sensors, SensorRecord, MAX_SENSORS, "sensors"))
        object.__setattr__(self, "uavs", _frozen_map(self.uavs, UavRecord, MAX_UAVS, "uavs"))

    @classmethod
    def trusted(cls, sensors: Mapping[str, SensorRecord],
                uavs: Mapping[str, UavRecord]) -> FleetState:
        """A view from read-only mappings already sorted by id and keyed by record id (no checks).

        For the merge's hot path only; everything else goes through the validating constructor.
        """
        state = object.__new__(cls)
        object.__setattr__(state, "sensors", sensors)
        object.__setattr__(state, "uavs", uavs)
        return state

    @classmethod
    def of(cls, sensors: tuple[SensorRecord, ...] | list[SensorRecord] = (),
           uavs: tuple[UavRecord, ...] | list[UavRecord] = ()) -> FleetState:
        """A view from record lists; ids must be unique (merge records first otherwise)."""
        s = {r.id: r for r in sensors}
        u = {r.id: r for r in uavs}
        if len(s) != len(sensors) or len(u) != len(uavs):
            raise ValueError("Expected unique record ids, got duplicates")
        return cls(s, u)

    def __len__(self) -> int:
        return len(self.sensors) + len(self.uavs)

    def __hash__(self) -> int:
        # Explicit, because the read-only mappings are not hashable (messages holding a
        # view can then go in sets); O(n), so do not hash big views in a hot loop.
        return hash((tuple(self.sensors.items()), tuple(self.uavs.items())))

    def to_map(self) -> dict[str, Any]:
        """The view as a plain map of wire rows (sorted by id): {"sensors": [...], "uavs": [...]}."""
        return {
            "sensors": [r.to_row() for r in self.sensors.values()],
            "uavs": [r.to_row() for r in self.uavs.values()],
        }


EMPTY = FleetState()


def present_sensors(state: FleetState) -> dict[str, tuple[float, float]]:
    """The sensors the planner should cover: id -> (x, y), in sorted-id order, tombstones out."""
    return {k: (r.x, r.y) for k, r in state.sensors.items() if r.present}


def active_uavs(state: FleetState) -> tuple[str, ...]:
    """Ids of UAVs whose own latest record says "active" (liveliness is checked by the agent)."""
    return tuple(k for k, r in state.uavs.items() if r.status == "active")
