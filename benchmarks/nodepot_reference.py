"""Best known no-depot min-max solutions and a Held-Karp lower bound for the small K = 2, 3 cases.

The no-depot problem: K closed paths covering every point once (node 1 is an ordinary point, a
one-point path has length 0, unrounded Euclidean), minimise the longest. For each case this runs
an LKH-based (elkai) iterated local search from several starts (the planner's min-max plan, the
cut of an LKH tour, K-means + LKH clusters, angular splits, and optionally solutions read from
--start files), re-measures every solution with `baselines.evaluate`, and compares the best found
and the lower bound (Held-Karp 1-tree bound - 2 x the K-1 longest MST edges) / K with the better
of the two baselines of `planner_bench.py` (cut tour, K-means + LKH).

Search: K LKH-ordered closed paths; descent relocates strings of 1-4 sensors from the longest
path to another one and swaps single sensors between the longest and another path (estimated
by cheapest insertion, confirmed by LKH on the two changed paths), accepting a lower (longest,
total); iterated local search ruins a sensor and its 3-12 nearest, reinserts them greedily
(min-max), re-routes and descends. Each start has its own seeded RNG, so a run is deterministic
apart from how many iterations the time budget allows. Half the budget is shared by all starts,
the other half by the best three.

usage: python benchmarks/nodepot_reference.py [--cases eil51/2,eil76/3,...] [--seconds S]
           [--out benchmarks/results/nodepot_best_known.json] [--start OLD.json ...] [--recombine-share F]

Recombination (--recombine-share F > 0, that share of the time): set covering (HiGHS MIP) over every
closed path the search routed with LKH, each shorter than the best's longest: K that hold every point
are a better solution (ILS + set partitioning, as in Subramanian et al.'s ILS-SP for vehicle routing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import baselines as bl
import numpy as np
import planner_bench as pb
from numpy.typing import NDArray
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse.csgraph import minimum_spanning_tree

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
DEFAULT_OUT = BENCH / "results" / "nodepot_best_known.json"
CASES = ("eil51/2", "eil51/3", "berlin52/2", "berlin52/3", "eil76/2", "eil76/3", "rat99/2")
TARGET = 0.95  # the target: longest path <= 0.95 x the better baseline
RACE_FINALISTS = 3  # starts that share the second half of the budget
ACCEPT_WORSE = 1.003  # ILS accepts a perturbed solution up to 0.3 % longer than the current one
RESTART_EVERY = 50  # ILS iterations before a start returns to its best solution

Json = dict[str, Any]
Key = tuple[float, float]


def key_of(lengths: Sequence[float]) -> Key:
    """The min-max objective: the longest path, then the total as a tie-break."""
    return (max(lengths), math.fsum(lengths))


def parse_case(text: str) -> tuple[str, int]:
    """'eil51/2' -> ('eil51', 2)."""
    name, sep, k = text.partition("/")
    if not sep or not name or not k.isdigit() or int(k) < 1:
        raise argparse.ArgumentTypeError(f"Expected NAME/K with K >= 1, got {text!r}")
    return name, int(k)


def nodepot_points(name: str) -> dict[str, bl.Point]:
    """A TSPLIB instance as the no-depot benchmark sees it: node 1 is an ordinary sensor."""
    pts, depot = pb.tsplib_instance(name)
    return {**pts, "1": depot}


# ---------------------------------------------------------------- the search


@dataclass
class StartState:
    """One start's iterated local search: its current and best solutions, RNG and counters."""

    label: str
    rng: np.random.Generator
    current: tuple[list[list[int]], list[float]]
    best: tuple[list[list[int]], list[float]]
    start_longest: float
    iterations: int = 0
    seconds: float = 0.0


