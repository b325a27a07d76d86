"""The no-depot bound never exceeds the brute-force min-max optimum, is exact on tiny cases, and its LP
certificate survives an independent check by enumerating every column."""

from __future__ import annotations

import itertools
import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("ortools")
pytest.importorskip("pyscipopt")
import nodepot_bound as nb  # after the skips: CP-SAT and SCIP are [bench] extras
import op_scip

Matrix = nb.Matrix


def dist_of(xy: list[tuple[float, float]]) -> Matrix:
    return nb.distances(np.array(xy, dtype=np.float64).reshape(len(xy), 2))


def closed(dist: Matrix, members: tuple[int, ...]) -> float:
    """The model's path length of a point set by trying every order (0, 2 d or the best cycle)."""
    if len(members) < 2:
        return 0.0
    first, rest = members[0], members[1:]
    return min(nb.path_length(dist, [first, *p]) for p in itertools.permutations(rest))


def brute_force(dist: Matrix, k: int) -> float:
    """The min-max optimum over every assignment of the points to k paths."""
    n = len(dist)
    length = cache(lambda s: closed(dist, s))
    best = math.inf
    for labels in itertools.product(range(k), repeat=n):
        paths = [tuple(i for i in range(n) if labels[i] == q) for q in range(k)]
        best = min(best, max(length(p) for p in paths))
    return best


def columns(dist: Matrix, cap: float) -> list[tuple[int, ...]]:
    """Every point set whose closed path is <= cap."""
    n = len(dist)
    return [s for r in range(1, n + 1) for s in itertools.combinations(range(n), r) if closed(dist, s) <= cap]


def make_pricer(pricing: str, dist: Matrix, cap: float) -> nb.Pricer | nb.GsecPricer | op_scip.ScipPricer:
    if pricing == "scip":
        return op_scip.ScipPricer(dist, cap)
    return nb.GsecPricer(dist, cap) if pricing == "highs" else nb.Pricer(dist, cap)


SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]
# two tight pairs far apart: the K = 2 optimum is two two-point paths, 2 x 1 each
PAIRS = [(0.0, 0.0), (1.0, 0.0), (50.0, 0.0), (51.0, 0.0)]
# an outlier: with K = 2 it is a one-point path (length 0) and the square is the other path
OUTLIER = [*SQUARE, (1000.0, 1000.0)]
RANDOM7 = [(float(x), float(y)) for x, y in np.random.default_rng(7).uniform(0, 100, size=(7, 2))]


@pytest.mark.parametrize(("xy", "k", "optimum"), [
    (SQUARE, 2, 200.0), (SQUARE, 3, 200.0), (PAIRS, 2, 2.0), (OUTLIER, 2, 400.0), (OUTLIER, 3, 200.0),
])
def test_brute_force_of_the_fixtures(xy: list[tuple[float, float]], k: int, optimum: float) -> None:
    assert brute_force(dist_of(xy), k) == pytest.approx(optimum)


@pytest.mark.parametrize(("xy", "k"), [(SQUARE, 2), (SQUARE, 3), (PAIRS, 2), (OUTLIER, 2), (OUTLIER, 3),
                                       (RANDOM7, 2), (RANDOM7, 3)])
def test_mip_is_exact_on_tiny_cases(xy: list[tuple[float, float]], k: int) -> None:
    dist = dist_of(xy)
    opt = brute_force(dist, k)
    cap = float(dist.sum()) + 1.0  # no cap in effect
    got = nb.mip_bound(dist, k, cap, seconds=10.0)
    assert got.status == "OPTIMAL"
    assert got.best_longest == pytest.approx(opt)
    # distances are rounded down to 1e-5 of the longest one: the bound is at most n such units below
    assert opt - len(xy) * float(dist.max()) / nb.DIST_SCALE <= got.lower_bound <= opt + 1e-9
    assert got.paths is not None
    assert sorted(i for p in got.paths for i in p) == list(range(len(xy)))


@pytest.mark.parametrize(("xy", "k"), [(SQUARE, 2), (PAIRS, 2), (OUTLIER, 2), (OUTLIER, 3), (RANDOM7, 3)])
def test_a_cap_just_below_the_optimum_is_proven_infeasible_and_at_it_not(xy: list[tuple[float, float]], k: int) -> None:
    dist = dist_of(xy)
    opt = brute_force(dist, k)
    below = nb.bound_case(dist, k, opt * (1 - 1e-3) - 1e-9, seconds=5.0)
    assert below["proven_infeasible"] and below["lower_bound_strict"]
    at = nb.bound_case(dist, k, opt * (1 + 1e-9) + 1e-9, seconds=5.0)
    assert not at["proven_infeasible"]
    assert not at["lp"]["proven"]
    assert at["lower_bound"] <= opt * (1 + 1e-9) + 1e-9


