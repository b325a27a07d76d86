"""Certified lower bounds for the no-depot min-max K = 2, 3 cases: is longest <= 0.95 x baseline feasible?

The problem is `nodepot_reference.py`'s: K closed paths that together visit every point once
(unrounded Euclidean; a one-point path has length 0, a two-point path a, b has length 2 d(a, b),
otherwise the cycle), minimise the longest. For a cap T (the case's `target_longest`) this tries to
prove that no solution has every path <= T, with two exact relaxations:

* lp: the set-covering LP over "columns" (point sets whose closed path is <= T). K paths of length
  <= T cover every point with K columns, so the LP optimum must be <= K. Column generation (HiGHS
  LP, an orienteering local search as the pricing heuristic) gives duals pi >= 0; an exact pricer
  then proves an upper bound U on max over columns of pi(column), an orienteering problem with the
  prizes rounded up to integers. The default pricer is SCIP branch and cut with subtour cuts
  separated at every node (benchmarks/op_scip.py; real distances, the cap relaxed by 1e-9);
  `--pricing highs` (HiGHS LPs and MIPs with subtour cuts) and `--pricing cpsat` (distances rounded
  down) are the slower alternatives. Each exact column found also seeds the local search.
  LP duality: every cover needs >= sum(pi) / U columns, so sum(pi) > K x U proves T infeasible.
  The certificate is the integer prize vector and the integer U: an exact comparison. The claim
  that no column beats U is the pricer's: exact arithmetic for CP-SAT, a floating-point MIP proof
  for SCIP and HiGHS, which is why U is kept a share SAFETY below sum(p) / K. With branching rules
  (op_scip.Rules, from nodepot_bp.py's branch and price) only the columns that obey them count.
* mip: the K-path model itself in CP-SAT (one optional-node circuit per path, an exactly-one
  assignment, symmetry broken by node 0 in path 0 and, for K = 3, the lowest node outside path 0
  in path 1; a one-point path is a separate assignment literal), the longest path minimised with
  the cap T; its proven objective bound (distances rounded down) is a lower bound on the optimum.
  It is exact on small instances and weak on the real ones (its LP relaxation splits every point).

Both prune pairs i, j with 2 d(i, j) > T (no closed path <= T holds both). The proven lower bound of
a case is T (strictly: every solution is longer) when either method proves T infeasible, else the
mip bound. JSON: one row per case with the bound, the target, bound / target, the certificate and
the methods' stats, the best known upper bound (from nodepot_best_known.json) and provenance.

usage: python benchmarks/nodepot_bound.py [--cases eil51/2,...] [--seconds S] [--first-share F]
           [--pricing scip|highs|cpsat] [--jobs J] [--out benchmarks/results/nodepot_bound.json] [--workers W]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from op_scip import NO_RULES, Rules, ScipPricer, cycle_order, penalty_sum, pricing_points, reach
from ortools.sat.python import cp_model
from scipy.optimize import Bounds, LinearConstraint, linprog, milp
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import maximum_flow

LOG = logging.getLogger("nodepot")  # progress of a long run: one line per exact call and cut round (--log)
BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
DEFAULT_OUT = BENCH / "results" / "nodepot_bound.json"
BEST_KNOWN = BENCH / "results" / "nodepot_best_known.json"
CASES = ("eil51/2", "eil51/3", "berlin52/2", "berlin52/3", "eil76/2", "rat99/2")
DIST_SCALE = 1e5  # the longest distance in CP-SAT integer units (rounded down: a relaxation)
PRIZE_SCALE = 10**4  # one unit of LP dual in CP-SAT integer prize units (small numbers help CP-SAT)
# ... and for the MIP pricers: rounding every dual up by 1e-4 adds up to ~0.004 to a 40-point column,
# more than eil76 K=2's LP margin over 2 (3e-5), so their prizes are finer (integers stay exact in floats)
FINE_PRIZE_SCALE = 10**8
SR_VIOLATION = 1e-3  # a subset-row cut enters the LP when the solution exceeds its right-hand side by this
SR_MAX = 400  # subset-row cuts in one LP at most by default (each is a variable and four rows in the pricing MIP)
DUAL_ZERO = 1e-12  # a cut's dual at most this is 0: the cut may leave the LP to make room
CAP_SLACK = 1e-6  # SCIP's feasibility tolerance: a priced column may exceed the cap by this share
# the certificate's U stays this share below sum(p) / K: a pricer that misses a column by less than
# that (floating-point MIP, tolerances ~1e-7 per variable, summed over a path's ~20 points) cannot
# turn a feasible cap into a "proof". A proof at the target has exactly this margin: at 1e-6 it was
# 100 prize units of 1e8, too near SCIP's tolerances
SAFETY = 1e-5
EPS = 1e-7  # a column must beat reduced cost 0 by this much to enter the LP
CENTER_STEPS = 100  # damped Newton steps at most for dual_center (20 to 30 on eil76 K=2's 11,800 columns)
CENTER_STARTS = 60  # the heuristic at the center grows from the columns worth most there

Json = dict[str, Any]
Matrix = NDArray[np.float64]


def distances(xy: NDArray[np.float64]) -> Matrix:
    """Euclidean distance matrix of points given as an (n, 2) array."""
    diff = xy[:, None, :] - xy[None, :, :]
    out: Matrix = np.sqrt((diff**2).sum(-1))
    return out


def instance_distances(name: str) -> tuple[list[str], Matrix]:
    """A real instance's point ids, sorted (every state, certificate and cover indexes points so),
    and their distance matrix."""
    import nodepot_reference as nr  # the instance exactly as the reference search reads it

    points = nr.nodepot_points(name)
    ids = sorted(points)
    return ids, distances(np.array([points[s] for s in ids], dtype=np.float64))


def path_length(dist: Matrix, tour: Sequence[int]) -> float:
    """The model's closed path length: 0 for <= 1 point, 2 d(a, b) for two, else the cycle."""
    if len(tour) < 2:
        return 0.0
    return math.fsum(float(dist[tour[i - 1], tour[i]]) for i in range(len(tour)))


@dataclass(frozen=True)
class Scaled:
    """Integer CP-SAT data of a cap T: distances rounded down, the cap rounded up (a relaxation)."""

    w: NDArray[np.int64]
    cap: int
    scale: float
    allowed: NDArray[np.bool_]  # pairs that may share a path: 2 d(i, j) <= T

    @staticmethod
    def of(dist: Matrix, cap: float) -> Scaled:
        """Scale so the longest distance is DIST_SCALE units; every real length <= T stays <= cap."""
        if cap < 0:
            raise ValueError(f"Expected a cap >= 0, got {cap}")
        top = float(dist.max()) if dist.size else 0.0
        scale = DIST_SCALE / top if top > 0 else 1.0
        # the 1e-12 margins absorb float rounding of d x scale and T x scale (both stay relaxations)
        w = np.floor(dist * scale * (1 - 1e-12)).astype(np.int64)
        allowed = 2 * dist <= cap * (1 + 1e-12)
        np.fill_diagonal(allowed, True)
        return Scaled(w=w, cap=math.floor(cap * scale * (1 + 1e-12)), scale=scale, allowed=allowed)


