"""The no-depot min-max cases solved exactly: K cycles in one SCIP branch and cut, the longest minimised.

The problem is `nodepot_reference.py`'s: K closed paths that together visit every point (unrounded
Euclidean; a one-point path has length 0, a two-point path a, b has length 2 d(a, b), otherwise the
cycle), minimise the longest. nodepot_bound.py and nodepot_bp.py ask the set-covering LP whether a
cap T is feasible; its pricing (an orienteering MIP) stays open on eil76 K=2. This is the compact
model instead, every path at once:

* y_cv = 1 if point v is on path c, one path per point (a plan whose paths share a point
  shortcuts to one where they do not: by the triangle inequality no path gets longer);
  x_ce the edges of path c, over the pairs with 2 d(i, j) <= T (no closed path <= T holds a pair
  farther apart: such a pair is never on one path); degree sum x_c(delta(v)) = 2 y_cv;
  L_c = sum d_e x_ce <= T; z >= L_c; minimise z.
* The generalized subtour cuts x_c(delta(S)) >= 2 (y_ca + y_cb - 1) on every path, separated at
  every node from fractional and integer points (op_scip's constraint handler, one per path).
* Symmetry: the paths in the order of their lowest point, so y_cv = 0 for v < c and path c holds v
  only if path c - 1 holds a point below v.
* Paths of one or two points (length 0 or 2 d) would need their own variables, and a relaxation
  where x may double every edge is far weaker (eil76's 2-matchings: 490.2 with doubled edges, 541.4
  without). So they are excluded first where a bound allows: if t of the K paths are small, the other
  K - t are cycles through all but <= 2 t points Q, and inserting each point of Q next to the nearest
  of its 2 t nearest neighbours outside Q (at most 2 t - 1 of them are in Q) costs at most twice that
  distance, so the cycles' sum is >= F - 2 S(t): F the minimum 2-factor of all n points (HiGHS MIP,
  its proven bound), S(t) the sum of the 2 t largest distances from a point to its 2 t-th nearest
  neighbour. If (F - 2 S(t)) / (K - t) > T for every t >= 1, every path is a cycle of >= 3 points
  (x binary); otherwise the model lets x double an edge (a two-point path) and gives each path
  optional one-point members (s_cv <= y_cv, degree 2 (y_cv - s_cv); the subtour cuts then leave
  them alone on their path). Exact either way.

A cap T and a start: the search proves no plan has every path <= T (INFEASIBLE: T is a strict
lower bound), or ends OPTIMAL with a plan and its proof, or at the time limit keeps SCIP's bound
(UNKNOWN: every plan is >= min(bound, T); also when SCIP's plan passes T by less than its row
tolerance, 1e-6 x T). Per case two runs: the 0.95 target as the cap (is it
infeasible?), then the best known plan (nodepot_best_known.json) as the start with its longest as
the cap (is it optimal?). SCIP is a floating-point solver (tolerances ~1e-6 absolute on a row): a
proof is its word, so each runs again with the points relabelled by a seeded permutation (another
symmetry breaking, another search) when --relabel is given. Each run's proof stands on its own;
per case the JSON has every run, the verdicts they prove together (the target infeasible: a run
at the target INFEASIBLE or any run's bound above it; the optimum: a run OPTIMAL), how many runs
made each claim, and provenance; runs that contradict each other stop the script. --render FILE
works the verdicts out again from a stored JSON's runs (no solving) and prints the table.

usage: python benchmarks/nodepot_exact.py [--cases eil76/2,...] [--seconds S] [--relabel SEED]
           [--skip-optimum] [--jobs J] [--out benchmarks/results/nodepot_exact.json] [--render FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from nodepot_bound import (
    BEST_KNOWN,
    CASES,
    Json,
    Matrix,
    instance_distances,
    known_cases,
    path_length,
    run_cases,
)
from nodepot_bound import provenance as nb_provenance
from op_scip import TUNED, _Gsec, cycle_order
from pyscipopt import Model, quicksum
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "nodepot_exact.json"
CAP_SLACK = 1e-9  # the cap a path must fit, relaxed by this share (SCIP compares in floating point)
BOUND_SLACK = 1e-9  # HiGHS's proven 2-factor bound, lowered by this share before any claim rests on it


def two_factor(dist: Matrix) -> float:
    """A proven lower bound on the shortest 2-factor (disjoint cycles of >= 3 points covering all the
    points) of the complete graph: HiGHS's MIP dual bound. 0 for fewer than 3 points."""
    n = len(dist)
    if n < 3:
        return 0.0
    iu, ju = np.triu_indices(n, 1)
    m = len(iu)
    a = coo_matrix((np.ones(2 * m), (np.concatenate([iu, ju]), np.tile(np.arange(m), 2))), shape=(n, m))
    res = milp(dist[iu, ju], constraints=LinearConstraint(a.tocsr(), 2, 2), integrality=np.ones(m),
               bounds=Bounds(0, 1), options={"mip_rel_gap": 0})
    if res.status != 0:
        raise RuntimeError(f"Expected HiGHS to solve the 2-factor MIP, got status {res.status}: {res.message}")
    return float(res.mip_dual_bound) * (1 - BOUND_SLACK)