@pytest.mark.parametrize(("xy", "k", "cap"), [(SQUARE, 2, 199.0), (SQUARE, 1, 399.0), (RANDOM7, 2, 150.0)])
def test_an_lp_certificate_holds_against_every_column(xy: list[tuple[float, float]], k: int, cap: float) -> None:
    dist = dist_of(xy)
    got = nb.lp_bound(dist, k, cap, seconds=5.0)
    if xy is not RANDOM7:
        assert got.proven  # the square: only singletons fit under 199; no cycle of all four under 399
    if got.proven:
        assert sum(got.prize) > k * got.upper
        assert all(p >= 0 for p in got.prize)
        for col in columns(dist, cap):  # the certificate's claim, checked without CP-SAT
            assert sum(got.prize[i] for i in col) <= got.upper
        assert brute_force(dist, k) > cap


def test_the_scaled_data_is_a_relaxation() -> None:
    dist = dist_of(RANDOM7)
    sc = nb.Scaled.of(dist, 123.456)
    assert (sc.w <= dist * sc.scale).all()
    assert sc.cap >= 123.456 * sc.scale - 1
    assert sc.cap <= 123.456 * sc.scale * (1 + 1e-9)
    with pytest.raises(ValueError, match="Expected a cap >= 0"):
        nb.Scaled.of(dist, -1.0)


@settings(max_examples=12, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 60), st.integers(0, 60)), min_size=4, max_size=6, unique=True),
       st.integers(2, 3))
def test_the_bound_never_exceeds_the_optimum(raw: list[tuple[int, int]], k: int) -> None:
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    opt = brute_force(dist, k)
    row = nb.bound_case(dist, k, opt * (1 + 1e-9) + 1e-9, seconds=2.0)
    assert not row["proven_infeasible"]
    assert row["lower_bound"] <= opt * (1 + 1e-9) + 1e-9


@settings(max_examples=10, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), min_size=4, max_size=7, unique=True),
       st.lists(st.integers(0, 9), min_size=7, max_size=7), st.floats(20.0, 120.0), st.sampled_from(["highs", "cpsat", "scip"]))
def test_pricing_finds_the_best_column_and_proves_nothing_beats_it(
    raw: list[tuple[int, int]], prizes: list[int], cap: float, pricing: str
) -> None:
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    prize = prizes[: len(raw)]
    # the pricers answer for columns with >= 2 points of positive prize (the LP handles one-point ones)
    multi = [c for c in columns(dist, cap) if sum(prize[i] > 0 for i in c) >= 2]
    best = max((sum(prize[i] for i in c) for c in multi), default=0)
    pricer = make_pricer(pricing, dist, cap)
    status, tour = pricer.find(prize, best + 1, 10.0)
    assert status == "INFEASIBLE"  # the law the certificate rests on: no column beats the best one
    if best > 0:
        status, tour = pricer.find(prize, best, 10.0)
        assert status == "FEASIBLE" and tour is not None
        assert sum(prize[i] for i in tour) >= best
        assert nb.path_length(dist, tour) <= cap * (1 + 1e-6)


@settings(max_examples=40, deadline=None)
@given(st.integers(5, 12).flatmap(lambda n: st.tuples(
    st.lists(st.tuples(st.integers(0, 50), st.integers(0, 50)), min_size=n, max_size=n, unique=True),
    st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n),
    st.lists(st.lists(st.integers(0, n - 1), min_size=3, max_size=3, unique=True), max_size=6),
    st.floats(0.0, 1.0), st.floats(30.0, 150.0), st.integers(0, n - 1), st.integers(0, 3))))
