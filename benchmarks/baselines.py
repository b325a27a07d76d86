"""Baselines for the planner benchmarks (OR-Tools, elkai) and the one independent evaluator."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Point = tuple[float, float]
Points = Mapping[str, Point]


@dataclass(frozen=True)
class Evaluation:
    """Measures of K closed paths, computed from coordinates alone (never from a solver's claim)."""

    lengths: tuple[float, ...]
    sensors_per_path: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.lengths) != len(self.sensors_per_path):
            raise ValueError(
                f"Expected one count per length, got {len(self.sensors_per_path)} for {len(self.lengths)}"
            )
        if not self.lengths:
            raise ValueError("Expected k >= 1 paths, got 0")

    @property
    def longest(self) -> float:
        """The longest closed path."""
        return max(self.lengths)

    @property
    def shortest(self) -> float:
        """The shortest closed path (empty paths count as 0)."""
        return min(self.lengths)

    @property
    def total(self) -> float:
        """The sum of all path lengths."""
        return math.fsum(self.lengths)

    def cost(self, exponent: float) -> float:
        """The paper's cost C = sum_k D_k^a (eq. 1)."""
        return math.fsum(length**exponent for length in self.lengths)

    def to_map(self, exponents: Sequence[float] = (3.0, 4.0, 6.0)) -> dict[str, object]:
        """A JSON-ready summary: longest, shortest, total, C per exponent, sensors per path."""
        return {
            "k": len(self.lengths),
            "longest": self.longest,
            "shortest": self.shortest,
            "total": self.total,
            "cost": {f"{a:g}": self.cost(a) for a in exponents},
            "sensors_per_path": list(self.sensors_per_path),
        }


def closed_length(seq: Sequence[Point], depot: Point | None) -> float:
    """Length of the closed path through `seq` (depot -> seq -> depot when a depot is given)."""
    if not seq:
        return 0.0
    stops = [depot, *seq, depot] if depot is not None else [*seq, seq[0]]
    return math.fsum(math.dist(p, q) for p, q in itertools.pairwise(stops))


def evaluate(
    points: Points, paths: Sequence[Sequence[str]], depot: Point | None = None
) -> Evaluation:
    """Check that `paths` visit every sensor of `points` exactly once and measure them."""
    if not paths:
        raise ValueError("Expected k >= 1 paths, got 0")
    seen: set[str] = set()
    for path in paths:
        for sid in path:
            if sid not in points:
                raise ValueError(f"Expected known sensor ids, got {sid!r}")
            if sid in seen:
                raise ValueError(f"Expected each sensor on one path, got {sid!r} twice")
            seen.add(sid)
    if len(seen) != len(points):
        raise ValueError(f"Expected all {len(points)} sensors on a path, got {len(seen)}")
    lengths = tuple(closed_length([points[s] for s in path], depot) for path in paths)
    return Evaluation(lengths=lengths, sensors_per_path=tuple(len(p) for p in paths))


def _coords(points: Points, ids: Sequence[str]) -> NDArray[np.float64]:
    return np.array([points[s] for s in ids], dtype=np.float64).reshape(len(ids), 2)


def _lkh_scale(xy: NDArray[np.float64]) -> float:
    # LKH's EUC_2D rounds every edge to an integer: scale the field to ~1e6 so rounding is noise.
    span = float(np.ptp(xy, axis=0).max()) if len(xy) else 0.0
    return 1e6 / span if span > 0 else 1.0


def elkai_tour(points: Points, ids: Sequence[str], runs: int = 1) -> list[str]:
    """A near-optimal closed tour through `ids` (LKH via elkai); trivial for fewer than 4 ids."""
    import elkai  # a [bench] extra, imported here so the evaluator works without it

    ordered = sorted(ids)
    if len(ordered) <= 3:
        return ordered  # every order of <= 3 points is the same closed path
    xy = _coords(points, ordered)
    scale = _lkh_scale(xy)
    centred = (xy - xy.min(axis=0)) * scale
    coords = {str(i): (float(x), float(y)) for i, (x, y) in enumerate(centred)}
    tour = elkai.Coordinates2D(coords).solve_tsp(runs=runs)
    return [ordered[int(i)] for i in tour[:-1]]


def kmeans_elkai(points: Points, k: int, seed: int = 0, runs: int = 1) -> list[list[str]]:
    """Baseline 2 (no depot): K-means++ clusters, then a near-optimal tour in each cluster."""
    from scipy.cluster.vq import kmeans2

    if k < 1:
        raise ValueError(f"Expected k >= 1, got {k}")
    ids = sorted(points)
    xy = _coords(points, ids)
    if k >= len(ids):
        return [[s] for s in ids] + [[] for _ in range(k - len(ids))]
    _, label = kmeans2(xy, k, minit="++", seed=np.random.default_rng(seed))
    clusters: list[list[str]] = [[] for _ in range(k)]
    for sid, lab in zip(ids, label.tolist(), strict=True):
        clusters[int(lab)].append(sid)
    return [elkai_tour(points, c, runs) if c else [] for c in clusters]


