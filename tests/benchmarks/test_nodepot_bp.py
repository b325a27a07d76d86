"""Branch and price decides tiny cases as brute force does, every closed leaf's certificate survives
enumeration of the leaf's legal columns, and the branching rules, the pricer under them and the LP
under them obey their laws."""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

pytest.importorskip("ortools")
pytest.importorskip("pyscipopt")
import nodepot_bound as nb  # after the skips: CP-SAT and SCIP are [bench] extras
import nodepot_bp as bp
import nodepot_reference as nr
import nodepot_verify as nv
from op_scip import Rules, ScipPricer

from tests.benchmarks.test_nodepot_bound import (
    OUTLIER,
    PAIRS,
    RANDOM7,
    SQUARE,
    brute_force,
    closed,
    columns,
    dist_of,
)

RANDOM8 = [(float(x), float(y)) for x, y in np.random.default_rng(3).uniform(0, 100, size=(8, 2))]
# at its K = 3 optimum the root LP solution is fractional: the tree branches (3 nodes, one closed)
BRANCHING9 = [(float(x), float(y)) for x, y in np.random.default_rng(17).integers(0, 100, size=(9, 2))]
# 0.5 % below its K = 3 optimum the root LP is exactly 3: only the tree proves the cap infeasible
GAP9 = [(float(x), float(y)) for x, y in np.random.default_rng(1116).integers(0, 100, size=(9, 2))]


@st.composite
def rules_on(draw: st.DrawFn, n: int) -> Rules:
    """Rules from a random sequence of together / apart decisions on free pairs."""
    rules = Rules()
    for _ in range(draw(st.integers(0, 4))):
        i, j = draw(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)))
        if i == j or j in rules.group(i) or (min(i, j), max(i, j)) in rules.apart:
            continue
        if any((min(a, b), max(a, b)) in rules.apart for a in rules.group(i) for b in rules.group(j)):
            continue  # merging would put an apart pair in one group: such a node has no legal cover
        rules = rules.together(i, j) if draw(st.booleans()) else rules.separate(i, j)
    return rules


def point_sets(n: int, count: int) -> st.SearchStrategy[list[list[int]]]:
    """`count` non-empty sorted sets of points 0..n-1 (columns, not necessarily short enough)."""
    one = st.lists(st.integers(0, n - 1), min_size=1, max_size=n).map(lambda v: sorted(set(v)))
    return st.lists(one, min_size=count, max_size=count)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_repair_leaves_a_legal_subsequence(data: st.DataObject) -> None:
    n = 8
    rules = data.draw(rules_on(n))
    col = data.draw(st.permutations(range(n)).map(lambda p: p[: data.draw(st.integers(0, n))]))
    fixed = rules.repair(col)
    assert rules.legal(fixed)
    assert fixed == [v for v in col if v in set(fixed)]  # a subsequence: the path is no longer
    if rules.legal(col):
        assert fixed == list(col)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), min_size=5, max_size=7, unique=True),
       st.lists(st.integers(0, 9), min_size=7, max_size=7), st.floats(40.0, 140.0), st.data())
def test_scip_pricing_under_rules_and_cut_penalties_finds_the_best_legal_column(
    raw: list[tuple[int, int]], prizes: list[int], cap: float, data: st.DataObject
) -> None:
    n = len(raw)
    dist = dist_of([(float(x), float(y)) for x, y in raw])
    prize = prizes[:n]
    rules = data.draw(rules_on(n))
    triples = data.draw(st.lists(st.sampled_from(list(itertools.combinations(range(n), 3))), max_size=4, unique=True))
    penalties = [(t, data.draw(st.integers(0, 6))) for t in triples]  # none at all, too
    held = [sum(prize[v] for v in rules.group(i)) for i in range(n)]
    # the pricer's domain: legal columns of >= 2 points, each in a group of positive prize
    multi = [c for c in columns(dist, cap) if len(c) >= 2 and rules.legal(c) and all(held[i] > 0 for i in c)]

    def value(c: tuple[int, ...] | list[int]) -> int:
        return sum(prize[i] for i in c) - sum(q for t, q in penalties if len(set(t) & set(c)) >= 2)

    best = max((value(c) for c in multi), default=0)
    pricer = ScipPricer(dist, cap, penalty_rows=data.draw(st.sampled_from(["pairs", "hull", "edges"])))
    assert pricer.find(prize, best + 1, 10.0, rules, penalties)[0] == "INFEASIBLE"
    if best > 0:
        status, tour = pricer.find(prize, best, 10.0, rules, penalties)
        assert status == "FEASIBLE" and tour is not None
        assert rules.legal(tour) and value(tour) >= best
        assert nb.path_length(dist, tour) <= cap * (1 + nb.CAP_SLACK)


