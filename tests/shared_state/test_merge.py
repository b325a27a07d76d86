"""The join laws of merge, the per-field orders and the HLC, checked by hypothesis."""

from __future__ import annotations

from types import MappingProxyType

import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared_state.merge import (
    apply,
    apply_all,
    leq,
    merge,
    merge_all,
    ops_records,
    sensor_max,
    uav_max,
)
from shared_state.model import (
    FleetState,
    Hlc,
    SensorRecord,
    UavRecord,
    active_uavs,
    observe,
    present_sensors,
    tick,
)
from tests.shared_state.strategies import (
    RELAXED,
    hlcs,
    records,
    sensor_records,
    states,
    uav_records,
)


@RELAXED
@given(states(), states())
def test_merge_is_commutative(a: FleetState, b: FleetState) -> None:
    assert merge(a, b) == merge(b, a)


@RELAXED
@given(states(), states(), states())
def test_merge_is_associative(a: FleetState, b: FleetState, c: FleetState) -> None:
    assert merge(merge(a, b), c) == merge(a, merge(b, c))


@RELAXED
@given(states())
def test_merge_is_idempotent(a: FleetState) -> None:
    assert merge(a, a) == a
    assert merge(a, FleetState()) == a


@RELAXED
@given(states(), states())
def test_merge_keeps_ids_sorted_and_digests_canonical(a: FleetState, b: FleetState) -> None:
    m = merge(a, b)
    assert list(m.sensors) == sorted(m.sensors)
    assert list(m.uavs) == sorted(m.uavs)
    assert m == FleetState(dict(m.sensors), dict(m.uavs))  # the validating constructor agrees


@RELAXED
@given(states(), states())
def test_merge_is_an_upper_bound(a: FleetState, b: FleetState) -> None:
    m = merge(a, b)
    assert leq(a, m)
    assert leq(b, m)


@RELAXED
@given(states(), records)
def test_apply_is_inflationary_and_idempotent(s: FleetState, r: SensorRecord | UavRecord) -> None:
    once = apply(s, r)
    assert leq(s, once)
    assert apply(once, r) == once


@RELAXED
@given(st.lists(records, max_size=10), st.permutations(range(10)))
def test_apply_all_is_order_independent(rs: list[SensorRecord | UavRecord], perm: list[int]) -> None:
    shuffled = [rs[i] for i in perm if i < len(rs)]
    assert apply_all(FleetState(), rs) == apply_all(FleetState(), shuffled)
    one_by_one = FleetState()
    for r in shuffled:
        one_by_one = apply(one_by_one, r)
    assert one_by_one == apply_all(FleetState(), rs)


@RELAXED
@given(sensor_records, sensor_records)
def test_sensor_order_is_total(a: SensorRecord, b: SensorRecord) -> None:
    b = SensorRecord(a.id, b.x, b.y, b.present, b.stamp, b.reporter)
    w = sensor_max(a, b)
    assert w == sensor_max(b, a)
    assert w in (a, b)
    if a.stamp != b.stamp:
        assert w.stamp == max(a.stamp, b.stamp)


@RELAXED
@given(uav_records, uav_records)
def test_uav_order_is_total(a: UavRecord, b: UavRecord) -> None:
    b = UavRecord(a.id, b.status, b.x, b.y, b.fuel, b.incarnation, b.seq, b.time_ms)
    w = uav_max(a, b)
    assert w == uav_max(b, a)
    if a.version != b.version:
        assert w.version == max(a.version, b.version)


def test_identical_stamps_with_different_content_pick_one_record_everywhere() -> None:
    h = Hlc(5, 0, "uav-0")
    a = SensorRecord("s", 1.0, 0.0, True, h, "uav-0")
    b = SensorRecord("s", 2.0, 0.0, True, h, "uav-0")
    left = merge(FleetState.of([a]), FleetState.of([b]))
    right = merge(FleetState.of([b]), FleetState.of([a]))
    assert left == right
    assert left.sensors["s"] in (a, b)


def test_newer_add_beats_older_remove_so_a_sensor_comes_back() -> None:
    added = SensorRecord("s", 1.0, 2.0, True, Hlc(1, 0, "uav-0"), "uav-0")
    removed = SensorRecord("s", 1.0, 2.0, False, Hlc(2, 0, "uav-1"), "uav-1")
    back = SensorRecord("s", 3.0, 4.0, True, Hlc(3, 0, "uav-0"), "ops")
    s = apply_all(FleetState(), [added, removed])
    assert present_sensors(s) == {}
    assert present_sensors(apply(s, back)) == {"s": (3.0, 4.0)}
    # An older add arriving late cannot undo the remove.
    assert present_sensors(apply(apply(FleetState(), removed), added)) == {}