@dataclass
class Search:
    """LKH iterated local search for K closed paths through the points `ids` (by index)."""

    points: dict[str, bl.Point]
    k: int
    ids: list[str] = field(init=False)
    dist: NDArray[np.float64] = field(init=False)
    near: NDArray[np.intp] = field(init=False)
    swap_radius: NDArray[np.float64] = field(init=False)
    cache: dict[frozenset[int], tuple[list[int], float]] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.ids = sorted(self.points)
        xy = np.array([self.points[s] for s in self.ids], dtype=np.float64)
        self.dist = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1))
        self.near = np.argsort(self.dist, axis=1, kind="stable")
        m = min(len(self.ids) - 1, 10)
        # a swap partner must be near: within 3x the median of the 7 nearest, or the 10 nearest
        med = np.median(self.dist[np.arange(len(self.ids))[:, None], self.near[:, 1:8]], axis=1)
        self.swap_radius = np.maximum(3 * med, self.dist[np.arange(len(self.ids)), self.near[:, m]])

    def length(self, tour: Sequence[int]) -> float:
        """Closed length of a tour given by indices (0 for fewer than two points)."""
        if len(tour) < 2:
            return 0.0
        t = np.asarray(tour)
        return float(self.dist[t, np.roll(t, -1)].sum())

    def lkh(self, members: Sequence[int], runs: int = 1) -> tuple[list[int], float]:
        """An LKH tour through `members` via `baselines.elkai_tour` (cached per set for runs=1)."""
        key = frozenset(members)
        if runs == 1 and key in self.cache:
            return self.cache[key]
        pos = {s: i for i, s in enumerate(self.ids)}
        tour = [pos[s] for s in bl.elkai_tour(self.points, [self.ids[v] for v in members], runs=runs)]
        found = (tour, self.length(tour))
        if runs == 1:
            if len(self.cache) > 200_000:
                self.cache.clear()
            self.cache[key] = found
        return found

    def route(self, tour: Sequence[int], runs: int = 1) -> tuple[list[int], float]:
        """The shorter of `tour` as given and an LKH tour through its points."""
        lkh_tour, lkh_len = self.lkh(tour, runs)
        own = self.length(tour)
        return (list(tour), own) if own < lkh_len else (list(lkh_tour), lkh_len)

    def insertion(self, tour: Sequence[int], first: int, last: int) -> tuple[float, int, bool]:
        """Cheapest insertion of a string first..last into a closed tour: (cost, edge, reversed)."""
        if not tour:
            return self.dist[first, last], -1, False
        a = np.asarray(tour)
        if len(a) == 1:
            return self.dist[a[0], first] + self.dist[last, a[0]], 0, False
        b = np.roll(a, -1)
        base = self.dist[a, b]
        fwd = self.dist[a, first] + self.dist[last, b] - base
        rev = self.dist[a, last] + self.dist[first, b] - base
        i, j = int(fwd.argmin()), int(rev.argmin())
        return (float(fwd[i]), i, False) if fwd[i] <= rev[j] else (float(rev[j]), j, True)

    @staticmethod
    def insert(tour: Sequence[int], string: Sequence[int], edge: int, reverse: bool) -> list[int]:
        """`tour` with `string` inserted after position `edge` (at the front of an empty tour)."""
        s = list(string)[::-1] if reverse else list(string)
        return [*tour[: edge + 1], *s, *tour[edge + 1 :]]

    def candidates(self, tours: list[list[int]], lens: list[float]) -> list[tuple[float, int, int, list[int], list[int]]]:
        """Estimated improving moves out of the longest path: (estimate, longest, other, new, new)."""
        d = self.dist
        li = max(range(self.k), key=lambda j: (lens[j], -j))
        t = tours[li]
        n = len(t)
        out: list[tuple[float, int, int, list[int], list[int]]] = []
        for m in (1, 2, 3, 4):
            if m >= n:
                break
            for i in range(n):
                s = [t[(i + j) % n] for j in range(m)]
                p, q = t[(i - 1) % n], t[(i + m) % n]
                internal = float(sum(d[s[j], s[j + 1]] for j in range(m - 1)))
                rest = [t[(i + m + j) % n] for j in range(n - m)]
                left = lens[li] - d[p, s[0]] - d[s[-1], q] - internal + d[p, q]
                if len(rest) == 2:
                    left = 2 * d[rest[0], rest[1]]
                elif len(rest) < 2:
                    left = 0.0
                for j in range(self.k):
                    if j == li:
                        continue
                    cost, edge, rev = self.insertion(tours[j], s[0], s[-1])
                    est = max(left, lens[j] + internal + cost)
                    if est < lens[li] - 1e-9:
                        out.append((est, li, j, rest, self.insert(tours[j], s, edge, rev)))
        for j in range(self.k):
            if j == li or not tours[j]:
                continue
            out.extend(self._swaps(t, lens[li], li, tours[j], lens[j], j))
        out.sort(key=lambda c: c[0])
        return out

    def _swaps(
        self, t: list[int], len_t: float, li: int, u: list[int], len_u: float, j: int
    ) -> list[tuple[float, int, int, list[int], list[int]]]:
        """Estimated swaps of one sensor of the longest path `t` with one of path `u`."""
        d = self.dist
        out: list[tuple[float, int, int, list[int], list[int]]] = []
        ta, ua = np.asarray(t), np.asarray(u)
        close = d[np.ix_(ta, ua)] <= self.swap_radius[ta][:, None] + 1e-9
        if not close.any():
            return out
        rem_t = self._removals(t, len_t)
        rem_u = self._removals(u, len_u)
        for i, w_i in zip(*np.nonzero(close), strict=True):
            v, w = t[int(i)], u[int(w_i)]
            rt = [x for x in t if x != v]
            ru = [x for x in u if x != w]
            c1, e1, r1 = self.insertion(rt, w, w)
            c2, e2, r2 = self.insertion(ru, v, v)
            est = max(rem_t[int(i)] + c1, rem_u[int(w_i)] + c2)
            if est < len_t - 1e-9:
                out.append((est, li, j, self.insert(rt, [w], e1, r1), self.insert(ru, [v], e2, r2)))
        return out

    def _removals(self, t: list[int], len_t: float) -> NDArray[np.float64]:
        """Closed length of `t` with each one sensor removed, by position."""
        n = len(t)
        if n <= 2:
            return np.zeros(n)
        if n == 3:
            a = np.asarray(t)
            removed: NDArray[np.float64] = 2 * self.dist[np.roll(a, 1), np.roll(a, -1)]
            return removed
        a = np.asarray(t)
        p, q = np.roll(a, 1), np.roll(a, -1)
        out: NDArray[np.float64] = len_t - self.dist[p, a] - self.dist[a, q] + self.dist[p, q]
        return out

    def descent(self, tours: list[list[int]], lens: list[float], max_tests: int) -> None:
        """Apply the first confirmed improving move out of the longest path until none is left."""
        improved = True
        while improved:
            improved = False
            for tested, (_est, li, j, new_i, new_j) in enumerate(self.candidates(tours, lens)):
                if tested >= max_tests:
                    break
                ti, l_i = self.route(new_i)
                tj, l_j = self.route(new_j)
                new = list(lens)
                new[li], new[j] = l_i, l_j
                old = key_of(lens)
                if max(new) < old[0] - 1e-9 or (max(new) <= old[0] + 1e-12 and key_of(new)[1] < old[1] - 1e-9):
                    tours[li], tours[j] = ti, tj
                    lens[:] = new
                    improved = True
                    break

    def perturb(
        self, tours: list[list[int]], lens: list[float], rng: np.random.Generator
    ) -> tuple[list[list[int]], list[float]]:
        """Ruin a sensor near a path boundary and its 3-12 nearest, reinsert them min-max, re-route."""
        n = len(self.ids)
        owner = np.empty(n, dtype=np.intp)
        for j, t in enumerate(tours):
            owner[t] = j
        li = max(range(self.k), key=lambda j: (lens[j], -j))
        boundary = np.nonzero((owner[self.near[:, 1:6]] != owner[:, None]).any(axis=1))[0]
        pool = boundary
        if rng.random() < 0.6:  # mostly ruin around the longest path
            on_longest = boundary[owner[boundary] == li]
            pool = on_longest if len(on_longest) else boundary
        if not len(pool):
            pool = np.arange(n)
        centre = int(pool[rng.integers(len(pool))])
        ruined = [int(v) for v in self.near[centre, : int(rng.integers(3, 13))]]
        gone = set(ruined)
        new = [[v for v in t if v not in gone] for t in tours]
        cur = [self.length(t) for t in new]
        rng.shuffle(ruined)
        for v in ruined:
            best: tuple[Key, int, int, bool, float] | None = None
            for j in range(self.k):
                cost, edge, rev = self.insertion(new[j], v, v)
                grown = cur[j] + cost
                score = (max(max((c for i, c in enumerate(cur) if i != j), default=0.0), grown), grown)
                if best is None or score < best[0]:
                    best = (score, j, edge, rev, cost)
            assert best is not None
            _, j, edge, rev, cost = best
            new[j] = self.insert(new[j], [v], edge, rev)
            cur[j] += cost
        routed = [self.route(t) for t in new]
        return [t for t, _ in routed], [le for _, le in routed]

    def begin(self, label: str, sets: Sequence[Sequence[int]], seed: int) -> StartState:
        """Route a start's K point sets (own order or LKH, the shorter), descend, set up its ILS."""
        sets = [list(s) for s in sets if s]
        sets += [[] for _ in range(self.k - len(sets))]
        routed = [self.route(s) if s else ([], 0.0) for s in sets]  # its own order or LKH
        tours, lens = [t for t, _ in routed], [le for _, le in routed]
        start_longest = max(lens)
        self.descent(tours, lens, max_tests=400)
        rng = np.random.default_rng([zlib.crc32(label.encode()), seed])
        snap = ([list(t) for t in tours], list(lens))
        return StartState(label, rng, snap, ([list(t) for t in tours], list(lens)), start_longest)

    def advance(self, st: StartState, seconds: float) -> None:
        """Run one start's iterated local search for about `seconds`."""
        began = time.perf_counter()
        stop = began + seconds
        while time.perf_counter() < stop:
            st.iterations += 1
            tours, lens = self.perturb(*st.current, st.rng)
            self.descent(tours, lens, max_tests=60)
            if key_of(lens) < key_of(st.best[1]):
                st.best = ([list(t) for t in tours], list(lens))
            if max(lens) <= max(st.current[1]) * ACCEPT_WORSE:
                st.current = (tours, lens)
            if st.iterations % RESTART_EVERY == 0:
                st.current = ([list(t) for t in st.best[0]], list(st.best[1]))
        st.seconds += time.perf_counter() - began

    def polish(self, tours: list[list[int]], lens: list[float]) -> tuple[list[list[int]], list[float]]:
        """Re-route every path with a 5-run LKH, keeping the shorter tour."""
        routed = [self.route(t, runs=5) if len(t) > 3 else (t, le) for t, le in zip(tours, lens, strict=True)]
        return [t for t, _ in routed], [le for _, le in routed]