def test_the_scip_pricer_refuses_an_unknown_option() -> None:
    dist = dist_of([(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)])
    with pytest.raises(ValueError, match="penalty_rows 'pairs', 'hull' or 'edges', got 'all'"):
        ScipPricer(dist, 10.0, penalty_rows="all")
    with pytest.raises(ValueError, match="separation 'components' or 'tree', got 'flow'"):
        ScipPricer(dist, 10.0, separation="flow")


def test_subset_row_separation_is_every_violated_triple() -> None:
    rng = np.random.default_rng(5)
    n = 7
    cols = [sorted(rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False).tolist()) for _ in range(9)]
    x = rng.uniform(0, 0.8, size=len(cols))
    a = nb.incidence(n, cols)
    want = sorted((-sum(x[c] for c, col in enumerate(cols) if len(set(t) & set(col)) >= 2), t)
                  for t in itertools.combinations(range(n), 3)
                  if sum(x[c] for c, col in enumerate(cols) if len(set(t) & set(col)) >= 2) > 1 + nb.SR_VIOLATION)
    assert want  # the draw has violated triples
    assert nb.separate_sr(a, x, [], 1000) == [t for _, t in want]
    assert nb.separate_sr(a, x, [want[0][1]], 2) == [t for _, t in want[1:3]]  # known cuts are skipped
    assert nb.sr_rows(a, [t for _, t in want]).tolist() == [
        [float(len(set(t) & set(col)) >= 2) for col in cols] for _, t in want]


@pytest.mark.parametrize(("xy", "k", "factor"), [(GAP9, 3, 0.995), (BRANCHING9, 3, 0.999), (RANDOM8, 2, 0.999),
                                                 (RANDOM8, 3, 1.02), (RANDOM7, 3, 1.05), (BRANCHING9, 3, 1.01)])
def test_subset_row_cuts_keep_the_lp_exact_and_the_certificate_true(
    xy: list[tuple[float, float]], k: int, factor: float
) -> None:
    # GAP9 0.5 % below its optimum: the LP without cuts is exactly 3; the cuts prove it at the root
    dist = dist_of(xy)
    opt = brute_force(dist, k)
    cap = opt * factor
    got = nb.lp_bound(dist, k, cap, seconds=60.0, sr_cuts=10)
    assert got.ended in ("converged", "proven")
    if got.proven:
        assert factor < 1  # a certificate only where the cap is really infeasible
        check_certificate(dist, cap, Rules(), k, got.prize, got.upper, got.cuts, got.cut_prize)
    else:
        assert factor >= 1 and got.lp_value <= k + 1e-9
        assert got.lp_value == pytest.approx(enumerated_lp(dist, cap, Rules(), got.cuts), abs=1e-6)
        assert got.lp_value >= enumerated_lp(dist, cap, Rules()) - 1e-9  # cuts only raise the LP
    if (xy, factor) == (GAP9, 0.995):
        assert got.proven and got.cuts


