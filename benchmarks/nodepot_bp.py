"""Branch and price for the no-depot min-max cases the root LP cannot settle: is longest <= T feasible?

nodepot_bound.py's set-covering LP proves "no K closed paths each <= T cover every point" when its
optimum is above K. Where the LP optimum is <= K (eil51 K=3 at its target: 2.998) the LP alone
cannot decide, so this searches the tree of Ryan-Foster branchings: a node fixes pairs of points to
share a path (their groups merge) or to be on different paths; its columns must obey every rule
(op_scip.Rules), its exact pricer too. A node closes when its LP is certified above K (the same
integer certificate as at the root, for the legal columns); it branches on the pair whose LP
togetherness is the most fractional; an integral LP solution of <= K columns is a solution with
every path <= T (the target is feasible). Every partition into K paths obeys the rules of exactly
one leaf, so "every leaf closed" proves T infeasible. The integer master over every column found
(HiGHS) is tried after the root: K columns that cover every point also settle it.

Options: --sr-cuts M puts subset-row cuts in every node's LP (lp_bound; their duals are penalties in
the pricer and terms of the certificate); --strong C chooses the pair by strong branching over C
candidates (restricted LPs over the column pool); --state DIR starts each case from the columns and
cuts an earlier run stored there, and stores its own at the end; --heuristic-share F lets the pricing
heuristic run for that share of a node's time (0.5 by default; 1 for a long run from a state, where
the heuristic, which counts the cuts' duals, still finds most columns); --sr-max N holds at most N
cuts in one LP (400 by default) and --state-cuts M starts from only the M stored cuts of largest dual;
--center F prices at the analytic center of the duals (lp_bound) rather than at the LP's vertex duals;
--cap-share F tries F x the target as the cap instead (a proof there is a lower bound below the target;
its state file is the case's and F's);
--log prints a line on stderr per exact pricing call and per round of cuts, to watch a long run.
Each cut is a variable and four rows of the pricing MIP: eil51 K=3 and berlin52 K=3 were proven at the
root with 40 cuts, where with 340-400 an exact call took up to 1400 s and the LP never converged.

JSON (written after every case): per case the verdict (infeasible / feasible / open), the nodes, each
closed leaf's rules and certificate, the open nodes left at the time limit, a cover if one was found,
and provenance.

usage: python benchmarks/nodepot_bp.py [--cases eil51/3,...] [--seconds S] [--jobs J] [--stall-after N]
           [--strong C] [--sr-cuts M] [--sr-max N] [--state DIR] [--state-cuts M] [--heuristic-share F]
           [--center F] [--cap-share F] [--log] [--out benchmarks/results/nodepot_bp.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nodepot_reference as nr
import numpy as np
from nodepot_bound import (
    BEST_KNOWN,
    CAP_SLACK,
    SR_MAX,
    LpResult,
    covering_lp,
    incidence,
    instance_distances,
    known_cases,
    lp_bound,
    path_length,
    run_cases,
    strongest_cuts,
)
from nodepot_bound import provenance as nb_provenance
from op_scip import Rules

BENCH = Path(__file__).resolve().parent
DEFAULT_OUT = BENCH / "results" / "nodepot_bp.json"
CASES = ("eil51/3", "eil76/2", "berlin52/3")
FRACTIONAL = 1e-6  # a pair's LP togetherness this far from an integer is fractional

Json = dict[str, Any]


@dataclass
class TreeResult:
    """The search's verdict: infeasible (every leaf closed), feasible (a cover found), or open."""

    verdict: str
    nodes: int
    closed: list[Json]
    open_rules: list[Rules]
    cover: list[list[int]] | None
    root: LpResult | None
    columns: int
    seconds: float
    max_depth: int = 0
    notes: list[str] = field(default_factory=list)
    branching_seconds: float = 0.0  # in strong branching's restricted LPs
    pool: list[list[int]] = field(default_factory=list, repr=False)  # every column found (and given)
    cuts: list[tuple[int, int, int]] = field(default_factory=list, repr=False)  # every subset-row cut