def starts(
    search: Search, planned: Sequence[Sequence[str]], extra: Sequence[tuple[str, list[list[str]]]]
) -> list[tuple[str, list[list[int]]]]:
    """Start solutions as index sets: planner, cut LKH tour, angular splits, K-means, --start files."""
    pts, k, ids = search.points, search.k, search.ids
    pos = {s: i for i, s in enumerate(ids)}
    n = len(ids)
    out: list[tuple[str, list[list[int]]]] = []
    out.append(("planner", [[pos[s] for s in p] for p in planned]))
    tour = bl.elkai_tour(pts, ids, runs=10)
    out.append(("cut_tour", [[pos[s] for s in p] for p in bl.cut_tour(pts, tour, k)]))
    xy = np.array([pts[s] for s in ids])
    centred = xy - xy.mean(axis=0)
    angle = np.arctan2(centred[:, 1], centred[:, 0])
    for r in range(6):  # K sectors of equal count around the centroid, rotated by 1/6 of a sector
        order = np.argsort((angle - r * 2 * math.pi / 6 / k) % (2 * math.pi), kind="stable")
        out.append((f"angular{r}", [[int(v) for v in order[j * n // k : (j + 1) * n // k]] for j in range(k)]))
    for seed in range(4):
        out.append((f"kmeans{seed}", [[pos[s] for s in p] for p in bl.kmeans_elkai(pts, k, seed=seed)]))
    for label, paths in extra:
        bl.evaluate(pts, paths)  # a start file must hold a valid solution of this case
        out.append((label, [[pos[s] for s in p] for p in paths]))
    return out


def integer_cover(n: int, cols: Sequence[Sequence[int]], k: int, seconds: float) -> list[list[int]] | None:
    """At most k of `cols` that together hold all n points (HiGHS MIP), or None (none, or out of time)."""
    if not cols or seconds <= 0:
        return None
    a = np.zeros((n, len(cols)))
    for c, col in enumerate(cols):
        a[list(col), c] = 1.0
    res = milp(np.ones(len(cols)), constraints=[LinearConstraint(a, lb=1), LinearConstraint(np.ones((1, len(cols))), ub=k)],
               bounds=Bounds(0, 1), integrality=np.ones(len(cols)), options={"time_limit": seconds})
    if res.x is None or res.status not in (0, 1):
        return None
    chosen = [list(cols[int(c)]) for c in np.nonzero(res.x > 0.5)[0]]
    return chosen if len(chosen) <= k and a[:, res.x > 0.5].sum(axis=1).min() >= 1 else None


def partition(cover: Sequence[Sequence[int]]) -> list[list[int]]:
    """A cover made a partition: each point stays on its first path, in that path's order (so the path
    is no longer, by the triangle inequality)."""
    seen: set[int] = set()
    out = []
    for col in cover:
        out.append([v for v in col if v not in seen])
        seen.update(col)
    return out


def recombine(search: Search, best: tuple[list[list[int]], list[float]], seconds: float) -> tuple[
        tuple[list[list[int]], list[float]], list[Json]]:
    """Set covering over every closed path the search has routed (its LKH cache): K of them, each
    shorter than the best's longest, that hold every point make a better solution (a cover made a
    partition, re-routed and descended). Repeats until the MIP finds none or the time is up."""
    stop = time.perf_counter() + seconds
    n, log = len(search.ids), []
    tours, lens = [list(t) for t in best[0]], list(best[1])
    while (left := stop - time.perf_counter()) > 0:
        cap = max(lens) * (1 - 1e-9)
        cols = [t for t, le in search.cache.values() if le <= cap and len(t) >= 2]
        cols += [t for t, le in zip(tours, lens, strict=True) if le <= cap and len(t) >= 2]
        t0 = time.perf_counter()
        found = integer_cover(n, cols, search.k, left)
        entry: Json = {"columns": len(cols), "cap": cap, "seconds": time.perf_counter() - t0}
        log.append(entry)
        if found is None:
            entry["found"] = None
            break
        sets = partition(found)
        sets += [[] for _ in range(search.k - len(sets))]
        routed = [search.route(t) if t else ([], 0.0) for t in sets]
        new_tours, new_lens = [t for t, _ in routed], [le for _, le in routed]
        search.descent(new_tours, new_lens, max_tests=400)
        entry["found"] = max(new_lens)
        if key_of(new_lens) >= key_of(lens):
            break  # cannot happen (every path is <= cap < the old longest), but never loop on it
        tours, lens = new_tours, new_lens
    return (tours, lens), log


def search_case(
    points: dict[str, bl.Point], k: int, seconds: float, planned: Sequence[Sequence[str]],
    extra: Sequence[tuple[str, list[list[str]]]] = (), recombine_share: float = 0.0,
) -> Json:
    """The best min-max solution the search finds in about `seconds` (re-measured), with a log. With
    `recombine_share` > 0 that share of the time goes to `recombine` on the race's best solution."""
    began = time.perf_counter()
    search = Search(points, k)
    todo = starts(search, planned, extra)
    states = [search.begin(label, sets, i) for i, (label, sets) in enumerate(todo)]
    # Race: every start gets an equal share of the first half, the best few share the rest.
    race = seconds * (1 - recombine_share)
    first = began + race / 2
    for i, st in enumerate(states):
        search.advance(st, (first - time.perf_counter()) / (len(states) - i))
    finalists = sorted(states, key=lambda s: (key_of(s.best[1]), s.label))[:RACE_FINALISTS]
    for i, st in enumerate(finalists):
        search.advance(st, (began + race - time.perf_counter()) / (len(finalists) - i))
    pool_log: list[Json] = []
    if recombine_share > 0:
        leader = min(states, key=lambda s: (key_of(s.best[1]), s.label))
        pooled = StartState("recombined", leader.rng, leader.best, leader.best, max(leader.best[1]))
        pooled.best, pool_log = recombine(search, leader.best, began + seconds - time.perf_counter())
        pooled.seconds = began + seconds - time.perf_counter()
        states.append(pooled)
    log = []
    best: tuple[Key, int, list[list[str]], bl.Evaluation] | None = None
    for index, st in enumerate(states):
        tours, _ = search.polish(*st.best)
        paths = [[search.ids[v] for v in t] for t in tours]
        ev = bl.evaluate(points, paths)  # every solution re-measured from the coordinates
        log.append({"start": st.label, "start_longest": st.start_longest, "best_longest": ev.longest,
                    "total": ev.total, "iterations": st.iterations, "seconds": st.seconds})
        if best is None or (key_of(ev.lengths), index) < (best[0], best[1]):
            best = (key_of(ev.lengths), index, paths, ev)  # ties go to the earlier start
    assert best is not None
    _, index, paths, ev = best
    label = states[index].label
    return {"best_longest": ev.longest, "lengths": list(ev.lengths), "paths": paths, "found_from": label,
            "starts": log, "recombine": pool_log, "search_seconds": time.perf_counter() - began}


# ---------------------------------------------------------------- the bound and the baselines


def one_tree(dist: NDArray[np.float64], pi: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """Held-Karp 1-tree value for penalties `pi` (node 0 special) and the node degrees."""
    n = len(dist)
    w = dist + pi[:, None] + pi[None, :]
    sub = w[1:, 1:]
    # scipy drops zero entries as missing edges: shift every weight above zero, undo it below
    shift = 1.0 - float(sub[~np.eye(n - 1, dtype=bool)].min())
    tree = minimum_spanning_tree(sub + shift * (1 - np.eye(n - 1))).tocoo()
    deg = np.zeros(n)
    np.add.at(deg, tree.row + 1, 1)
    np.add.at(deg, tree.col + 1, 1)
    two = np.argsort(w[0, 1:], kind="stable")[:2] + 1
    deg[0] = 2
    deg[two] += 1
    value = float(tree.data.sum()) - shift * (n - 2) + float(w[0, two].sum())
    return value - 2 * float(pi.sum()), deg


def held_karp(dist: NDArray[np.float64], upper: float, iterations: int = 3000) -> float:
    """The Held-Karp lower bound on the shortest closed tour (subgradient ascent on 1-trees)."""
    n = len(dist)
    if n < 3:
        return 2 * float(dist.max())
    pi = np.zeros(n)
    best = -math.inf
    step, stale = 2.0, 0
    for _ in range(iterations):
        value, deg = one_tree(dist, pi)
        if value > best + 1e-12:
            best, stale = value, 0
        else:
            stale += 1
        if stale > 60:
            step, stale = step / 2, 0
        g = deg - 2
        if not g.any() or step < 1e-7:
            break  # a 1-tree with all degrees 2 is an optimal tour
        pi = pi + step * max(upper - value, 1e-9) / float(g @ g) * g
    return best


def lower_bound(points: dict[str, bl.Point], k: int, hk_iterations: int = 3000) -> Json:
    """max path >= (HK - 2 x the K-1 longest MST edges) / K: K closed paths joined along K-1 MST edges
    (at most 2 d(u, v) each, triangle inequality) make one closed tour, which is >= HK."""
    ids = sorted(points)
    xy = np.array([points[s] for s in ids])
    dist = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1))
    tour = bl.elkai_tour(points, ids, runs=1)
    upper = bl.closed_length([points[s] for s in tour], None)
    hk = held_karp(dist, upper, hk_iterations)
    mst = minimum_spanning_tree(dist).data  # no duplicate points in these instances
    top = np.sort(mst)[::-1][: k - 1]
    return {"hk_bound": hk, "tsp_upper_lkh": upper, "mst_longest_edges": top.tolist(),
            "lower_bound": (hk - 2 * float(top.sum())) / k}


def baselines(points: dict[str, bl.Point], k: int, runs: int) -> Json:
    """The two no-depot baselines exactly as `planner_bench.nodepot_section` computes them."""
    tour = bl.elkai_tour(points, sorted(points), runs=runs)
    cut = bl.evaluate(points, bl.cut_tour(points, tour, k)).longest
    km = bl.evaluate(points, bl.kmeans_elkai(points, k, runs=runs)).longest
    return {"cut_longest": cut, "kmeans_elkai_longest": km, "better_baseline_longest": min(cut, km)}


def run_case(
    name: str, k: int, seconds: float, extra: Sequence[tuple[str, list[list[str]]]] = (),
    hk_iterations: int = 3000, recombine_share: float = 0.0,
) -> Json:
    """One case: baselines, the planner's min-max plan, the search's best and the lower bound."""
    began = time.perf_counter()
    points = nodepot_points(name)
    base = baselines(points, k, pb.PRESETS["full"].lkh_runs)
    plan_paths = pb.solve(points, pb.uav_ids(k), minmax=True).paths
    planned = bl.evaluate(points, plan_paths).longest
    found = search_case(points, k, seconds, plan_paths, extra, recombine_share)
    bound = lower_bound(points, k, hk_iterations)
    better = base["better_baseline_longest"]
    row: Json = {"instance": name, "k": k, "n": len(points), **found, **bound, **base,
                 "planner_minmax_longest": planned, "target_longest": TARGET * better}
    row["ratios"] = {"best_over_baseline": found["best_longest"] / better,
                     "lower_bound_over_baseline": bound["lower_bound"] / better,
                     "planner_over_baseline": planned / better}
    row["seconds"] = time.perf_counter() - began
    return row


# ---------------------------------------------------------------- files and the command line


def read_starts(paths: Sequence[Path]) -> dict[tuple[str, int], list[tuple[str, list[list[str]]]]]:
    """Start solutions from earlier result files: this script's JSON or one {'case', 'paths'} map."""
    out: dict[tuple[str, int], list[tuple[str, list[list[str]]]]] = {}
    for path in paths:
        doc = json.loads(path.read_text())
        rows = doc.get("cases", [doc])
        for row in rows:
            name, k = (row["instance"], int(row["k"])) if "instance" in row else parse_case(row["case"])
            paths_ = [[str(s) for s in p] for p in row["paths"]]
            out.setdefault((name, k), []).append((f"start_file:{path.name}", paths_))
    return out


def check_file(doc: Json) -> None:
    """Re-measure every stored solution; raise if a path length or the longest is not reproduced."""
    for row in doc["cases"]:
        ev = bl.evaluate(nodepot_points(row["instance"]), row["paths"])
        if len(ev.lengths) != row["k"]:
            raise ValueError(f"Expected {row['k']} paths, got {len(ev.lengths)}")
        for got, stated in zip(ev.lengths, row["lengths"], strict=True):
            if abs(got - stated) > 1e-6 * max(1.0, stated):
                raise ValueError(f"{row['instance']}/{row['k']}: length {got} vs stated {stated}")
        if abs(ev.longest - row["best_longest"]) > 1e-6 * max(1.0, ev.longest):
            raise ValueError(f"{row['instance']}/{row['k']}: longest {ev.longest} vs {row['best_longest']}")


WATCHED = ("planner", "benchmarks/baselines.py", "benchmarks/planner_bench.py", "benchmarks/nodepot_reference.py")


def provenance(argv: Sequence[str], script: str = "benchmarks/nodepot_reference.py",
               watched: Sequence[str] = WATCHED) -> Json:
    """Command, date, commit and machine of a run of `script` (also for nodepot_bound.py)."""

    def git(*args: str) -> str:
        proc = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30, check=False)
        return proc.stdout.strip()

    return {"command": " ".join(["python", script, *argv]),
            "date": datetime.now(UTC).isoformat(timespec="seconds"), "commit": git("rev-parse", "--short", "HEAD"),
            # uncommitted changes in the code the numbers depend on (empty for a clean run)
            "dirty": git("status", "--porcelain", "--", *watched).splitlines(),
            "python": platform.python_version(), "cpus": os.cpu_count(),
            "load_avg_at_start": list(os.getloadavg())}


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, run every case, write the JSON and print a table."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated NAME/K")
    ap.add_argument("--seconds", type=float, default=90.0, help="search time per case")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--start", type=Path, action="append", default=[], help="extra start solutions (JSON)")
    ap.add_argument("--hk-iterations", type=int, default=3000)
    ap.add_argument("--recombine-share", type=float, default=0.0,
                    help="share of the time for set covering over the routed paths (default 0: none)")
    args = ap.parse_args(args_list)
    if not 0 <= args.recombine_share < 1:
        ap.error(f"Expected 0 <= --recombine-share < 1, got {args.recombine_share}")
    cases = [parse_case(c) for c in args.cases.split(",") if c]
    if args.seconds <= 0:
        ap.error(f"Expected --seconds > 0, got {args.seconds}")
    extra = read_starts(args.start)
    doc: Json = {"bench": "nodepot_reference", **provenance(args_list), "seconds_per_case": args.seconds,
                 "cases": []}
    began = time.perf_counter()
    for name, k in cases:
        row = run_case(name, k, args.seconds, extra.get((name, k), ()), args.hk_iterations, args.recombine_share)
        doc["cases"].append(row)
        r = row["ratios"]
        print(f"{name} K={k}: baseline {row['better_baseline_longest']:.3f} best {row['best_longest']:.3f} "
              f"({row['found_from']}) LB {row['lower_bound']:.3f}; best/base {r['best_over_baseline']:.4f} "
              f"LB/base {r['lower_bound_over_baseline']:.3f}; {row['seconds']:.0f} s", file=sys.stderr, flush=True)
    doc["wall_s"] = time.perf_counter() - began
    check_file(doc)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print("| case | better baseline | planner | best found | lower bound | best / baseline | LB / baseline |")
    print("|---|---|---|---|---|---|---|")
    for row in doc["cases"]:
        r = row["ratios"]
        print(f"| {row['instance']} K={row['k']} | {row['better_baseline_longest']:.3f} | "
              f"{row['planner_minmax_longest']:.3f} | {row['best_longest']:.3f} | {row['lower_bound']:.2f} | "
              f"{r['best_over_baseline']:.4f} | {r['lower_bound_over_baseline']:.3f} |")
    print(f"wrote {args.out} in {doc['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