def small_paths_bound(dist: Matrix, k: int, factor: float) -> float:
    """A lower bound on the longest path of any plan with at least one path of <= 2 points (the
    insertion argument of the module docstring; -inf where it says nothing)."""
    n = len(dist)
    if n < 3:
        return -math.inf
    near = np.sort(dist, axis=1)  # near[p, m]: the distance from p to its m-th nearest neighbour
    best = math.inf
    for t in range(1, k):
        if n - 2 * t < 3:  # the cycles may hold fewer than 3 points: no 2-factor argument
            return -math.inf
        spread = float(np.sort(near[:, min(2 * t, n - 1)])[-2 * t:].sum())
        best = min(best, (factor - 2 * spread) / (k - t))
    return best if k > 1 else math.inf  # one path of all n >= 3 points is never small


@dataclass
class ExactResult:
    status: str  # INFEASIBLE (no plan <= cap), OPTIMAL, or UNKNOWN at the time limit
    lower_bound: float  # every plan's longest is >= this (> it when INFEASIBLE)
    best_longest: float | None
    paths: list[list[int]] | None
    small_excluded: bool  # the bound ruled out paths of <= 2 points: every path a cycle
    nodes: int
    cuts: int
    seconds: float


def solve(dist: Matrix, k: int, cap: float, seconds: float,
          start: Sequence[Sequence[int]] | None = None) -> ExactResult:
    """Minimise the longest of k closed paths covering every point, with every path <= cap. `start`
    (paths of point indices) seeds SCIP's incumbent if it fits the cap."""
    began = time.perf_counter()
    n = len(dist)
    if k < 1 or n < 1:
        raise ValueError(f"Expected k >= 1 and at least one point, got k={k}, n={n}")
    if cap < 0 or seconds <= 0:
        raise ValueError(f"Expected cap >= 0 and seconds > 0, got cap={cap}, seconds={seconds}")
    limit = cap * (1 + CAP_SLACK)
    small_ok = small_paths_bound(dist, k, two_factor(dist)) <= cap
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if 2 * dist[i, j] <= limit]
    m = Model()
    m.hideOutput()
    m.setParam("limits/time", seconds)
    m.setIntParam("parallel/maxnthreads", 1)
    for name, setting in TUNED.items():
        m.setParam(name, setting)
    y = [[m.addVar(vtype="B", name=f"y{c}_{v}", ub=0.0 if v < c else 1.0) for v in range(n)] for c in range(k)]
    x = [[m.addVar(vtype="I" if small_ok else "B", lb=0.0, ub=2.0 if small_ok else 1.0, name=f"x{c}_{a}_{b}")
          for a, b in pairs] for c in range(k)]
    s = [[m.addVar(vtype="B", name=f"s{c}_{v}") for v in range(n)] for c in range(k)] if small_ok else None
    z = m.addVar(vtype="C", lb=0.0, name="z", obj=1.0)
    for c in range(k):
        touching: list[list[Any]] = [[] for _ in range(n)]
        for e, (a, b) in enumerate(pairs):
            touching[a].append(x[c][e])
            touching[b].append(x[c][e])
            m.addCons(x[c][e] <= 2 * y[c][a] if small_ok else x[c][e] <= y[c][a])
            m.addCons(x[c][e] <= 2 * y[c][b] if small_ok else x[c][e] <= y[c][b])
        for v in range(n):
            alone = s[c][v] if s is not None else 0.0
            if s is not None:
                m.addCons(s[c][v] <= y[c][v])
            m.addCons(quicksum(touching[v]) == 2 * (y[c][v] - alone))
            if c > 0:  # path c's lowest point is above path c - 1's
                m.addCons(y[c][v] <= quicksum(y[c - 1][u] for u in range(v)))
        length = quicksum(float(dist[a, b]) * x[c][e] for e, (a, b) in enumerate(pairs))
        m.addCons(length <= limit)
        m.addCons(z >= length)
        # a plan with an empty path has one as long with a point moved onto it alone (n >= k)
        m.addCons(quicksum(y[c]) >= (3 if not small_ok else 1 if n >= k else 0))
    for v in range(n):
        m.addCons(quicksum(y[c][v] for c in range(k)) == 1)
    for a, b in zip(*np.nonzero(np.triu(2 * dist > limit, 1)), strict=True):  # the pairs left out of `pairs`
        for c in range(k):
            m.addCons(y[c][a] + y[c][b] <= 1)
    handlers = []
    for c in range(k):
        handler = _Gsec(pairs, x[c], y[c], "components")
        m.includeConshdlr(handler, f"gsec{c}", "generalized subtour cuts", sepapriority=1000000,
                          enfopriority=-1, chckpriority=-1, sepafreq=1, needscons=True)
        m.addPyCons(m.createCons(handler, f"gsec{c}", modifiable=False))
        handlers.append(handler)
    if start is not None:
        seed_incumbent(m, dist, k, limit, pairs, x, y, s, z, start)
    m.optimize()
    status = m.getStatus()
    paths = None
    best = None
    if m.getNSols() > 0:
        sol = m.getBestSol()
        paths = []
        for c in range(k):
            chosen = [pairs[e] for e in range(len(pairs)) if m.getSolVal(sol, x[c][e]) > 0.5]
            on = [v for v in range(n) if m.getSolVal(sol, y[c][v]) > 0.5]
            paths.append(cycle_order(chosen) if len(on) > 2 else on)
        if sorted(v for p in paths for v in p) != list(range(n)):
            raise RuntimeError(f"Expected SCIP's plan to cover every point once, got {paths}")
        best = max(path_length(dist, p) for p in paths)
    nodes, cuts = m.getNNodes(), sum(h.cuts["fractional"] + h.cuts["integral"] for h in handlers)
    if status in ("infeasible", "inforunbd"):
        verdict, bound = "INFEASIBLE", cap
    # a plan over the cap is within SCIP's tolerance (1e-6 of the row), not within the cap: no optimum
    elif status == "optimal" and best is not None and best <= limit:
        verdict, bound = "OPTIMAL", min(float(m.getDualbound()), best)
    else:
        verdict, bound = "UNKNOWN", min(float(m.getDualbound()), cap)
    return ExactResult(verdict, bound, best, paths, not small_ok, nodes, cuts, time.perf_counter() - began)


