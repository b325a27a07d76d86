"""Exact orienteering by branch and cut in SCIP: is there a closed path <= cap with prize sum >= a threshold?

The pricing problem of nodepot_bound.py's set-covering LP. Variables: y_v (point v is on the path) and
x_e (edge e is on the path) for the edges that fit (2 d(i, j) <= cap). Constraints: degree 2 y_v,
sum d_e x_e <= cap, x_e <= y_i, y_i + y_j <= 1 for points that cannot share a path, at least 3
points, and the generalized subtour cuts x(delta(S)) >= 2 (y_a + y_b - 1) for a in S, b outside,
separated at every node of SCIP's search (a constraint handler), not only at integer points: where
the LP point's support falls apart, its connected components are the cuts (x(delta(S)) = 0, one
pass); else a Gomory-Hu cut tree of the support holds every pair's minimum cut, so its edges find
every violated cut. The MAX_CUTS most violated enter. SCIP runs with TUNED (no Gomory cuts);
`benchmarks/pricing_bench.py` times it against the pricer before it, same calls, same run. Points
of prize 0 are left out: by the triangle inequality a path without them is no longer.
Two-point paths (length 2 d) are enumerated apart, as in the HiGHS pricer. Branching rules (`Rules`)
add y_i = y_j for points that must share a path and y_i + y_j <= 1 for points that must not.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyscipopt import Conshdlr, Model, quicksum
from pyscipopt.scip import PY_SCIP_RESULT as SCIP_RESULT
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, maximum_flow

Matrix = NDArray[np.float64]
FLOW_SCALE = 1e6  # scipy's max-flow takes integer capacities
VIOLATION = 1e-4  # a cut enters when the point violates it by this much
MAX_CUTS = 10  # the most violated cuts a separation round adds
SEPARATIONS = ("components", "tree")
# SCIP parameters every solve starts from (a pricer's `settings` override them). No Gomory cuts:
# SCIP's Gomory separator took a third of a solve's time (11 of 31 s on eil51 K=3's first pricing
# call) for cuts it mostly threw away (23 applied of 1670). At the root only (ROOT_GOMORY, the
# thirteenth session's setting) they still cost more than they lift: without them eil51 K=3's
# feasible calls took 0.39 of the time and the six stored proofs 0.66 (RESULTS.md, fourteenth
# session).
TUNED: dict[str, float] = {"separating/gomory/freq": -1}
ROOT_GOMORY: dict[str, float] = {"separating/gomory/freq": 0}  # the previous TUNED: the baseline
_VERBOSE = False  # SCIP's log on stdout, for a look at one solve


class _Gsec(Conshdlr):
    """Generalized subtour cuts, separated from fractional and integer points."""

    def __init__(self, edges: list[tuple[int, int]], x: list[Any], y: list[Any], separation: str = "components") -> None:
        self.edges, self.x, self.y = edges, x, y
        self.separation = separation
        self.n = len(y)
        self.cuts = {"fractional": 0, "integral": 0}

    def _values(self, sol: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        xs = np.array([self.model.getSolVal(sol, v) for v in self.x])
        ys = np.array([self.model.getSolVal(sol, v) for v in self.y])
        return xs, ys

    def _graph(self, xs: NDArray[np.float64]) -> csr_matrix:
        keep = xs > 1e-9
        e = np.asarray(self.edges, dtype=np.intp)[keep]
        c = np.floor(xs[keep] * FLOW_SCALE).astype(np.int32)
        rows = np.concatenate([e[:, 0], e[:, 1]]) if len(e) else np.zeros(0, np.intp)
        cols = np.concatenate([e[:, 1], e[:, 0]]) if len(e) else np.zeros(0, np.intp)
        return csr_matrix((np.concatenate([c, c]), (rows, cols)), shape=(self.n, self.n), dtype=np.int32)

    def _violated(self, xs: NDArray[np.float64], ys: NDArray[np.float64], integral: bool) -> list[tuple[frozenset[int], int, int]]:
        """(S, a, b) with x(delta(S)) < 2 (y_a + y_b - 1) - VIOLATION."""
        g = self._graph(xs)
        out: list[tuple[frozenset[int], int, int]] = []
        if integral:
            on = [v for v in range(self.n) if ys[v] > 0.5]
            _, label = connected_components(g, directed=False)
            comps: dict[int, list[int]] = {}
            for v in on:
                comps.setdefault(int(label[v]), []).append(v)
            if len(comps) > 1:
                groups = list(comps.values())
                for s in groups:
                    side = frozenset(s)
                    b = next(v for other in groups if other is not s for v in other)
                    for a in s:
                        out.append((side, a, b))
            return out
        return self._tree_cuts(g, ys)

    def _component_cuts(self, sub: csr_matrix, ys: NDArray[np.float64],
                        on: NDArray[np.intp]) -> list[tuple[frozenset[int], int, int]]:
        """The MAX_CUTS most violated cuts whose side is a connected component of the support (no
        x crosses it, so x(delta(S)) = 0): one pass of connected_components instead of the tree's
        max-flows, where the LP point falls apart. `sub` is the support on the points `on` (row u is
        point on[u]). Empty if the support is connected or no component violates its cut."""
        count, label = connected_components(sub, directed=False)
        if count < 2:
            return []
        best: dict[int, int] = {}  # per component, its point of largest y
        for u in range(len(on)):
            c = int(label[u])
            if c not in best or ys[on[u]] > ys[on[best[c]]]:
                best[c] = u
        ranked = sorted(best.items(), key=lambda cu: -ys[on[cu[1]]])
        out: list[tuple[float, frozenset[int], int, int]] = []
        for c, u in ranked:
            w = next(v for d, v in ranked if d != c)  # the largest y outside the component
            slack = 2 * (ys[on[u]] + ys[on[w]] - 1)
            if slack > VIOLATION:
                side = frozenset(int(on[v]) for v in np.nonzero(label == c)[0])
                out.append((slack, side, int(on[u]), int(on[w])))
        out.sort(key=lambda cut: -cut[0])
        return [(side, a, b) for _, side, a, b in out[:MAX_CUTS]]

    def _tree_cuts(self, g: csr_matrix, ys: NDArray[np.float64]) -> list[tuple[frozenset[int], int, int]]:
        """The MAX_CUTS most violated cuts, from a Gomory-Hu tree of the support (Gusfield: one max-flow
        per point with y > 0). The min cut of any pair a, b is the lightest tree edge on their path; if
        any cut violates the inequality of a, b, that edge's cut does, with the largest y on each of
        its sides. So the tree's edges find a violated cut whenever there is one (points with y = 0
        have no x and sit on either side). With separation "components", a support that falls apart
        gives its components' cuts instead, and no tree is built."""
        on = np.nonzero(ys > 1e-9)[0]
        m = len(on)
        if m < 2:
            return []
        sub = g[on][:, on].tocsr()  # the support on the points with y > 0, sliced once for both
        split = self._component_cuts(sub, ys, on) if self.separation == "components" else []
        if split:
            return split
        weight, sides = cut_tree(sub)
        out: list[tuple[float, frozenset[int], int, int]] = []
        for v in range(1, m):
            inside = max(sides[v], key=lambda u: ys[on[u]])
            outside = max((u for u in range(m) if u not in sides[v]), key=lambda u: ys[on[u]])
            slack = 2 * (ys[on[inside]] + ys[on[outside]] - 1) - weight[v] / FLOW_SCALE
            if slack <= VIOLATION:
                continue
            out.append((slack, frozenset(int(on[u]) for u in sides[v]), int(on[inside]), int(on[outside])))
        out.sort(key=lambda c: -c[0])
        return [(side, a, b) for _, side, a, b in out[:MAX_CUTS]]

    def _add(self, found: list[tuple[frozenset[int], int, int]], integral: bool) -> None:
        """The cuts as global LP rows, also kept in SCIP's cut pool for the rest of the search."""
        self.cuts["integral" if integral else "fractional"] += len(found)
        for side, a, b in found:
            row = self.model.createEmptyRowUnspec(name="gsec", lhs=-2.0, rhs=None, local=False, removable=True)
            self.model.cacheRowExtensions(row)
            for e, (i, j) in enumerate(self.edges):
                if (i in side) != (j in side):
                    self.model.addVarToRow(row, self.x[e], 1.0)
            self.model.addVarToRow(row, self.y[a], -2.0)
            self.model.addVarToRow(row, self.y[b], -2.0)
            self.model.flushRowExtensions(row)
            self.model.addCut(row, forcecut=True)
            self.model.addPoolCut(row)
            self.model.releaseRow(row)

    def _integral(self, ys: NDArray[np.float64], xs: NDArray[np.float64]) -> bool:
        return bool(np.all(np.abs(ys - np.round(ys)) < 1e-6) and np.all(np.abs(xs - np.round(xs)) < 1e-6))

    def conscheck(self, constraints: Any, solution: Any, checkintegrality: Any, checklprows: Any,
                  printreason: Any, completely: Any) -> dict[str, Any]:
        xs, ys = self._values(solution)
        if self._violated(xs, ys, True):
            return {"result": SCIP_RESULT.INFEASIBLE}
        return {"result": SCIP_RESULT.FEASIBLE}

    def _separate_lp(self, nothing: Any) -> dict[str, Any]:
        """Cut off the current LP point if it violates a cut, else report `nothing`."""
        xs, ys = self._values(None)
        integral = self._integral(ys, xs)
        found = self._violated(xs, ys, integral)
        if not found:
            return {"result": nothing}
        self._add(found, integral)
        return {"result": SCIP_RESULT.SEPARATED}

    def consenfolp(self, constraints: Any, nusefulconss: Any, solinfeasible: Any) -> dict[str, Any]:
        return self._separate_lp(SCIP_RESULT.FEASIBLE)

    def consenfops(self, constraints: Any, nusefulconss: Any, solinfeasible: Any, objinfeasible: Any) -> dict[str, Any]:
        xs, ys = self._values(None)
        if self._violated(xs, ys, True):
            return {"result": SCIP_RESULT.SOLVELP}
        return {"result": SCIP_RESULT.FEASIBLE}

    def conssepalp(self, constraints: Any, nusefulconss: Any) -> dict[str, Any]:
        return self._separate_lp(SCIP_RESULT.DIDNOTFIND)

    def conslock(self, constraint: Any, locktype: Any, nlockspos: int, nlocksneg: int) -> None:
        for v in self.x:  # the cuts bound crossing edges from below: every x may not be rounded down
            self.model.addVarLocks(v, nlockspos + nlocksneg, nlockspos + nlocksneg)
        for v in self.y:
            self.model.addVarLocks(v, nlockspos + nlocksneg, nlockspos + nlocksneg)


