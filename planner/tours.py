"""Mutable closed tours over indexed points with the local search moves (pure, deterministic).

Routes are Python lists of node indices. Sensor nodes are 0..n-1; with a depot every route also
holds its own depot node (n + route index) that never leaves it. Every decision compares floats
computed the same way in every process (IEEE elementwise arithmetic and math.hypot, no BLAS
reductions) with a strict tolerance, so byte-identical inputs give byte-identical tours.
"""

from __future__ import annotations

import itertools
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
        self.changed: set[int] = set()  # routes re-indexed since the caller last cleared it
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

    def _index(self, r: int, length: float | None = None) -> None:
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
        if self.minmax:
            return max(self.lengths, default=0.0)
        return math.fsum(length**self.a for length in self.lengths)

    # --- intra-route search: 2-opt and Or-opt ------------------------------------------------
    def _candidates(self, r: int, a: int, k: int) -> list[int]:
        """Nodes of route r near node a, nearest first: the whole route when it is small."""
        route = self.routes[r]
        xs, ys, hyp = self.xs, self.ys, math.hypot
        ax, ay = xs[a], ys[a]
        if len(route) <= k + 1:
            return sorted((v for v in route if v != a),
                          key=lambda v: (hyp(ax - xs[v], ay - ys[v]), v))
        route_of = self.route_of
        cand = [v for v in self.nbrs[a] if route_of[v] == r] if a < self.n else []
        if len(cand) < 3:
            cand = sorted((v for v in route if v != a),
                          key=lambda v: (hyp(ax - xs[v], ay - ys[v]), v))[:k]
        elif self.n < len(xs):
            dep = self.n + r
            if dep != a and dep not in cand:
                cand.append(dep)  # the depot: not in the sensors' neighbour lists
        return cand

    def optimise_route(self, r: int, k: int, seeds: set[int] | None = None) -> bool:
        """2-opt and Or-opt inside route r from the `seeds` (all nodes if None) with don't-look
        bits, until no move helps; True if the route changed."""
        route = self.routes[r]
        m = len(route)
        if m < 4:
            return False
        order = route if seeds is None else [v for v in route if v in seeds]
        if not order:
            return False
        cands: dict[int, list[int]] = {}
        pos = {v: i for i, v in enumerate(route)}
        queue = deque(order)
        queued = set(order)
        changed = False
        while queue and self.budget > 0:
            a = queue.popleft()
            queued.discard(a)
            if a not in cands:
                cands[a] = self._candidates(r, a, k)
            woken = self._two_opt_at(route, pos, a, cands[a])
            if woken is None:
                woken = self._or_opt_at(route, pos, a, r, k, cands)
            if woken is None:
                continue
            changed = True
            for v in woken:
                if v not in queued:
                    queue.append(v)
                    queued.add(v)
        if changed:
            self._index(r)
        return changed

    def _two_opt_at(self, route: list[int], pos: dict[int, int], a: int, cand: list[int]
                    ) -> list[int] | None:
        m = len(route)
        xs, ys, hyp = self.xs, self.ys, math.hypot
        ax, ay = xs[a], ys[a]
        i = pos[a]
        evals = 0
        for direction in (1, -1):
            b = route[(i + direction) % m]
            bx, by = xs[b], ys[b]
            dab = hyp(ax - bx, ay - by)
            for c in cand:
                evals += 1
                dac = hyp(ax - xs[c], ay - ys[c])
                if dac >= dab:
                    break
                j = pos[c]
                e = route[(j + direction) % m]
                if c == b or e == a:
                    continue
                ex, ey = xs[e], ys[e]
                delta = dac + hyp(bx - ex, by - ey) - dab - hyp(xs[c] - ex, ys[c] - ey)
                if delta < -EPS:
                    if direction == 1:
                        self._reverse(route, pos, (i + 1) % m, j)
                    else:
                        self._reverse(route, pos, j, (i - 1) % m)
                    self.budget -= evals
                    return [a, b, c, e]
        self.budget -= evals
        return None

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

    def _or_opt_at(self, route: list[int], pos: dict[int, int], a: int, r: int, k: int,
                   cands: dict[int, list[int]]) -> list[int] | None:
        """Move the stretch of 1-3 nodes starting at a (either way round) next to a near node."""
        xs, ys, hyp, n = self.xs, self.ys, math.hypot, self.n
        m = len(route)
        if a >= n:
            return None
        i = pos[a]
        evals = 0
        for seg_len in (1, 2, 3):
            if m < seg_len + 3:
                break
            seg = [route[(i + t) % m] for t in range(seg_len)]
            if seg[-1] >= n:
                break
            s0, s1 = seg[0], seg[-1]
            p, q = route[(i - 1) % m], route[(i + seg_len) % m]
            gain = (hyp(xs[p] - xs[s0], ys[p] - ys[s0]) + hyp(xs[s1] - xs[q], ys[s1] - ys[q])
                    - hyp(xs[p] - xs[q], ys[p] - ys[q]))
            if gain <= EPS:
                continue
            best_cost, best_c, best_flip = gain - EPS, -1, False
            for end in (s0, s1) if seg_len > 1 else (s0,):
                if end not in cands:
                    cands[end] = self._candidates(r, end, k)
                ex0, ey0 = xs[end], ys[end]
                for c in cands[end]:
                    evals += 1
                    if c in seg:
                        continue
                    if hyp(xs[c] - ex0, ys[c] - ey0) >= gain:
                        break  # the gain criterion: a new edge must be shorter than the gain
                    pc = pos[c]
                    for c2 in (c, route[(pc - 1) % m]):
                        if c2 == p or c2 in seg:
                            continue
                        e = route[(pos[c2] + 1) % m]
                        if e in seg:
                            continue
                        cx, cy, ex, ey = xs[c2], ys[c2], xs[e], ys[e]
                        base = hyp(cx - ex, cy - ey)
                        fwd = hyp(cx - xs[s0], cy - ys[s0]) + hyp(xs[s1] - ex, ys[s1] - ey) - base
                        rev = hyp(cx - xs[s1], cy - ys[s1]) + hyp(xs[s0] - ex, ys[s0] - ey) - base
                        if fwd < best_cost:
                            best_cost, best_c, best_flip = fwd, c2, False
                        if rev < best_cost:
                            best_cost, best_c, best_flip = rev, c2, True
            if best_c < 0:
                continue
            segset = set(seg)
            rest = [v for v in route if v not in segset]
            at = rest.index(best_c) + 1
            e = rest[at % len(rest)]
            piece = seg[::-1] if best_flip else seg
            route[:] = rest[:at] + piece + rest[at:]
            pos.clear()
            pos.update((v, t) for t, v in enumerate(route))
            self.budget -= evals
            return [p, q, s0, s1, best_c, e, a]
        self.budget -= evals
        return None

    # --- inter-route search: relocate (eqs. 4-6) and swap -----------------------------------
    def balance(self, active: Iterable[int], touched: set[int], woken: set[int]) -> int:
        """Relocate and swap sensors between nearby paths while the cost falls; returns moves made.

        Starts from the `active` sensors only (don't-look bits), so paths far from a change
        stay as they are unless a move reaches them. Routes that change are added to `touched`,
        the nodes around each move to `woken`.
        """
        queue = deque(sorted(set(active)))
        queued = set(queue)
        moves = 0
        xs, ys, hyp, n, a = self.xs, self.ys, math.hypot, self.n, self.a
        route_of, pos, routes, lengths = self.route_of, self.pos, self.routes, self.lengths
        minmax = self.minmax
        evals = 0
        while queue and self.budget > evals:
            j = queue.popleft()
            queued.discard(j)
            if j >= n:
                continue
            p = route_of[j]
            rp = routes[p]
            mp = len(rp)
            jx, jy = xs[j], ys[j]
            ij = rp[(pos[j] - 1) % mp]
            kj = rp[(pos[j] + 1) % mp]
            dij = hyp(xs[ij] - jx, ys[ij] - jy)
            djk = hyp(xs[kj] - jx, ys[kj] - jy)
            dp = lengths[p]
            dp_out = 0.0 if mp <= 2 else dp - (dij + djk - hyp(xs[ij] - xs[kj], ys[ij] - ys[kj]))
            dpa = dp**a
            # Best move so far: score (lexicographic, lower is better), kind, m, at, new lengths.
            b1, b2 = 0.0, 0.0
            found = False
            bkind = bm = bat = 0
            bdp = bdq = 0.0
            for m_ in self.nbrs[j]:
                q = route_of[m_]
                if q == p or q < 0:
                    continue
                evals += 1
                rq = routes[q]
                mq = len(rq)
                dq = lengths[q]
                pm = pos[m_]
                mx, my = xs[m_], ys[m_]
                djm = hyp(jx - mx, jy - my)
                options: tuple[tuple[int, int, float, float], ...]
                if mq == 1:
                    options = ((0, pm + 1, dp_out, 2.0 * djm),)
                else:
                    u = rq[(pm - 1) % mq]
                    w = rq[(pm + 1) % mq]
                    ux, uy, wx, wy = xs[u], ys[u], xs[w], ys[w]
                    dum = hyp(ux - mx, uy - my)
                    dmw = hyp(wx - mx, wy - my)
                    duj = hyp(ux - jx, uy - jy)
                    djw = hyp(wx - jx, wy - jy)
                    # Relocate j next to m (eqs. 4-6): between pred(m)-m and m-succ(m).
                    reloc1 = (0, pm, dp_out, dq + duj + djm - dum)
                    reloc2 = (0, pm + 1, dp_out, dq + djm + djw - dmw)
                    if mp > 1 and m_ < n:
                        # Swap j and m in place.
                        if mp == 2:
                            dp2 = 2.0 * hyp(xs[ij] - mx, ys[ij] - my)
                        else:
                            dp2 = (dp - dij - djk + hyp(xs[ij] - mx, ys[ij] - my)
                                   + hyp(xs[kj] - mx, ys[kj] - my))
                        dq2 = 2.0 * duj if mq == 2 else dq - dum - dmw + duj + djw
                        options = (reloc1, reloc2, (1, pm, dp2, dq2))
                    else:
                        options = (reloc1, reloc2)
                for kind, at, np_, nq in options:
                    if minmax:
                        s1 = max(np_, nq) - max(dp, dq)
                        s2 = (np_ + nq) - (dp + dq)
                        if not (s1 < -EPS or (s1 <= 0.0 and s2 < -EPS)):
                            continue
                    else:
                        dqa = dq**a
                        s1 = (np_**a + nq**a) - (dpa + dqa)
                        s2 = 0.0
                        if not s1 < -REL * (dpa + dqa):
                            continue
                    if not found or s1 < b1 or (s1 == b1 and s2 < b2):
                        found = True
                        b1, b2, bkind, bm, bat, bdp, bdq = s1, s2, kind, m_, at, np_, nq
            if not found:
                continue
            m_ = bm
            q = route_of[m_]
            wake = [j, ij, kj, m_, *self.nbrs[j][:4], *self.nbrs[m_][:4]]
            if bkind == 0:
                del rp[pos[j]]
                routes[q].insert(bat, j)
            else:
                rq = routes[q]
                rp[pos[j]], rq[pos[m_]] = m_, j
                wake += [rq[(bat - 1) % len(rq)], rq[(bat + 1) % len(rq)]]
            self._index(p, bdp)
            self._index(q, bdq)
            touched.update((p, q))
            woken.update(wake)
            moves += 1
            for v in wake:
                if v < n and v not in queued:
                    queue.append(v)
                    queued.add(v)
        self.budget -= evals
        return moves

    # --- inter-route 2-opt* (depot paths only) ------------------------------------------------
    def _depot_order(self, r: int) -> tuple[list[int], list[float]]:
        """Route r from its depot round to the depot again, with cumulative lengths."""
        route = self.routes[r]
        at = self.pos[self.n + r]
        seq = route[at:] + route[:at] + [route[at]]
        xs, ys, hyp = self.xs, self.ys, math.hypot
        cum = [0.0]
        for u, w in itertools.pairwise(seq):
            cum.append(cum[-1] + hyp(xs[u] - xs[w], ys[u] - ys[w]))
        return seq, cum

    def _gain_key(self, dp: float, dp2: float, dq: float, dq2: float) -> tuple[float, float] | None:
        """Lexicographic score of two new path lengths (lower is better), None if no gain."""
        if self.minmax:
            s1 = max(dp2, dq2) - max(dp, dq)
            s2 = (dp2 + dq2) - (dp + dq)
            return (s1, s2) if s1 < -EPS or (s1 <= 0.0 and s2 < -EPS) else None
        a = self.a
        old = dp**a + dq**a
        s = (dp2**a + dq2**a) - old
        return (s, 0.0) if s < -REL * old else None

    def two_opt_star(self, active: Iterable[int], touched: set[int], woken: set[int]) -> int:
        """Exchange the tails of two depot paths at a pair of neighbouring sensors (2-opt*),
        either keeping both directions or reversing the pieces; returns moves made."""
        if self.n >= len(self.xs):
            return 0
        xs, ys, hyp, n = self.xs, self.ys, math.hypot, self.n
        cache: dict[int, tuple[list[int], list[float]]] = {}
        queue = deque(sorted(set(active)))
        queued = set(queue)
        moves = evals = 0
        while queue and self.budget > evals:
            a = queue.popleft()
            queued.discard(a)
            if a >= n:
                continue
            p = self.route_of[a]
            if p not in cache:
                cache[p] = self._depot_order(p)
            sp, cp = cache[p]
            mp = len(sp) - 1
            i = (self.pos[a] - self.pos[n + p]) % len(self.routes[p])
            lp = cp[mp]
            best: tuple[tuple[float, float], int, int, int, int] | None = None
            for b in self.nbrs[a]:
                q = self.route_of[b]
                if q == p or q < 0:
                    continue
                evals += 1
                if q not in cache:
                    cache[q] = self._depot_order(q)
                sq, cq = cache[q]
                mq = len(sq) - 1
                j = (self.pos[b] - self.pos[n + q]) % len(self.routes[q])
                lq = cq[mq]
                dab = hyp(xs[a] - xs[b], ys[a] - ys[b])
                pa1, qb0, qb1 = sp[i + 1], sq[j - 1], sq[j + 1]
                # Keep directions: P[..i] + Q[j..], Q[..j-1] + P[i+1..].
                np1 = cp[i] + dab + (lq - cq[j])
                nq1 = cq[j - 1] + hyp(xs[qb0] - xs[pa1], ys[qb0] - ys[pa1]) + (lp - cp[i + 1])
                # Reverse: P[..i] + rev(Q[1..j]), rev(P[i+1..]) + Q[j+1..].
                np2 = cp[i] + dab + cq[j]
                nq2 = (lp - cp[i + 1]) + hyp(xs[pa1] - xs[qb1], ys[pa1] - ys[qb1]) + (lq - cq[j + 1])
                for variant, x, y in ((1, np1, nq1), (2, np2, nq2)):
                    key = self._gain_key(lp, x, lq, y)
                    if key is not None and (best is None or key < best[0]):
                        best = (key, variant, q, i, j)
            if best is None:
                continue
            _, variant, q, i, j = best
            sq = cache[q][0]
            dp_, dq_ = n + p, n + q
            head_p, tail_p = sp[1:i + 1], sp[i + 1:-1]
            head_q, tail_q = sq[1:j], sq[j:-1]
            if variant == 1:
                new_p = [dp_, *head_p, *tail_q]
                new_q = [dq_, *head_q, *tail_p]
            else:
                new_p = [dp_, *head_p, *reversed([*head_q, sq[j]])]
                new_q = [dq_, *reversed(tail_p), *tail_q[1:]]
            self.routes[p], self.routes[q] = new_p, new_q
            self._index(p)
            self._index(q)
            cache.pop(p, None)
            cache.pop(q, None)
            touched.update((p, q))
            wake = [a, *sp[max(0, i - 1):i + 3], *sq[max(0, j - 2):j + 2]]
            woken.update(wake)
            moves += 1
            for v in wake:
                if v < n and v not in queued:
                    queue.append(v)
                    queued.add(v)
        self.budget -= evals
        return moves

    def insert_cheapest(self, j: int, r: int) -> None:
        """Insert sensor j into route r at the position of least added length (eq. 3)."""
        route = self.routes[r]
        m = len(route)
        grow = 0.0
        if m <= 1:
            grow = 2.0 * self.d(route[0], j) if m == 1 else 0.0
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
            grow = best_cost
        self._index(r, self.lengths[r] + grow)

    def remove(self, j: int) -> None:
        """Take sensor j off its route."""
        r = self.route_of[j]
        route = self.routes[r]
        m, at = len(route), self.pos[j]
        if m <= 2:
            length = 0.0
        else:
            i, k = route[at - 1], route[(at + 1) % m]
            length = self.lengths[r] - (self.d(i, j) + self.d(j, k) - self.d(i, k))
        del route[at]
        self.route_of[j] = -1
        self.pos[j] = -1
        self._index(r, length)

    # --- ruin and recreate support ------------------------------------------------------------
    def snapshot(self) -> list[list[int]]:
        """A copy of every route (restore() brings it back)."""
        return [list(r) for r in self.routes]

    def restore(self, snap: list[list[int]], routes: Iterable[int]) -> None:
        """Bring `routes` back to a snapshot (all routes that changed since it was taken)."""
        for r in sorted(set(routes)):
            self.routes[r] = list(snap[r])
            self._index(r)

    def key(self) -> tuple[float, float]:
        """The objective, lower is better: (cost, 0), or (longest, total) under min-max."""
        if self.minmax:
            return (max(self.lengths, default=0.0), math.fsum(self.lengths))
        return (self.cost(), 0.0)

    def best_insert(self, j: int) -> int:
        """Insert an unrouted sensor j where the objective grows least; returns its route."""
        d = self.d
        top = max(self.lengths, default=0.0)
        best: tuple[tuple[float, float], int, int] | None = None

        def consider(r: int, at: int, grow: float) -> None:
            nonlocal best
            new = self.lengths[r] + grow
            if self.minmax:
                k = (max(0.0, new - top), grow)
            else:
                k = (new**self.a - self.lengths[r] ** self.a, grow)
            if best is None or k < best[0]:
                best = (k, r, at)

        def edges_at(r: int, p: int) -> None:
            route = self.routes[r]
            m = len(route)
            if m == 1:
                consider(r, 1, 2.0 * d(route[0], j))
                return
            u, w = route[(p - 1) % m], route[p]
            consider(r, p, d(u, j) + d(j, w) - d(u, w))
            u, w = route[p], route[(p + 1) % m]
            consider(r, p + 1, d(u, j) + d(j, w) - d(u, w))

        for m_ in self.nbrs[j]:
            if self.route_of[m_] >= 0:
                edges_at(self.route_of[m_], self.pos[m_])
        for r, route in enumerate(self.routes):
            if not route:
                consider(r, 0, 0.0)
            elif self.n < len(self.xs):
                edges_at(r, self.pos[self.n + r])
        if best is None:
            for r, route in enumerate(self.routes):
                for p in range(len(route)):
                    edges_at(r, p)
        assert best is not None
        (_, grow), r, at = best
        self.routes[r].insert(at, j)
        self._index(r, self.lengths[r] + grow)
        return r