def test_cuts_of_dual_zero_make_room_and_the_lp_stays_exact() -> None:
    dropped = 0
    for xy, k, factor in [(GAP9, 3, 0.995), (BRANCHING9, 3, 0.999), (RANDOM8, 3, 1.02)]:
        dist = dist_of(xy)
        cap = brute_force(dist, k) * factor
        got = nb.lp_bound(dist, k, cap, seconds=60.0, sr_cuts=10, sr_max=2)  # the later cuts need the room
        assert got.ended in ("converged", "proven") and len(got.cuts) <= 2
        if got.proven:
            check_certificate(dist, cap, Rules(), k, got.prize, got.upper, got.cuts, got.cut_prize)
        else:
            assert got.lp_value == pytest.approx(enumerated_lp(dist, cap, Rules(), got.cuts), abs=1e-6)
        dropped += got.cuts_dropped
    assert dropped > 0  # the cap was reached and cuts left
    # a pool of more cuts than the cap (an earlier run's, under a larger cap) is no trouble either
    dist = dist_of(GAP9)
    cap = brute_force(dist, 3) * 1.01
    pool = list(itertools.combinations(range(5), 3))
    got = nb.lp_bound(dist, 3, cap, seconds=60.0, sr_cuts=10, cut_pool=pool, sr_max=2)
    assert got.ended == "converged"
    assert got.lp_value == pytest.approx(enumerated_lp(dist, cap, Rules(), got.cuts), abs=1e-6)


def test_the_strongest_cuts_are_those_of_largest_dual_and_keep_the_lp() -> None:
    dist = dist_of(GAP9)
    cap = brute_force(dist, 3) * 1.01
    got = nb.lp_bound(dist, 3, cap, seconds=60.0, sr_cuts=10, cut_pool=list(itertools.combinations(range(6), 3)))
    a = nb.incidence(len(dist), got.cols)
    res = nb.covering_lp(a, [], got.cuts)
    sigma = np.maximum(-np.asarray(res.ineqlin.marginals), 0.0)[len(dist):]
    positive = int((sigma > 1e-12).sum())
    assert 0 < positive < len(got.cuts)  # some cuts bind, some do not
    strongest = nb.strongest_cuts(len(dist), got.cols, got.cuts, positive)
    assert len(strongest) == positive and set(strongest) <= set(got.cuts)
    assert min(sigma[got.cuts.index(t)] for t in strongest) >= max(
        sigma[i] for i, t in enumerate(got.cuts) if t not in strongest)
    # without the cuts of dual 0 the restricted LP keeps its optimum
    assert nb.covering_lp(a, [], strongest).fun == pytest.approx(res.fun, abs=1e-9)
    assert nb.strongest_cuts(len(dist), got.cols, got.cuts, len(got.cuts)) == got.cuts


def check_certificate(dist: nb.Matrix, cap: float, rules: Rules, k: int, prize: list[int], upper: int,
                      cuts: list[tuple[int, int, int]] | list[list[int]], cut_prize: list[int]) -> None:
    """sum(p) - sum(q) > K U, and every legal column's value p(c) - q(cuts holding two of c) <= U."""
    assert len(cuts) == len(cut_prize) and min(cut_prize, default=0) >= 0 and min(prize) >= 0
    assert sum(prize) - sum(cut_prize) > k * upper
    for col in columns(dist, cap):
        if rules.legal(col):
            held = sum(q for t, q in zip(cuts, cut_prize, strict=True) if len(set(t) & set(col)) >= 2)
            assert sum(prize[i] for i in col) - held <= upper


def enumerated_lp(dist: nb.Matrix, cap: float, rules: Rules, cuts: Sequence[tuple[int, int, int]] = ()) -> float:
    """The covering LP over every legal column, with lp_bound's slack (cost n + 1) for grouped points
    and a row <= 1 for each subset-row cut."""
    n = len(dist)
    cols = [c for c in columns(dist, cap) if rules.legal(c)]
    grouped = [i for i in range(n) if len(rules.group(i)) > 1]
    a = nb.incidence(n, cols)
    slack = np.zeros((n, len(grouped)))
    slack[grouped, np.arange(len(grouped))] = 1.0
    rows = np.hstack([nb.sr_rows(a, cuts), np.zeros((len(cuts), len(grouped)))])
    cost = np.concatenate([np.ones(len(cols)), np.full(len(grouped), n + 1.0)])
    res = linprog(cost, A_ub=np.vstack([-np.hstack([a, slack]), rows]),
                  b_ub=np.concatenate([-np.ones(n), np.ones(len(cuts))]), bounds=(0, None), method="highs")
    return float(res.fun)


