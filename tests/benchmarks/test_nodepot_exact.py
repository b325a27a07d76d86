"""The exact K-cycle model of benchmarks/nodepot_exact.py against brute force, and its command."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("pyscipopt")
import nodepot_exact as ne  # after the skip: SCIP is a [bench] extra
from nodepot_bound import Matrix, path_length

from tests.benchmarks.test_nodepot_bound import (
    OUTLIER,
    PAIRS,
    RANDOM7,
    SQUARE,
    brute_force,
    dist_of,
)

# a 3 x 4 grid of step 10: its minimum 2-factor is 120 (every point on two unit steps), and with
# K = 2 a path of <= 2 points leaves a cycle of >= 10 points, >= 120 - 2 x 2 x 10 = 80, above the
# optimum (two 3 x 2 blocks, 60 each): the model runs with cycles only
GRID = [(10.0 * i, 10.0 * j) for i in range(3) for j in range(4)]
JITTERED = [(x + float(dx), y + float(dy))
            for (x, y), (dx, dy) in zip(GRID, np.random.default_rng(5).uniform(-2, 2, size=(12, 2)), strict=True)]


def subset_tours(dist: Matrix) -> list[float]:
    """The model's closed path length of every point set (bit mask), by Held-Karp."""
    n = len(dist)
    best = [0.0] * (1 << n)
    for mask in range(1, 1 << n):
        members = [v for v in range(n) if mask >> v & 1]
        if len(members) == 2:
            best[mask] = 2 * float(dist[members[0], members[1]])
        elif len(members) > 2:
            first = members[0]
            reach = {(1 << first | 1 << v, v): float(dist[first, v]) for v in members[1:]}
            for size in range(3, len(members) + 1):
                for sub in itertools.combinations(members[1:], size - 1):
                    sm = 1 << first | sum(1 << v for v in sub)
                    for v in sub:
                        prev = sm ^ (1 << v)
                        reach[sm, v] = min(reach[prev, u] + float(dist[u, v]) for u in sub if u != v)
            best[mask] = min(reach[mask, v] + float(dist[v, first]) for v in members[1:])
    return best


def partition_optimum(dist: Matrix, k: int) -> float:
    """The min-max optimum over every split of the points into k sets (empty ones allowed)."""
    n = len(dist)
    tour = subset_tours(dist)
    full = (1 << n) - 1

    def split(mask: int, paths: int) -> float:
        if paths == 1:
            return tour[mask]
        low = mask & -mask  # the lowest point's set: every split counted once
        best = math.inf
        rest = mask ^ low
        sub = rest
        while True:
            part = sub | low
            best = min(best, max(tour[part], split(mask ^ part, paths - 1) if mask ^ part else 0.0))
            if sub == 0:
                break
            sub = (sub - 1) & rest
        return best

    return split(full, k)


@pytest.mark.parametrize(("xy", "k"), [(SQUARE, 2), (SQUARE, 3), (PAIRS, 2), (OUTLIER, 2), (OUTLIER, 3),
                                       (RANDOM7, 2), (RANDOM7, 3), (SQUARE[:2], 3)])
def test_the_model_is_exact_on_tiny_cases_with_small_paths(xy: list[tuple[float, float]], k: int) -> None:
    dist = dist_of(xy)
    opt = brute_force(dist, k)
    got = ne.solve(dist, k, float(dist.sum()) + 1.0, seconds=20.0)
    assert got.status == "OPTIMAL" and not got.small_excluded
    assert got.best_longest == pytest.approx(opt)
    assert got.lower_bound == pytest.approx(opt) and got.lower_bound <= opt + 1e-9
    assert got.paths is not None and sorted(v for p in got.paths for v in p) == list(range(len(xy)))


