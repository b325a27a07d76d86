"""The no-depot reference search returns valid, re-measured solutions, and its committed JSON holds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import baselines as bl
import nodepot_reference as nr
import numpy as np
import pytest

from tests.conftest import REPO

RESULT = REPO / "benchmarks" / "results" / "nodepot_best_known.json"


def test_held_karp_and_the_lower_bound_on_a_square(square4: dict[str, tuple[float, float]]) -> None:
    xy = np.array([square4[s] for s in sorted(square4)])
    dist = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1))
    # the perimeter is the optimal tour and a 1-tree of it: Held-Karp is exact here
    assert nr.held_karp(dist, upper=400.0) == pytest.approx(400.0)
    pytest.importorskip("elkai")
    bound = nr.lower_bound(square4, 2)
    # (400 - 2 x 100) / 2; the optimum is two sides, each a closed path of 200
    assert bound["lower_bound"] == pytest.approx(100.0)


def test_search_finds_the_optimum_of_a_square(square4: dict[str, tuple[float, float]]) -> None:
    pytest.importorskip("elkai")
    planned = [["a", "b", "c", "d"], []]
    found = nr.search_case(square4, 2, 0.2, planned)
    assert found["best_longest"] == pytest.approx(200.0)
    assert bl.evaluate(square4, found["paths"]).lengths == pytest.approx(found["lengths"])


def test_a_short_run_is_valid_and_no_worse_than_the_planner() -> None:
    pytest.importorskip("elkai")
    row = nr.run_case("eil51", 3, seconds=2.0, hk_iterations=300)
    points = nr.nodepot_points("eil51")
    assert len(points) == 51  # node 1 is an ordinary point without a depot
    ev = bl.evaluate(points, row["paths"])  # raises unless every point is on exactly one path
    assert len(ev.lengths) == 3
    assert ev.lengths == pytest.approx(row["lengths"], rel=1e-12)
    assert ev.longest == pytest.approx(row["best_longest"], rel=1e-12)
    assert row["best_longest"] <= row["planner_minmax_longest"] * (1 + 1e-12)
    assert row["lower_bound"] <= row["best_longest"]
    assert row["lower_bound"] <= row["hk_bound"] / 3
    assert row["found_from"] in {s["start"] for s in row["starts"]}
    # the better baseline is the one planner_bench.py reports for eil51 K=3 (K-means + LKH)
    assert row["better_baseline_longest"] == min(row["cut_longest"], row["kmeans_elkai_longest"])
    assert row["ratios"]["best_over_baseline"] == row["best_longest"] / row["better_baseline_longest"]


def test_recombination_covers_with_routed_paths_the_search_never_combined() -> None:
    pytest.importorskip("elkai")
    # two far clusters of four: the optimum is one path per cluster (a 10 x 10 square each, 40)
    pts = {f"a{i}": (10.0 * (i % 2), 10.0 * (i // 2)) for i in range(4)}
    pts |= {f"b{i}": (500 + 10.0 * (i % 2), 10.0 * (i // 2)) for i in range(4)}
    search = nr.Search(pts, 2)
    a, b = [search.ids.index(f"a{i}") for i in range(4)], [search.ids.index(f"b{i}") for i in range(4)]
    search.lkh(a)
    search.lkh(b)  # routed once each, never together in a solution
    mixed = [a[:2] + b[:2], a[2:] + b[2:]]  # each path spans both clusters
    (tours, lens), log = nr.recombine(search, (mixed, [search.length(t) for t in mixed]), seconds=30.0)
    assert sorted(v for t in tours for v in t) == list(range(8))
    assert max(lens) == pytest.approx(40.0) and log[0]["found"] == pytest.approx(40.0)
    assert log[-1]["found"] is None  # nothing routed is shorter than 40: the loop ends on a failed cover


def test_a_search_with_recombination_is_valid(square4: dict[str, tuple[float, float]]) -> None:
    pytest.importorskip("elkai")
    found = nr.search_case(square4, 2, 0.4, [["a", "b", "c", "d"], []], recombine_share=0.5)
    assert found["best_longest"] == pytest.approx(200.0)
    assert bl.evaluate(square4, found["paths"]).lengths == pytest.approx(found["lengths"])
    assert "recombined" in {s["start"] for s in found["starts"]} and found["recombine"]


def test_the_command_refuses_a_recombine_share_out_of_range(tmp_path: Path) -> None:
    for bad in ("1", "-0.1"):
        with pytest.raises(SystemExit) as exc:
            nr.main(["--recombine-share", bad, "--out", str(tmp_path / "x.json")])
        assert exc.value.code == 2


def test_integer_cover_and_partition() -> None:
    cols = [[0, 1, 2], [2, 3], [3, 4], [0, 4]]
    cover = nr.integer_cover(5, cols, 2, 10.0)
    assert cover is not None and len(cover) == 2 and {v for c in cover for v in c} == set(range(5))
    assert nr.integer_cover(5, cols[1:], 1, 10.0) is None
    assert nr.partition([[0, 1, 2], [2, 3, 1, 4]]) == [[0, 1, 2], [3, 4]]  # first path keeps, order kept


def test_check_file_rejects_a_wrong_stated_length() -> None:
    points = nr.nodepot_points("eil51")
    ids = sorted(points)
    paths = [ids[:25], ids[25:]]
    lengths = list(bl.evaluate(points, paths).lengths)
    row = {"instance": "eil51", "k": 2, "paths": paths, "lengths": lengths, "best_longest": max(lengths)}
    nr.check_file({"cases": [row]})
    with pytest.raises(ValueError, match="length"):
        nr.check_file({"cases": [{**row, "lengths": [lengths[0] * 0.999, lengths[1]]}]})


def test_the_committed_results_re_measure_to_their_stated_lengths() -> None:
    doc = json.loads(RESULT.read_text())
    assert {"command", "date", "commit"} <= set(doc)
    assert [f"{r['instance']}/{r['k']}" for r in doc["cases"]] == list(nr.CASES)
    nr.check_file(doc)
    for row in doc["cases"]:
        points = nr.nodepot_points(row["instance"])
        ev = bl.evaluate(points, row["paths"])  # every point exactly once, measured from coordinates
        assert len(ev.lengths) == row["k"]
        assert ev.lengths == pytest.approx(row["lengths"], rel=1e-9)
        assert row["found_from"] in {s["start"] for s in row["starts"]}
        assert row["lower_bound"] <= row["best_longest"] <= row["planner_minmax_longest"] * (1 + 1e-12)
        better = row["better_baseline_longest"]
        assert math.isclose(row["ratios"]["best_over_baseline"], row["best_longest"] / better)
        assert math.isclose(row["ratios"]["lower_bound_over_baseline"], row["lower_bound"] / better)