@pytest.mark.parametrize(("xy", "k", "cap", "decisions"), [
    (RANDOM7, 2, 150.0, ()), (RANDOM7, 3, 120.0, ()), (RANDOM8, 2, 200.0, ()),
    (RANDOM7, 2, 150.0, (("together", 0, 3), ("apart", 1, 2))),
    (RANDOM8, 3, 160.0, (("apart", 0, 1), ("together", 2, 5), ("together", 5, 6))),
])
def test_column_generation_reaches_the_enumerated_lp(
    xy: list[tuple[float, float]], k: int, cap: float, decisions: tuple[tuple[str, int, int], ...]
) -> None:
    # run to the end, not stopped by a rounding artefact: the exact pricer proves no column is left
    dist = dist_of(xy)
    rules = Rules()
    for kind, i, j in decisions:
        rules = rules.together(i, j) if kind == "together" else rules.separate(i, j)
    got = nb.lp_bound(dist, k, cap, seconds=30.0, rules=rules)
    assert got.ended in ("converged", "proven")
    assert all(rules.legal(c) and nb.path_length(dist, c) <= cap * (1 + nb.CAP_SLACK) for c in got.cols)
    want = enumerated_lp(dist, cap, rules)
    if got.ended == "converged":
        assert got.lp_value == pytest.approx(want, abs=1e-6)
    else:
        assert want > k  # the certificate's claim, against the enumerated LP


def check_cover(dist: nb.Matrix, cover: list[list[int]], k: int, cap: float) -> None:
    assert len(cover) <= k
    assert sorted(v for p in cover for v in p) == list(range(len(dist)))
    assert max(closed(dist, tuple(p)) for p in cover) <= cap * (1 + nb.CAP_SLACK)


def check_leaves(dist: nb.Matrix, tree: bp.TreeResult, k: int, cap: float) -> None:
    """Every closed leaf's certificate against an enumeration of that leaf's legal columns."""
    for leaf in tree.closed:
        check_certificate(dist, cap, bp.json_rules(leaf), k, leaf["prize"], leaf["upper"], leaf["cuts"],
                          leaf["cut_prize"])


@pytest.mark.parametrize(("stall_after", "strong", "sr_cuts"), [(None, 0, 0), (1, 0, 0), (1, 4, 0), (None, 0, 10)])
@pytest.mark.parametrize(("xy", "k"), [(SQUARE, 2), (PAIRS, 2), (OUTLIER, 3), (RANDOM7, 2), (RANDOM7, 3),
                                       (RANDOM8, 2), (RANDOM8, 3), (BRANCHING9, 3)])
def test_branch_and_price_decides_tiny_cases(xy: list[tuple[float, float]], k: int, stall_after: int | None,
                                             strong: int, sr_cuts: int) -> None:
    # stall_after 1: every node branches after its first exact column, converged or not; strong 4: the
    # pair is chosen by strong branching (a different tree, the same verdicts)
    dist = dist_of(xy)
    opt = brute_force(dist, k)
    below = bp.branch_and_price(dist, k, opt * (1 - 1e-3) - 1e-9, seconds=60.0, stall_after=stall_after,
                                strong=strong, sr_cuts=sr_cuts)
    assert below.verdict == "infeasible" and below.cover is None and below.closed
    check_leaves(dist, below, k, opt * (1 - 1e-3) - 1e-9)
    # no integer master: the tree itself has to branch its way to an integral LP solution
    at = bp.branch_and_price(dist, k, opt * (1 + 1e-9) + 1e-9, seconds=60.0, master_seconds=0.0,
                             stall_after=stall_after, strong=strong, sr_cuts=sr_cuts)
    assert at.verdict == "feasible" and at.cover is not None
    check_cover(dist, at.cover, k, opt * (1 + 1e-9) + 1e-9)
    check_leaves(dist, at, k, opt * (1 + 1e-9) + 1e-9)


