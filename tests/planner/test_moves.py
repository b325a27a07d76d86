"""The local-search moves on hand-made tours whose best answer is obvious."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import perturb
from planner.rng import Stream
from planner.tours import Tours


def make(points: Sequence[tuple[float, float]], routes: list[list[int]], depot: bool = False,
         minmax: bool = False, exponent: float = 4.0) -> Tours:
    n = len(points)
    xs = [p[0] for p in points] + ([0.0] * len(routes) if depot else [])
    ys = [p[1] for p in points] + ([0.0] * len(routes) if depot else [])
    nbrs = [sorted((j for j in range(n) if j != i),
                   key=lambda j: (math.dist(points[i], points[j]), j)) for i in range(n)]
    if depot:
        routes = [[n + r, *route] for r, route in enumerate(routes)]
    return Tours(xs, ys, n, routes, nbrs, exponent, minmax, 10**6)


def test_two_opt_uncrosses_a_bow_tie() -> None:
    t = make([(0, 0), (10, 10), (10, 0), (0, 10)], [[0, 1, 2, 3]])
    assert t.lengths[0] == pytest.approx(20 + 20 * math.sqrt(2))
    assert t.optimise_route(0, 8)
    assert t.lengths[0] == pytest.approx(40.0)


def test_or_opt_moves_a_stray_sensor_home() -> None:
    # (5, 0.1) sits on the bottom edge but the route visits it between the top corners.
    pts = [(0, 0), (10, 0), (10, 10), (5, 10.1), (0, 10), (5, 0.1)]
    t = make(pts, [[0, 1, 2, 5, 3, 4]])
    t.optimise_route(0, 8)
    route = t.routes[0]
    i = route.index(5)
    assert {route[i - 1], route[(i + 1) % 6]} == {0, 1}


def test_three_opt_improves_a_route_that_two_opt_and_or_opt_leave() -> None:
    # Found by random search: a 2-opt and Or-opt local optimum (neither finds a move here: Or-opt
    # prunes the relocation of sensor 2 by its gain criterion, the 3-opt's second edge finds it).
    pts = [(17, 6), (10, 10), (16, 12), (18, 15), (3, 4), (20, 14), (16, 17), (18, 16), (17, 0)]
    route = [8, 0, 5, 3, 7, 6, 2, 1, 4]
    t = make(pts, [list(route)])
    pos = {v: i for i, v in enumerate(route)}
    for a in route:
        assert t._two_opt_at(t.routes[0], pos, a, t._candidates(0, a, 8)) is None
        assert t._or_opt_at(t.routes[0], pos, a, 0, 8, {}) is None
    before = t.lengths[0]
    assert t.optimise_route(0, 8)
    assert t.lengths[0] < before - 0.09
    assert sorted(t.routes[0]) == list(range(9))


@settings(max_examples=60, deadline=None)
@given(pts=st.lists(st.tuples(st.integers(0, 50), st.integers(0, 50)), min_size=6, max_size=16,
                    unique=True), data=st.data())
def test_three_opt_moves_shorten_the_route_by_what_they_claim(
    pts: list[tuple[int, int]], data: st.DataObject,
) -> None:
    n = len(pts)
    route = data.draw(st.permutations(list(range(n))))
    t = make([(float(x), float(y)) for x, y in pts], [list(route)])
    pos = {v: i for i, v in enumerate(t.routes[0])}
    for a in list(t.routes[0]):
        before = t.route_length(t.routes[0])
        woken = t._three_opt_at(t.routes[0], pos, a, 0, 4, {}, {})
        assert sorted(t.routes[0]) == list(range(n))
        assert all(t.routes[0][i] == v for v, i in pos.items())
        after = t.route_length(t.routes[0])
        assert after < before if woken is not None else after == before


def test_balance_relocates_from_the_long_path_to_the_short_one() -> None:
    # Route 0 holds three sensors of a tight group at x = 0 and one at x = 9 next to route 1.
    pts = [(0, 0), (0, 1), (1, 0), (9, 0), (10, 0), (10, 1)]
    t = make(pts, [[0, 1, 2, 3], [4, 5]])
    before = t.cost()
    moved = t.balance(range(6), set(), set())
    assert moved >= 1 and t.route_of[3] == 1 and t.cost() < before


def test_swap_exchanges_misassigned_sensors() -> None:
    # Each route owns one sensor of the other group: a swap (not a relocate) fixes both.
    pts = [(0, 0), (0, 1), (10, 0.5), (10, 0), (10, 1), (0, 0.5)]
    t = make(pts, [[0, 1, 2], [3, 4, 5]])
    t.balance(range(6), set(), set())
    assert {t.route_of[v] for v in (0, 1, 5)} == {t.route_of[0]}
    assert {t.route_of[v] for v in (2, 3, 4)} == {t.route_of[3]}


def test_two_opt_star_uncrosses_two_depot_paths() -> None:
    # From a depot at the origin: one path goes up then down, the other down then up.
    pts = [(10, 10), (20, -10), (10, -10), (20, 10)]
    t = make(pts, [[0, 1], [2, 3]], depot=True, minmax=True)
    before = max(t.lengths)
    assert t.two_opt_star(range(4), set(), set()) >= 1
    assert {frozenset(t.sensors_of(r)) for r in (0, 1)} == {frozenset({0, 3}), frozenset({1, 2})}
    assert max(t.lengths) < before
    for r in (0, 1):
        assert t.lengths[r] == pytest.approx(t.route_length(t.routes[r]))


def test_ruin_and_recreate_support_round_trips() -> None:
    t = make([(0, 0), (1, 0), (2, 0), (3, 0)], [[0, 1], [2, 3]])
    snap = t.snapshot()
    t.remove(1)
    r = t.best_insert(1)
    t.restore(snap, {0, 1, r})
    assert t.routes == snap and t.route_of[1] == 0


def test_retire_gives_the_idle_uav_half_of_the_longest_path() -> None:
    # Route 1 holds two sensors beside the 4 x 4 grid of route 0: the shortest path by far.
    grid = [(float(x), float(y)) for x in range(4) for y in range(4)]
    t = make([*grid, (5.0, 0.0), (5.0, 1.0)], [list(range(16)), [16, 17]], minmax=True)
    before = max(t.lengths)
    out = perturb._retire(t, Stream(0))
    assert out is not None
    removed, seeds = out
    assert removed == [16, 17] and seeds == set(range(18))
    # The grid is split between both UAVs; the two neighbours wait to be reinserted.
    assert t.sensors_of(0) and t.sensors_of(1)
    assert sorted(t.sensors_of(0) + t.sensors_of(1)) == list(range(16))
    for v in removed:
        t.best_insert(v)
    assert max(t.lengths) < before
    for r in (0, 1):
        assert t.lengths[r] == pytest.approx(t.route_length(t.routes[r]))


def test_retire_needs_a_path_to_split() -> None:
    t = make([(0.0, 0.0), (9.0, 0.0)], [[0], [1]], minmax=True)
    assert perturb._retire(t, Stream(0)) is None


points = st.lists(st.tuples(st.integers(0, 100), st.integers(0, 100)), min_size=4, max_size=30,
                  unique=True)


@settings(max_examples=40, deadline=None)
@given(pts=points, k=st.integers(2, 4), depot=st.booleans(), minmax=st.booleans(),
       seed=st.integers(0, 3))
def test_ruin_and_recreate_keeps_every_sensor_once_and_never_ends_worse(
    pts: list[tuple[int, int]], k: int, depot: bool, minmax: bool, seed: int,
) -> None:
    # Lopsided on purpose (route 0 holds all but k - 1 sensors), so retire moves are drawn.
    n = len(pts)
    routes = [list(range(n - k + 1)), *[[v] for v in range(n - k + 1, n)]]
    t = make([(float(x), float(y)) for x, y in pts], routes, depot=depot, minmax=minmax)
    start = t.key()
    perturb.ruin_and_recreate(t, 30, seed, lambda tours, rs, seeds: None)
    assert t.key() <= start
    sensors = sorted(v for route in t.routes for v in route if v < n)
    assert sensors == list(range(n))
    for r in range(k):
        assert all(t.route_of[v] == r and t.routes[r][t.pos[v]] == v for v in t.routes[r])
        assert t.lengths[r] == pytest.approx(t.route_length(t.routes[r]), abs=1e-9)
        assert not depot or [v for v in t.routes[r] if v >= n] == [n + r]