def _circuit(
    m: cp_model.CpModel, sc: Scaled, present: Sequence[cp_model.IntVar], tag: str
) -> tuple[dict[tuple[int, int], cp_model.IntVar], cp_model.LinearExpr]:
    """An optional-node circuit over the allowed arcs; returns the arc literals and the scaled length."""
    n = len(present)
    arcs: list[tuple[int, int, Any]] = []
    lits: dict[tuple[int, int], cp_model.IntVar] = {}
    for i in range(n):
        arcs.append((i, i, present[i].Not()))
        for j in range(n):
            if i != j and sc.allowed[i, j]:
                lit = m.new_bool_var(f"{tag}a{i}_{j}")
                arcs.append((i, j, lit))
                lits[i, j] = lit
    m.add_circuit(arcs)
    for i in range(n):
        for j in range(i + 1, n):
            if not sc.allowed[i, j]:
                m.add_bool_or([present[i].Not(), present[j].Not()])
    length = cp_model.LinearExpr.weighted_sum(list(lits.values()), [int(sc.w[a]) for a in lits])
    return lits, length


# ---------------------------------------------------------------- the exact K-path model


@dataclass(frozen=True)
class MipResult:
    """CP-SAT on the K-path model with the cap: status, proven bound (real units), best found."""

    status: str
    lower_bound: float
    best_longest: float | None
    paths: list[list[int]] | None
    seconds: float
    branches: int


def mip_bound(dist: Matrix, k: int, cap: float, seconds: float, workers: int = 1) -> MipResult:
    """Minimise the longest path subject to every path <= cap; the bound is <= every solution's longest
    (INFEASIBLE: every solution is longer than cap, reported as lower_bound = cap)."""
    if k < 1:
        raise ValueError(f"Expected k >= 1, got {k}")
    n = len(dist)
    sc = Scaled.of(dist, cap)
    m = cp_model.CpModel()
    y = [[m.new_bool_var(f"y{i}_{q}") for q in range(k)] for i in range(n)]  # i on cycle q (>= 2 points)
    z = [[m.new_bool_var(f"z{i}_{q}") for q in range(k)] for i in range(n)]  # path q is i alone
    longest = m.new_int_var(0, sc.cap, "longest")
    arcs: list[dict[tuple[int, int], cp_model.IntVar]] = []
    for q in range(k):
        lits, length = _circuit(m, sc, [y[i][q] for i in range(n)], f"p{q}")
        arcs.append(lits)
        m.add(longest >= length)
        alone = [z[i][q] for i in range(n)]
        m.add_at_most_one(alone)
        for i in range(n):
            for j in range(n):
                m.add_implication(alone[i], y[j][q].Not())
    member = [[m.new_bool_var(f"m{i}_{q}") for q in range(k)] for i in range(n)]
    for i in range(n):
        m.add_exactly_one([*y[i], *z[i]])
        for q in range(k):
            m.add(member[i][q] == y[i][q] + z[i][q])
    # symmetry: paths are interchangeable, so label them by their lowest point
    if n:
        m.add(member[0][0] == 1)
    for q in range(1, k):
        for j in range(n):
            # path q may hold j only if path q-1 holds a point below j
            m.add(member[j][q] <= sum(member[i][q - 1] for i in range(j)))
    m.minimize(longest)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = seconds
    solver.parameters.num_workers = workers
    began = time.perf_counter()
    status = solver.solve(m)
    took = time.perf_counter() - began
    name = solver.status_name(status)
    if status == cp_model.INFEASIBLE:
        return MipResult(name, cap, None, None, took, solver.num_branches)
    bound = solver.best_objective_bound / sc.scale
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return MipResult(name, min(bound, cap), None, None, took, solver.num_branches)
    paths = [_cycle(solver, arcs[q], [y[i][q] for i in range(n)], [z[i][q] for i in range(n)]) for q in range(k)]
    best = max(path_length(dist, p) for p in paths)
    return MipResult(name, min(bound, cap), best, paths, took, solver.num_branches)


def _cycle(
    solver: cp_model.CpSolver, arcs: dict[tuple[int, int], cp_model.IntVar],
    on: Sequence[cp_model.IntVar], alone: Sequence[cp_model.IntVar],
) -> list[int]:
    """The points of one path in cycle order from a CP-SAT solution."""
    single = [i for i, v in enumerate(alone) if solver.boolean_value(v)]
    if single:
        return single
    succ = {i: j for (i, j), lit in arcs.items() if solver.boolean_value(lit)}
    members = [i for i, v in enumerate(on) if solver.boolean_value(v)]
    if not members:
        return []
    tour = [members[0]]
    while succ[tour[-1]] != tour[0]:
        tour.append(succ[tour[-1]])
    return tour


# ---------------------------------------------------------------- the set-covering LP


def two_opt(dist: Matrix, tour: list[int]) -> list[int]:
    """2-opt descent of a closed tour (first improvement, vectorised over the second edge)."""
    t = list(tour)
    m = len(t)
    if m < 4:
        return t
    improved = True
    while improved:
        improved = False
        for i in range(m - 2):
            a, b = t[i], t[i + 1]
            js = np.arange(i + 2, m if i > 0 else m - 1)
            if not len(js):
                continue
            c = np.asarray(t)[js]
            d = np.asarray(t)[(js + 1) % m]
            gain = dist[a, b] + dist[c, d] - dist[a, c] - dist[b, d]
            best = int(gain.argmax())
            if gain[best] > 1e-10:
                j = int(js[best])
                t[i + 1 : j + 1] = t[i + 1 : j + 1][::-1]
                improved = True
    return t