def seed_incumbent(m: Model, dist: Matrix, k: int, limit: float, pairs: Sequence[tuple[int, int]],
                   x: Sequence[Sequence[Any]], y: Sequence[Sequence[Any]], s: Sequence[Sequence[Any]] | None,
                   z: Any, start: Sequence[Sequence[int]]) -> bool:
    """Give SCIP `start` as a solution, its paths renumbered into the model's path order (by lowest
    point) and padded with empty paths. False (and nothing added) if it does not fit the model."""
    paths = sorted((list(p) for p in start if p), key=min)
    lengths = [path_length(dist, p) for p in paths]
    if len(paths) > k or max(lengths, default=0.0) > limit or (s is None and min(map(len, paths)) < 3):
        return False
    edge = {pair: e for e, pair in enumerate(pairs)}
    sol = m.createSol()
    for c, path in enumerate(paths):
        for v in path:
            m.setSolVal(sol, y[c][v], 1.0)
        if len(path) == 1 and s is not None:
            m.setSolVal(sol, s[c][path[0]], 1.0)
        steps = [(path[i - 1], path[i]) for i in range(len(path))] if len(path) > 2 else (
            [(path[0], path[1])] * 2 if len(path) == 2 else [])
        for a, b in steps:
            e = edge.get((min(a, b), max(a, b)))
            if e is None:
                return False
            m.setSolVal(sol, x[c][e], m.getSolVal(sol, x[c][e]) + 1.0)
    m.setSolVal(sol, z, max(lengths, default=0.0))
    return bool(m.addSol(sol, free=True))


