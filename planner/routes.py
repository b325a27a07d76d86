"""The state of K closed tours over indexed points: positions, lengths, the objective.

Routes are Python lists of node indices. Sensor nodes are 0..n-1; with a depot every route also
holds its own depot node (n + route index) that never leaves it. Every decision compares floats
computed from IEEE basic operations only (planner.model.hyp and power_fn: no libm, no BLAS
reductions) with a strict tolerance, so byte-identical inputs give byte-identical tours on every
platform.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from planner.model import hyp as _hyp
from planner.model import plan_cost, power_fn

EPS = 1e-7  # metres: a move must shorten a path by more than this to count (no float cycling)
REL = 1e-12  # relative tolerance on the cost sum D^a of the two paths a move touches


class TourState:
    """K closed tours with per-route lengths, node positions and neighbour lists."""

    def __init__(
        self,
        xs: Sequence[float],
        ys: Sequence[float],
        n_sensors: int,
        routes: list[list[int]],
        neighbours: list[list[int]],
        exponent: float,
        minmax: bool,
        budget: int,
    ) -> None:
        self.xs = list(xs)
        self.ys = list(ys)
        self.n = n_sensors
        self.routes = routes
        self.nbrs = neighbours
        self.a = exponent
        self.pw = power_fn(exponent)  # x**a with the same bits everywhere (planner.model)
        self.minmax = minmax
        self.budget = budget
        self.route_of = [-1] * len(self.xs)
        self.pos = [-1] * len(self.xs)
        self.lengths = [0.0] * len(routes)
        self.changed: set[int] = set()  # routes re-indexed since the caller last cleared it
        for r in range(len(routes)):
            self.reindex(r)

    # --- basic geometry -------------------------------------------------------------------
    def d(self, i: int, j: int) -> float:
        """Distance between nodes i and j."""
        return _hyp(self.xs[i] - self.xs[j], self.ys[i] - self.ys[j])

    def route_length(self, route: Sequence[int]) -> float:
        """Closed length of a node sequence."""
        m = len(route)
        if m < 2:
            return 0.0
        # An explicit loop, not sum(): Python 3.12's sum() of floats compensates, 3.11's does
        # not, and every move decision reads these lengths.
        xs, ys, sqrt = self.xs, self.ys, math.sqrt
        total = 0.0
        u = route[-1]
        for w in route:
            dx, dy = xs[u] - xs[w], ys[u] - ys[w]
            total += sqrt(dx * dx + dy * dy)  # _hyp inline
            u = w
        return total

    def reindex(self, r: int, length: float | None = None) -> None:
        """Refresh positions on route r and its length (recomputed unless the caller knows it)."""
        route = self.routes[r]
        route_of, pos = self.route_of, self.pos
        for i, v in enumerate(route):
            route_of[v] = r
            pos[v] = i
        self.lengths[r] = self.route_length(route) if length is None else max(0.0, length)
        self.changed.add(r)

    def sensors_of(self, r: int) -> list[int]:
        """The sensor nodes of route r in flying order (the depot left out)."""
        return [v for v in self.routes[r] if v < self.n]

    # --- the objective --------------------------------------------------------------------
    def cost(self) -> float:
        """The objective: sum of length**a, or the longest length under min-max."""
        return plan_cost(self.lengths, self.a, self.minmax)