@dataclass
class Orienteering:
    """Pricing heuristic: closed paths <= cap with a large value (insertion, drops, 2-opt).

    A path's value is its prize sum less, with subset-row cuts (`cuts`: cuts x points, 1 on each
    cut's triple; `sigma` their duals), the dual of every cut it holds two or three points of: the
    column's LP value. Without the cuts in the search the paths it grows are rich in prize and
    poor in value (with 400 cuts on berlin52 K=3 none of them priced out while the exact pricer
    still found columns worth 1.15)."""

    dist: Matrix
    cap: float
    rng: np.random.Generator

    def value(self, tour: Sequence[int], prize: NDArray[np.float64], cuts: Matrix | None = None,
              sigma: NDArray[np.float64] | None = None) -> float:
        """The path's prize sum less the duals of the cuts it holds two or three points of."""
        held = float(prize[list(tour)].sum())
        if cuts is None or sigma is None or not len(sigma) or not tour:
            return held
        return held - float(sigma @ (cuts[:, list(tour)].sum(axis=1) >= 2))

    def grow(self, tour: list[int], prize: NDArray[np.float64], cuts: Matrix | None = None,
             sigma: NDArray[np.float64] | None = None) -> list[int]:
        """Insert points of positive value by value per added length while the path stays <= cap (a
        point's value: its prize less the duals of the cuts of which the path holds one point)."""
        d = self.dist
        t = list(tour)
        length = path_length(d, t)
        penalised = cuts is not None and sigma is not None and len(sigma) > 0
        while True:
            out = np.setdiff1d(np.nonzero(prize > 0)[0], t)
            if not len(out):
                return t
            gain = prize[out]
            if penalised and t:
                assert cuts is not None and sigma is not None
                one = cuts[:, t].sum(axis=1) == 1  # adding a second point of these cuts costs their dual
                gain = gain - sigma[one] @ cuts[one][:, out]
            if len(t) == 1:
                cost = 2 * d[t[0], out]
                pos = np.zeros(len(out), dtype=np.intp)
            else:
                a = np.asarray(t)
                b = np.roll(a, -1)
                # (edges, candidates); a two-point path's length 2 d(a, b) holds the edge twice, so
                # its delta to the triangle is the same d(a, v) + d(v, b) - d(a, b)
                extra = d[a][:, out] + d[b][:, out] - d[a, b][:, None]
                pos = extra.argmin(axis=0)
                cost = extra[pos, np.arange(len(out))]
            ok = (length + cost <= self.cap) & (gain > 0)
            if not ok.any():
                better = two_opt(d, t)
                if path_length(d, better) < length - 1e-9:
                    t, length = better, path_length(d, better)
                    continue
                return t
            score = np.where(ok, gain / np.maximum(cost, 1e-9), -np.inf)
            c = int(score.argmax())
            t.insert(int(pos[c]) + 1, int(out[c]))
            length = path_length(d, t)

    def search(self, start: list[int], prize: NDArray[np.float64], rounds: int, cuts: Matrix | None = None,
               sigma: NDArray[np.float64] | None = None) -> list[list[int]]:
        """Grow `start`, then drop a few low-value points and regrow; every path found (<= cap)."""
        found = []
        t = self.grow(start, prize, cuts, sigma)
        found.append(t)
        best = (self.value(t, prize, cuts, sigma), t)
        penalised = cuts is not None and sigma is not None and len(sigma) > 0
        for _ in range(rounds):
            cur = list(best[1])
            if len(cur) <= 2:
                break
            drop = int(self.rng.integers(1, max(2, len(cur) // 6) + 1))
            for _ in range(drop):
                # drop by a noisy value per saved length, so the rounds explore different paths
                m = len(cur)
                saves = [self.dist[cur[i - 1], cur[i]] + self.dist[cur[i], cur[(i + 1) % m]]
                         - self.dist[cur[i - 1], cur[(i + 1) % m]] for i in range(m)]
                worth = prize[cur]
                if penalised:
                    assert cuts is not None and sigma is not None
                    two = cuts[:, cur].sum(axis=1) == 2  # dropping one of two points of these cuts saves their dual
                    worth = worth - sigma[two] @ cuts[two][:, cur]
                value = worth / np.maximum(np.asarray(saves), 1e-9) * self.rng.uniform(0.5, 1.5, m)
                cur.pop(int(value.argmin()))
            t = self.grow(two_opt(self.dist, cur), prize, cuts, sigma)
            found.append(t)
            v = self.value(t, prize, cuts, sigma)
            if v > best[0] + 1e-12:
                best = (v, t)
        return found


@dataclass
class Pricer:
    """CP-SAT orienteering: is there a closed path <= cap (scaled, relaxed) with prize sum >= a threshold?"""

    dist: Matrix
    cap: float
    workers: int = 1
    sc: Scaled = field(init=False)
    model: cp_model.CpModel = field(init=False)
    on: list[cp_model.IntVar] = field(init=False)
    arcs: dict[tuple[int, int], cp_model.IntVar] = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.dist)
        self.sc = Scaled.of(self.dist, self.cap)
        self.model = cp_model.CpModel()
        self.on = [self.model.new_bool_var(f"y{i}") for i in range(n)]
        self.arcs, length = _circuit(self.model, self.sc, self.on, "")
        self.model.add(length <= self.sc.cap)

    def find(self, prize: Sequence[int], threshold: int, seconds: float) -> tuple[str, list[int] | None]:
        """INFEASIBLE (no path of >= 2 points has prize sum >= threshold), FEASIBLE with one, or UNKNOWN."""
        m = self.model.clone()
        on = [m.get_bool_var_from_proto_index(v.index) for v in self.on]
        m.add(cp_model.LinearExpr.weighted_sum(on, [int(p) for p in prize]) >= threshold)
        for v, p in zip(on, prize, strict=True):
            if p <= 0:
                # a zero-prize point can be shortcut (triangle inequality on the real distances):
                # the best column without it is no longer, so leaving it out keeps a relaxation
                m.add(v == 0)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(0.1, seconds)
        solver.parameters.num_workers = self.workers
        status = solver.solve(m)
        if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            return solver.status_name(status), None
        succ = {i: j for (i, j), lit in self.arcs.items() if solver.boolean_value(m.get_bool_var_from_proto_index(lit.index))}
        members = [i for i, v in enumerate(on) if solver.boolean_value(v)]
        tour = [members[0]]
        while succ[tour[-1]] != tour[0]:
            tour.append(succ[tour[-1]])
        return "FEASIBLE", tour


# ---------------------------------------------------------------- exact pricing by branch and cut (HiGHS)


@dataclass
class GsecPricer:
    """Orienteering by HiGHS: an LP with generalized subtour cuts (separated by max-flow), then MIPs
    with the cuts of their integer subtours. Same contract as `Pricer.find`."""

    dist: Matrix
    cap: float
    flow_scale: float = 1e6  # scipy's max-flow takes integer capacities
    stats: dict[str, float] = field(default_factory=lambda: {"lp_solves": 0, "mip_solves": 0, "cuts": 0})
    # generalized subtour cuts do not depend on the prizes: every call starts from the earlier ones
    pool: dict[tuple[frozenset[int], int, int], None] = field(default_factory=dict)

    def find(self, prize: Sequence[int], threshold: int, seconds: float) -> tuple[str, list[int] | None]:
        """INFEASIBLE (no closed path <= cap of >= 2 points has prize sum >= threshold), FEASIBLE with one,
        or UNKNOWN at the time limit."""
        began = time.perf_counter()
        d = self.dist
        p = np.asarray(prize, dtype=np.int64)
        nodes, pairs, two = pricing_points(d, self.cap, p, threshold)
        if two is not None:
            return "FEASIBLE", two
        nv, ne = len(nodes), len(pairs)
        if nv < 3 or ne < 3:
            return "INFEASIBLE", None
        col = {v: ne + a for a, v in enumerate(nodes)}  # variables: x_e (edges), then y_v (points)
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        lo: list[float] = []
        hi: list[float] = []

        def row(entries: Sequence[tuple[int, float]], low: float, high: float) -> None:
            r = len(lo)
            for c, v in entries:
                rows.append(r)
                cols.append(c)
                vals.append(v)
            lo.append(low)
            hi.append(high)

        incident: dict[int, list[int]] = {v: [] for v in nodes}
        for e, (i, j) in enumerate(pairs):
            incident[i].append(e)
            incident[j].append(e)
        for v in nodes:  # degree 2 on the cycle, 0 off it
            row([*((e, 1.0) for e in incident[v]), (col[v], -2.0)], 0.0, 0.0)
        # the length cap, relaxed by 1e-9 so float rounding cannot cut off a real column
        row([(e, float(d[i, j])) for e, (i, j) in enumerate(pairs)], -np.inf, self.cap * (1 + 1e-9))
        row([(col[v], 1.0) for v in nodes], 3.0, np.inf)
        for e, (i, j) in enumerate(pairs):
            row([(e, 1.0), (col[i], -1.0)], -np.inf, 0.0)
            row([(e, 1.0), (col[j], -1.0)], -np.inf, 0.0)
        nvar = ne + nv
        gain = np.zeros(nvar)
        gain[ne:] = p[nodes].astype(np.float64)

        def matrix() -> LinearConstraint:
            a = coo_matrix((vals, (rows, cols)), shape=(len(lo), nvar)).tocsr()
            return LinearConstraint(a, np.asarray(lo), np.asarray(hi))

        def gsec(side: frozenset[int], a: int, b: int, new: bool = True) -> None:
            """x(delta(S)) >= 2 (y_a + y_b - 1) for a in S, b outside: a closed path holding both crosses S twice."""
            crossing = [(e, 1.0) for e, (i, j) in enumerate(pairs) if (i in side) != (j in side)]
            row([*crossing, (col[a], -2.0), (col[b], -2.0)], -2.0, np.inf)
            if new:
                self.pool[side, a, b] = None
                self.stats["cuts"] += 1

        for side, a, b in list(self.pool):
            if a in col and b in col:
                gsec(side, a, b, new=False)

        # 1. the LP relaxation with cuts separated from fractional points
        history: list[float] = []
        while True:
            if time.perf_counter() - began > seconds:
                return "UNKNOWN", None
            res = milp(-gain, constraints=matrix(), bounds=Bounds(0, 1), integrality=np.zeros(nvar))
            self.stats["lp_solves"] += 1
            if res.status == 2:
                return "INFEASIBLE", None
            if res.x is None:
                return "UNKNOWN", None
            if -float(res.fun) < threshold - 0.5:  # prize sums are integers: none reaches threshold
                return "INFEASIBLE", None
            found = self._separate(pairs, nodes, res.x[:ne], res.x[ne:])
            history.append(-float(res.fun))
            if len(history) > 6 and history[-6] - history[-1] < 1e-3 * history[-1]:
                found = []  # tailing off: the MIPs below finish the job
            if not found:
                break
            for cut_side, a, b in found:
                gsec(frozenset(cut_side), a, b)
        # 2. MIPs (find a column reaching threshold) with the cuts of their integer subtours
        row([(col[v], float(p[v])) for v in nodes], float(threshold), np.inf)
        while True:
            left = seconds - (time.perf_counter() - began)
            if left <= 0:
                return "UNKNOWN", None
            res = milp(np.zeros(nvar), constraints=matrix(), bounds=Bounds(0, 1), integrality=np.ones(nvar),
                       options={"time_limit": left})
            self.stats["mip_solves"] += 1
            if res.status == 2:
                return "INFEASIBLE", None
            if res.x is None:
                return "UNKNOWN", None
            chosen = [e for e in range(ne) if res.x[e] > 0.5]
            comps = _components(nodes, [pairs[e] for e in chosen])
            if len(comps) == 1:
                return "FEASIBLE", cycle_order([pairs[e] for e in chosen])
            for s in comps:
                side = frozenset(s)
                for other in comps:
                    if other is not s:
                        for a in s:
                            gsec(side, a, other[0])

    def _separate(self, pairs: list[tuple[int, int]], nodes: list[int], x: NDArray[np.float64],
                  y: NDArray[np.float64]) -> list[tuple[set[int], int, int]]:
        """Violated x(delta(S)) >= 2 (y_a + y_b - 1) by min cuts from the three points of largest y."""
        pos = {v: a for a, v in enumerate(nodes)}
        nv = len(nodes)
        cap_ij: dict[tuple[int, int], int] = {}
        for (i, j), xe in zip(pairs, x, strict=True):
            if xe > 1e-9:
                c = int(xe * self.flow_scale)
                cap_ij[pos[i], pos[j]] = c
                cap_ij[pos[j], pos[i]] = c
        if cap_ij:
            keys = list(cap_ij)
            graph = csr_matrix(([cap_ij[k] for k in keys], ([k[0] for k in keys], [k[1] for k in keys])),
                               shape=(nv, nv), dtype=np.int32)
        else:
            graph = csr_matrix((nv, nv), dtype=np.int32)
        out: list[tuple[set[int], int, int]] = []
        seen: set[frozenset[int]] = set()
        roots = [int(r) for r in np.argsort(-y, kind="stable")[:3] if y[r] > 1e-6]
        for r in roots:
            for t in range(nv):
                if t == r or y[r] + y[t] - 1 <= 1e-6:
                    continue
                flow = maximum_flow(graph, r, t)
                value = flow.flow_value / self.flow_scale
                if value >= 2 * (y[r] + y[t] - 1) - 1e-4:
                    continue
                residual = graph - flow.flow
                side = reach(residual, r)
                key = frozenset(side)
                if key in seen:
                    continue
                seen.add(key)
                inside = [a for a in range(nv) if a in side]
                outside = [a for a in range(nv) if a not in side]
                a = max(inside, key=lambda v: y[v])  # the strongest pair across this cut
                b = max(outside, key=lambda v: y[v])
                crossing = sum(xe for (i, j), xe in zip(pairs, x, strict=True) if (pos[i] in side) != (pos[j] in side))
                if crossing < 2 * (y[a] + y[b] - 1) - 1e-4:  # violated in floats, not only after rounding
                    out.append(({nodes[v] for v in side}, nodes[a], nodes[b]))
        return out


def _components(nodes: Sequence[int], edges: Sequence[tuple[int, int]]) -> list[list[int]]:
    """Connected components of the chosen edges (isolated points are not on any path)."""
    parent = {v: v for v in nodes}

    def root(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for i, j in edges:
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for v in sorted({v for e in edges for v in e}):
        groups.setdefault(root(v), []).append(v)
    return list(groups.values())


@dataclass(frozen=True)
class LpResult:
    """Column generation and its certificate: every column's prize sum <= upper < sum(prize) / K."""

    proven: bool
    lp_value: float  # the restricted LP's last optimum (a number, not a proof)
    prize: list[int]  # the certificate: integer prizes (the LP duals rounded up) ...
    upper: int  # ... and the proven upper bound on any column's prize sum
    status: str  # the last exact pricing call
    iterations: int
    columns: int
    exact_calls: int
    seconds: float
    exact_seconds: float
    pricing: str = "scip"
    pricing_stats: dict[str, float] = field(default_factory=dict)
    ended: str = "time"  # why column generation stopped: proven, converged, stalled, time, no-progress
    cols: list[list[int]] = field(default_factory=list, repr=False)  # every column (all <= the cap)
    x: list[float] = field(default_factory=list, repr=False)  # the last restricted LP's solution, per column
    cuts: list[tuple[int, int, int]] = field(default_factory=list)  # subset-row cuts in the LP at the end (cut_pool's too)
    cut_prize: list[int] = field(default_factory=list)  # the certificate's integer cut duals q, per cut
    cuts_dropped: int = 0  # cuts of dual 0 that left the LP to make room for violated ones
    centered: int = 0  # exact pricing calls at the duals' center (lp_bound's `center`), of exact_calls


def sr_rows(a: Matrix, cuts: Sequence[tuple[int, int, int]]) -> Matrix:
    """rows[s, c] = 1 where column c holds at least two points of cut s's triple."""
    if not cuts:
        return np.zeros((0, a.shape[1]))
    t = np.asarray(cuts)
    out: Matrix = ((a[t[:, 0]] + a[t[:, 1]] + a[t[:, 2]]) >= 2).astype(np.float64)
    return out


def separate_sr(a: Matrix, x: NDArray[np.float64], cuts: Sequence[tuple[int, int, int]],
                limit: int) -> list[tuple[int, int, int]]:
    """The `limit` most violated subset-row cuts (by more than SR_VIOLATION) over every triple of
    points, not already in `cuts`, at the LP solution x (columns of `a`)."""
    n = a.shape[0]
    sup = np.nonzero(x > 1e-9)[0]
    if len(sup) == 0 or n < 3:
        return []
    held, xs = a[:, sup] > 0.5, x[sup]
    have = set(cuts)
    found: list[tuple[float, tuple[int, int, int]]] = []
    for i in range(n - 2):  # the triples (i, j, m) for every j < m above i: n^2 x support at a time
        j, m = np.triu_indices(n - i - 1, 1)
        j, m = j + i + 1, m + i + 1
        two = (held[i] & (held[j] | held[m])) | (held[j] & held[m])
        lhs = two @ xs
        for e in np.nonzero(lhs > 1 + SR_VIOLATION)[0]:
            t = (i, int(j[e]), int(m[e]))
            if t not in have:
                found.append((float(lhs[e]), t))
    found.sort(key=lambda f: (-f[0], f[1]))
    return [t for _, t in found[:limit]]


def covering_lp(a: Matrix, grouped: Sequence[int], cuts: Sequence[tuple[int, int, int]] = ()) -> Any:
    """The restricted covering LP over the columns of `a` (points x columns): min the columns' sum plus
    n + 1 per unit of a grouped point's slack, every point covered, every subset-row cut's row <= 1.
    The HiGHS result: x (columns, then slacks) and the rows' marginals (points, then cuts)."""
    n = a.shape[0]
    slack = np.zeros((n, len(grouped)))
    slack[list(grouped), np.arange(len(grouped))] = 1.0
    cost = np.concatenate([np.ones(a.shape[1]), np.full(len(grouped), n + 1.0)])
    a_ub = np.vstack([-np.hstack([a, slack]), np.hstack([sr_rows(a, cuts), np.zeros((len(cuts), len(grouped)))])])
    res = linprog(cost, A_ub=a_ub, b_ub=np.concatenate([-np.ones(n), np.ones(len(cuts))]), bounds=(0, None),
                  method="highs")
    if res.status != 0:
        raise RuntimeError(f"Expected an optimal restricted LP, got {res.message}")
    return res


def strongest_cuts(n: int, cols: Sequence[Sequence[int]], cuts: Sequence[tuple[int, int, int]],
                   m: int) -> list[tuple[int, int, int]]:
    """The `m` cuts of largest dual in the covering LP over `cols` with every cut (ties in the given
    order). Each cut is a variable and rows in the pricing MIP, so a few strong cuts can keep most of
    the LP's rise at a fraction of the pricing time (eil51 K=3: 40 of 340 cuts)."""
    if m >= len(cuts):
        return list(cuts)
    res = covering_lp(incidence(n, cols), [], cuts)
    sigma = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=np.float64), 0.0)[n:]
    return [cuts[i] for i in np.argsort(-sigma, kind="stable")[:m]]


def dual_center(a: Matrix, grouped: Sequence[int], cuts: Sequence[tuple[int, int, int]],
                u_lp: NDArray[np.float64], need: float) -> NDArray[np.float64]:
    """The analytic center of the duals u = (pi, sigma) > 0 under which every column of `a` is worth
    less than 1 (a grouped point's slack: less than n + 1) and the net sum(pi) - sum(sigma) exceeds
    `need`: the maximiser of the sum of the logs of those slacks, by damped Newton from `u_lp` (the
    LP's duals, whose net must exceed `need`) pulled a little inside.

    Any duals make a certificate (lp_bound's docstring): the LP's own are a vertex fitted to the
    columns known. On eil76 K=2 (benchmarks/RESULTS.md, eleventh session) the exact pricer at the
    LP's duals found columns worth more than the threshold 1.0135, or nothing in two hours; at the
    center of F = 0.5 its columns were 0.01-0.3 % above that center's threshold 1.0069, and the
    heuristic, dry at the LP's duals, found columns again."""
    n = a.shape[0]
    values = np.vstack([a, -sr_rows(a, cuts)]).T  # a column's value is values @ u
    slack = np.zeros((len(grouped), len(u_lp)))
    slack[np.arange(len(grouped)), list(grouped)] = 1.0
    rows = np.vstack([values, slack])
    rhs = np.concatenate([np.ones(len(values)), np.full(len(grouped), n + 1.0)])
    net = np.concatenate([np.ones(n), -np.ones(len(cuts))])
    z = float(net @ u_lp)
    if not z > need:
        raise ValueError(f"Expected LP duals of net above {need}, got {z}")
    # the LP's duals meet their rows with equality: shrink them, then lift every dual off 0 (the
    # points' by at most shrink / 2 on a column's value, the cuts' by at most shrink / 2 on the net)
    shrink = min(1e-3, (z - need) / (2 * z))
    u = np.maximum(u_lp, 0.0) * (1 - shrink)
    u[:n] += shrink / (2 * n)
    u[n:] += shrink / (2 * max(1, len(cuts)))

    def barrier(v: NDArray[np.float64]) -> float:
        gaps = np.concatenate([rhs - rows @ v, v, [net @ v - need]])
        return float(np.log(gaps).sum()) if (gaps > 0).all() else -math.inf

    f = barrier(u)
    if f == -math.inf:
        raise ValueError(f"Expected LP duals under which no column is worth more than 1, got {float((rows @ u_lp).max())}")
    for _ in range(CENTER_STEPS):
        gaps, over = rhs - rows @ u, net @ u - need
        grad = -rows.T @ (1 / gaps) + 1 / u + net / over
        hess = (rows.T / gaps**2) @ rows + np.diag(1 / u**2) + np.outer(net, net) / over**2
        step = np.linalg.solve(hess, grad)
        decrement = float(grad @ step)
        if decrement < 1e-9:
            break
        t = 1.0
        while barrier(u + t * step) < f + 0.25 * t * decrement and t > 1e-12:
            t /= 2
        u, f = u + t * step, barrier(u + t * step)
    center: NDArray[np.float64] = u
    return center


def incidence(n: int, cols: Sequence[Sequence[int]]) -> Matrix:
    """The n x len(cols) 0/1 matrix of which column holds which point."""
    a = np.zeros((n, len(cols)))
    for c, col in enumerate(cols):
        a[list(col), c] = 1.0
    return a


def lp_bound(dist: Matrix, k: int, cap: float, seconds: float, workers: int = 1, seed: int = 0,
             pricing: str = "scip", heuristic_share: float = 0.5, rules: Rules = NO_RULES,
             pool: Sequence[list[int]] = (), stall_after: int | None = None, sr_cuts: int = 0,
             cut_pool: Sequence[tuple[int, int, int]] = (), sr_max: int = SR_MAX, center: float = 0.0) -> LpResult:
    """Column generation for the set-covering LP of closed paths <= cap, certified by exact pricing.

    With integer prizes p >= 0 and every column's prize sum <= U, k columns cover prize <= k U; so
    sum(p) > k U means no k paths <= cap visit every point. Under branching `rules` only legal columns
    count (the bound is then on the solutions that obey them); `pool` holds columns to start from.
    `stall_after` ends it ("stalled") after that many exact columns: branch and price may branch on
    an LP that is still tailing off.

    Subset-row cuts (`sr_cuts` > 0: up to that many per round, before each exact pricing call, at
    most `sr_max` in the LP at once, the cuts of dual 0 leaving to make room; `cut_pool` to start
    with): for a triple S of points, the sum over columns of
    [|S ∩ c| >= 2] x_c is <= 1 for every partition (only one path can hold two of S's three points).
    With their integer duals q >= 0 a column's value is p(c) - q([|S ∩ c| >= 2]); the paths of a
    partition are worth at least sum(p) - sum(q) together, so every value <= U with
    sum(p) - sum(q) > K U is again a proof.

    The proof holds for any duals, not only the LP's. With `center` = F in (0, 1], once the heuristic
    runs dry at the LP's duals the exact pricer runs at dual_center's duals of net K + F (LP - K)
    instead, after the heuristic has run dry there too (its columns worth > 1 at the center enter the
    LP; an exact column found there does too). The LP's optimum must exceed K for that."""
    began = time.perf_counter()
    stop = began + seconds
    # past this the heuristic stops: on 99 points its columns alone can fill the budget
    heuristic_until = began + seconds * heuristic_share
    n = len(dist)
    rng = np.random.default_rng(seed)
    heur = Orienteering(dist, cap, rng)
    # a one-point path always fits; a point whose group holds more has a slack of cost n + 1 instead,
    # so every LP is feasible (an extra column only lowers the optimum: the LP stays a relaxation)
    singles = [i for i in range(n) if len(rules.group(i)) == 1]
    grouped = [i for i in range(n) if len(rules.group(i)) > 1]
    cols: list[list[int]] = [[i] for i in singles]
    seen = {frozenset(c) for c in cols}
    if not 0 <= center <= 1:
        raise ValueError(f"Expected center in [0, 1], got {center}")
    if pricing not in ("highs", "cpsat", "scip"):
        raise ValueError(f"Expected pricing 'highs', 'cpsat' or 'scip', got {pricing!r}")
    if rules != NO_RULES and pricing != "scip":
        raise ValueError(f"Expected pricing 'scip' with branching rules, got {pricing!r}")
    pricer: Pricer | GsecPricer | ScipPricer
    if pricing == "scip":
        pricer = ScipPricer(dist, cap)
    elif pricing == "highs":
        pricer = GsecPricer(dist, cap)
    else:
        pricer = Pricer(dist, cap, workers)
    scale = PRIZE_SCALE if pricing == "cpsat" else FINE_PRIZE_SCALE
    iterations, calls, lp_value, exact_s = 0, 0, float(n), 0.0
    xs: list[float]
    status, prize, upper, ended, xs = "none", [scale] * n, scale * n, "time", []
    cut_prize: list[int] = []  # the certificate's cut duals, one per cut (a proof ends the loop at once)
    found = 0  # exact columns

    def add(tour: list[int]) -> bool:
        # a column up to CAP_SLACK over the cap keeps the LP a relaxation (more columns, lower optimum)
        key = frozenset(tour)
        if key in seen or not tour or not rules.legal(tour) or path_length(dist, tour) > cap * (1 + CAP_SLACK):
            return False
        seen.add(key)
        cols.append(tour)
        return True

    def live(sig: NDArray[np.float64]) -> tuple[Matrix, NDArray[np.float64]]:
        """The cuts of positive dual as a matrix (cuts x points) for the heuristic, and their duals."""
        on = np.nonzero(sig > 0)[0]
        held = np.zeros((len(on), n))
        held[np.arange(len(on))[:, None], np.asarray(cuts, dtype=np.intp).reshape(-1, 3)[on]] = 1.0
        return held, sig[on]

    def grow(start: list[int], pi: NDArray[np.float64], sig: NDArray[np.float64]) -> int:
        """The local search's paths from `start` worth more than 1 at duals (pi, sig) become columns."""
        held, on = live(sig)
        paths = (rules.repair(t) for t in heur.search(start, pi, rounds=6, cuts=held, sigma=on))
        return sum(add(t) for t in paths if heur.value(t, pi, held, on) > 1 + EPS)

    def priced(pi: NDArray[np.float64], sig: NDArray[np.float64]) -> tuple[list[int], list[int], int, int]:
        """Integer duals (prizes rounded up, cut duals down: both only raise column values), the target
        (net > k x target) and the exact pricer's threshold."""
        p = [math.ceil(x * scale) for x in pi]
        q = [math.floor(x * scale) for x in sig]
        net = sum(p) - sum(q)
        target = min((net - 1) // k, math.floor(net / k * (1 - SAFETY)))
        # rounding adds < 1 per point and per cut: a column of value >= scale (1 + EPS) + n + cuts has
        # an LP value > 1 + EPS, so it is new (the LP is optimal: its columns have value <= 1); below
        # that, the pricer kept returning basic columns whose rounding excess alone passed the
        # threshold, and CG stopped early
        return p, q, target, max(target + 1, scale + math.ceil(scale * EPS) + n + len(cuts))

    cuts: list[tuple[int, int, int]] = list(dict.fromkeys(cut_pool))
    centered = 0  # exact calls at the duals' center
    sigma = np.zeros(len(cuts))
    q: list[int] = []
    dropped = 0

    for col in pool:
        add(list(col))
    for g in {rules.group(i) for i in grouped}:
        add(two_opt(dist, sorted(g)))  # the group alone, if its path fits
    while time.perf_counter() < stop:
        iterations += 1
        a = incidence(n, cols)
        res = covering_lp(a, grouped, cuts)
        lp_value, xs = float(res.fun), [float(v) for v in res.x[: len(cols)]]
        duals = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=np.float64), 0.0)
        pi, sigma = duals[:n], duals[n:]
        basis = [cols[c] for c in np.nonzero(res.x[: len(cols)] > 1e-9)[0]]
        starts = [*basis, *([int(i)] for i in rng.choice(n, size=min(n, 4), replace=False))]
        if time.perf_counter() < heuristic_until and sum(grow(s, pi, sigma) for s in starts) > 0:
            continue
        if sr_cuts > 0:
            # before each exact call: the LP tails off for hours on eil51 K=3, so the cuts go in as soon
            # as the heuristic runs dry, not at convergence (any LP with valid cuts is as sound)
            found_cuts = separate_sr(a, np.asarray(xs), cuts, sr_cuts)
            if len(cuts) + len(found_cuts) > sr_max:
                # room for them: the cuts of dual 0 leave (without them the LP's optimum stays optimal)
                keep = sigma > DUAL_ZERO
                dropped += int((~keep).sum())
                cuts, sigma = [t for t, kept in zip(cuts, keep, strict=True) if kept], sigma[keep]
                found_cuts = found_cuts[: max(0, sr_max - len(cuts))]
            if found_cuts:
                LOG.info("LP %.6f: %d cuts enter (%d in the LP)", lp_value, len(found_cuts), len(cuts) + len(found_cuts))
                cuts += found_cuts
                sigma = np.zeros(len(cuts))
                continue
        # exact pricing on prizes rounded up: a column > sum / k, a column > 1 (LP not optimal), or a proof
        p, q, target, threshold = priced(pi, sigma)
        at = "LP"
        if center > 0 and lp_value > k:
            # at the duals' analytic center (dual_center), where the LP's vertex duals keep missing columns
            u = dual_center(a, grouped, cuts, duals, k + center * (lp_value - k))
            pc, sc = u[:n], u[n:]
            worth = a.T @ pc - sr_rows(a, cuts).T @ sc
            top = np.argsort(-worth, kind="stable")[:CENTER_STARTS]
            grown = sum(grow(cols[c], pc, sc) for c in top) if time.perf_counter() < heuristic_until else 0
            LOG.info("LP %.6f: the center of net %.6f, its known columns worth at most %.6f; %d columns from the "
                     "heuristic there", lp_value, float(pc.sum() - sc.sum()), float(worth.max()), grown)
            if grown:
                continue
            pc_p, pc_q, pc_target, pc_threshold = priced(pc, sc)
            if pc_threshold == pc_target + 1:  # a proof if no column reaches it
                pi, sigma, p, q, target, threshold = pc, sc, pc_p, pc_q, pc_target, pc_threshold
                centered += 1
                at = "center"
        t0 = time.perf_counter()
        penalties = list(zip(cuts, q, strict=True))
        if penalties and not isinstance(pricer, ScipPricer):
            raise ValueError(f"Expected pricing 'scip' with subset-row cuts, got {pricing!r}")
        status, tour = pricer.find(p, threshold, stop - t0, rules, penalties) if isinstance(pricer, ScipPricer) \
            else pricer.find(p, threshold, stop - t0)
        exact_s += time.perf_counter() - t0
        calls += 1
        LOG.info("exact call %d at the %s's duals: %s in %.0f s, LP %.6f, threshold %.6f, column value %s, "
                 "SCIP's bound %s, %d columns, %d cuts", calls, at, status, time.perf_counter() - t0, lp_value,
                 threshold / scale,
                 "-" if tour is None else f"{(sum(p[v] for v in tour) - penalty_sum(tour, penalties)) / scale:.6f}",
                 f"{pricer.last_bound / scale:.6f}" if isinstance(pricer, ScipPricer) else "-", len(cols), len(cuts))
        if tour is not None:
            if not add(tour):
                ended = "no-progress"  # already a column, or over the real cap: a tolerance artefact
                break
            found += 1
            if stall_after is not None and found >= stall_after:
                ended = "stalled"
                break
            # the exact column's neighbours are cheap: the next exact call starts from a better LP
            grow(tour, pi, sigma)
            continue
        if status == "INFEASIBLE" and threshold == target + 1 and max((p[i] for i in singles), default=0) <= target:
            # proven: every legal column (one-point ones too: no cut holds two of one point) is <= target
            prize, upper, cut_prize = p, target, q
        ended = {"INFEASIBLE": "proven" if sum(prize) - sum(cut_prize) > k * upper else "converged"}.get(status, "time")
        break
    return LpResult(proven=sum(prize) - sum(cut_prize) > k * upper, lp_value=lp_value, prize=prize, upper=upper,
                    status=status, cuts=list(cuts), cut_prize=cut_prize, cuts_dropped=dropped,
                    iterations=iterations, columns=len(cols), exact_calls=calls,
                    seconds=time.perf_counter() - began, exact_seconds=exact_s, pricing=pricing,
                    pricing_stats=dict(pricer.stats) if isinstance(pricer, GsecPricer | ScipPricer) else {},
                    ended=ended, cols=cols, x=xs + [0.0] * (len(cols) - len(xs)), centered=centered)