def cut_tree(g: csr_matrix) -> tuple[list[float], list[frozenset[int]]]:
    """A Gomory-Hu cut tree of an undirected graph (symmetric integer capacities; Gusfield's
    algorithm, one max-flow per point but the first). Tree edge v (v >= 1, to its parent) has the
    weight weight[v] and cuts off sides[v]: that side's cut has capacity weight[v], and for any two
    points the lightest edge on their tree path is a minimum cut between them (weights in the
    capacities' units)."""
    m = g.shape[0]
    parent, weight = [0] * m, [0.0] * m
    for s in range(1, m):
        t = parent[s]
        flow = maximum_flow(g, s, t)
        side = reach(g - flow.flow, s)
        value = float(flow.flow_value)
        weight[s] = value
        for i in range(m):
            if i != s and i in side and parent[i] == t:
                parent[i] = s
        if parent[t] in side:  # Gusfield's swap keeps the tree a cut tree
            parent[s], parent[t] = parent[t], s
            weight[s], weight[t] = weight[t], value
    children: list[list[int]] = [[] for _ in range(m)]
    for v in range(1, m):
        children[parent[v]].append(v)
    sides: list[frozenset[int]] = [frozenset()] * m
    order = [0]
    for v in order:  # parents before children, then subtrees bottom up
        order.extend(children[v])
    for v in reversed(order):
        sides[v] = frozenset({v}.union(*(sides[c] for c in children[v])))
    return weight, sides