def relabelled(dist: Matrix, seed: int) -> tuple[Matrix, np.ndarray]:
    """The distances with the points in a seeded random order, and the order (new i is old order[i])."""
    order = np.random.default_rng(seed).permutation(len(dist))
    return dist[np.ix_(order, order)], order


def run_one(dist: Matrix, k: int, cap: float, seconds: float, start: Sequence[Sequence[int]] | None,
            ids: Sequence[str], relabel: int | None) -> Json:
    """One solve (on relabelled points if `relabel` is a seed), as JSON with the plan in point ids."""
    order = np.arange(len(dist))
    if relabel is not None:
        dist, order = relabelled(dist, relabel)
        back = {int(old): new for new, old in enumerate(order)}
        start = [[back[v] for v in p] for p in start] if start is not None else None
    got = solve(dist, k, cap, seconds, start)
    paths = [[ids[int(order[v])] for v in p] for p in got.paths] if got.paths is not None else None
    return {"cap": cap, "relabel_seed": relabel, "status": got.status, "lower_bound": got.lower_bound,
            "lower_bound_strict": got.status == "INFEASIBLE", "best_longest": got.best_longest, "paths": paths,
            "small_paths_excluded": got.small_excluded, "nodes": got.nodes, "cuts": got.cuts, "seconds": got.seconds}


def run_case(name: str, k: int, seconds: float, known: Json, relabel: int | None = None,
             optimum: bool = True) -> Json:
    """The target as the cap, then (if `optimum`) the best known plan as start and cap; each again
    relabelled if `relabel` is a seed."""
    began = time.perf_counter()
    ids, dist = instance_distances(name)
    index = {p: i for i, p in enumerate(ids)}
    best_paths = [[index[p] for p in path] for path in known["paths"]]
    best = max(path_length(dist, p) for p in best_paths)
    runs = {"target": [run_one(dist, k, float(known["target_longest"]), seconds, None, ids, None)]}
    if optimum:
        runs["best_known"] = [run_one(dist, k, best, seconds, best_paths, ids, None)]
    if relabel is not None:
        for key, cap, start in (("target", float(known["target_longest"]), None), ("best_known", best, best_paths)):
            if key in runs:
                runs[key].append(run_one(dist, k, cap, seconds, start, ids, relabel))
    return {"instance": name, "k": k, "n": len(ids), "target_longest": float(known["target_longest"]),
            "best_known_longest": best, **verdicts(runs, float(known["target_longest"])), "runs": runs,
            "seconds": time.perf_counter() - began}