def test_uav_restart_with_higher_incarnation_wins_over_its_old_life() -> None:
    old = UavRecord("uav-0", "active", 0.0, 0.0, 1.0, incarnation=100, seq=50)
    new = UavRecord("uav-0", "active", 9.0, 9.0, 1.0, incarnation=200, seq=0)
    assert merge(FleetState.of(uavs=[new]), FleetState.of(uavs=[old])).uavs["uav-0"] == new


def test_present_sensors_and_active_uavs_are_sorted_and_filtered() -> None:
    h = Hlc(1, 0, "u")
    s = FleetState.of(
        [SensorRecord("b", 1, 1, True, h, "u"), SensorRecord("a", 2, 2, True, h, "u"),
         SensorRecord("c", 3, 3, False, h, "u")],
        [UavRecord("u2", "gone", 0, 0, 0, 0, 0), UavRecord("u1", "active", 0, 0, 1, 0, 0)])
    assert list(present_sensors(s).items()) == [("a", (2.0, 2.0)), ("b", (1.0, 1.0))]
    assert active_uavs(s) == ("u1",)
    assert list(s.sensors) == ["a", "b", "c"]


def test_a_view_does_not_change_when_the_callers_dict_does() -> None:
    r = SensorRecord("a", 0, 0, True, Hlc(1, 0, "u"), "u")
    d = {"a": r}
    s = FleetState(MappingProxyType(d), {})
    d.clear()
    assert list(s.sensors) == ["a"]


def test_merge_all_of_nothing_is_empty() -> None:
    assert merge_all([]) == FleetState()
    assert len(FleetState()) == 0


def test_ops_records_write_adds_and_tombstones_with_one_stamp() -> None:
    h = Hlc(7, 0, "uav-1")
    held = FleetState.of([SensorRecord("old", 5.0, 6.0, True, Hlc(1, 0, "uav-0"), "uav-0")])
    recs = ops_records(held, [("new", 1.0, 2.0)], ["old", "never-seen"], h)
    assert [(r.id, r.present, (r.x, r.y)) for r in recs] == [
        ("never-seen", False, (0.0, 0.0)), ("new", True, (1.0, 2.0)), ("old", False, (5.0, 6.0))]
    assert present_sensors(apply_all(held, recs)) == {"new": (1.0, 2.0)}


@RELAXED
@given(hlcs, st.integers(0, 10))
def test_tick_is_strictly_increasing(c: Hlc, now: int) -> None:
    t = tick(c, now)
    assert t > c
    assert t.wall_ms >= now
    assert t.node == c.node


@RELAXED
@given(hlcs, hlcs, st.integers(0, 10))
def test_observe_exceeds_both_clocks(c: Hlc, remote: Hlc, now: int) -> None:
    o = observe(c, remote, now)
    assert (o.wall_ms, o.counter) > (c.wall_ms, c.counter)
    assert (o.wall_ms, o.counter) > (remote.wall_ms, remote.counter)
    assert o.wall_ms == max(c.wall_ms, remote.wall_ms, now) or o.counter == 0
    assert o.node == c.node


def test_tick_borrows_a_millisecond_instead_of_overflowing_the_counter() -> None:
    assert tick(Hlc(5, 2**32 - 1, "n"), 0) == Hlc(6, 0, "n")


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: Hlc(-1, 0, "n"), "Expected wall_ms an integer"),
        (lambda: Hlc(0, 0, "bad id"), "Expected node an id"),
        (lambda: SensorRecord("s", float("nan"), 0, True, Hlc(0, 0, "n"), "n"), "finite"),
        (lambda: SensorRecord("s", 2e8, 0, True, Hlc(0, 0, "n"), "n"), "finite number in"),
        (lambda: SensorRecord("s", 0, 0, 1, Hlc(0, 0, "n"), "n"), "Expected present a bool"),  # type: ignore[arg-type]
        (lambda: UavRecord("u", "flying", 0, 0, 1, 0, 0), "Expected status one of"),
        (lambda: UavRecord("u", "active", 0, 0, 1.5, 0, 0), "Expected fuel"),
        (lambda: FleetState({"x": UavRecord("u", "active", 0, 0, 1, 0, 0)}), "Expected sensors"),  # type: ignore[dict-item]
    ],
)
def test_records_validate_at_construction(build: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build()  # type: ignore[operator]