def pricing_points(dist: Matrix, cap: float, prize: NDArray[np.int64],
                   threshold: int) -> tuple[list[int], list[tuple[int, int]], list[int] | None]:
    """What both MIP pricers start from: the points of positive prize (a zero-prize point can be
    shortcut, by the triangle inequality, so leaving it out keeps a relaxation), the pairs of them
    that fit on one closed path (2 d <= cap), and a two-point path reaching `threshold` if there is
    one (two-point paths, of length 2 d, are enumerated: the models hold >= 3 points)."""
    nodes = [int(i) for i in np.nonzero(prize > 0)[0]]
    pairs = [(i, j) for a, i in enumerate(nodes) for j in nodes[a + 1 :] if 2 * dist[i, j] <= cap]
    two = next(([i, j] for i, j in pairs if prize[i] + prize[j] >= threshold), None)
    return nodes, pairs, two


def reach(residual: Any, source: int) -> set[int]:
    """Points reachable from `source` along arcs of positive residual capacity (a sparse matrix)."""
    residual = residual.tocsr()
    seen = {source}
    todo = [source]
    while todo:
        u = todo.pop()
        start, end = residual.indptr[u], residual.indptr[u + 1]
        for v, c in zip(residual.indices[start:end], residual.data[start:end], strict=True):
            if c > 0 and int(v) not in seen:
                seen.add(int(v))
                todo.append(int(v))
    return seen