@pytest.mark.parametrize("xy", [GRID, JITTERED])
def test_where_the_bound_excludes_small_paths_the_cycles_model_is_exact(xy: list[tuple[float, float]]) -> None:
    dist = dist_of(xy)
    opt = partition_optimum(dist, 2)
    if xy is GRID:
        assert opt == pytest.approx(60.0)
        assert ne.two_factor(dist) == pytest.approx(120.0)
    assert ne.small_paths_bound(dist, 2, ne.two_factor(dist)) > opt
    got = ne.solve(dist, 2, opt * (1 + 1e-9), seconds=60.0)
    assert got.small_excluded and got.status == "OPTIMAL"
    assert got.best_longest == pytest.approx(opt)
    below = ne.solve(dist, 2, opt * (1 - 1e-4), seconds=60.0)
    assert below.status == "INFEASIBLE" and below.lower_bound == opt * (1 - 1e-4)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 60), st.integers(0, 60)), min_size=3, max_size=7, unique=True),
       st.integers(1, 3))
def test_the_optimum_is_brute_forces_and_just_below_it_nothing_fits(raw: list[tuple[int, int]], k: int) -> None:
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    opt = brute_force(dist, k)
    got = ne.solve(dist, k, float(dist.sum()) + 1.0, seconds=20.0)
    assert got.status == "OPTIMAL" and got.best_longest == pytest.approx(opt, abs=1e-9)
    assert got.paths is not None and max(path_length(dist, p) for p in got.paths) == got.best_longest
    if opt > 0:  # 1e-4 below: beyond SCIP's row tolerance (1e-6 of the cap), inside it a plan is UNKNOWN
        assert ne.solve(dist, k, opt * (1 - 1e-4), seconds=20.0).status == "INFEASIBLE"
        near = ne.solve(dist, k, opt * (1 - 1e-7), seconds=20.0)
        assert near.status in ("INFEASIBLE", "UNKNOWN") and near.lower_bound <= opt * (1 - 1e-7)
    at = ne.solve(dist, k, opt * (1 + 1e-9) + 1e-12, seconds=20.0)
    assert at.status == "OPTIMAL" and at.lower_bound <= opt + 1e-9


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), min_size=5, max_size=7, unique=True),
       st.integers(2, 3))
def test_every_plan_with_a_small_path_is_at_least_the_small_paths_bound(raw: list[tuple[int, int]], k: int) -> None:
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    n = len(dist)
    tour = subset_tours(dist)
    factor = ne.two_factor(dist)
    bound = ne.small_paths_bound(dist, k, factor)
    for labels in itertools.product(range(k), repeat=n):
        masks = [sum(1 << v for v in range(n) if labels[v] == c) for c in range(k)]
        if any(m.bit_count() <= 2 for m in masks):
            assert max(tour[m] for m in masks) >= bound - 1e-9
    # the 2-factor bound is below every split into cycles of >= 3 points
    for labels in itertools.product(range(2), repeat=n):
        masks = [sum(1 << v for v in range(n) if labels[v] == c) for c in range(2)]
        if all(m.bit_count() >= 3 for m in masks) or 0 in masks:
            assert sum(tour[m] for m in masks) >= factor - 1e-9


def test_a_start_that_fits_is_the_incumbent_and_one_that_does_not_is_ignored() -> None:
    dist = dist_of(GRID)
    blocks = [[0, 4, 8, 9, 5, 1], [2, 6, 10, 11, 7, 3]]  # the two 3 x 2 blocks, 60 each (the optimum)
    assert max(path_length(dist, p) for p in blocks) == pytest.approx(60.0)
    got = ne.solve(dist, 2, 60.0, seconds=60.0, start=blocks)
    assert got.status == "OPTIMAL" and got.best_longest == pytest.approx(60.0)
    # a start longer than the cap is not a solution of the model: the search goes on without it
    assert ne.solve(dist, 2, 59.0, seconds=60.0, start=blocks).status == "INFEASIBLE"


