"""The join of two fleet views (commutative, associative, idempotent) and local writes."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import TypeVar

from shared_state.canonical import canonical_bytes
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord

R = TypeVar("R", SensorRecord, UavRecord)


def sensor_max(a: SensorRecord, b: SensorRecord) -> SensorRecord:
    """The winner of two records of one sensor: higher stamp, then higher canonical row bytes."""
    if a.stamp != b.stamp:
        return a if a.stamp > b.stamp else b
    return _by_bytes(a, b)


def uav_max(a: UavRecord, b: UavRecord) -> UavRecord:
    """The winner of two records of one UAV: higher (incarnation, seq), then higher row bytes."""
    va, vb = a.version, b.version
    if va != vb:
        return a if va > vb else b
    return _by_bytes(a, b)


def _by_bytes(a: R, b: R) -> R:
    # Equal versions with different content only come from a buggy or hostile writer; the
    # byte order still makes the join total, so every replica picks the same record.
    if a == b:
        return a
    return a if canonical_bytes(a.to_row()) >= canonical_bytes(b.to_row()) else b


def _join(a: Mapping[str, R], b: Mapping[str, R], pick: type[R]) -> Mapping[str, R]:
    if a is b or not b:
        return a
    if not a:
        return b
    best = sensor_max if pick is SensorRecord else uav_max
    out = dict(a)
    changed = added = False
    for k, rb in b.items():
        ra = out.get(k)
        if ra is None:
            out[k] = rb
            changed = added = True
        elif ra is not rb:
            w = best(ra, rb)  # type: ignore[arg-type]
            if w is not ra:
                out[k] = w  # type: ignore[assignment]
                changed = True
    if not changed:
        return a
    if not added:  # replacing values keeps a dict's (sorted) key order: no re-sort needed
        return MappingProxyType(out)
    return MappingProxyType({k: out[k] for k in sorted(out)})


def merge(a: FleetState, b: FleetState) -> FleetState:
    """The least upper bound of two views: per id, the greater record under its field's order."""
    sensors = _join(a.sensors, b.sensors, SensorRecord)
    uavs = _join(a.uavs, b.uavs, UavRecord)
    if sensors is a.sensors and uavs is a.uavs:
        return a
    if sensors is b.sensors and uavs is b.uavs:
        return b
    # Both inputs were validated and _join keeps ids sorted and records keyed by their id.
    return FleetState.trusted(sensors, uavs)


def merge_all(states: Iterable[FleetState]) -> FleetState:
    """The join of many views (the empty view for none)."""
    out = FleetState()
    for s in states:
        out = merge(out, s)
    return out


def apply(state: FleetState, record: SensorRecord | UavRecord) -> FleetState:
    """Join one record into the view (a local write, or one received record).

    A record that loses to the one held is ignored, so apply is itself a join: writers
    must stamp local writes with a fresh clock (`model.tick`) or a higher (incarnation, seq).
    """
    if isinstance(record, SensorRecord):
        return merge(state, FleetState({record.id: record}, {}))
    if isinstance(record, UavRecord):
        return merge(state, FleetState({}, {record.id: record}))
    raise ValueError(f"Expected a SensorRecord or UavRecord, got {type(record).__name__}")


def apply_all(state: FleetState, records: Iterable[SensorRecord | UavRecord]) -> FleetState:
    """Join many records into the view in one pass (the last duplicate is not special)."""
    sensors: dict[str, SensorRecord] = {}
    uavs: dict[str, UavRecord] = {}
    for r in records:
        if isinstance(r, SensorRecord):
            held = sensors.get(r.id)
            sensors[r.id] = r if held is None else sensor_max(held, r)
        elif isinstance(r, UavRecord):
            held_u = uavs.get(r.id)
            uavs[r.id] = r if held_u is None else uav_max(held_u, r)
        else:
            raise ValueError(f"Expected a SensorRecord or UavRecord, got {type(r).__name__}")
    return merge(state, FleetState(sensors, uavs))


def leq(a: FleetState, b: FleetState) -> bool:
    """The semilattice order: a <= b exactly when merge(a, b) == b."""
    return merge(a, b) == b


def ops_records(
    state: FleetState, cmd_sensors: Iterable[tuple[str, float, float]], removed: Iterable[str],
    stamp: Hlc, reporter: str = "ops",
) -> tuple[SensorRecord, ...]:
    """The sensor records an operator command writes: adds as present, removals as tombstones.

    A removal keeps the last known position (0, 0 for an unknown sensor) and is written even
    for a sensor not yet seen, so a concurrent older add cannot resurrect it.
    """
    out = [SensorRecord(i, x, y, True, stamp, reporter) for i, x, y in cmd_sensors]
    for i in removed:
        held = state.sensors.get(i)
        x, y = (held.x, held.y) if held is not None else (0.0, 0.0)
        out.append(SensorRecord(i, x, y, False, stamp, reporter))
    return tuple(sorted(out, key=lambda r: r.id))