# ---------------------------------------------------------------- cases, files and the command line


def parse_case(text: str) -> tuple[str, int]:
    """'eil51/2' -> ('eil51', 2)."""
    name, sep, k = text.partition("/")
    if not sep or not name or not k.isdigit() or int(k) < 1:
        raise argparse.ArgumentTypeError(f"Expected NAME/K with K >= 1, got {text!r}")
    return name, int(k)


def bound_case(dist: Matrix, k: int, cap: float, seconds: float, workers: int = 1, mip_share: float = 0.2,
               pricing: str = "scip") -> Json:
    """Both methods on one cap: is every solution longer than `cap`? The proven lower bound and stats."""
    if seconds <= 0:
        raise ValueError(f"Expected seconds > 0, got {seconds}")
    mip = mip_bound(dist, k, cap, seconds * mip_share, workers)
    lp = lp_bound(dist, k, cap, seconds * (1 - mip_share), workers, pricing=pricing)
    proven = lp.proven or mip.status == "INFEASIBLE"
    found_below = mip.best_longest is not None and mip.best_longest <= cap
    return {
        "cap": cap, "proven_infeasible": proven, "target_feasible": found_below,
        "lower_bound": cap if proven else mip.lower_bound,
        "lower_bound_strict": proven,  # True: every solution is longer than lower_bound
        "mip": {"status": mip.status, "lower_bound": mip.lower_bound, "best_longest": mip.best_longest,
                "paths": mip.paths if found_below else None, "branches": mip.branches, "seconds": mip.seconds},
        "lp": {"proven": lp.proven, "lp_value": lp.lp_value, "certificate_prize": lp.prize if lp.proven else None,
               "certificate_upper": lp.upper if lp.proven else None,
               "certified_columns": sum(lp.prize) / lp.upper if lp.proven else None,
               "last_pricing_status": lp.status, "iterations": lp.iterations, "columns": lp.columns,
               "exact_pricing_calls": lp.exact_calls, "exact_pricing_seconds": lp.exact_seconds,
               "pricing": lp.pricing, "pricing_stats": lp.pricing_stats,
               "seconds": lp.seconds},
    }