def test_a_relabelled_solve_reports_the_plan_in_the_original_points() -> None:
    dist = dist_of(RANDOM7)
    ids = [f"p{v}" for v in range(len(dist))]
    opt = brute_force(dist, 2)
    plain = ne.run_one(dist, 2, opt * (1 + 1e-9), 20.0, None, ids, None)
    moved = ne.run_one(dist, 2, opt * (1 + 1e-9), 20.0, None, ids, 3)
    assert plain["status"] == moved["status"] == "OPTIMAL"
    assert moved["best_longest"] == pytest.approx(opt) and moved["relabel_seed"] == 3
    index = {p: i for i, p in enumerate(ids)}
    paths = [[index[p] for p in path] for path in moved["paths"]]
    assert sorted(v for p in paths for v in p) == list(range(len(ids)))
    assert max(path_length(dist, p) for p in paths) == pytest.approx(opt)


def test_bad_input_is_refused() -> None:
    dist = dist_of(SQUARE)
    for k, cap, seconds in ((0, 10.0, 1.0), (2, -1.0, 1.0), (2, 10.0, 0.0)):
        with pytest.raises(ValueError, match="Expected"):
            ne.solve(dist, k, cap, seconds)


def test_the_command_writes_a_row_per_case_and_refuses_bad_flags(tmp_path: Path) -> None:
    out = tmp_path / "exact.json"
    assert ne.main(["--cases", "eil51/2", "--seconds", "2", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    (row,) = doc["cases"]
    assert (row["instance"], row["k"], row["n"]) == ("eil51", 2, 51)
    assert set(row["runs"]) == {"target", "best_known"}
    assert row["lower_bound"] <= row["best_known_longest"] + 1e-9
    start = row["runs"]["best_known"][0]
    assert start["best_longest"] == pytest.approx(row["best_known_longest"])  # the start is the incumbent
    assert row["proofs"]["runs"] == 2 and row["proofs"]["optimum_runs"] == 1
    assert ne.main(["--render", str(out)]) == 0  # the verdicts again, from the stored runs
    assert json.loads(out.read_text())["cases"][0]["lower_bound"] == row["lower_bound"]
    for bad in (["--render", str(tmp_path / "none.json")],):
        with pytest.raises(SystemExit) as exc:
            ne.main(bad)
        assert exc.value.code == 2
    for bad in (["--seconds", "0"], ["--jobs", "0"], ["--cases", "nowhere/2"]):
        with pytest.raises(SystemExit) as exc:
            ne.main([*bad, "--out", str(out)])
        assert exc.value.code == 2


def run(status: str, bound: float, best: float | None = None) -> dict[str, object]:
    return {"status": status, "lower_bound": bound, "best_longest": best}


def test_each_runs_proof_stands_alone_and_runs_that_contradict_stop() -> None:
    target = 100.0
    got = ne.verdicts({"target": [run("UNKNOWN", 98.0), run("INFEASIBLE", 100.0)],
                       "best_known": [run("OPTIMAL", 101.5, 101.5), run("UNKNOWN", 99.0, 101.5)]}, target)
    assert got["target_proven_infeasible"] and got["optimum"] == 101.5 and got["lower_bound"] == 101.5
    assert got["proofs"] == {"target_infeasible": 2, "optimal": 1, "runs": 4, "optimum_runs": 2}
    # an optimum above the target proves the target infeasible without a run at the target
    alone = ne.verdicts({"target": [run("UNKNOWN", 97.0)], "best_known": [run("OPTIMAL", 100.5, 100.5)]}, target)
    assert alone["target_proven_infeasible"] and alone["bound_over_target"] == pytest.approx(1.005)
    open_case = ne.verdicts({"target": [run("UNKNOWN", 97.0)], "best_known": [run("UNKNOWN", 98.0, 101.0)]}, target)
    assert not open_case["target_proven_infeasible"] and open_case["optimum"] is None
    with pytest.raises(RuntimeError, match="below the proven bound"):
        ne.verdicts({"target": [run("INFEASIBLE", 100.0)], "best_known": [run("UNKNOWN", 95.0, 99.0)]}, target)
