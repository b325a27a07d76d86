"""plan(): the hand-checkable fixtures, the contract invariants as properties, the objectives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Plan, PlannerParams, from_record, plan, to_record
from planner.construct import hull_order, insertion_path, maximin_seeds
from tests.planner.strategies import check_valid, crossings, fields, uav_ids


def test_square4_one_uav_flies_the_perimeter(square4: dict[str, tuple[float, float]]) -> None:
    p = plan(square4, ["uav-0"])
    assert p.paths[0].length == pytest.approx(400.0)
    assert p.cost == pytest.approx(400.0**4)
    check_valid(p, square4, ["uav-0"])


def test_line3_goes_out_and_back(line3: dict[str, tuple[float, float]]) -> None:
    p = plan(line3, ["a"])
    assert p.paths[0].length == pytest.approx(40.0)


def test_one_point_has_length_zero(one_point: dict[str, tuple[float, float]]) -> None:
    p = plan(one_point, ["u"])
    assert p.paths[0].sensors == ("only",)
    assert p.paths[0].length == 0.0


def test_more_uavs_than_sensors_leaves_paths_empty(
    two_uavs_one_sensor: tuple[dict[str, tuple[float, float]], list[str]],
) -> None:
    sensors, uavs = two_uavs_one_sensor
    p = plan(sensors, uavs)
    assert sorted(len(x.sensors) for x in p.paths) == [0, 1]
    check_valid(p, sensors, uavs)


def test_no_sensors_gives_empty_paths() -> None:
    p = plan({}, ["b", "a"])
    assert [x.uav for x in p.paths] == ["a", "b"]
    assert p.cost == 0.0


def test_square4_two_uavs_split_into_two_pairs(square4: dict[str, tuple[float, float]]) -> None:
    # Two adjacent corners per UAV: 200 m each, cost 2 * 200^4, better than 400 + 0.
    p = plan(square4, ["u0", "u1"])
    assert sorted(x.length for x in p.paths) == pytest.approx([200.0, 200.0])


def test_depot_is_on_every_path(square4: dict[str, tuple[float, float]]) -> None:
    p = plan(square4, ["u0", "u1"], PlannerParams(depot=(50.0, 50.0)))
    check_valid(p, square4, ["u0", "u1"])
    # From the centre to two adjacent corners and back: 2 * 50 sqrt(2) + 100.
    assert sorted(x.length for x in p.paths) == pytest.approx([100 + 100 * math.sqrt(2)] * 2)


def test_minmax_cost_is_the_longest_path(square4: dict[str, tuple[float, float]]) -> None:
    p = plan(square4, ["u0", "u1", "u2"], PlannerParams(minmax=True))
    check_valid(p, square4, ["u0", "u1", "u2"])
    assert p.cost == max(p.lengths)


def test_acceptance_defaults_to_the_objectives_threshold() -> None:
    assert PlannerParams().acceptance_threshold() == 0.01
    assert PlannerParams(minmax=True).acceptance_threshold() == 0.02
    assert PlannerParams(minmax=True, acceptance=0).acceptance_threshold() == 0.0


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"exponent": 0.5}, "exponent"),
        ({"neighbours": 0}, "neighbours >= 1"),
        ({"seed": -1}, "seed >= 0"),
        ({"depot": (math.nan, 0.0)}, "depot"),
        ({"max_evaluations": -1}, "max_evaluations >= 0"),
        ({"starts": 0}, "starts -1 \\(auto\\) or >= 1"),
        ({"acceptance": 1.5}, "acceptance"),
        ({"acceptance": "high"}, "acceptance"),
    ],
)
def test_params_are_validated(bad: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlannerParams(**bad)  # type: ignore[arg-type]


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="k >= 1"):
        plan({"a": (0.0, 0.0)}, [])
    with pytest.raises(ValueError, match="distinct"):
        plan({"a": (0.0, 0.0)}, ["u", "u"])
    with pytest.raises(ValueError, match="finite"):
        plan({"a": (math.inf, 0.0)}, ["u"])


def test_hull_handles_degenerate_subnets() -> None:
    assert hull_order(np.zeros((0, 2))) == []
    assert hull_order(np.array([[1.0, 1.0]])) == [0]
    assert sorted(hull_order(np.array([[0.0, 0.0], [5.0, 0.0], [2.0, 0.0]]))) == [0, 1]
    assert hull_order(np.array([[3.0, 3.0]] * 4)) == [0]
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    assert sorted(hull_order(square)) == [0, 1, 2, 3]


def test_cheapest_insertion_puts_the_centre_on_one_edge() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 0.5]])
    order = insertion_path(square, [0, 1, 2, 3])
    assert sorted(order) == [0, 1, 2, 3, 4]
    i = order.index(4)
    # (1, 0.5) is cheapest between (0, 0) and (2, 0), the bottom edge.
    assert {order[i - 1], order[(i + 1) % 5]} == {0, 1}


def test_maximin_seeds_pick_far_apart_sensors() -> None:
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [10.0, 0.0], [10.1, 0.0]])
    seeds = maximin_seeds(pts, 2, seed=3)
    assert {int(s) // 3 for s in seeds} == {0, 1}, "one seed per far-apart group"


@settings(max_examples=40, deadline=None)
@given(sensors=fields(), k=st.integers(min_value=1, max_value=6),
       depot=st.none() | st.tuples(st.just(500.0), st.just(500.0)), minmax=st.booleans())
def test_plan_invariants(
    sensors: dict[str, tuple[float, float]], k: int, depot: tuple[float, float] | None,
    minmax: bool,
) -> None:
    uavs = uav_ids(k)
    params = PlannerParams(depot=depot, minmax=minmax, perturbations=20)
    p = plan(sensors, uavs, params)
    check_valid(p, sensors, uavs)
    shuffled = dict(reversed(list(sensors.items())))
    assert plan(shuffled, list(reversed(uavs)), params) == p, "deterministic, input order free"
    back = from_record(to_record(p))
    assert (back.paths, back.cost, back.depot, back.exponent) == (p.paths, p.cost, p.depot, p.exponent)
    if len(set(p.lengths)) > 1:
        assert back.minmax == minmax, "min-max is recognised from the record's cost"


@settings(max_examples=40, deadline=None)
@given(sensors=fields(min_size=4, max_size=12), k=st.integers(min_value=1, max_value=3))
def test_small_paths_never_cross_themselves(sensors: dict[str, tuple[float, float]], k: int) -> None:
    p = plan(sensors, uav_ids(k), PlannerParams(perturbations=20))
    for x in p.paths:
        assert crossings([sensors[s] for s in x.sensors]) == 0, x


@settings(max_examples=30, deadline=None)
@given(sensors=fields(min_size=1, max_size=30), k=st.integers(min_value=1, max_value=5),
       a=st.sampled_from([1.0, 3.0, 4.0, 6.0]))
def test_search_never_worsens_the_construction(
    sensors: dict[str, tuple[float, float]], k: int, a: float
) -> None:
    # One start each: auto starts would make `built` the best of several seeds' constructions.
    built = plan(sensors, uav_ids(k), PlannerParams(exponent=a, max_evaluations=0, starts=1))
    searched = plan(sensors, uav_ids(k), PlannerParams(exponent=a, perturbations=20, starts=1))
    assert searched.cost <= built.cost * (1 + 1e-9) + 1e-9


@settings(max_examples=15, deadline=None)
@given(sensors=fields(min_size=2, max_size=25), k=st.integers(min_value=1, max_value=4),
       minmax=st.booleans())
def test_starts_keep_the_best_of_their_seeds(
    sensors: dict[str, tuple[float, float]], k: int, minmax: bool
) -> None:
    one = [plan(sensors, uav_ids(k), PlannerParams(minmax=minmax, seed=s, perturbations=10,
                                                   starts=1))
           for s in (3, 4, 5)]
    best = plan(sensors, uav_ids(k), PlannerParams(minmax=minmax, seed=3, starts=3,
                                                  perturbations=10))
    check_valid(best, sensors, uav_ids(k))
    # It is one of the three single starts, the lowest seed among equally good ones.
    def key(p: Plan) -> tuple[float, float]:
        return (max(p.lengths), math.fsum(p.lengths)) if minmax else (p.cost, 0.0)  # as plan()
    least = min(key(p) for p in one)
    assert best == next(p for p in one if key(p) == least)


def test_auto_starts_share_one_starts_rounds_on_small_fields(
    field124: dict[str, tuple[float, float]],
) -> None:
    auto = PlannerParams(minmax=True)
    budget = auto.max_evaluations
    assert auto.search_starts(76) == (3, 333, budget // 3)  # 1000 rounds, >= 4 per sensor each
    assert auto.search_starts(51) == (4, 250, budget // 4)
    assert auto.search_starts(400) == (1, 1000, budget)
    assert auto.search_starts(10_000) == (1, 250, budget)
    explicit = PlannerParams(minmax=True, starts=2)
    assert explicit.search_starts(76) == (2, 1000, budget)  # each start gets the whole budget
    assert PlannerParams(perturbations=0).search_starts(76) == (1, 0, budget)  # FAST: no split
    # N = 124, sum D^4: 1000 rounds and the move budget shared by two starts, the same plan as
    # asking for two starts with half of each.
    shared = plan(field124, uav_ids(10), PlannerParams())
    halves = PlannerParams(starts=2, perturbations=500, max_evaluations=budget // 2)
    assert shared == plan(field124, uav_ids(10), halves)
    # A budget that binds is shared too: the two starts get half of it each, not all of it.
    tight = plan(field124, uav_ids(10), PlannerParams(max_evaluations=200_000))
    assert tight == plan(field124, uav_ids(10),
                         PlannerParams(starts=2, perturbations=500, max_evaluations=100_000))
    assert tight != plan(field124, uav_ids(10),
                         PlannerParams(starts=2, perturbations=500, max_evaluations=200_000))


def test_field124_matches_the_papers_subnet_sizes(
    field124: dict[str, tuple[float, float]], plan16: Plan
) -> None:
    p = plan16
    check_valid(p, field124, uav_ids(16))
    sizes = sorted(len(x.sensors) for x in p.paths)
    assert sizes[0] >= 3 and sizes[-1] <= 14, sizes  # the paper: 5 to 11
    assert max(p.lengths) / min(p.lengths) < 2.5


def test_coincident_sensors_and_collinear_fields() -> None:
    same = {f"s{i}": (5.0, 5.0) for i in range(10)}
    p = plan(same, uav_ids(3))
    check_valid(p, same, uav_ids(3))
    assert p.cost == 0.0
    line = {f"s{i:02d}": (float(i), 0.0) for i in range(20)}
    q = plan(line, uav_ids(3))
    check_valid(q, line, uav_ids(3))
    assert max(q.lengths) <= 14.0  # three stretches of about 6-7 m, out and back


def test_an_objective_beyond_the_float_range_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="stay finite"):
        plan({"a": (0.0, 0.0), "b": (1e6, 0.0)}, ["u"], PlannerParams(exponent=64))
