"""The plan contract checker on plans a person can check by hand, and on every plan the planner makes."""

from __future__ import annotations

import contextlib
import copy
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import FAST, PlannerParams, plan, to_record
from planner.check import check_plan, closed_length
from shared_state.canonical import plan_digest
from tests.planner.strategies import fields, uav_ids

Points = dict[str, tuple[float, float]]


def plan_map(paths: list[tuple[str, list[str], float]], cost: float, exponent: float = 4.0,
             depot: list[float] | None = None) -> dict[str, Any]:
    """A contract plan map with its digest, written out field by field."""
    m: dict[str, Any] = {
        "format": "uav-plan/1", "epoch": 0, "exponent": exponent, "depot": depot, "origin": None,
        "parent": None, "cost": cost,
        "paths": [{"uav": u, "sensors": s, "length": length} for u, s, length in paths],
    }
    m["digest"] = plan_digest(m)
    return m


def redigest(m: dict[str, Any]) -> dict[str, Any]:
    """The same map with its digest made right again (so only the change under test is wrong)."""
    with contextlib.suppress(ValueError):  # no canonical form (a NaN): the checker must say so
        m["digest"] = plan_digest(m)
    return m


@pytest.fixture
def square_plan() -> dict[str, Any]:
    """square4 on one UAV: the perimeter, 400 m, C = 400**4."""
    return plan_map([("uav-0", ["a", "b", "c", "d"], 400.0)], 400.0**4)


def test_closed_lengths_of_the_hand_fixtures(square4: Points, line3: Points, one_point: Points) -> None:
    assert closed_length(list(square4.values())) == 400.0
    assert closed_length(list(line3.values())) == 40.0  # out and back
    assert closed_length(list(one_point.values())) == 0.0
    assert closed_length([]) == 0.0
    assert closed_length([(3.0, 4.0)], (0.0, 0.0)) == 10.0  # depot -> sensor -> depot
    assert closed_length([], (3.0, 4.0)) == 0.0  # an idle UAV does not fly


def test_valid_plans_have_no_violations(square4: Points, line3: Points, square_plan: dict[str, Any],
                                        two_uavs_one_sensor: tuple[Points, list[str]]) -> None:
    assert check_plan(square_plan, square4, ["uav-0"]) == []
    assert check_plan(square_plan, square4, 1) == []
    # two UAVs, two corners each: 200 m each; C = 2 * 200**4, min-max cost 200
    two = [("u1", ["a", "b"], 200.0), ("u2", ["c", "d"], 200.0)]
    assert check_plan(plan_map(two, 2 * 200.0**4), square4, ["u1", "u2"]) == []
    assert check_plan(plan_map(two, 200.0), square4, ["u1", "u2"]) == []
    # a depot at the centre: centre -> a -> b -> centre is 100 + 2 * 50 sqrt 2
    via = 100.0 + 2 * math.hypot(50.0, 50.0)
    depot = plan_map([("u1", ["a", "b"], via), ("u2", ["c", "d"], via)], via, depot=[50.0, 50.0])
    assert check_plan(depot, square4) == []
    assert check_plan(plan_map([("uav-0", ["p", "q", "r"], 40.0)], 40.0**3, exponent=3.0), line3) == []
    sensors, uavs = two_uavs_one_sensor
    idle = plan_map([("uav-0", ["s"], 0.0), ("uav-1", [], 0.0)], 0.0)
    assert check_plan(idle, sensors, uavs) == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m: m.update(format="uav-plan/2"), "format is 'uav-plan/2'"),
        (lambda m: m.update(epoch=-1), "epoch is -1"),
        (lambda m: m.update(epoch=True), "epoch is True"),
        (lambda m: m.update(exponent=0.5), "exponent is 0.5"),
        (lambda m: m.update(depot=[1.0]), "depot is [1.0]"),
        (lambda m: m.update(origin=[91.0, 0.0]), "origin is [91.0, 0.0]"),
        (lambda m: m.update(parent="xyz"), "parent is 'xyz'"),
        (lambda m: m.update(extra=1), "unknown fields ['extra']"),
        (lambda m: m.pop("origin"), "missing fields ['origin']"),
        (lambda m: m.update(cost=1.0), "cost 1.0 is neither"),
        (lambda m: m.update(cost=math.nan), "cost is nan"),
        (lambda m: m.update(cost=math.nan), "no canonical encoding"),
        (lambda m: m["paths"][0].update(length=401.0), "length 401.0, but its sensors give 400.0"),
        (lambda m: m["paths"][0].update(sensors=["a", "b", "c"]), "1 sensors on no path"),
        (lambda m: m["paths"][0].update(sensors=["a", "b", "c", "d", "a"]), "sensor 'a' is on the paths"),
        (lambda m: m["paths"][0].update(sensors=["a", "b", "c", "d", "zz"]), "unknown sensor 'zz'"),
        (lambda m: m["paths"][0].update(uav="uav 0"), "is not an id"),
        (lambda m: m["paths"][0].pop("length"), "not a map of uav, sensors and length"),
        (lambda m: m.update(paths=[]), "no paths"),
        (lambda m: m.update(paths="a,b"), "paths is str"),
    ],
)
def test_each_violation_is_named(square4: Points, square_plan: dict[str, Any], change: Any,
                                 message: str) -> None:
    m = copy.deepcopy(square_plan)
    change(m)
    found = check_plan(redigest(m), square4)
    assert any(message in v for v in found), found