def togetherness(n: int, cols: Sequence[list[int]], x: Sequence[float]) -> np.ndarray:
    """f[i, j] = the LP weight of the columns that hold both i and j."""
    a = incidence(n, cols)
    out: np.ndarray = (a * np.asarray(x)) @ a.T
    return out


def free_pairs(n: int, rules: Rules) -> np.ndarray:
    """free[i, j] (i < j): the pair is not yet decided, neither grouped nor kept apart by `rules`."""
    free = np.ones((n, n), dtype=bool)
    for g in rules.groups:
        idx = np.array(sorted(g))
        free[np.ix_(idx, idx)] = False
    for i, j in rules.apart:  # joining i's group to j's would put an apart pair on one path
        gi, gj = np.array(sorted(rules.group(i))), np.array(sorted(rules.group(j)))
        free[np.ix_(gi, gj)] = free[np.ix_(gj, gi)] = False
    out: np.ndarray = free & np.triu(free, 1)
    return out


def branch_pair(n: int, cols: Sequence[list[int]], x: Sequence[float], rules: Rules) -> tuple[int, int] | None:
    """The free pair (not grouped, not apart) whose togetherness is the most fractional, else the free
    pair that shares the most LP weight (a covering LP can be fractional with integral pairs), else None
    (every pair is decided: the node's LP is its integer problem)."""
    f = togetherness(n, cols, x)
    free = free_pairs(n, rules)
    if not free.any():
        return None
    frac = np.where(free, np.abs(f - np.round(f)), -1.0)
    i, j = (int(v) for v in np.unravel_index(int(frac.argmax()), frac.shape))
    if frac[i, j] > FRACTIONAL:
        return i, j
    weight = np.where(free, f, -1.0)
    i, j = (int(v) for v in np.unravel_index(int(weight.argmax()), weight.shape))
    return i, j


def legal_mask(a: np.ndarray, rules: Rules) -> np.ndarray:
    """Which columns of the points x columns 0/1 incidence `a` obey `rules`."""
    ok = np.ones(a.shape[1], dtype=bool)
    for g in rules.groups:
        rows = a[sorted(g)]
        ok &= rows.min(axis=0) == rows.max(axis=0)
    for i, j in rules.apart:
        ok &= (a[i] == 0) | (a[j] == 0)
    return ok


def restricted_value(a: np.ndarray, rules: Rules) -> float:
    """The covering LP's optimum over the columns of `a` (legal under `rules`), with lp_bound's slack of
    cost n + 1 for every grouped point: a guess at a node's LP, not a bound (its pricing is not done)."""
    return float(covering_lp(a, [i for i in range(a.shape[0]) if len(rules.group(i)) > 1]).fun)


def strong_pair(n: int, cols: Sequence[list[int]], x: Sequence[float], rules: Rules, pool: Sequence[list[int]],
                candidates: int) -> tuple[tuple[int, int] | None, list[Json]]:
    """Strong branching on the restricted master: of the `candidates` free pairs whose togetherness is
    nearest 1/2, the one whose two children's LPs over the pool (no pricing) rise the most (the product
    of the rises); branch_pair's choice when no pair is fractional. Also returns each candidate's guesses."""
    f = togetherness(n, cols, x)
    free = free_pairs(n, rules)
    frac = np.where(free, np.abs(f - np.round(f)), -1.0)
    order = np.argsort(-frac, axis=None)[:candidates]
    pairs = [(int(i), int(j)) for i, j in zip(*np.unravel_index(order, frac.shape), strict=True)
             if frac[i, j] > FRACTIONAL]
    if len(pairs) < 2:
        return branch_pair(n, cols, x, rules), []
    a = incidence(n, pool)
    a = a[:, legal_mask(a, rules)]
    base = restricted_value(a, rules)
    scored: list[Json] = []
    for i, j in pairs:
        both = (a[i] > 0) & (a[j] > 0)
        together = restricted_value(a[:, (a[i] == a[j])], rules.together(i, j))
        apart = restricted_value(a[:, ~both], rules.separate(i, j))
        score = max(together - base, 1e-6) * max(apart - base, 1e-6)
        scored.append({"pair": [i, j], "together": together, "apart": apart, "score": score})
    best = max(scored, key=lambda s: s["score"])
    return (best["pair"][0], best["pair"][1]), scored