def cut_tour(points: Points, tour: Sequence[str], k: int) -> list[list[str]]:
    """Baseline 3 (no depot): cut one closed tour into k contiguous closed paths, minimising the longest.

    For a threshold L, paths are grown greedily while their closed length stays <= L from each
    start that can matter, and L is bisected to the smallest feasible value (1e-9 relative).
    """
    if k < 1:
        raise ValueError(f"Expected k >= 1, got {k}")
    n = len(tour)
    if k >= n:
        return [[s] for s in tour] + [[] for _ in range(k - n)]
    if k == 1:
        return [list(tour)]
    xy = _coords(points, tour)
    xy2 = np.vstack([xy, xy])  # the tour twice, so a segment may wrap around
    step = np.hypot(*(xy2[1:] - xy2[:-1]).T)
    prefix = np.concatenate([[0.0], np.cumsum(step)])  # prefix[j] - prefix[i] = open length i..j

    def segment_end(i: int, stop: int, limit: float) -> int:
        """The end (exclusive) of the longest segment from i, before `stop`, closing within limit."""
        js = np.arange(i, stop)
        closed = prefix[js] - prefix[i] + np.hypot(*(xy2[js] - xy2[i]).T)
        over = np.nonzero(closed > limit)[0]
        return i + (int(over[0]) if len(over) else len(js))

    def segments(start: int, limit: float) -> list[int] | None:
        """End indices (exclusive) of greedy segments from `start`, or None if more than k."""
        ends: list[int] = []
        i = start
        stop = start + n
        while i < stop:
            if len(ends) == k:
                return None
            end = segment_end(i, stop, limit)
            if end == i:
                return None  # a single sensor has closed length 0, so this means limit < 0
            ends.append(end)
            i = end
        return ends

    def feasible(limit: float) -> tuple[int, list[int]] | None:
        # By the triangle inequality a closed length only grows as a segment grows, so greedy is
        # exact for a fixed start, and some optimal cut lies within the greedy first segment
        # from 0: only those starts need trying.
        first = segments(0, limit)
        if first is not None:
            return 0, first
        window = segment_end(0, n, limit)
        for start in range(1, window + 1):
            ends = segments(start, limit)
            if ends is not None:
                return start, ends
        return None

    lo, hi = 0.0, float(prefix[n])  # the whole tour as one path always fits
    best = feasible(hi)
    assert best is not None
    while hi - lo > 1e-9 * max(hi, 1.0):
        mid = (lo + hi) / 2
        found = feasible(mid)
        if found is None:
            lo = mid
        else:
            hi, best = mid, found
    start, ends = best
    paths: list[list[str]] = []
    i = start
    for end in ends:
        paths.append([tour[j % n] for j in range(i, end)])
        i = end
    return paths + [[] for _ in range(k - len(paths))]


def ortools_minmax_depot(
    points: Points, depot: Point, k: int, time_limit_s: float, scale: float | None = None,
    first_solution: str = "PATH_CHEAPEST_ARC", span_coefficient: int = 100,
) -> list[list[str]] | None:
    """Baseline 1 (depot, min-max): OR-Tools routing, global span cost, guided local search.

    Distances are unrounded Euclidean scaled to integers (about 1e5 for the longest edge);
    returns None when OR-Tools finds no solution in the time limit.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    if k < 1:
        raise ValueError(f"Expected k >= 1, got {k}")
    if time_limit_s <= 0:
        raise ValueError(f"Expected time_limit_s > 0, got {time_limit_s}")
    ids = sorted(points)
    xy = np.vstack([np.array([depot], dtype=np.float64), _coords(points, ids)])
    dist = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    if scale is None:
        longest = float(dist.max())
        scale = 1e5 / longest if longest > 0 else 1.0
    matrix = np.rint(dist * scale).astype(np.int64)
    manager = pywrapcp.RoutingIndexManager(len(xy), k, 0)
    routing = pywrapcp.RoutingModel(manager)
    transit = routing.RegisterTransitMatrix(matrix.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    bound = int(matrix.sum(axis=1).max()) * 2 + 1  # no route can be longer than this
    routing.AddDimension(transit, 0, bound, True, "distance")
    # The OR-Tools VRP guide's min-max recipe: arc costs plus a large span coefficient.
    routing.GetDimensionOrDie("distance").SetGlobalSpanCostCoefficient(span_coefficient)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first_solution)
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.time_limit.FromMilliseconds(max(1, round(time_limit_s * 1000)))
    solution = routing.SolveWithParameters(params)
    if solution is None:
        return None
    routes: list[list[str]] = []
    for vehicle in range(k):
        index = routing.Start(vehicle)
        route: list[str] = []
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if node != 0:
                route.append(ids[node - 1])
            index = solution.Value(routing.NextVar(index))
        routes.append(route)
    return routes