def cycle_order(edges: Sequence[tuple[int, int]]) -> list[int]:
    """The cycle order of a set of edges forming one cycle."""
    nbr: dict[int, list[int]] = {}
    for i, j in edges:
        nbr.setdefault(i, []).append(j)
        nbr.setdefault(j, []).append(i)
    start = min(nbr)
    tour, prev = [start], -1
    while True:
        cur = tour[-1]
        nxt = nbr[cur][0] if prev == -1 else next(v for v in nbr[cur] if v != prev)
        if nxt == start:
            return tour
        prev = cur
        tour.append(nxt)


@dataclass(frozen=True)
class Rules:
    """Branching decisions on pairs of points (Ryan-Foster): `groups` must share a path (every group's
    points are all on a column or none is), `apart` pairs must not. A column that obeys both is legal."""

    groups: tuple[frozenset[int], ...] = ()
    apart: frozenset[tuple[int, int]] = frozenset()

    def together(self, i: int, j: int) -> Rules:
        """These rules with i and j on one path (their groups merged)."""
        gi, gj = self.group(i), self.group(j)
        rest = tuple(g for g in self.groups if g not in (gi, gj))
        return Rules(tuple(sorted((*rest, gi | gj), key=min)), self.apart)

    def separate(self, i: int, j: int) -> Rules:
        """These rules with i and j on different paths."""
        return Rules(self.groups, self.apart | {(min(i, j), max(i, j))})

    def group(self, i: int) -> frozenset[int]:
        return next((g for g in self.groups if i in g), frozenset((i,)))

    def legal(self, column: Sequence[int]) -> bool:
        s = set(column)
        return (all(g <= s for g in self.groups if s & g)
                and not any(i in s and j in s for i, j in self.apart))

    def repair(self, column: Sequence[int]) -> list[int]:
        """The column without the points that break a rule (the path stays <= its length: the
        triangle inequality): partly held groups go, and of two points kept apart the later one."""
        s = set(column)
        for g in self.groups:
            if s & g and not g <= s:
                s -= g
        for i, j in sorted(self.apart):
            if i in s and j in s:
                s -= self.group(j)
        return [v for v in column if v in s]


NO_RULES = Rules()


Penalty = tuple[tuple[int, int, int], int]  # a subset-row cut's triple of points and its integer dual


def penalty_sum(tour: Sequence[int], penalties: Sequence[Penalty]) -> int:
    """The penalties of the subset-row cuts (S, q) of which `tour` holds at least two points."""
    s = set(tour)
    return sum(q for triple, q in penalties if sum(v in s for v in triple) >= 2)