def run_case(name: str, k: int, seconds: float, known: Json, workers: int = 1, first_share: float = 0.4,
             steps: int = 3, mip_share: float = 0.05, pricing: str = "scip") -> Json:
    """One real case: the 0.95 target first; if it is not proven infeasible, bisect between the
    reference's Held-Karp bound and the target for the largest cap this method proves infeasible."""
    began = time.perf_counter()
    ids, dist = instance_distances(name)
    target = float(known["target_longest"])
    attempts = [bound_case(dist, k, target, seconds * first_share, workers, mip_share, pricing)]
    low, high = float(known["lower_bound"]), target  # the bisection's ends, not claims
    while not attempts[0]["proven_infeasible"] and len(attempts) <= steps and first_share < 1:
        cap = (low + high) / 2
        attempts.append(bound_case(dist, k, cap, seconds * (1 - first_share) / steps, workers, mip_share, pricing))
        low, high = (cap, high) if attempts[-1]["proven_infeasible"] else (low, cap)
    for row in attempts:
        if row["mip"]["paths"] is not None:
            row["mip"]["paths"] = [[ids[i] for i in p] for p in row["mip"]["paths"]]
    proven = [row["cap"] for row in attempts if row["proven_infeasible"]]
    bound = max([*proven, *(row["lower_bound"] for row in attempts)])
    return {"instance": name, "k": k, "n": len(ids), "target_longest": target,
            "better_baseline_longest": known["better_baseline_longest"],
            "best_known_longest": known["best_longest"], "reference_lower_bound": known["lower_bound"],
            "proven_infeasible": attempts[0]["proven_infeasible"],
            "target_feasible": any(row["target_feasible"] for row in attempts[:1]),
            "lower_bound": bound, "lower_bound_strict": bool(proven) and bound == max(proven),
            "bound_over_target": bound / target, "attempts": attempts, "seconds": time.perf_counter() - began}


