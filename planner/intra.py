"""Search inside one closed path: 2-opt, Or-opt and segment 3-opt with neighbour lists and
don't-look bits."""

from __future__ import annotations

import math
from collections import deque

from planner.model import hyp as _hyp
from planner.routes import EPS, TourState


class IntraSearch(TourState):
    """2-opt and Or-opt moves inside a route (no path crosses itself at a 2-opt optimum)."""

    def _candidates(self, r: int, a: int, k: int) -> list[int]:
        """Nodes of route r near node a, nearest first: the whole route when it is small."""
        route = self.routes[r]
        xs, ys, hyp = self.xs, self.ys, _hyp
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
        cdist: dict[int, list[float]] = {}  # distances to cands, for the 3-opt's gain tests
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
                woken = self._three_opt_at(route, pos, a, r, k, cands, cdist)
            if woken is None:
                continue
            changed = True
            for v in woken:
                if v not in queued:
                    queue.append(v)
                    queued.add(v)
        if changed:
            self.reindex(r)
        return changed

    def _two_opt_at(self, route: list[int], pos: dict[int, int], a: int, cand: list[int]
                    ) -> list[int] | None:
        m = len(route)
        xs, ys, hyp, sqrt = self.xs, self.ys, _hyp, math.sqrt
        ax, ay = xs[a], ys[a]
        i = pos[a]
        evals = 0
        for direction in (1, -1):
            b = route[(i + direction) % m]
            bx, by = xs[b], ys[b]
            dab = hyp(ax - bx, ay - by)
            for c in cand:
                evals += 1
                cx, cy = xs[c], ys[c]
                fx, fy = ax - cx, ay - cy
                dac = sqrt(fx * fx + fy * fy)  # _hyp inline, as below
                if dac >= dab:
                    break
                j = pos[c]
                e = route[(j + direction) % m]
                if c == b or e == a:
                    continue
                ex, ey = xs[e], ys[e]
                fx, fy, gx, gy = bx - ex, by - ey, cx - ex, cy - ey
                delta = dac + sqrt(fx * fx + fy * fy) - dab - sqrt(gx * gx + gy * gy)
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
        xs, ys, hyp, n, sqrt = self.xs, self.ys, _hyp, self.n, math.sqrt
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
            x0, y0, x1, y1 = xs[s0], ys[s0], xs[s1], ys[s1]
            best_cost, best_c, best_flip = gain - EPS, -1, False
            for end in (s0, s1) if seg_len > 1 else (s0,):
                if end not in cands:
                    cands[end] = self._candidates(r, end, k)
                ex0, ey0 = xs[end], ys[end]
                for c in cands[end]:
                    evals += 1
                    if c in seg:
                        continue
                    fx, fy = xs[c] - ex0, ys[c] - ey0
                    if sqrt(fx * fx + fy * fy) >= gain:
                        break  # the gain criterion: a new edge must be shorter than the gain
                    pc = pos[c]
                    for c2 in (c, route[(pc - 1) % m]):
                        if c2 == p or c2 in seg:
                            continue
                        e = route[(pos[c2] + 1) % m]
                        if e in seg:
                            continue
                        cx, cy, ex, ey = xs[c2], ys[c2], xs[e], ys[e]
                        # _hyp inline: the hottest loop of Or-opt.
                        fx, fy = cx - ex, cy - ey
                        base = sqrt(fx * fx + fy * fy)
                        fx, fy, gx, gy = cx - x0, cy - y0, x1 - ex, y1 - ey
                        fwd = sqrt(fx * fx + fy * fy) + sqrt(gx * gx + gy * gy) - base
                        fx, fy, gx, gy = cx - x1, cy - y1, x0 - ex, y0 - ey
                        rev = sqrt(fx * fx + fy * fy) + sqrt(gx * gx + gy * gy) - base
                        if fwd < best_cost:
                            best_cost, best_c, best_flip = fwd, c2, False
                        if rev < best_cost:
                            best_cost, best_c, best_flip = rev, c2, True
            if best_c < 0:
                continue
            piece = seg[::-1] if best_flip else seg
            e = route[(pos[best_c] + 1) % m]
            if i + seg_len <= m:
                # No wrap-around: cut and paste, renumbering only the stretch in between.
                del route[i:i + seg_len]
                at = pos[best_c] + 1
                if at > i:
                    at -= seg_len
                route[at:at] = piece
                for t in range(min(i, at), max(at, i) + seg_len):
                    pos[route[t]] = t
            else:
                segset = set(seg)
                rest = [v for v in route if v not in segset]
                at = rest.index(best_c) + 1
                route[:] = rest[:at] + piece + rest[at:]
                pos.clear()
                pos.update((v, t) for t, v in enumerate(route))
            self.budget -= evals
            return [p, q, s0, s1, best_c, e, a]
        self.budget -= evals
        return None

    def _near(self, r: int, v: int, k: int, cands: dict[int, list[int]],
              cdist: dict[int, list[float]]) -> tuple[list[int], list[float]]:
        """v's candidates on route r and their distances to v (cached for one optimise_route)."""
        ds = cdist.get(v)
        if ds is None:
            if v not in cands:
                cands[v] = self._candidates(r, v, k)
            xs, ys, sqrt = self.xs, self.ys, math.sqrt
            vx, vy = xs[v], ys[v]
            ds = []
            for c in cands[v]:
                ex, ey = xs[c] - vx, ys[c] - vy
                ds.append(sqrt(ex * ex + ey * ey))  # _hyp inline
            cdist[v] = ds
        return cands[v], ds

    def _three_opt_at(self, route: list[int], pos: dict[int, int], a: int, r: int, k: int,
                      cands: dict[int, list[int]], cdist: dict[int, list[float]]
                      ) -> list[int] | None:
        """A pure 3-opt move that cuts (a, succ a): with the route read as a [b..c] [d..e] f..,
        reconnect as [d..e] [b..c], [d..e] [c..b], [e..d] [b..c] or [c..b] [e..d] (segments of
        any length, so it reaches what Or-opt's strings of 1-3 cannot); first improvement, each
        new edge shorter than the gain so far (the Lin-Kernighan criterion)."""
        m = len(route)
        if m < 6:
            return None
        xs, ys, sqrt = self.xs, self.ys, math.sqrt
        pb = (pos[a] + 1) % m
        b = route[pb]
        ex, ey = xs[a] - xs[b], ys[a] - ys[b]
        dab = sqrt(ex * ex + ey * ey)  # _hyp inline, as below
        near_a, dist_a = self._near(r, a, k, cands, cdist)
        if not dist_a or dist_a[0] >= dab:
            return None  # a's nearest candidate is no closer than b: no first edge gains
        evals = 0
        move: tuple[int, int, int, int] | None = None  # case, rel(c), rel(e), and one more node
        for x, dax in zip(near_a, dist_a, strict=True):
            if dax >= dab:
                break
            g1 = dab - dax
            rx = (pos[x] - pb) % m
            if not 1 <= rx <= m - 2:
                continue
            # x as d (cases 1, 2: c = pred(x)) or as c (case 4: d = succ(x)); then e from the
            # first node after the cut to pred(a), f = succ(e): the new edge at y is (y, e), the
            # closing one (other, f). Each: case, y, other, first rel(e), rel(c), gain so far.
            c = route[(pos[x] - 1) % m]
            ex, ey = xs[c] - xs[x], ys[c] - ys[x]
            gain2 = g1 + sqrt(ex * ex + ey * ey)
            options = [(1, b, c, rx, rx - 1, gain2), (2, c, b, rx, rx - 1, gain2)]
            if rx <= m - 3:
                d = route[(pos[x] + 1) % m]
                ex, ey = xs[d] - xs[x], ys[d] - ys[x]
                options.append((4, b, d, rx + 1, rx, g1 + sqrt(ex * ex + ey * ey)))
            for case, y, other, lo, rc, gain2 in options:
                near_y, dist_y = self._near(r, y, k, cands, cdist)
                ox, oy = xs[other], ys[other]
                for e, dye in zip(near_y, dist_y, strict=True):
                    evals += 1
                    if dye >= gain2:
                        break
                    re = (pos[e] - pb) % m
                    if not lo <= re <= m - 2:
                        continue
                    f = route[(pos[e] + 1) % m]
                    fx, fy = xs[f], ys[f]
                    ex, ey, gx, gy = xs[e] - fx, ys[e] - fy, ox - fx, oy - fy
                    if gain2 - dye + sqrt(ex * ex + ey * ey) - sqrt(gx * gx + gy * gy) > EPS:
                        move = (case, rc, re, f)
                        break
                if move:
                    break
            if move:
                break
            # x as e (case 3): f = succ(x); d between succ(b) and e; new edges (d, b) and (c, f).
            f = route[(pos[x] + 1) % m]
            fx, fy = xs[f], ys[f]
            ex, ey = xs[x] - fx, ys[x] - fy
            gain2 = g1 + sqrt(ex * ex + ey * ey)
            near_b, dist_b = self._near(r, b, k, cands, cdist)
            for d, ddb in zip(near_b, dist_b, strict=True):
                evals += 1
                if ddb >= gain2:
                    break
                rd = (pos[d] - pb) % m
                if not 1 <= rd <= rx:
                    continue
                c = route[(pos[d] - 1) % m]
                cx, cy = xs[c], ys[c]
                ex, ey, gx, gy = cx - xs[d], cy - ys[d], cx - fx, cy - fy
                if gain2 - ddb + sqrt(ex * ex + ey * ey) - sqrt(gx * gx + gy * gy) > EPS:
                    move = (3, rd - 1, rx, f)
                    break
            if move:
                break
        self.budget -= evals
        if move is None:
            return None
        case, rc, re, f = move
        rot = route[pb:] + route[:pb]  # b first, a last
        s1, s2, s3 = rot[:rc + 1], rot[rc + 1:re + 1], rot[re + 1:]
        if case == 1:
            new = s2 + s1
        elif case == 2:
            new = s2 + s1[::-1]
        elif case == 3:
            new = s2[::-1] + s1
        else:
            new = s1[::-1] + s2[::-1]
        woken = [a, b, s1[-1], s2[0], s2[-1], f]
        route[:] = new + s3
        pos.clear()
        pos.update((v, t) for t, v in enumerate(route))
        return woken