def test_the_heuristic_grows_paths_that_fit_and_never_lose_value_to_the_cuts(
    case: tuple[list[tuple[int, int]], list[float], list[list[int]], float, float, int, int]
) -> None:
    raw, prizes, triples, dual, cap, start, seed = case
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    prize = np.asarray(prizes)
    cuts = np.zeros((len(triples), len(raw)))
    for row, t in enumerate(triples):
        cuts[row, t] = 1.0
    sigma = np.full(len(triples), dual)

    def value(tour: list[int]) -> float:  # the column's LP value, straight from the definition
        return float(prize[tour].sum()) - sum(dual for t in triples if len(set(t) & set(tour)) >= 2)

    heur = nb.Orienteering(dist, cap, np.random.default_rng(seed))
    grown = heur.grow([start], prize, cuts, sigma)
    assert start in grown and len(set(grown)) == len(grown)
    assert nb.path_length(dist, grown) <= cap + 1e-9
    # every insertion gains: the grown path is worth at least its start, cuts and all
    assert heur.value(grown, prize, cuts, sigma) == pytest.approx(value(grown))
    assert value(grown) >= value([start]) - 1e-12
    for tour in heur.search([start], prize, rounds=4, cuts=cuts, sigma=sigma):
        assert nb.path_length(dist, tour) <= cap + 1e-9 and len(set(tour)) == len(tour)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scip_and_highs_pricing_agree_where_fractional_cuts_matter(seed: int) -> None:
    # 16 points: large enough that SCIP's LP points are fractional and the handler's max-flow
    # separation (not only its integer-subtour check) has to cut them off
    rng = np.random.default_rng(seed)
    dist = dist_of([(float(x), float(y)) for x, y in rng.uniform(0, 100, size=(16, 2))])
    prize = [int(v) for v in rng.integers(1, 50, size=16)]
    cap = 220.0
    scip = op_scip.ScipPricer(dist, cap)
    best = 0  # the most prize a closed path <= cap holds, by bisection on the SCIP pricer
    high = sum(prize) + 1
    while high - best > 1:
        mid = (best + high) // 2
        status, tour = scip.find(prize, mid, 120.0)
        assert status in ("FEASIBLE", "INFEASIBLE")
        if status == "FEASIBLE":
            assert tour is not None and nb.path_length(dist, tour) <= cap * (1 + nb.CAP_SLACK)
            best = max(mid, sum(prize[i] for i in tour))
        else:
            high = mid
    assert scip.stats["fractional_cuts"] > 0
    highs = nb.GsecPricer(dist, cap)
    assert highs.find(prize, best, 120.0)[0] == "FEASIBLE"
    assert highs.find(prize, best + 1, 120.0)[0] == "INFEASIBLE"


def test_a_first_share_of_one_runs_the_target_only() -> None:
    # --first-share 1 leaves no time to bisect: one attempt, not a crash on a zero time budget
    known = {(r["instance"], int(r["k"])): r for r in json.loads(nb.BEST_KNOWN.read_text())["cases"]}
    row = nb.run_case("eil51", 2, 2.0, known["eil51", 2], first_share=1.0)
    assert len(row["attempts"]) == 1
    assert row["attempts"][0]["cap"] == row["target_longest"]


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 8).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.integers(0, 9), min_size=n * (n - 1) // 2, max_size=n * (n - 1) // 2))))
def test_the_cut_tree_holds_every_pairs_minimum_cut(graph: tuple[int, list[int]]) -> None:
    # the law the subtour separation rests on: for every pair the lightest tree edge between them is
    # a minimum cut, and every tree edge's side has exactly that edge's weight as its cut capacity
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_flow

    n, caps = graph
    w = np.zeros((n, n), dtype=np.int32)
    w[np.triu_indices(n, 1)] = caps
    w = w + w.T
    g = csr_matrix(w)
    weight, sides = op_scip.cut_tree(g)
    for v in range(1, n):
        side = np.isin(np.arange(n), sorted(sides[v]))
        assert 0 < side.sum() < n
        assert weight[v] == w[np.ix_(side, ~side)].sum()
    for u, v in itertools.combinations(range(n), 2):
        between = [weight[e] for e in range(1, n) if (u in sides[e]) != (v in sides[e])]
        assert min(between) == maximum_flow(g, u, v).flow_value


def test_the_command_writes_every_case_in_order_and_refuses_bad_flags(tmp_path: Path) -> None:
    out = tmp_path / "bound.json"
    assert nb.main(["--cases", "eil51/3,eil51/2", "--seconds", "1", "--first-share", "1", "--jobs", "2",
                    "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [(r["instance"], r["k"]) for r in doc["cases"]] == [("eil51", 3), ("eil51", 2)]
    assert all(len(r["attempts"]) == 1 for r in doc["cases"]) and doc["wall_s"] > 0
    for bad in (["--seconds", "0"], ["--jobs", "0"], ["--first-share", "0"], ["--cases", "nowhere/2"]):
        with pytest.raises(SystemExit) as exc:
            nb.main([*bad, "--out", str(out)])
        assert exc.value.code == 2
