"""Search between paths: relocate (the paper's eqs. 4-6), swap, and 2-opt* for depot paths."""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Iterable

from planner.model import hyp as _hyp
from planner.routes import EPS, REL, TourState


def _requeue(queue: deque[int], queued: set[int], wake: list[int], n: int) -> None:
    """Queue the sensors of `wake` that are not queued yet, in order (depot nodes never)."""
    for v in wake:
        if v < n and v not in queued:
            queue.append(v)
            queued.add(v)


class InterSearch(TourState):
    """Moves that change which UAV serves a sensor, tested only against nearby sensors."""

    def balance(self, active: Iterable[int], touched: set[int], woken: set[int]) -> int:
        """Relocate and swap sensors between nearby paths while the cost falls; returns moves made.

        Starts from the `active` sensors only (don't-look bits), so paths far from a change
        stay as they are unless a move reaches them. Routes that change are added to `touched`,
        the nodes around each move to `woken`.
        """
        queue = deque(sorted(set(active)))
        queued = set(queue)
        moves = 0
        # Distances are spelled out inline as sqrt(ex * ex + ey * ey): planner.model.hyp's bits,
        # without a Python call in the hottest loop of the planner.
        xs, ys, hyp, n, pw, sqrt = self.xs, self.ys, _hyp, self.n, self.pw, math.sqrt
        route_of, pos, routes, lengths = self.route_of, self.pos, self.routes, self.lengths
        minmax = self.minmax
        # A depot path with no sensors is in no sensor's neighbour list: its depot node is
        # offered to every sensor, or an idle UAV would stay idle (a depot on a sensor, say).
        spare = [n + r for r, route in enumerate(routes) if n + r < len(xs) and len(route) == 1]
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
            dpa = pw(dp)
            # Best move so far: score (lexicographic, lower is better), kind, m, at, new lengths.
            b1, b2 = 0.0, 0.0
            found = False
            bkind = bm = bat = 0
            bdp = bdq = 0.0
            for m_ in (self.nbrs[j] + spare) if spare else self.nbrs[j]:
                q = route_of[m_]
                if q == p or q < 0:
                    continue
                evals += 1
                rq = routes[q]
                mq = len(rq)
                dq = lengths[q]
                pm = pos[m_]
                mx, my = xs[m_], ys[m_]
                ex, ey = jx - mx, jy - my
                djm = sqrt(ex * ex + ey * ey)
                options: tuple[tuple[int, int, float, float], ...]
                if mq == 1:
                    options = ((0, pm + 1, dp_out, 2.0 * djm),)
                else:
                    u = rq[(pm - 1) % mq]
                    w = rq[(pm + 1) % mq]
                    ux, uy, wx, wy = xs[u], ys[u], xs[w], ys[w]
                    ex, ey = ux - mx, uy - my
                    dum = sqrt(ex * ex + ey * ey)
                    ex, ey = wx - mx, wy - my
                    dmw = sqrt(ex * ex + ey * ey)
                    ex, ey = ux - jx, uy - jy
                    duj = sqrt(ex * ex + ey * ey)
                    ex, ey = wx - jx, wy - jy
                    djw = sqrt(ex * ex + ey * ey)
                    # Relocate j next to m (eqs. 4-6): between pred(m)-m and m-succ(m).
                    reloc1 = (0, pm, dp_out, dq + duj + djm - dum)
                    reloc2 = (0, pm + 1, dp_out, dq + djm + djw - dmw)
                    if mp > 1 and m_ < n:
                        # Swap j and m in place.
                        ex, ey = xs[ij] - mx, ys[ij] - my
                        if mp == 2:
                            dp2 = 2.0 * sqrt(ex * ex + ey * ey)
                        else:
                            fx, fy = xs[kj] - mx, ys[kj] - my
                            dp2 = (dp - dij - djk + sqrt(ex * ex + ey * ey)
                                   + sqrt(fx * fx + fy * fy))
                        dq2 = 2.0 * duj if mq == 2 else dq - dum - dmw + duj + djw
                        options = (reloc1, reloc2, (1, pm, dp2, dq2))
                    else:
                        options = (reloc1, reloc2)
                for kind, at, np_, nq in options:
                    if minmax:
                        # max() spelled out: this is the hottest line of min-max search.
                        s1 = (np_ if np_ > nq else nq) - (dp if dp > dq else dq)
                        s2 = (np_ + nq) - (dp + dq)
                        if not (s1 < -EPS or (s1 <= 0.0 and s2 < -EPS)):
                            continue
                    else:
                        dqa = pw(dq)
                        s1 = (pw(np_) + pw(nq)) - (dpa + dqa)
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
            wake = [j, ij, kj, m_, *self.nbrs[j][:4], *(self.nbrs[m_][:4] if m_ < n else ())]
            if bkind == 0:
                del rp[pos[j]]
                routes[q].insert(bat, j)
            else:
                rq = routes[q]
                rp[pos[j]], rq[pos[m_]] = m_, j
                wake += [rq[(bat - 1) % len(rq)], rq[(bat + 1) % len(rq)]]
            self.reindex(p, bdp)
            self.reindex(q, bdq)
            touched.update((p, q))
            woken.update(wake)
            moves += 1
            _requeue(queue, queued, wake, n)
        self.budget -= evals
        return moves

    # --- inter-route 2-opt* (depot paths only) ------------------------------------------------
    def _depot_order(self, r: int) -> tuple[list[int], list[float]]:
        """Route r from its depot round to the depot again, with cumulative lengths."""
        route = self.routes[r]
        at = self.pos[self.n + r]
        seq = route[at:] + route[:at] + [route[at]]
        xs, ys, hyp = self.xs, self.ys, _hyp
        cum = [0.0]
        for u, w in itertools.pairwise(seq):
            cum.append(cum[-1] + hyp(xs[u] - xs[w], ys[u] - ys[w]))
        return seq, cum

    def _gain_key(self, dp: float, dp2: float, dq: float, dq2: float) -> tuple[float, float] | None:
        """Lexicographic score of two new path lengths (lower is better), None if no gain."""
        if self.minmax:
            s1 = (dp2 if dp2 > dq2 else dq2) - (dp if dp > dq else dq)
            s2 = (dp2 + dq2) - (dp + dq)
            return (s1, s2) if s1 < -EPS or (s1 <= 0.0 and s2 < -EPS) else None
        pw = self.pw
        old = pw(dp) + pw(dq)
        s = (pw(dp2) + pw(dq2)) - old
        return (s, 0.0) if s < -REL * old else None

    def two_opt_star(self, active: Iterable[int], touched: set[int], woken: set[int]) -> int:
        """Exchange the tails of two depot paths at a pair of neighbouring sensors (2-opt*),
        either keeping both directions or reversing the pieces; returns moves made."""
        if self.n >= len(self.xs):
            return 0
        xs, ys, hyp, n = self.xs, self.ys, _hyp, self.n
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
            self.reindex(p)
            self.reindex(q)
            cache.pop(p, None)
            cache.pop(q, None)
            touched.update((p, q))
            wake = [a, *sp[max(0, i - 1):i + 3], *sq[max(0, j - 2):j + 2]]
            woken.update(wake)
            moves += 1
            _requeue(queue, queued, wake, n)
        self.budget -= evals
        return moves