def test_branch_and_price_branches_to_an_optimum_the_root_lp_leaves_fractional() -> None:
    dist = dist_of(BRANCHING9)
    cap = brute_force(dist, 3) * (1 + 1e-9)
    tree = bp.branch_and_price(dist, 3, cap, seconds=60.0, master_seconds=0.0)
    assert tree.nodes > 1 and tree.max_depth >= 1 and tree.closed  # it did branch, and closed a leaf
    assert tree.verdict == "feasible" and tree.cover is not None
    check_cover(dist, tree.cover, 3, cap)
    check_leaves(dist, tree, 3, cap)  # the closed leaf's certificate, under its rules


@pytest.mark.parametrize(("stall_after", "strong"), [(None, 0), (1, 0), (1, 4)])
def test_branch_and_price_proves_a_cap_the_root_lp_cannot(stall_after: int | None, strong: int) -> None:
    dist = dist_of(GAP9)
    cap = brute_force(dist, 3) * 0.995
    root = nb.lp_bound(dist, 3, cap, seconds=30.0)
    assert root.ended == "converged" and not root.proven and root.lp_value <= 3 + 1e-9
    tree = bp.branch_and_price(dist, 3, cap, seconds=60.0, stall_after=stall_after, strong=strong)
    assert tree.verdict == "infeasible" and tree.nodes > 1 and len(tree.closed) > 1
    check_leaves(dist, tree, 3, cap)


def test_the_stricter_second_solve_confirms_true_leaves_and_refuses_forged_ones() -> None:
    dist = dist_of(GAP9)
    cap = brute_force(dist, 3) * 0.995
    tree = bp.branch_and_price(dist, 3, cap, seconds=60.0, sr_cuts=10)
    assert tree.verdict == "infeasible" and tree.closed
    for leaf in tree.closed:
        assert nv.verify_leaf(dist, 3, cap, leaf, 30.0)["verdict"] == "verified"

    # forged: every point worth 10 and U one below the largest legal path's worth, so that the
    # arithmetic holds (K = 1) and the second solve finds the path
    most = max(len(c) for c in columns(dist, cap))
    forged_leaf = {"depth": 0, "together": [], "apart": [], "prize": [10] * len(dist), "cuts": [], "cut_prize": []}
    forged = nv.verify_leaf(dist, 1, cap, {**forged_leaf, "upper": 10 * most - 1}, 30.0)
    assert (forged["verdict"], forged["status"]) == ("refused", "FEASIBLE") and len(forged["path"]) == most
    low = nv.verify_leaf(dist, 1, cap, {**forged_leaf, "upper": 9}, 30.0)
    assert (low["verdict"], low["status"]) == ("refused", "a one-point column beats U")
    leaf = tree.closed[0]
    too_high = nv.verify_leaf(dist, 3, cap, {**leaf, "upper": sum(leaf["prize"])}, 30.0)
    assert (too_high["verdict"], too_high["status"]) == ("refused", "bad arithmetic")


def test_the_certificates_of_both_jsons_are_read_at_their_caps() -> None:
    leaf = {"depth": 1, "together": [[0, 1]], "apart": [], "prize": [1, 2], "upper": 1, "cuts": [], "cut_prize": []}
    assert nv.certificates({"target_longest": 9.0, "leaves": [leaf]}, "nodepot_bp") == [(9.0, leaf)]
    assert nv.certificates({"target_longest": 9.0, "cap": 8.5, "leaves": [leaf]}, "nodepot_bp") == [(8.5, leaf)]
    proven = {"cap": 7.0, "lp": {"proven": True, "certificate_prize": [3, 4], "certificate_upper": 3}}
    unproven = {"cap": 8.0, "lp": {"proven": False, "certificate_prize": None, "certificate_upper": None}}
    (cap, got), = nv.certificates({"target_longest": 8.0, "attempts": [unproven, proven, {"cap": 6.0, "lp": None}]},
                                  "nodepot_bound")
    assert cap == 7.0 and (got["prize"], got["upper"], got["cuts"], got["together"]) == ([3, 4], 3, [], [])


