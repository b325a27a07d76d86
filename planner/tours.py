"""Mutable closed tours with every local-search move, and the edits adapt and ruin-and-recreate
make (insert, remove, snapshot, restore). See planner.routes for the representation."""

from __future__ import annotations

import math
from collections.abc import Iterable

from planner.inter import InterSearch
from planner.intra import IntraSearch
from planner.model import hyp as _hyp
from planner.model import objective_key
from planner.routes import EPS


class Tours(IntraSearch, InterSearch):
    """K closed tours with per-route lengths, node positions, neighbour lists and all moves."""

    def insert_cheapest(self, j: int, r: int) -> None:
        """Insert sensor j into route r at the position of least added length (eq. 3)."""
        route = self.routes[r]
        m = len(route)
        grow = 0.0
        if m <= 1:
            grow = 2.0 * self.d(route[0], j) if m == 1 else 0.0
            route.append(j)
        else:
            xs, ys, hyp = self.xs, self.ys, _hyp
            jx, jy = xs[j], ys[j]
            best_at, best_cost = 0, math.inf
            u = route[-1]
            ux, uy = xs[u], ys[u]
            duj = hyp(ux - jx, uy - jy)
            for t in range(m):
                w = route[t]
                wx, wy = xs[w], ys[w]
                dwj = hyp(wx - jx, wy - jy)
                c = duj + dwj - hyp(ux - wx, uy - wy)
                if c < best_cost - EPS:
                    best_at, best_cost = t, c
                ux, uy, duj = wx, wy, dwj
            route.insert(best_at, j)
            grow = best_cost
        self.reindex(r, self.lengths[r] + grow)

    def set_sensors(self, r: int, order: list[int]) -> None:
        """Make route r fly `order` (sensors not on r are taken off theirs); its depot, if any,
        goes back where it adds least."""
        for v in self.sensors_of(r):
            self.remove(v)
        for v in order:
            if self.route_of[v] >= 0:
                self.remove(v)
        route = self.routes[r]
        depot = [v for v in route if v >= self.n]
        route[:] = list(order)
        self.reindex(r)
        for v in depot:
            self.insert_cheapest(v, r)

    def remove(self, j: int) -> None:
        """Take sensor j off its route."""
        r = self.route_of[j]
        route = self.routes[r]
        m, at = len(route), self.pos[j]
        if m <= 2:
            length = 0.0
        else:
            i, k = route[at - 1], route[(at + 1) % m]
            xs, ys, hyp = self.xs, self.ys, _hyp
            length = self.lengths[r] - (hyp(xs[i] - xs[j], ys[i] - ys[j])
                                        + hyp(xs[j] - xs[k], ys[j] - ys[k])
                                        - hyp(xs[i] - xs[k], ys[i] - ys[k]))
        del route[at]
        self.route_of[j] = -1
        self.pos[j] = -1
        self.reindex(r, length)

    # --- ruin and recreate support ------------------------------------------------------------
    def snapshot(self) -> list[list[int]]:
        """A copy of every route (restore() brings it back)."""
        return [list(r) for r in self.routes]

    def restore(self, snap: list[list[int]], routes: Iterable[int]) -> None:
        """Bring `routes` back to a snapshot (all routes that changed since it was taken)."""
        for r in sorted(set(routes)):
            self.routes[r] = list(snap[r])
            self.reindex(r)

    def key(self) -> tuple[float, float]:
        """The objective, lower is better: (cost, 0), or (longest, total) under min-max."""
        return objective_key(self.lengths, self.a, self.minmax)

    def best_insert(self, j: int) -> int:
        """Insert an unrouted sensor j where the objective grows least; returns its route."""
        xs, ys, hyp, pw, lengths, sqrt = self.xs, self.ys, _hyp, self.pw, self.lengths, math.sqrt
        jx, jy = xs[j], ys[j]
        top = max(lengths, default=0.0)
        best_key = (math.inf, math.inf)
        best_r = best_at = -1
        tried: set[tuple[int, int]] = set()

        def consider(r: int, at: int, grow: float) -> None:
            nonlocal best_key, best_r, best_at
            new = lengths[r] + grow
            k = (max(0.0, new - top), grow) if self.minmax else (pw(new) - pw(lengths[r]), grow)
            if k < best_key:
                best_key, best_r, best_at = k, r, at

        def edge(r: int, at: int) -> None:
            # Between route[at - 1] and route[at] (cyclically); each edge is costed once.
            if (r, at) in tried:
                return
            tried.add((r, at))
            route = self.routes[r]
            u, w = route[at - 1], route[at % len(route)]
            ux, uy, wx, wy = xs[u], ys[u], xs[w], ys[w]
            # _hyp inline: the hottest call of ruin-and-recreate.
            ax, ay, bx, by, cx, cy = ux - jx, uy - jy, wx - jx, wy - jy, ux - wx, uy - wy
            consider(r, at, sqrt(ax * ax + ay * ay) + sqrt(bx * bx + by * by)
                     - sqrt(cx * cx + cy * cy))

        def edges_at(r: int, p: int) -> None:
            route = self.routes[r]
            m = len(route)
            if m == 1:
                consider(r, 1, 2.0 * hyp(xs[route[0]] - jx, ys[route[0]] - jy))
                return
            edge(r, p if p > 0 else m)
            edge(r, p + 1)

        route_of, pos = self.route_of, self.pos
        for m_ in self.nbrs[j]:
            if route_of[m_] >= 0:
                edges_at(route_of[m_], pos[m_])
        for r, route in enumerate(self.routes):
            if not route:
                consider(r, 0, 0.0)
            elif self.n < len(xs):
                edges_at(r, pos[self.n + r])
        if best_r < 0:
            for r, route in enumerate(self.routes):
                for p in range(len(route)):
                    edges_at(r, p)
        grow = best_key[1]
        self.routes[best_r].insert(best_at, j)
        self.reindex(best_r, lengths[best_r] + grow)
        return best_r