def test_a_wrong_digest_is_named(square4: Points, square_plan: dict[str, Any]) -> None:
    square_plan["epoch"] = 1  # changed after the digest was made
    assert check_plan(square_plan, square4) == [
        f"digest is {square_plan['digest']!r}, but the plan's canonical bytes give "
        f"{plan_digest(square_plan)!r}"
    ]
    square_plan["digest"] = None
    assert any("digest is None" in v for v in check_plan(square_plan, square4))


def test_paths_sorted_one_per_uav_and_matching_the_uavs(square4: Points) -> None:
    two = [("u2", ["a", "b"], 200.0), ("u1", ["c", "d"], 200.0)]
    assert "paths are not sorted by uav" in check_plan(plan_map(two, 200.0), square4)
    twice = [("u1", ["a", "b"], 200.0), ("u1", ["c", "d"], 200.0)]
    assert "UAVs with more than one path: ['u1']" in check_plan(plan_map(twice, 200.0), square4)
    ok = plan_map([("u1", ["a", "b"], 200.0), ("u2", ["c", "d"], 200.0)], 200.0)
    assert check_plan(ok, square4, 3) == ["2 paths, expected 3"]
    assert check_plan(ok, square4, ["u1", "u3"]) == [
        "paths do not match the UAVs: without a path ['u3'], not a UAV ['u2']"
    ]


def test_not_a_map() -> None:
    assert check_plan([1, 2], {}) == ["the plan is list, expected a map"]


def test_the_tolerance_is_relative(square4: Points) -> None:
    near = plan_map([("uav-0", ["a", "b", "c", "d"], 400.0 * (1 + 1e-8))], 400.0**4)
    assert check_plan(near, square4) == []
    assert check_plan(near, square4, rel_tol=1e-12) != []


@settings(max_examples=40, deadline=None)
@given(sensors=fields(min_size=1, max_size=14), k=st.integers(1, 4), minmax=st.booleans(),
       depot=st.none() | st.tuples(st.integers(0, 1000), st.integers(0, 1000)), seed=st.integers(0, 9))
def test_every_plan_the_planner_makes_passes_and_any_one_change_fails(
    sensors: Points, k: int, minmax: bool, depot: tuple[int, int] | None, seed: int
) -> None:
    uavs = uav_ids(k)
    params = PlannerParams(
        neighbours=FAST.neighbours, kmeans_iterations=FAST.kmeans_iterations, rounds=FAST.rounds,
        perturbations=20, minmax=minmax, seed=seed,
        depot=(float(depot[0]), float(depot[1])) if depot is not None else None,
    )
    m = to_record(plan(sensors, uavs, params)).to_map()
    assert check_plan(m, sensors, uavs) == []
    assert check_plan(m, sensors, k) == []
    # Drop one sensor from its path: it is then on no path, and the digest no longer matches.
    dropped = copy.deepcopy(m)
    path = next(p for p in dropped["paths"] if p["sensors"])
    path["sensors"] = path["sensors"][1:]
    assert any("on no path" in v for v in check_plan(dropped, sensors, uavs))
    # State one length 1 m too long (every length is >= 0, so this is always outside 1e-6).
    longer = copy.deepcopy(m)
    longer["paths"][0]["length"] += 1.0 + longer["paths"][0]["length"] * 1e-5
    found = check_plan(redigest(longer), sensors, uavs)
    assert any("but its sensors give" in v for v in found), found