def rules_json(rules: Rules) -> Json:
    return {"together": [sorted(g) for g in rules.groups], "apart": sorted([list(p) for p in rules.apart])}


def json_rules(doc: Json) -> Rules:
    """The Rules that rules_json wrote (a leaf's "together" and "apart")."""
    return Rules(tuple(sorted((frozenset(g) for g in doc["together"]), key=min)),
                 frozenset((min(i, j), max(i, j)) for i, j in doc["apart"]))


def branch_and_price(dist: np.ndarray, k: int, cap: float, seconds: float, seed: int = 0,
                     master_seconds: float = 60.0, stall_after: int | None = None, strong: int = 0,
                     sr_cuts: int = 0, start_columns: Sequence[list[int]] = (),
                     start_cuts: Sequence[tuple[int, int, int]] = (), heuristic_share: float = 0.5,
                     sr_max: int = SR_MAX, center: float = 0.0) -> TreeResult:
    """Depth first over Ryan-Foster branchings (together first), every node's LP to a certificate or
    to convergence (or, with `stall_after`, to that many exact columns: branching on an LP still
    tailing off is as sound, only the order of work changes); the time limit leaves the nodes not
    yet closed open. With `strong` > 0 the pair is chosen by strong branching over that many
    candidates (strong_pair), and the child whose guessed LP is lower is searched first. With `sr_cuts`
    > 0 every node's LP separates subset-row cuts (lp_bound); they hold for every partition, so every
    node starts from all the cuts found so far. `start_columns` and `start_cuts` (an earlier run's)
    seed the pool: lp_bound keeps only the columns that fit the cap and the node's rules, and any
    triple is a valid cut. `heuristic_share`, `sr_max` and `center` are lp_bound's: the share of a
    node's time the pricing heuristic may run, the most cuts in one LP, and where between K and the LP's
    optimum the duals' center sits (0: price at the LP's duals)."""
    began = time.perf_counter()
    stop = began + seconds
    n = len(dist)
    # the integer master and strong branching read the pool directly: only columns that fit the cap
    pool = [list(c) for c in dict.fromkeys(tuple(c) for c in start_columns)
            if path_length(dist, list(c)) <= cap * (1 + CAP_SLACK)]
    cut_pool: list[tuple[int, int, int]] = list(dict.fromkeys(start_cuts))
    seen: set[frozenset[int]] = {frozenset(c) for c in pool}
    stack: list[tuple[Rules, int]] = [(Rules(), 0)]
    closed: list[Json] = []
    root: LpResult | None = None
    nodes, depth = 0, 0
    notes: list[str] = []

    master_tried = False
    branching_s = 0.0

    def master(budget: float, when: str) -> list[list[int]] | None:
        """The integer master over every column so far, noted in the JSON whatever it finds."""
        nonlocal master_tried
        master_tried = True
        found = nr.integer_cover(n, pool, k, budget)
        notes.append(f"integer master over {len(pool)} columns {when}: "
                     f"{'a cover' if found is not None else 'no cover of <= K columns found'}")
        return nr.partition(found) if found is not None else None

    def done(verdict: str, cover: list[list[int]] | None = None) -> TreeResult:
        if verdict == "open" and not master_tried:
            # out of time before the root's master: one more look (past the budget, by master_seconds)
            cover = master(master_seconds, "after the time limit")
            verdict = "feasible" if cover is not None else verdict
        return TreeResult(verdict, nodes, closed, [r for r, _ in stack], cover, root, len(pool),
                          time.perf_counter() - began, depth, notes, branching_s, pool, cut_pool)

    while stack:
        left = stop - time.perf_counter()
        if left <= 0:
            return done("open")
        rules, level = stack.pop()
        nodes += 1
        depth = max(depth, level)
        lp = lp_bound(dist, k, cap, left, seed=seed + nodes, rules=rules, pool=pool, stall_after=stall_after,
                      sr_cuts=sr_cuts, cut_pool=cut_pool, heuristic_share=heuristic_share, sr_max=sr_max,
                      center=center)
        cut_pool[:] = lp.cuts  # the node's LP started from the pool: its cuts hold every one
        for col in lp.cols:
            if frozenset(col) not in seen:
                seen.add(frozenset(col))
                pool.append(col)
        root = root or lp
        if lp.proven:
            closed.append({**rules_json(rules), "depth": level, "lp_value": lp.lp_value,
                           "certified_columns": (sum(lp.prize) - sum(lp.cut_prize)) / lp.upper, "prize": lp.prize,
                           "upper": lp.upper, "cuts": [list(t) for t in lp.cuts], "cut_prize": lp.cut_prize,
                           "seconds": lp.seconds})
            continue
        if lp.ended not in ("converged", "stalled"):
            stack.append((rules, level))  # out of time (or a tolerance stall): the node stays open
            notes.append(f"node at depth {level} ended {lp.ended} at LP {lp.lp_value:.6f}")
            return done("open")
        chosen = [c for c, v in enumerate(lp.x) if v > FRACTIONAL]
        covered = {v for c in chosen for v in lp.cols[c]}
        # an integral LP solution of <= K real columns (no slack) that holds every point is a solution
        if all(abs(lp.x[c] - 1) <= FRACTIONAL for c in chosen) and len(chosen) <= k and len(covered) == n:
            return done("feasible", nr.partition([lp.cols[c] for c in chosen]))
        if nodes == 1:
            cover = master(min(master_seconds, stop - time.perf_counter()), "after the root")
            if cover is not None:
                return done("feasible", cover)
        scored: list[Json] = []
        if strong > 0:
            t0 = time.perf_counter()
            pair, scored = strong_pair(n, lp.cols, lp.x, rules, pool, strong)
            branching_s += time.perf_counter() - t0
        else:
            pair = branch_pair(n, lp.cols, lp.x, rules)
        if pair is None:
            notes.append(f"node at depth {level}: every pair decided and LP {lp.lp_value:.6f} <= {k}")
            stack.append((rules, level))
            return done("open")
        children = [(rules.separate(*pair), level + 1), (rules.together(*pair), level + 1)]
        best = next((c for c in scored if tuple(c["pair"]) == pair), None)
        if best is not None and best["apart"] < best["together"]:
            children.reverse()  # the child that looks more likely to hold a solution goes first
        stack.extend(children)
    return done("infeasible")


