"""Ruin and recreate after local search: remove a spatial cluster of sensors, reinsert them
greedily, re-optimise the touched paths, and keep the result under threshold acceptance.

Deterministic: the random choices come from a PCG64 generator seeded by the parameters.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planner.construct import split_subnet
from planner.rng import Stream
from planner.tours import Tours


class Stopped(Exception):
    """The caller asked a search to stop before its end."""


STRINGS = 0.8  # share of rounds that ruin strings of consecutive sensors instead of a disc
RETIRE = 0.1  # share of rounds that retire the shortest path and split the longest one ...
LOPSIDED = 0.5  # ... while the shortest path is under this share of the longest


def _strings(tours: Tours, centre: int, size: int, rng: Stream) -> list[int]:
    """Up to three strings of consecutive sensors, on the paths nearest `centre` (SISR-like)."""
    removed: list[int] = []
    seen: set[int] = set()
    routes: list[int] = []
    for v in [centre, *tours.nbrs[centre]]:
        r = tours.route_of[v]
        if r >= 0 and r not in routes:
            routes.append(r)
            route = tours.routes[r]
            m = len(route)
            length = min(m, max(1, size // 2 + rng.below(size // 2 + 1)))
            start = tours.pos[v] - rng.below(length)
            for t in range(length):
                u = route[(start + t) % m]
                if u < tours.n and u not in seen:
                    seen.add(u)
                    removed.append(u)
        if len(routes) == 3:
            break
    return removed


def _retire(tours: Tours, rng: Stream) -> tuple[list[int], set[int]] | None:
    """Empty the shortest path, give its UAV half of the longest (2-means, hull, insertion),
    and return the emptied path's sensors for reinsertion, with the sensors to re-optimise.

    Relocations only reach nearby paths, so a UAV left with a small, remote cluster (K-means
    seeds favour outliers) keeps it for good; this move frees the UAV where it is needed.
    """
    k = len(tours.routes)
    order = sorted(range(k), key=lambda r: (tours.lengths[r], r))
    short, long_ = order[0], order[-1]
    members = tours.sensors_of(long_)
    if short == long_ or len(members) < 2:
        return None
    removed = tours.sensors_of(short)
    seeds = set(removed) | set(members)
    for v in removed:
        tours.remove(v)
    xy = np.array([(tours.xs[v], tours.ys[v]) for v in members], dtype=np.float64)
    local = list(range(len(members)))
    stay, go = split_subnet(xy, local, rng.below(1 << 31))
    tours.set_sensors(long_, [members[t] for t in stay])
    tours.set_sensors(short, [members[t] for t in go])
    return removed, seeds


def _ruin_near(tours: Tours, rng: Stream, biggest: int) -> tuple[list[int], set[int]]:
    """Remove a disc or strings of 2..biggest sensors (near the longest path half the time under
    min-max); return them for reinsertion, with the sensors to re-optimise."""
    n, k = tours.n, len(tours.routes)
    if tours.minmax and rng.random() < 0.5:
        longest = max(range(k), key=lambda r: (tours.lengths[r], -r))
        members = tours.sensors_of(longest)
        centre = members[rng.below(len(members))] if members else rng.below(n)
    else:
        centre = rng.below(n)
    size = rng.between(2, biggest + 1)
    if rng.random() < STRINGS:
        removed = _strings(tours, centre, size, rng)
    else:
        removed = [centre, *tours.nbrs[centre][: size - 1]]
    seeds = set(removed)
    for v in removed:
        route = tours.routes[tours.route_of[v]]
        at = tours.pos[v]
        seeds.update((route[at - 1], route[(at + 1) % len(route)]))
        tours.remove(v)
    return removed, seeds


def _score(key: tuple[float, float], minmax: bool, k: int) -> float:
    # The scalar the acceptance threshold applies to: a length under min-max, else the cost.
    if minmax:
        return key[0] + 1e-3 * key[1] / max(1, k)
    return key[0]


def ruin_and_recreate(
    tours: Tours,
    rounds: int,
    seed: int,
    reoptimise: Callable[[Tours, set[int], set[int]], object],
    threshold: float = 0.01,
    allowed: Callable[[Tours], bool] | None = None,
    stop: Callable[[], bool] | None = None,
) -> int:
    """Run up to `rounds` ruin-and-recreate steps; leaves `tours` at the best found; returns accepts.

    `threshold` is the relative worsening a round may bring at the start, falling linearly to 0
    (PlannerParams.acceptance_threshold: 2 % under min-max, 1 % on sum D^a; measured in
    benchmarks/RESULTS.md, Planner, "Acceptance threshold"). With `allowed`, a round is kept
    only if its state is allowed (a refinement that may move only so many sensors). `stop`
    is asked before every round; when it says so the search raises Stopped (its partial
    result is never used, so a search that ends is still a pure function of its inputs).
    """
    n = tours.n
    if n < 4 or rounds <= 0:
        return 0
    rng = Stream([seed, n, len(tours.routes)])
    k = len(tours.routes)
    best_key = tours.key()
    best = tours.snapshot()
    current = tours.snapshot()
    since_best: set[int] = set()
    cur = _score(best_key, tours.minmax, k)
    accepted = 0
    biggest = max(2, min(15, n // 4))
    for it in range(rounds):
        if tours.budget <= 0:
            break
        if stop is not None and stop():
            raise Stopped
        tours.changed.clear()
        lengths = tours.lengths
        lopsided = k > 1 and min(lengths) < LOPSIDED * max(lengths)
        retired = _retire(tours, rng) if lopsided and rng.random() < RETIRE else None
        removed, seeds = retired if retired is not None else _ruin_near(tours, rng, biggest)
        for t in rng.permutation(len(removed)):
            tours.best_insert(removed[int(t)])
        reoptimise(tours, set(tours.changed), seeds)
        changed = set(tours.changed)
        key = tours.key()
        score = _score(key, tours.minmax, k)
        # One relative threshold on a length-like scale for both objectives: a cost sum D^a
        # may grow by the a-th power of the factor (no a-th root: pow is libm's).
        factor = 1.0 + threshold * (1.0 - it / rounds)
        limit = cur * (factor if tours.minmax else tours.pw(factor))
        if score <= limit and (allowed is None or allowed(tours)):
            cur = score
            accepted += 1
            for r in changed:
                current[r] = list(tours.routes[r])
            since_best |= changed
            if key < best_key:
                best_key = key
                for r in since_best:
                    best[r] = list(tours.routes[r])
                since_best.clear()
        else:
            tours.restore(current, changed)
    tours.restore(best, since_best)
    return accepted