@dataclass
class ScipPricer:
    """Same contract as nodepot_bound's pricers: find(prize, threshold, seconds)."""

    dist: Matrix
    cap: float
    stats: dict[str, float] = field(
        default_factory=lambda: {"mip_solves": 0, "fractional_cuts": 0, "integral_cuts": 0, "nodes": 0})
    last_status: str = ""  # SCIP's status of the last solve
    last_bound: float = float("inf")  # SCIP's dual bound at the end of the last solve (prize units)
    # fractional subtour cuts: "components" (the support's connected components when it falls apart,
    # else as "tree") or "tree" (Gomory-Hu, the most violated)
    separation: str = "components"
    # how w_S = [the path holds >= 2 of S] is bounded from below: "pairs" (w >= y_a + y_b - 1 for each
    # pair of S), "hull" (also 2 w >= y_a + y_b + y_c - 1: with the pairs, the convex hull of w over
    # binary y, so at y = 1/2 on all three w >= 1/4 where the pairs allow 0) or "edges" (also w >= x_ab:
    # a path on edge ab holds a and b; exact too, not yet timed against "hull")
    penalty_rows: str = "hull"
    settings: dict[str, float] = field(default_factory=dict)  # SCIP parameters over TUNED, e.g. numerics/*

    def __post_init__(self) -> None:
        if self.separation not in SEPARATIONS:
            raise ValueError(f"Expected separation 'components' or 'tree', got {self.separation!r}")
        if self.penalty_rows not in ("pairs", "hull", "edges"):
            raise ValueError(f"Expected penalty_rows 'pairs', 'hull' or 'edges', got {self.penalty_rows!r}")

    def find(self, prize: Sequence[int], threshold: int, seconds: float,
             rules: Rules = NO_RULES, penalties: Sequence[Penalty] = ()) -> tuple[str, list[int] | None]:
        """INFEASIBLE (no legal closed path <= cap of >= 2 points has value >= threshold), FEASIBLE
        with one, or UNKNOWN at the time limit. A path's value is its prize sum less the penalty q of
        every subset-row cut (triple S, q) of which it holds two or three points (penalty_sum)."""
        began = time.perf_counter()
        p = np.asarray(prize, dtype=np.int64)
        penalties = [(s, q) for s, q in penalties if q > 0]

        def value(tour: Sequence[int]) -> int:
            return int(p[list(tour)].sum()) - penalty_sum(tour, penalties)

        # a point of prize 0 in a group of positive prize stays: leaving it out would break the group
        held = np.array([int(p[list(rules.group(i))].sum()) for i in range(len(p))], dtype=np.int64)
        nodes, fitting, _ = pricing_points(self.dist, self.cap, held, threshold)
        fitting = [(i, j) for i, j in fitting if (i, j) not in rules.apart]
        # penalties only lower a path's value: pruning on prize sums alone stays exact
        two = next(([i, j] for i, j in fitting if value([i, j]) >= threshold and rules.legal([i, j])), None)
        if two is not None:
            return "FEASIBLE", two
        nv = len(nodes)
        if nv < 3 or len(fitting) < 3:
            return "INFEASIBLE", None
        pos = {g: v for v, g in enumerate(nodes)}
        pairs = [(pos[i], pos[j]) for i, j in fitting]  # in this model's point numbers
        local = self.dist[np.ix_(nodes, nodes)]
        fits = 2 * local <= self.cap
        m = Model()
        m.hideOutput(not _VERBOSE)
        m.setParam("limits/time", max(0.1, seconds - (time.perf_counter() - began)))
        m.setParam("limits/solutions", 1)  # one column reaching the threshold is all the LP needs
        m.setParam("randomization/randomseedshift", 0)
        m.setIntParam("parallel/maxnthreads", 1)
        for name, setting in {**TUNED, **self.settings}.items():
            m.setParam(name, setting)
        y = [m.addVar(vtype="B", name=f"y{a}", obj=float(p[nodes[a]])) for a in range(nv)]
        x = [m.addVar(vtype="B", name=f"x{a}_{b}") for a, b in pairs]
        inc: list[list[Any]] = [[] for _ in range(nv)]
        for e, (a, b) in enumerate(pairs):
            inc[a].append(x[e])
            inc[b].append(x[e])
            m.addCons(x[e] <= y[a])
            m.addCons(x[e] <= y[b])
        for a in range(nv):
            m.addCons(quicksum(inc[a]) == 2 * y[a])
            for b in range(a + 1, nv):
                if not fits[a, b] or (nodes[a], nodes[b]) in rules.apart:
                    m.addCons(y[a] + y[b] <= 1)
        for g in rules.groups:
            members = sorted(pos[v] for v in g if v in pos)
            for a, b in itertools.pairwise(members):
                m.addCons(y[a] == y[b])
        m.addCons(quicksum(float(local[a, b]) * x[e] for e, (a, b) in enumerate(pairs)) <= self.cap * (1 + 1e-9))
        m.addCons(quicksum(y) >= 3)
        edge_of = {(min(a, b), max(a, b)): e for e, (a, b) in enumerate(pairs)}
        for e, (triple, q) in enumerate(penalties):  # w_S = [|S ∩ path| >= 2], bounded below (penalty_rows)
            held_here = [pos[v] for v in triple if v in pos]
            if len(held_here) < 2:
                continue
            w = m.addVar(vtype="C", lb=0.0, ub=1.0, name=f"w{e}", obj=-float(q))
            for a, b in itertools.combinations(held_here, 2):
                m.addCons(w >= y[a] + y[b] - 1)
                if self.penalty_rows == "edges" and (min(a, b), max(a, b)) in edge_of:
                    m.addCons(w >= x[edge_of[min(a, b), max(a, b)]])
            if len(held_here) == 3 and self.penalty_rows != "pairs":
                m.addCons(2 * w >= quicksum(y[a] for a in held_here) - 1)
        m.setMaximize()
        m.setObjlimit(threshold - 0.5)  # prize sums are integers: only a column reaching threshold counts
        handler = _Gsec(pairs, x, y, self.separation)
        m.includeConshdlr(handler, "gsec", "generalized subtour cuts", sepapriority=1000000, enfopriority=-1,
                          chckpriority=-1, sepafreq=1, needscons=True)
        cons = m.createCons(handler, "gsec", modifiable=False)
        m.addPyCons(cons)

        def column() -> list[int] | None:
            """A stored solution's path whose exact integer prize sum reaches the threshold: SCIP's own
            objective may pass it by a binary's tolerance (1e-6 x a prize of 1e8 is 100 units)."""
            for sol in m.getSols():
                chosen = [pairs[e] for e in range(len(pairs)) if m.getSolVal(sol, x[e]) > 0.5]
                tour = [nodes[v] for v in cycle_order(chosen)] if chosen else []
                if value(tour) >= threshold:
                    return tour
            return None

        m.optimize()
        found = column()
        while found is None and m.getStatus() == "sollimit":  # a near miss used up the solution limit
            m.setParam("limits/solutions", m.getNSolsFound() + 1)
            m.setParam("limits/time", max(0.1, seconds - (time.perf_counter() - began)))
            m.optimize()  # SCIP resumes the interrupted search
            found = column()
        self.stats["mip_solves"] += 1
        self.stats["fractional_cuts"] += handler.cuts["fractional"]
        self.stats["integral_cuts"] += handler.cuts["integral"]
        self.stats["nodes"] += m.getNNodes()
        status = m.getStatus()
        self.last_status = status
        self.last_bound = m.getDualbound()
        if found is not None:
            return "FEASIBLE", found
        if any(m.getSolObjVal(sol) >= threshold - 0.5 for sol in m.getSols()):
            # SCIP holds a near miss at the limit: its search may have pruned a real column as no better
            return "UNKNOWN", None
        if status in ("infeasible", "inforunbd"):
            return "INFEASIBLE", None
        if status == "optimal":  # solved, and no solution at or above the limit: none reaches the threshold
            return "INFEASIBLE", None
        return "UNKNOWN", None
