"""The plan order is total, and exceptions() finds exactly the differences that were injected."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared_state.exceptions import Exceptions, exceptions
from shared_state.plan import PathRecord, PlanError, PlanRecord, newer, plan_from_map
from tests.shared_state.strategies import RELAXED, plans


@RELAXED
@given(plans(), plans())
def test_plan_order_is_total_and_newer_is_symmetric(a: PlanRecord, b: PlanRecord) -> None:
    assert (a.key < b.key) or (a.key > b.key) or (a.key == b.key and a == b)
    assert newer(a, b) == newer(b, a)
    assert newer(a, b) == max(a, b, key=lambda p: p.key)


@RELAXED
@given(plans(), plans(), plans())
def test_newer_is_associative(a: PlanRecord, b: PlanRecord, c: PlanRecord) -> None:
    assert newer(newer(a, b), c) == newer(a, newer(b, c))


@RELAXED
@given(plans())
def test_none_loses_to_any_plan_and_maps_round_trip(p: PlanRecord) -> None:
    assert newer(None, p) == p == newer(p, None)
    assert plan_from_map(p.to_map()) == p


@RELAXED
@given(plans())
def test_a_higher_epoch_wins_whatever_the_digest(p: PlanRecord) -> None:
    later = p.with_epoch(p.epoch + 1, p.digest)
    assert newer(p, later) == later


def _plan(paths: dict[str, list[str]]) -> PlanRecord:
    return PlanRecord(epoch=0, exponent=4.0, cost=0.0,
                      paths=tuple(PathRecord(u, tuple(s), 0.0) for u, s in sorted(paths.items())))


@RELAXED
@given(plans(), st.data())
def test_exceptions_finds_exactly_the_injected_changes(p: PlanRecord, data: st.DataObject) -> None:
    uavs = set(p.uavs())
    sensors = {s for path in p.paths for s in path.sensors}
    gone_u = data.draw(st.sets(st.sampled_from(sorted(uavs))))
    new_u = data.draw(st.sets(st.from_regex(r"\Anew-u[0-9]\Z")))
    gone_s = data.draw(st.sets(st.sampled_from(sorted(sensors)))) if sensors else set()
    new_s = data.draw(st.sets(st.from_regex(r"\Anew-s[0-9]\Z")))
    view = {s: (0.0, 0.0) for s in (sensors - gone_s) | new_s}
    e = exceptions(p, view, (uavs - gone_u) | new_u)
    assert e == Exceptions(tuple(sorted(gone_u)), tuple(sorted(new_u)),
                           tuple(sorted(gone_s)), tuple(sorted(new_s)))
    assert bool(e) == bool(gone_u or new_u or gone_s or new_s)
    assert e.count() == len(gone_u) + len(new_u) + len(gone_s) + len(new_s)


def test_no_change_is_falsy() -> None:
    p = _plan({"uav-0": ["a", "b"], "uav-1": []})
    assert not exceptions(p, {"a": (0, 0), "b": (1, 1)}, {"uav-0", "uav-1"})


def test_hand_checked_exceptions() -> None:
    p = _plan({"uav-0": ["a", "b"], "uav-1": ["c"]})
    e = exceptions(p, {"a": (0, 0), "c": (1, 1), "d": (2, 2)}, ["uav-1", "uav-2"])
    assert e == Exceptions(("uav-0",), ("uav-2",), ("b",), ("d",))


def test_without_a_plan_everything_has_entered() -> None:
    e = exceptions(None, {"b": (0, 0), "a": (1, 1)}, {"uav-1", "uav-0"})
    assert e == Exceptions((), ("uav-0", "uav-1"), (), ("a", "b"))
    assert not exceptions(None, {}, set())


@pytest.mark.parametrize(("where", "match"), [("cost", "cost >= 0"), ("length", "lengths >= 0")])
def test_plan_files_with_negative_cost_or_length_are_refused(where: str, match: str) -> None:
    m = PlanRecord(epoch=0, exponent=4.0, paths=(PathRecord("u1", ("a", "b"), 2.0),),
                   cost=16.0).to_map()
    if where == "cost":
        m["cost"] = -1.0
    else:
        m["paths"][0]["length"] = -2.0
    m["digest"] = None
    with pytest.raises(PlanError, match=match):
        plan_from_map(m)