def run_cases(cases: Sequence[tuple[str, int]], task: Callable[[tuple[str, int]], tuple[Any, ...]], jobs: int,
              doc: Json, out: Path, line: Callable[[Json], str]) -> None:
    """Every case's `task` (a function and its arguments), `jobs` at a time, one process each. As each
    case ends: its `line` on stderr, and the JSON at `out` rewritten with the cases done so far, in
    the order of `cases` (a crash later keeps them)."""
    began = time.perf_counter()
    done: dict[tuple[str, int], Json] = {}
    out.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        runs = {pool.submit(*task(case)): case for case in cases}
        for run in as_completed(runs):
            row = run.result()
            done[runs[run]] = row
            print(line(row), file=sys.stderr, flush=True)
            doc["cases"] = [done[c] for c in cases if c in done]
            doc["wall_s"] = time.perf_counter() - began
            out.write_text(json.dumps(doc, indent=1) + "\n")


def provenance(argv: Sequence[str], script: str = "benchmarks/nodepot_bound.py",
               watched: Sequence[str] = ("benchmarks/nodepot_bound.py",),
               solvers: Sequence[str] = ("ortools", "scipy", "pyscipopt")) -> Json:
    """Command, date, commit and machine of a run of `script` (nodepot_reference's: `watched` are
    the files whose uncommitted changes it lists), plus the versions of the `solvers`."""
    from importlib.metadata import version

    import nodepot_reference as nr

    return {**nr.provenance(argv, script, watched), **{name: version(name) for name in solvers}}