def verdicts(runs: dict[str, list[Json]], target: float) -> Json:
    """What a case's runs prove together. Each run's proof stands alone: the relabelled search is a
    second look, and "proofs" counts how many runs made each claim. Runs that contradict each
    other (a plan shorter than another run's proven bound) are an error, not a verdict."""
    every = [r for rs in runs.values() for r in rs]
    bound = max(r["lower_bound"] for r in every)
    plans = [r["best_longest"] for r in every if r["best_longest"] is not None]
    if plans and min(plans) < bound * (1 - 1e-9):
        raise RuntimeError(f"Expected no plan below the proven bound {bound}, got one of {min(plans)}")
    strict = [r for r in runs["target"] if r["status"] == "INFEASIBLE"]
    optimal = [r for r in every if r["status"] == "OPTIMAL"]
    above = [r for r in every if r["lower_bound"] > target]  # a bound above the target proves it too
    return {"target_proven_infeasible": bool(strict or above), "optimum": optimal[0]["best_longest"] if optimal else None,
            "proofs": {"target_infeasible": len(strict) + len(above),  # disjoint: a strict run's bound is the target
                       "optimal": len(optimal), "runs": len(every), "optimum_runs": len(runs.get("best_known", []))},
            "lower_bound": bound, "bound_over_target": bound / target}


def render(path: Path) -> Json:
    """A stored JSON with each case's verdicts worked out again from its runs (no solving), as
    the rule in `verdicts` stands now; the file is rewritten."""
    doc: Json = json.loads(path.read_text())
    for row in doc["cases"]:
        row.update(verdicts(row["runs"], float(row["target_longest"])))
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def table(doc: Json) -> None:
    """The cases as a markdown table on stdout."""
    print("| case | target | target infeasible (runs) | best known | optimum (runs) | proven bound | bound / target |")
    print("|---|---|---|---|---|---|---|")
    for row in doc["cases"]:
        proofs = row["proofs"]
        optimum = "-" if row["optimum"] is None else f"{row['optimum']:.3f}"
        print(f"| {row['instance']} K={row['k']} | {row['target_longest']:.3f} | "
              f"{'yes' if row['target_proven_infeasible'] else 'no'} ({proofs['target_infeasible']} of "
              f"{proofs['runs']}) | {row['best_known_longest']:.3f} | {optimum} ({proofs['optimal']} of "
              f"{proofs['optimum_runs']}) | {row['lower_bound']:.3f} | {row['bound_over_target']:.4f} |")


def provenance(argv: Sequence[str]) -> Json:
    """Command, date, commit and machine of a run, and the solvers' versions."""
    watched = ("benchmarks/nodepot_exact.py", "benchmarks/op_scip.py", "benchmarks/nodepot_bound.py")
    return nb_provenance(argv, "benchmarks/nodepot_exact.py", watched, ("scipy", "pyscipopt"))


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, solve every case, write the JSON after each and print a table."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated NAME/K")
    ap.add_argument("--seconds", type=float, default=600.0, help="time per solve (a case has 2 or 4)")
    ap.add_argument("--relabel", type=int, default=None,
                    help="solve each again with the points permuted by this seed (a second search)")
    ap.add_argument("--skip-optimum", action="store_true", help="only the target, not the best known plan")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once, one process each")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--best-known", type=Path, default=BEST_KNOWN)
    ap.add_argument("--render", type=Path, default=None,
                    help="no solving: work out the verdicts of this JSON's runs again, rewrite it, print the table")
    args = ap.parse_args(args_list)
    if args.render is not None:
        if not args.render.is_file():
            ap.error(f"Expected a JSON of nodepot_exact.py, got {args.render}")
        table(render(args.render))
        return 0
    if args.seconds <= 0:
        ap.error(f"Expected --seconds > 0, got {args.seconds}")
    if args.jobs < 1:
        ap.error(f"Expected --jobs >= 1, got {args.jobs}")
    cases, known = known_cases(ap, args.cases, args.best_known)
    doc: Json = {"bench": "nodepot_exact", **provenance(args_list), "seconds_per_solve": args.seconds,
                 "relabel": args.relabel, "cases": []}
    run_cases(cases, lambda c: (run_case, *c, args.seconds, known[c], args.relabel, not args.skip_optimum),
              args.jobs, doc, args.out,
              lambda row: (f"{row['instance']} K={row['k']}: target infeasible {row['target_proven_infeasible']}, "
                           f"optimum {row['optimum']}, bound "
                           f"{row['lower_bound']:.3f}; {row['seconds']:.0f} s"))
    table(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