def state_file(state: Path, name: str, k: int, cap_share: float = 1.0) -> Path:
    """Where a case's columns and cuts are stored: one file per case and cap (its share of the target)."""
    return state / (f"{name}-{k}.json" if cap_share == 1 else f"{name}-{k}-at-{cap_share:g}.json")


def load_state(path: Path, name: str, k: int, cap: float) -> tuple[list[list[int]], list[tuple[int, int, int]]]:
    """An earlier run's columns and cuts for this case and cap (none if there is no file)."""
    if not path.exists():
        return [], []
    doc = json.loads(path.read_text())
    if (doc["instance"], doc["k"], doc["target_longest"]) != (name, k, cap):
        raise ValueError(f"Expected a state of {name}/{k} at {cap}, got {doc['instance']}/{doc['k']} at "
                         f"{doc['target_longest']} in {path}")
    return [list(c) for c in doc["columns"]], [(a, b, c) for a, b, c in doc["cuts"]]


def run_case(name: str, k: int, seconds: float, known: Json, stall_after: int | None = None,
             strong: int = 0, sr_cuts: int = 0, state: Path | None = None, heuristic_share: float = 0.5,
             sr_max: int = SR_MAX, state_cuts: int | None = None, center: float = 0.0,
             cap_share: float = 1.0) -> Json:
    """The case's 0.95 target through the tree (or `cap_share` of it: "infeasible" there proves a lower
    bound below the target); a cover found is checked against the cap here. With a `state` directory
    the tree starts from that case's stored columns and cuts at this cap (only the `state_cuts` of
    largest dual, if given) and stores its own."""
    if not 0 < cap_share <= 1:
        raise ValueError(f"Expected cap_share in (0, 1], got {cap_share}")
    ids, dist = instance_distances(name)
    target = float(known["target_longest"])
    cap = target * cap_share
    where = state_file(state, name, k, cap_share) if state else None
    columns, cuts = load_state(where, name, k, cap) if where else ([], [])
    stored_cuts = len(cuts)
    if state_cuts is not None:
        cuts = strongest_cuts(len(ids), columns, cuts, state_cuts)
    tree = branch_and_price(dist, k, cap, seconds, stall_after=stall_after, strong=strong, sr_cuts=sr_cuts,
                            start_columns=columns, start_cuts=cuts, heuristic_share=heuristic_share, sr_max=sr_max,
                            center=center)
    if where:
        where.parent.mkdir(parents=True, exist_ok=True)  # point indices are into the sorted ids, as `dist`
        where.write_text(json.dumps(
            {"instance": name, "k": k, "target_longest": cap, "columns": tree.pool,
             "cuts": [list(t) for t in tree.cuts]}, separators=(",", ":")) + "\n")
    cover = None
    if tree.cover is not None:
        lengths = [path_length(dist, p) for p in tree.cover]
        if max(lengths) > cap * (1 + CAP_SLACK) or sorted(v for p in tree.cover for v in p) != list(range(len(ids))):
            raise RuntimeError(f"Expected a cover of every point with paths <= {cap}, got lengths {lengths}")
        cover = {"paths": [[ids[v] for v in p] for p in tree.cover], "lengths": lengths, "longest": max(lengths)}
    return {"instance": name, "k": k, "n": len(ids), "target_longest": target, "cap": cap, "cap_share": cap_share,
            "better_baseline_longest": known["better_baseline_longest"], "best_known_longest": known["best_longest"],
            "verdict": tree.verdict, "nodes": tree.nodes, "closed_leaves": len(tree.closed),
            "open_nodes": len(tree.open_rules), "max_depth": tree.max_depth, "columns": tree.columns,
            "root_lp_value": tree.root.lp_value if tree.root else None,
            "root_ended": tree.root.ended if tree.root else None,
            "root_exact_calls": tree.root.exact_calls if tree.root else None,
            "root_exact_seconds": tree.root.exact_seconds if tree.root else None,
            "root_centered_calls": tree.root.centered if tree.root else None,
            "root_iterations": tree.root.iterations if tree.root else None,
            "root_cuts": len(tree.root.cuts) if tree.root else None,
            "started_from": {"columns": len(columns), "cuts": len(cuts), "stored_cuts": stored_cuts},
            "branching_seconds": tree.branching_seconds, "cover": cover, "notes": tree.notes,
            "leaves": tree.closed, "open": [rules_json(r) for r in tree.open_rules], "seconds": tree.seconds}