def known_cases(ap: argparse.ArgumentParser, text: str,
                best_known: Path) -> tuple[list[tuple[str, int]], dict[tuple[str, int], Json]]:
    """The cases of a --cases flag and the best known rows of `best_known` by case; a case it does
    not hold is a usage error (exit 2)."""
    cases = [parse_case(c) for c in text.split(",") if c]
    known = {(r["instance"], int(r["k"])): r for r in json.loads(best_known.read_text())["cases"]}
    for case in cases:
        if case not in known:
            ap.error(f"Expected a case of {best_known.name}, got {case[0]}/{case[1]}")
    return cases, known


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, bound every case, write the JSON and print a table."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated NAME/K")
    ap.add_argument("--seconds", type=float, default=300.0, help="time per case (both methods)")
    ap.add_argument("--workers", type=int, default=1, help="CP-SAT workers")
    ap.add_argument("--first-share", type=float, default=0.4,
                    help="share of a case's time for the target itself (the rest bisects below it if unproven; "
                         "1: the target only)")
    ap.add_argument("--pricing", choices=("scip", "highs", "cpsat"), default="scip",
                    help="the exact orienteering pricing: SCIP or HiGHS branch and cut, or CP-SAT")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once, one process each")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--best-known", type=Path, default=BEST_KNOWN)
    args = ap.parse_args(args_list)
    if args.seconds <= 0:
        ap.error(f"Expected --seconds > 0, got {args.seconds}")
    if not 0 < args.first_share <= 1:
        ap.error(f"Expected 0 < --first-share <= 1, got {args.first_share}")
    if args.jobs < 1:
        ap.error(f"Expected --jobs >= 1, got {args.jobs}")
    cases, known = known_cases(ap, args.cases, args.best_known)
    doc: Json = {"bench": "nodepot_bound", **provenance(args_list), "seconds_per_case": args.seconds, "cases": []}
    task = partial(run_case, pricing=args.pricing)  # a partial of a module function pickles for the pool
    run_cases(cases, lambda c: (task, *c, args.seconds, known[c], args.workers, args.first_share), args.jobs, doc,
              args.out,
              lambda row: (f"{row['instance']} K={row['k']}: target {row['target_longest']:.3f} "
                           f"bound {row['lower_bound']:.3f} proven {row['proven_infeasible']} "
                           f"caps {[(round(a['cap'], 3), a['proven_infeasible']) for a in row['attempts']]}; "
                           f"{row['seconds']:.0f} s"))
    print("| case | target | proven bound | bound / target | target proven infeasible | LP value at target | best known |")
    print("|---|---|---|---|---|---|---|")
    for row in doc["cases"]:
        print(f"| {row['instance']} K={row['k']} | {row['target_longest']:.3f} | {row['lower_bound']:.3f} | "
              f"{row['bound_over_target']:.4f} | {'yes' if row['proven_infeasible'] else 'no'} | "
              f"{row['attempts'][0]['lp']['lp_value']:.4f} | {row['best_known_longest']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
