"""The benchmark's independent evaluator and its baselines, on hand-checkable and reference cases."""

from __future__ import annotations

import itertools
import json
import math

import baselines as bl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.benchmarks.conftest import needs
from tests.conftest import MTSP_REFERENCE as REFERENCE
from tests.conftest import TSPLIB

Points = dict[str, tuple[float, float]]


def _tsp(name: str) -> dict[str, tuple[float, float]]:
    # A local reader on purpose: the evaluator's check must not lean on the planner's reader.
    points: dict[str, tuple[float, float]] = {}
    inside = False
    for line in (TSPLIB / f"{name}.tsp").read_text().splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "NODE_COORD_SECTION":
            inside = True
        elif words[0] == "EOF":
            break
        elif inside:
            points[words[0]] = (float(words[1]), float(words[2]))
    return points


def test_closed_length_of_the_hand_fixtures(square4: Points, line3: Points, one_point: Points) -> None:
    assert bl.closed_length(list(square4.values()), None) == pytest.approx(400.0)
    assert bl.closed_length(list(line3.values()), None) == pytest.approx(40.0)
    assert bl.closed_length(list(one_point.values()), None) == 0.0
    # depot at the origin corner: 0 -> (100,0) -> (100,100) -> (0,100) -> 0 is the perimeter too
    assert bl.closed_length([(100.0, 0.0), (100.0, 100.0), (0.0, 100.0)], (0.0, 0.0)) == pytest.approx(400.0)
    assert bl.closed_length([], (3.0, 4.0)) == 0.0


def test_evaluate_measures_and_costs(square4: Points) -> None:
    ev = bl.evaluate(square4, [["a", "b"], ["c", "d"], []])
    assert ev.lengths == pytest.approx((200.0, 200.0, 0.0))
    assert (ev.longest, ev.shortest, ev.total) == pytest.approx((200.0, 0.0, 400.0))
    assert ev.cost(4.0) == pytest.approx(2 * 200.0**4)
    assert ev.sensors_per_path == (2, 2, 0)


@pytest.mark.parametrize(
    ("paths", "message"),
    [
        ([["a", "b"], ["b", "c", "d"]], "twice"),
        ([["a", "b", "c"]], "all 4 sensors"),
        ([["a", "b", "c", "d", "zz"]], "known sensor"),
        ([], "k >= 1"),
    ],
)
def test_evaluate_rejects_bad_solutions(square4: Points, paths: list[list[str]], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        bl.evaluate(square4, paths)


@pytest.mark.parametrize("name", ["minmax_depot1_mtsplib.json", "minmax_depot1_large_m10.json"])
def test_evaluator_reproduces_every_reference_length(name: str) -> None:
    solutions = json.loads((REFERENCE / name).read_text())["solutions"]
    assert solutions
    for sol in solutions:
        points = _tsp(sol["instance"])
        depot = points.pop(str(sol["depot"]))
        routes = [[str(v) for v in r[1:-1]] for r in sol["routes"]]
        ev = bl.evaluate(points, routes, depot)
        assert ev.lengths == pytest.approx(sol["lengths"], abs=1e-3)
        assert ev.longest == pytest.approx(sol["max_len"], abs=1e-3)
        assert ev.total == pytest.approx(sol["sum_len"], abs=1e-3)


def _brute_force_cut(points: dict[str, tuple[float, float]], tour: list[str], k: int) -> float:
    n = len(tour)
    best = math.inf
    for cuts in itertools.combinations(range(n), k):
        segs = [[tour[j % n] for j in range(a, b)] for a, b in zip(cuts, [*cuts[1:], cuts[0] + n], strict=True)]
        best = min(best, max(bl.closed_length([points[s] for s in seg], None) for seg in segs))
    return best


coords = st.floats(min_value=0.0, max_value=1000.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(xy=st.lists(st.tuples(coords, coords), min_size=2, max_size=8), k=st.integers(1, 4))
def test_cut_tour_is_a_cover_in_tour_order_and_optimal(xy: list[tuple[float, float]], k: int) -> None:
    points = {f"p{i}": p for i, p in enumerate(xy)}
    tour = list(points)
    paths = bl.cut_tour(points, tour, k)
    assert len(paths) == k
    bl.evaluate(points, paths)  # raises unless every point is on exactly one path
    flat = [s for p in paths if p for s in p]
    start = tour.index(flat[0])
    assert flat == tour[start:] + tour[:start]  # contiguous pieces of the tour, in order
    got = max(bl.closed_length([points[s] for s in p], None) for p in paths)
    if k < len(tour):
        assert got <= _brute_force_cut(points, tour, k) * (1 + 1e-6) + 1e-6


def test_cut_tour_with_one_path_is_the_tour(square4: Points) -> None:
    assert bl.cut_tour(square4, ["a", "b", "c", "d"], 1) == [["a", "b", "c", "d"]]
    assert bl.cut_tour(square4, ["a", "b"], 3) == [["a"], ["b"], []]


@pytest.mark.bench
def test_kmeans_elkai_covers_every_sensor() -> None:
    needs("elkai")
    points = _tsp("eil51")
    for k in (1, 3, 7):
        ev = bl.evaluate(points, bl.kmeans_elkai(points, k))
        assert len(ev.lengths) == k
    tour = bl.elkai_tour(points, sorted(points))
    # eil51's best unrounded tour is 428.87 (tests/data/tsplib/README.md): LKH gets within 1 %
    assert bl.closed_length([points[s] for s in tour], None) <= 428.88 * 1.01


@pytest.mark.bench
def test_ortools_minmax_depot_on_a_square(square4: Points) -> None:
    needs("ortools")
    routes = bl.ortools_minmax_depot(square4, (50.0, 50.0), 2, time_limit_s=0.5)
    assert routes is not None
    ev = bl.evaluate(square4, routes, (50.0, 50.0))
    # two corners each: centre -> a -> b -> centre is 2 * 70.71 + 100; nothing better splits 2/2
    assert ev.longest == pytest.approx(100.0 + 2 * math.hypot(50.0, 50.0), rel=1e-4)


@settings(max_examples=60, deadline=None)
@given(xy=st.lists(st.tuples(coords, coords), min_size=1, max_size=12), shift=st.integers(0, 11),
       depot=st.none() | st.tuples(coords, coords))
def test_a_closed_length_ignores_rotation_and_direction(
    xy: list[tuple[float, float]], shift: int, depot: tuple[float, float] | None
) -> None:
    # Without a depot a closed path has no start; with one, reversing still gives the same loop.
    rotated = xy[shift % len(xy):] + xy[:shift % len(xy)]
    base = bl.closed_length(xy, depot)
    assert bl.closed_length(xy[::-1], depot) == pytest.approx(base, rel=1e-9, abs=1e-9)
    if depot is None:
        assert bl.closed_length(rotated, None) == pytest.approx(base, rel=1e-9, abs=1e-9)
    # the triangle inequality: a loop through p and q is at least 2 d(p, q) long
    stops = [*xy, depot] if depot is not None else xy
    far = max(math.dist(p, q) for p in stops for q in stops)
    assert base >= 2 * far - 1e-6


@pytest.mark.bench
def test_kmeans_elkai_is_deterministic() -> None:
    needs("elkai")
    points = _tsp("berlin52")
    assert bl.kmeans_elkai(points, 5, seed=3) == bl.kmeans_elkai(points, 5, seed=3)
