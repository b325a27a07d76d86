"""Mutable closed tours over indexed points with the local search moves (pure, deterministic).

Routes are Python lists of node indices. Sensor nodes are 0..n-1; with a depot every route also
holds its own depot node (n + route index) that never leaves it. Every decision compares floats
computed the same way in every process (IEEE elementwise arithmetic and math.hypot, no BLAS
reductions) with a strict tolerance, so byte-identical inputs give byte-identical tours.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence

EPS = 1e-7  # metres: a move must shorten a path by more than this to count (no float cycling)
REL = 1e-12  # relative tolerance on the cost sum D^a of the two paths a move touches


class Tours:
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
        self.minmax = minmax
        self.budget = budget
        self.route_of = [-1] * len(self.xs)
        self.pos = [-1] * len(self.xs)
        self.lengths = [0.0] * len(routes)
        for r in range(len(routes)):
            self._index(r)

    # --- basic geometry -------------------------------------------------------------------
    def d(self, i: int, j: int) -> float:
        """Distance between nodes i and j."""
        return math.hypot(self.xs[i] - self.xs[j], self.ys[i] - self.ys[j])

    def route_length(self, route: Sequence[int]) -> float:
        """Closed length of a node sequence."""
        m = len(route)
        if m < 2:
            return 0.0
        return sum(self.d(route[i - 1], route[i]) for i in range(m))

    def _index(self, r: int) -> None:
        route = self.routes[r]
        for i, v in enumerate(route):
            self.route_of[v] = r
            self.pos[v] = i
        self.lengths[r] = self.route_length(route)

    def is_depot(self, v: int) -> bool:
        return v >= self.n

    def sensors_of(self, r: int) -> list[int]:
        return [v for v in self.routes[r] if v < self.n]

    # --- the objective --------------------------------------------------------------------
    def better(self, dp: float, dp2: float, dq: float, dq2: float) -> tuple[float, float] | None:
        """Score of changing two path lengths dp->dp2, dq->dq2 (lower is better); None if no gain."""
        if self.minmax:
            first = max(dp2, dq2) - max(dp, dq)
            second = (dp2 + dq2) - (dp + dq)
            if first < -EPS or (first <= 0.0 and second < -EPS):
                return (first, second)
            return None
        a = self.a
        old = dp**a + dq**a
        delta = (dp2**a + dq2**a) - old
        if delta < -REL * old:
            return (delta, 0.0)
        return None

    def cost(self) -> float:
        if self.minmax:
            return max(self.lengths, default=0.0)
        return math.fsum(length**self.a for length in self.lengths)

    # --- intra-route search: 2-opt and Or-opt ------------------------------------------------
    def _candidates(self, r: int, a: int, k: int) -> list[int]:
        route = self.routes[r]
        if len(route) <= k + 1:
            cand = [v for v in route if v != a]
            cand.sort(key=lambda v: (self.d(a, v), v))
            return cand
        cand = [v for v in self.nbrs[a] if self.route_of[v] == r] if a < self.n else []
        if len(cand) < 3:
            cand = sorted((v for v in route if v != a), key=lambda v: (self.d(a, v), v))[:k]
        dep = [v for v in route if v >= self.n]
        for v in dep:
            if v != a and v not in cand:
                cand.append(v)
        return cand

    def optimise_route(self, r: int, k: int) -> bool:
        """2-opt and Or-opt inside route r until neither helps; True if the route changed."""
        changed = False
        while self.budget > 0:
            a = self._two_opt(r, k)
            b = self._or_opt(r, k)
            changed = changed or a or b
            if not (a or b):
                break
        if changed:
            self._index(r)
        return changed

    def _two_opt(self, r: int, k: int) -> bool:
        route = self.routes[r]
        m = len(route)
        if m < 4:
            return False
        pos = {v: i for i, v in enumerate(route)}
        cands = {v: self._candidates(r, v, k) for v in route}
        queue = deque(route)
        queued = set(route)
        improved = False
        d = self.d
        while queue and self.budget > 0:
            a = queue.popleft()
            queued.discard(a)
            i = pos[a]
            done = False
            for direction in (1, -1):
                b = route[(i + direction) % m]
                dab = d(a, b)
                for c in cands[a]:
                    self.budget -= 1
                    dac = d(a, c)
                    if dac >= dab:
                        break
                    j = pos[c]
                    e = route[(j + direction) % m]
                    if c == b or e == a:
                        continue
                    delta = dac + d(b, e) - dab - d(c, e)
                    if delta < -EPS:
                        if direction == 1:
                            self._reverse(route, pos, (i + 1) % m, j)
                        else:
                            self._reverse(route, pos, j, (i - 1) % m)
                        for v in (a, b, c, e):
                            if v not in queued:
                                queue.append(v)
                                queued.add(v)
                        improved = done = True
                        break
                if done:
                    break
        return improved

    @staticmethod
    def _reverse(route: list[int], pos: dict[int, int], s: int, e: int) -> None:
        """Reverse the cyclic stretch s..e (inclusive), or its complement when that is shorter."""
        m = len(route)
        length = (e - s) % m + 1
        if 2 * length > m:
            s, e = (e + 1) % m, (s - 1) % m
            length = m - length
        for _ in range(length // 2):
            route[s], route[e] = route[e], route[s]
            pos[route[s]] = s
            pos[route[e]] = e
            s = (s + 1) % m
            e = (e - 1) % m

    def _or_opt(self, r: int, k: int) -> bool:
        route = self.routes[r]
        improved = False
        d = self.d
        for seg_len in (1, 2, 3):
            i = 0
            while i < len(route) and self.budget > 0:
                m = len(route)
                if m < seg_len + 3:
                    break
                seg = [route[(i + t) % m] for t in range(seg_len)]
                if any(v >= self.n for v in seg):
                    i += 1
                    continue
                p, q = route[(i - 1) % m], route[(i + seg_len) % m]
                s0, s1 = seg[0], seg[-1]
                gain = d(p, s0) + d(s1, q) - d(p, q)
                if gain <= EPS:
                    i += 1
                    continue
                best: tuple[float, int, int, bool] | None = None
                pos = {v: t for t, v in enumerate(route)}
                seen: set[int] = set()
                for end in (s0, s1):
                    for c in self._candidates(r, end, k):
                        self.budget -= 1
                        if c in seg:
                            continue
                        for c2 in (c, route[(pos[c] - 1) % m]):
                            if c2 in seen or c2 in seg or c2 == p:
                                continue
                            seen.add(c2)
                            e = route[(pos[c2] + 1) % m]
                            if e in seg:
                                continue
                            base = d(c2, e)
                            fwd = d(c2, s0) + d(s1, e) - base
                            rev = d(c2, s1) + d(s0, e) - base
                            cost, flip = (fwd, False) if fwd <= rev else (rev, True)
                            if cost < gain - EPS and (best is None or cost < best[0]):
                                best = (cost, c2, 0, flip)
                if best is None:
                    i += 1
                    continue
                _, c2, _, flip = best
                rest = [v for v in route if v not in seg]
                at = rest.index(c2) + 1
                piece = seg[::-1] if flip else seg
                route[:] = rest[:at] + piece + rest[at:]
                improved = True
                i = 0 if i >= len(route) else i
        return improved

    # --- inter-route search: relocate (eqs. 4-6) and swap -----------------------------------
    def balance(self, active: Iterable[int], touched: set[int]) -> int:
        """Relocate and swap sensors between nearby paths while the cost falls; returns moves made.

        Starts from the `active` sensors only (don't-look bits), so paths far from a change
        stay as they are unless a move reaches them. Routes that change are added to `touched`.
        """
        queue = deque(sorted(set(active)))
        queued = set(queue)
        moves = 0
        d = self.d
        while queue and self.budget > 0:
            j = queue.popleft()
            queued.discard(j)
            if j >= self.n:
                continue
            p = self.route_of[j]
            rp = self.routes[p]
            mp = len(rp)
            ij = rp[(self.pos[j] - 1) % mp]
            kj = rp[(self.pos[j] + 1) % mp]
            dp = self.lengths[p]
            dp_out = 0.0 if mp == 1 or mp == 2 else dp - (d(ij, j) + d(j, kj) - d(ij, kj))
            best: tuple[tuple[float, float], int, int, int] | None = None  # score, kind, m, at
            for m_ in self.nbrs[j]:
                q = self.route_of[m_]
                if q == p or q < 0:
                    continue
                self.budget -= 1
                rq = self.routes[q]
                mq = len(rq)
                dq = self.lengths[q]
                pm = self.pos[m_]
                # Relocate j next to m (eqs. 4-6): between pred(m)-m and m-succ(m).
                for at, (u, w) in ((pm, (rq[(pm - 1) % mq], m_)), (pm + 1, (m_, rq[(pm + 1) % mq]))):
                    dq2 = 2.0 * d(m_, j) if mq == 1 else dq + d(u, j) + d(j, w) - d(u, w)
                    score = self.better(dp, dp_out, dq, dq2)
                    if score is not None and (best is None or score < best[0]):
                        best = (score, 0, m_, at)
                # Swap j and m in place.
                if mp > 1 and mq > 1 and m_ < self.n:
                    um, wm = rq[(pm - 1) % mq], rq[(pm + 1) % mq]
                    if mp == 2:
                        dp2 = 2.0 * d(ij, m_)
                    else:
                        dp2 = dp - d(ij, j) - d(j, kj) + d(ij, m_) + d(m_, kj)
                    if mq == 2:
                        dq2 = 2.0 * d(um, j)
                    else:
                        dq2 = dq - d(um, m_) - d(m_, wm) + d(um, j) + d(j, wm)
                    score = self.better(dp, dp2, dq, dq2)
                    if score is not None and (best is None or score < best[0]):
                        best = (score, 1, m_, pm)
            if best is None:
                continue
            _, kind, m_, at = best
            q = self.route_of[m_]
            wake = [j, ij, kj, m_, *self.nbrs[j][:4], *self.nbrs[m_][:4]]
            if kind == 0:
                del rp[self.pos[j]]
                self.routes[q].insert(at, j)
            else:
                rq = self.routes[q]
                rp[self.pos[j]], rq[self.pos[m_]] = m_, j
                wake += [rq[(at - 1) % len(rq)], rq[(at + 1) % len(rq)]]
            self._index(p)
            self._index(q)
            touched.update((p, q))
            moves += 1
            for v in wake:
                if v < self.n and v not in queued:
                    queue.append(v)
                    queued.add(v)
        return moves

    def insert_cheapest(self, j: int, r: int) -> None:
        """Insert sensor j into route r at the position of least added length (eq. 3)."""
        route = self.routes[r]
        m = len(route)
        if m <= 1:
            route.append(j)
        else:
            d = self.d
            best_at, best_cost = 0, math.inf
            for t in range(m):
                u, w = route[t - 1], route[t]
                c = d(u, j) + d(j, w) - d(u, w)
                if c < best_cost - EPS:
                    best_at, best_cost = t, c
            route.insert(best_at, j)
        self._index(r)

    def remove(self, j: int) -> None:
        """Take sensor j off its route."""
        r = self.route_of[j]
        del self.routes[r][self.pos[j]]
        self.route_of[j] = -1
        self.pos[j] = -1
        self._index(r)