def provenance(argv: Sequence[str]) -> Json:
    """Command, date, commit and machine of a run, and the solvers' versions."""
    watched = ("benchmarks/nodepot_bp.py", "benchmarks/nodepot_bound.py", "benchmarks/op_scip.py")
    return nb_provenance(argv, "benchmarks/nodepot_bp.py", watched, ("scipy", "pyscipopt"))


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, search every case, write the JSON after each and print a table."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated NAME/K")
    ap.add_argument("--seconds", type=float, default=1800.0, help="time per case")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once, one process each")
    ap.add_argument("--stall-after", type=int, default=None,
                    help="branch after this many exact columns at a node (default: at convergence)")
    ap.add_argument("--strong", type=int, default=0,
                    help="strong branching over this many candidate pairs (default 0: the most fractional pair)")
    ap.add_argument("--sr-cuts", type=int, default=0,
                    help="subset-row cuts per round in every node's LP (default 0: none)")
    ap.add_argument("--state", type=Path, default=None,
                    help="directory of per-case columns and cuts: read at the start, written at the end")
    ap.add_argument("--sr-max", type=int, default=SR_MAX,
                    help=f"subset-row cuts in one LP at most (default {SR_MAX})")
    ap.add_argument("--state-cuts", type=int, default=None,
                    help="start from only this many of the state's cuts, those of largest dual (default: all)")
    ap.add_argument("--heuristic-share", type=float, default=0.5,
                    help="share of each node's time the pricing heuristic may run (default 0.5)")
    ap.add_argument("--center", type=float, default=0.0,
                    help="price at the duals' analytic center, its net this share of the way from K to the LP (0: off)")
    ap.add_argument("--cap-share", type=float, default=1.0,
                    help="try this share of the target as the cap (infeasible there: a proven lower bound)")
    ap.add_argument("--log", action="store_true", help="progress on stderr: each exact call and cut round")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--best-known", type=Path, default=BEST_KNOWN)
    args = ap.parse_args(args_list)
    if args.seconds <= 0:
        ap.error(f"Expected --seconds > 0, got {args.seconds}")
    if args.jobs < 1:
        ap.error(f"Expected --jobs >= 1, got {args.jobs}")
    if args.stall_after is not None and args.stall_after < 1:
        ap.error(f"Expected --stall-after >= 1, got {args.stall_after}")
    if args.strong < 0:
        ap.error(f"Expected --strong >= 0, got {args.strong}")
    if args.sr_cuts < 0:
        ap.error(f"Expected --sr-cuts >= 0, got {args.sr_cuts}")
    if args.sr_max < 1:
        ap.error(f"Expected --sr-max >= 1, got {args.sr_max}")
    if args.state_cuts is not None and (args.state_cuts < 0 or args.state is None):
        ap.error(f"Expected --state-cuts >= 0 with --state, got {args.state_cuts}"
                 f"{'' if args.state is not None else ' without --state'}")
    if not 0 <= args.center <= 1:
        ap.error(f"Expected --center in [0, 1], got {args.center}")
    if not 0 < args.cap_share <= 1:
        ap.error(f"Expected --cap-share in (0, 1], got {args.cap_share}")
    if not 0 <= args.heuristic_share <= 1:
        ap.error(f"Expected --heuristic-share in [0, 1], got {args.heuristic_share}")
    if args.log:  # the case processes are forked: they log with this configuration
        logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(message)s")
    cases, known = known_cases(ap, args.cases, args.best_known)
    doc: Json = {"bench": "nodepot_bp", **provenance(args_list), "seconds_per_case": args.seconds,
                 "stall_after": args.stall_after, "strong": args.strong, "sr_cuts": args.sr_cuts,
                 "heuristic_share": args.heuristic_share, "sr_max": args.sr_max, "state_cuts": args.state_cuts,
                 "center": args.center, "cap_share": args.cap_share, "cases": []}
    run_cases(cases, lambda c: (run_case, *c, args.seconds, known[c], args.stall_after, args.strong, args.sr_cuts,
                                      args.state, args.heuristic_share, args.sr_max, args.state_cuts, args.center,
                                      args.cap_share),
              args.jobs, doc, args.out,
              lambda row: (f"{row['instance']} K={row['k']}: {row['verdict']} after {row['nodes']} nodes "
                           f"({row['closed_leaves']} closed, {row['open_nodes']} open), root LP "
                           f"{row['root_lp_value']}; {row['seconds']:.0f} s"))
    print("| case | target | cap | verdict | nodes | closed leaves | open | root LP | best known |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in doc["cases"]:
        print(f"| {row['instance']} K={row['k']} | {row['target_longest']:.3f} | {row['cap']:.3f} | {row['verdict']} | "
              f"{row['nodes']} | {row['closed_leaves']} | {row['open_nodes']} | {row['root_lp_value']:.4f} | "
              f"{row['best_known_longest']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
