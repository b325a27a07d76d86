"""Every pricer configuration gives every pricing call the same answer, and the components' cuts are
violated subtour cuts; the bench's command runs end to end on stored calls and refuses bad flags."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("ortools")
pytest.importorskip("pyscipopt")
import nodepot_bound as nb  # after the skips: CP-SAT and SCIP are [bench] extras
import op_scip
import pricing_bench as pb


def test_every_configuration_answers_every_captured_call_alike() -> None:
    rng = np.random.default_rng(5)
    dist = nb.distances(rng.uniform(0, 100, size=(18, 2)))
    calls = [{"set": "feasible", "case": "tiny/2", "cap": 260.0, **c} for c in pb.capture(dist, 2, 260.0, seconds=8.0)]
    assert calls  # the tiny case needs exact pricing too
    rows = pb.time_calls(calls[:6], limit=60.0, dists={"tiny": dist})
    for row in rows:
        statuses = {row[c]["status"] for c in pb.CONFIGS}
        assert len(statuses) == 1 and statuses <= {"FEASIBLE", "INFEASIBLE"}
    assert set(pb.totals(rows)["feasible"]["over_previous"]) == set(pb.CONFIGS)


def test_component_cuts_are_violated_and_cut_a_split_support_only() -> None:
    # two triangles at y = 1, no edge between them: each triangle is a cut with x(delta(S)) = 0 < 2
    edges = [(0, 1), (1, 2), (0, 2), (3, 4), (4, 5), (3, 5), (2, 3)]
    gsec = op_scip._Gsec(edges, [None] * len(edges), [None] * 6)
    ys = np.ones(6)
    split = np.array([1, 1, 1, 1, 1, 1, 0], dtype=np.float64)
    cuts = gsec._component_cuts(gsec._graph(split), ys, np.arange(6))
    assert {side for side, _, _ in cuts} == {frozenset({0, 1, 2}), frozenset({3, 4, 5})}
    for side, a, b in cuts:
        assert a in side and b not in side
    # joined by the bridge edge the support is connected: no component cut (the tree takes over)
    joined = np.array([1, 1, 1, 1, 1, 1, 0.5])
    assert gsec._component_cuts(gsec._graph(joined), ys, np.arange(6)) == []
    # at y = 1/2 the components violate nothing: 2 (y_a + y_b - 1) = 0
    assert gsec._component_cuts(gsec._graph(split), ys / 2, np.arange(6)) == []


@settings(max_examples=80, deadline=None)
@given(st.integers(3, 9).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.sampled_from([0.0, 0.0, 0.3, 0.5, 1.0]), min_size=n * (n - 1) // 2, max_size=n * (n - 1) // 2),
    st.lists(st.sampled_from([0.25, 0.5, 0.75, 1.0]), min_size=n, max_size=n))))
def test_every_component_cut_is_violated_and_one_is_found_when_any_is(point: tuple[int, list[float], list[float]]) -> None:
    n, xs_list, ys_list = point
    edges = list(itertools.combinations(range(n), 2))
    xs, ys = np.array(xs_list), np.array(ys_list)
    gsec = op_scip._Gsec(edges, [None] * len(edges), [None] * n)
    cuts = gsec._component_cuts(gsec._graph(xs), ys, np.arange(n))
    for side, a, b in cuts:
        crossing = sum(x for (i, j), x in zip(edges, xs, strict=True) if (i in side) != (j in side))
        assert a in side and b not in side
        assert crossing < 2 * (ys[a] + ys[b] - 1) - op_scip.VIOLATION
    # the components of the support, by hand: a violated one exists exactly when some cut is returned
    comp = list(range(n))
    for (i, j), x in zip(edges, xs, strict=True):
        if x > 0:
            old, new = comp[j], comp[i]
            comp = [new if c == old else c for c in comp]
    groups = [{v for v in range(n) if comp[v] == c} for c in set(comp)]
    violated = len(groups) > 1 and any(
        2 * (max(ys[v] for v in g) + max(ys[v] for v in range(n) if v not in g) - 1) > op_scip.VIOLATION for g in groups)
    assert bool(cuts) == violated
    assert len(cuts) <= op_scip.MAX_CUTS


def test_proof_calls_are_the_stored_certificates() -> None:
    calls = pb.proof_calls()
    assert {c["case"] for c in calls} == {"berlin52/2", "eil51/2", "rat99/2", "eil76/2", "berlin52/3"}
    for c in calls:
        margin = sum(c["prize"]) - sum(q for _, q in c["penalties"]) - int(c["case"].split("/")[1]) * (c["threshold"] - 1)
        assert margin > 0  # a certificate: no column worth U + 1 means the cap is infeasible


def test_the_command_times_stored_calls_and_refuses_bad_flags(tmp_path: Path) -> None:
    dist, cap = pb.case_data("eil51", 3)
    assert dist.shape == (51, 51) and cap == pytest.approx(json.loads(pb.DEFAULT_CALLS.read_text())["cap"])
    stored = json.loads(pb.DEFAULT_CALLS.read_text())
    calls = tmp_path / "calls.json"
    calls.write_text(json.dumps({**stored, "calls": stored["calls"][:1]}))
    out = tmp_path / "out.json"
    assert pb.main(["--sets", "feasible", "--calls", str(calls), "--out", str(out), "--limit", "2"]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["rows"]) == 1 and set(doc["totals"]) == {"feasible"}
    assert set(doc["totals"]["feasible"]["seconds"]) == set(pb.CONFIGS)
    assert doc["rows"][0]["case"] == "eil51/3" and doc["tuned"] == op_scip.TUNED
    # the hard call runs for its own time and reports how far SCIP's bound still is from a proof
    assert pb.main(["--sets", "hard", "--hard-seconds", "2", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["case"] == "eil76/2" and all(row[c]["status"] == "UNKNOWN" for c in pb.CONFIGS)
    assert all(row[c]["bound_over_threshold"] > 1 for c in pb.CONFIGS)
    for bad in (["--limit", "0"], ["--hard-seconds", "-1"], ["--case", "nowhere/2"], ["--case", "eil51/2"], ["--calls", str(tmp_path / "none")],
                ["--sets", "all"], ["--sets", ""]):
        with pytest.raises(SystemExit) as exc:
            pb.main([*bad, *([] if "--calls" in bad else ["--calls", str(calls)]), "--out", str(out)])
        assert exc.value.code == 2