def test_the_verify_command_refuses_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "v.json"
    for bad in (["--seconds", "0"], ["--bp", str(tmp_path / "missing.json")], ["--cases", "nowhere/2"]):
        with pytest.raises(SystemExit) as exc:
            nv.main([*bad, "--out", str(out)])
        assert exc.value.code == 2
    assert not out.exists()


def test_the_integer_master_finds_a_cover_among_the_columns() -> None:
    dist = dist_of(RANDOM8)
    opt = brute_force(dist, 2)
    cols = [list(c) for c in columns(dist, opt * (1 + 1e-9))]
    cover = nr.integer_cover(len(dist), cols, 2, 10.0)
    assert cover is not None
    check_cover(dist, nr.partition(cover), 2, opt * (1 + 1e-9))
    assert nr.integer_cover(len(dist), [list(c) for c in columns(dist, opt * 0.999)], 2, 10.0) is None


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_the_branching_pair_is_free(data: st.DataObject) -> None:
    n = 6
    rules = data.draw(rules_on(n))
    cols = data.draw(point_sets(n, 4))
    x = data.draw(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
    pair = bp.branch_pair(n, cols, x, rules)
    # free: not in one group, and no apart pair between their groups (merging them would break it)
    free = [(i, j) for i, j in itertools.combinations(range(n), 2)
            if j not in rules.group(i)
            and not any((min(a, b), max(a, b)) in rules.apart for a in rules.group(i) for b in rules.group(j))]
    assert (pair is None) == (not free)
    if pair is not None:
        assert pair in free


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_the_legal_mask_is_rules_legal_per_column(data: st.DataObject) -> None:
    n = 7
    rules = data.draw(rules_on(n))
    cols = data.draw(point_sets(n, 6))
    mask = bp.legal_mask(nb.incidence(n, cols), rules)
    assert mask.tolist() == [rules.legal(c) for c in cols]


@pytest.mark.parametrize(("xy", "cap", "decisions"), [
    (RANDOM7, 150.0, ()), (RANDOM8, 160.0, (("apart", 0, 1), ("together", 2, 5))),
])
def test_the_restricted_value_over_every_legal_column_is_the_nodes_lp(
    xy: list[tuple[float, float]], cap: float, decisions: tuple[tuple[str, int, int], ...]
) -> None:
    dist = dist_of(xy)
    rules = Rules()
    for kind, i, j in decisions:
        rules = rules.together(i, j) if kind == "together" else rules.separate(i, j)
    every = [list(c) for c in columns(dist, cap)]
    a = nb.incidence(len(dist), every)
    got = bp.restricted_value(a[:, bp.legal_mask(a, rules)], rules)
    assert got == pytest.approx(enumerated_lp(dist, cap, rules), abs=1e-9)


@settings(max_examples=20, deadline=None)
@given(st.data())
def test_the_strong_branching_pair_is_free_and_scored_on_both_children(data: st.DataObject) -> None:
    n = 6
    dist = dist_of(RANDOM7[:n])
    rules = data.draw(rules_on(n))
    pool = [list(c) for c in columns(dist, 150.0)]
    cols = [c for c in pool if rules.legal(c)]
    x = data.draw(st.lists(st.floats(0.0, 1.0), min_size=len(cols), max_size=len(cols)))
    pair, scored = bp.strong_pair(n, cols, x, rules, pool, candidates=4)
    assert (pair is None) == (not bp.free_pairs(n, rules).any())
    if pair is not None:
        assert bp.free_pairs(n, rules)[min(pair), max(pair)]
    for row in scored:  # each guess is the LP over the pool's columns legal in that child
        i, j = row["pair"]
        for child, value in ((rules.together(i, j), row["together"]), (rules.separate(i, j), row["apart"])):
            a = nb.incidence(n, [c for c in pool if child.legal(c)])
            assert value == pytest.approx(bp.restricted_value(a, child), abs=1e-9)
    if scored:
        assert pair is not None and list(pair) == max(scored, key=lambda r: r["score"])["pair"]


def test_a_run_resumes_from_the_state_an_earlier_run_stored(tmp_path: Path) -> None:
    out, state = tmp_path / "bp.json", tmp_path / "state"
    args = ["--cases", "eil51/3", "--seconds", "3", "--sr-cuts", "5", "--state", str(state), "--out", str(out)]
    assert bp.main(args) == 0
    first = json.loads(out.read_text())["cases"][0]
    stored = json.loads((state / "eil51-3.json").read_text())
    assert first["started_from"] == {"columns": 0, "cuts": 0, "stored_cuts": 0}
    assert len(stored["columns"]) == first["columns"]
    assert bp.main(args) == 0
    second = json.loads(out.read_text())["cases"][0]
    assert second["started_from"] == {"columns": len(stored["columns"]), "cuts": len(stored["cuts"]),
                                      "stored_cuts": len(stored["cuts"])}
    assert second["columns"] >= first["columns"]  # the second run starts from every column of the first
    stored = json.loads((state / "eil51-3.json").read_text())
    assert bp.main([*args, "--state-cuts", "1"]) == 0  # only the strongest stored cut
    third = json.loads(out.read_text())["cases"][0]
    assert third["started_from"] == {"columns": len(stored["columns"]), "cuts": min(1, len(stored["cuts"])),
                                     "stored_cuts": len(stored["cuts"])}
    stored["target_longest"] += 1.0
    (state / "eil51-3.json").write_text(json.dumps(stored))
    with pytest.raises(ValueError, match="Expected a state of eil51/3"):
        bp.load_state(state / "eil51-3.json", "eil51", 3, stored["target_longest"] - 1.0)


def test_the_command_writes_a_row_per_case_and_refuses_bad_flags(tmp_path: Path) -> None:
    out = tmp_path / "bp.json"
    assert bp.main(["--cases", "eil51/2", "--seconds", "2", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    (row,) = doc["cases"]
    assert (row["instance"], row["k"]) == ("eil51", 2)
    assert row["verdict"] in ("open", "infeasible")  # 2 s: the root LP may not finish, and eil51 K=2 is infeasible
    assert row["verdict"] != "infeasible" or row["closed_leaves"] >= 1
    assert doc["command"].startswith("python benchmarks/nodepot_bp.py")
    for bad in (["--seconds", "0"], ["--jobs", "0"], ["--stall-after", "0"], ["--strong", "-1"], ["--sr-cuts", "-1"],
                ["--heuristic-share", "2"], ["--cases", "nowhere/2"], ["--sr-max", "0"], ["--state-cuts", "3"],
                ["--center", "1.5"], ["--cap-share", "0"], ["--cap-share", "1.5"]):
        with pytest.raises(SystemExit) as exc:
            bp.main([*bad, "--out", str(out)])
        assert exc.value.code == 2


def test_a_cap_below_the_target_is_tried_and_stored_apart(tmp_path: Path) -> None:
    out, state = tmp_path / "bp.json", tmp_path / "state"
    assert bp.main(["--cases", "eil51/2", "--seconds", "60", "--cap-share", "0.45", "--state", str(state),
                    "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["cases"]
    assert row["cap_share"] == 0.45 and row["cap"] == pytest.approx(0.45 * row["target_longest"])
    # 0.45 of the target is far below eil51 K=2's optimum (216.854): the root's certificate proves it
    assert row["verdict"] == "infeasible" and row["closed_leaves"] == 1
    ((cap, leaf),) = nv.certificates(row, "nodepot_bp")
    assert cap == row["cap"] and sum(leaf["prize"]) - sum(leaf["cut_prize"]) > 2 * leaf["upper"]
    stored = json.loads((state / "eil51-2-at-0.45.json").read_text())
    assert stored["target_longest"] == row["cap"] and not (state / "eil51-2.json").exists()
    with pytest.raises(ValueError, match="Expected cap_share"):
        bp.run_case("eil51", 2, 1.0, {"target_longest": 200.0}, cap_share=0.0)


@pytest.mark.parametrize(("xy", "k", "factor", "share"), [(RANDOM8, 2, 0.99, 0.5), (RANDOM8, 3, 0.97, 0.1),
                                                          (GAP9, 3, 0.95, 0.9), (RANDOM7, 2, 0.95, 1.0)])
def test_the_dual_center_is_strictly_inside_and_stationary(
    xy: list[tuple[float, float]], k: int, factor: float, share: float
) -> None:
    dist = dist_of(xy)
    n = len(dist)
    cap = brute_force(dist, k) * factor
    cols = [list(c) for c in columns(dist, cap)]
    cuts = list(itertools.combinations(range(4), 3))
    a = nb.incidence(n, cols)
    res = nb.covering_lp(a, [], cuts)
    assert res.fun > k  # an infeasible cap whose LP over every column says so
    u_lp = np.maximum(-np.asarray(res.ineqlin.marginals), 0.0)
    need = k + share * (res.fun - k) * (1 - 1e-3)
    u = nb.dual_center(a, [], cuts, u_lp, need)
    values = a.T @ u[:n] - nb.sr_rows(a, cuts).T @ u[n:]
    net = u[:n].sum() - u[n:].sum()
    assert (u > 0).all() and (values < 1).all() and net > need
    # the barrier's gradient vanishes there: no direction raises the sum of the logs of the slacks
    rows = np.vstack([a, -nb.sr_rows(a, cuts)]).T
    ones = np.concatenate([np.ones(n), -np.ones(len(cuts))])
    grad = -rows.T @ (1 / (1 - values)) + 1 / u + ones / (net - need)
    assert np.abs(grad * u).max() < 1e-4
    assert np.array_equal(u, nb.dual_center(a, [], cuts, u_lp, need))  # deterministic
    with pytest.raises(ValueError, match="Expected LP duals of net above"):
        nb.dual_center(a, [], cuts, u_lp, float(res.fun) + 1e-3)


@pytest.mark.parametrize(("xy", "k", "factor"), [(GAP9, 3, 0.995), (BRANCHING9, 3, 0.999), (RANDOM8, 2, 0.999),
                                                 (RANDOM8, 3, 1.02), (RANDOM7, 3, 0.97)])
def test_pricing_at_the_dual_center_proves_the_same_caps(xy: list[tuple[float, float]], k: int, factor: float) -> None:
    dist = dist_of(xy)
    cap = brute_force(dist, k) * factor
    plain = nb.lp_bound(dist, k, cap, seconds=60.0, sr_cuts=10)
    got = nb.lp_bound(dist, k, cap, seconds=60.0, sr_cuts=10, center=0.5)
    assert got.proven == plain.proven and got.ended in ("converged", "proven")
    if got.proven:
        # priced at the center: its certificate is the center's duals, not the LP's, and as true
        assert got.centered >= 1 and got.status == "INFEASIBLE"
        check_certificate(dist, cap, Rules(), k, got.prize, got.upper, got.cuts, got.cut_prize)
    else:
        assert got.lp_value == pytest.approx(enumerated_lp(dist, cap, Rules(), got.cuts), abs=1e-6)
    with pytest.raises(ValueError, match=r"Expected center in \[0, 1\]"):
        nb.lp_bound(dist, k, cap, seconds=1.0, center=1.5)
