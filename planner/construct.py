"""Paper 2.1: widely separated seeds, K-means subnets, convex-hull paths, cheapest insertion."""

from __future__ import annotations

import math

__all__ = ["hull_order", "insertion_path", "kmeans", "maximin_seeds", "split_subnet", "subnet_path"]

import numpy as np
from numpy.typing import NDArray

from planner.geometry import hull_order, nearest
from planner.geometry import norm as _norm
from planner.rng import Stream

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def maximin_seeds(xy: FloatArray, k: int, seed: int, max_swaps: int = 0) -> IntArray:
    """K widely separated sensor indices: start from K random ones, then (paper 2.1) replace one
    of the two closest seeds by the sensor farthest from the rest while the minimum separation grows.
    """
    n = len(xy)
    if not 1 <= k <= n:
        raise ValueError(f"Expected 1 <= k <= {n}, got {k}")
    chosen = np.array(Stream(seed).sample(n, k), dtype=np.int64)
    if k == 1:
        return chosen
    # d[i, c]: distance from every sensor to seed c, kept up to date one column per swap.
    d = _norm(xy[:, 0:1] - xy[chosen, 0], xy[:, 1:2] - xy[chosen, 1])
    swaps = max_swaps if max_swaps > 0 else 4 * k
    for _ in range(swaps):
        sep = d[chosen].copy()
        np.fill_diagonal(sep, np.inf)
        flat = int(np.argmin(sep))  # first minimum: ties go to the lowest indices
        m, c = divmod(flat, k)
        current = sep[m, c]
        # Discard the one of the pair that is more crowded by the other seeds.
        sep_m = np.partition(sep[m], 1)[1] if k > 2 else np.inf
        sep_c = np.partition(sep[c], 1)[1] if k > 2 else np.inf
        drop = c if sep_c <= sep_m else m
        rest = np.delete(np.arange(k), drop)
        to_rest = d[:, rest].min(axis=1)
        to_rest[chosen] = -1.0  # seeds are not candidates
        p = int(np.argmax(to_rest))
        rest_sep = sep[np.ix_(rest, rest)].min() if k > 2 else np.inf
        if min(float(to_rest[p]), float(rest_sep)) <= current:
            break  # the minimum separation stopped growing
        chosen[drop] = p
        d[:, drop] = _norm(xy[:, 0] - xy[p, 0], xy[:, 1] - xy[p, 1])
    return chosen


def _nearest_centre(xy: FloatArray, centres: FloatArray) -> IntArray:
    """Index of the nearest centre of every point; ties go to the lowest centre index."""
    k = len(centres)
    if len(xy) * k <= 250_000:
        dx = xy[:, 0:1] - centres[None, :, 0]
        dy = xy[:, 1:2] - centres[None, :, 1]
        # Rooted like nearest()'s, so both branches break the same ties (lowest index).
        first: IntArray = np.argmin(_norm(dx, dy), axis=1).astype(np.int64)
        return first
    # Large K: a KD-tree proposes, exact distances decide (ties to the lowest centre index).
    out: IntArray = nearest(centres, xy, 1)[:, 0]
    return out


def kmeans(xy: FloatArray, seeds: IntArray, iterations: int) -> IntArray:
    """Lloyd's K-means from the seed sensors; every cluster keeps at least one sensor."""
    k = len(seeds)
    centres = xy[seeds].copy()
    labels = np.full(len(xy), -1, dtype=np.int64)
    for _ in range(max(1, iterations)):
        new = _nearest_centre(xy, centres)
        counts = np.bincount(new, minlength=k)
        for c in np.flatnonzero(counts == 0):
            # An empty cluster takes the sensor farthest from its centre (ties: lowest index).
            far = _norm(xy[:, 0] - centres[new, 0], xy[:, 1] - centres[new, 1])
            far[counts[new] <= 1] = -1.0
            s = int(np.argmax(far))
            counts[new[s]] -= 1
            new[s] = c
            counts[c] = 1
        if np.array_equal(new, labels):
            break
        labels = new
        # Centroids as correctly rounded sums (math.fsum): no summation order to depend on.
        members = np.argsort(labels, kind="stable")
        ends = np.cumsum(counts).tolist()
        xs, ys = xy[members, 0].tolist(), xy[members, 1].tolist()
        start = 0
        for cl, end in enumerate(ends):
            centres[cl, 0] = math.fsum(xs[start:end]) / counts[cl]
            centres[cl, 1] = math.fsum(ys[start:end]) / counts[cl]
            start = end
    return labels


def insertion_path(xy: FloatArray, start: list[int]) -> list[int]:
    """Cheapest insertion (eq. 3) of every sensor not on `start` into the closed path `start`.

    Exact and lazy: when its best edge is split, a sensor's stored cost becomes a lower bound
    and is recomputed only when it comes out as the cheapest.
    """
    n = len(xy)
    if n == 0:
        return []
    if not start:
        start = [0]
    nxt = np.full(n, -1, dtype=np.int64)
    for a, b in zip(start, start[1:] + start[:1], strict=True):
        nxt[a] = b
    on = np.zeros(n, dtype=bool)
    on[start] = True
    rest = np.flatnonzero(~on)
    if len(rest) == 0:
        return list(start)
    xs = np.ascontiguousarray(xy[:, 0])
    ys = np.ascontiguousarray(xy[:, 1])
    rx, ry = xs[rest].copy(), ys[rest].copy()
    members = list(start)

    def to_point(px: float, py: float) -> FloatArray:
        out: FloatArray = _norm(rx - px, ry - py)
        return out

    def exact(t: int) -> tuple[float, int]:
        m = np.array(members, dtype=np.int64)
        e = nxt[m]
        qx, qy = rx[t], ry[t]
        cost = (_norm(xs[m] - qx, ys[m] - qy) + _norm(xs[e] - qx, ys[e] - qy)
                - _norm(xs[m] - xs[e], ys[m] - ys[e]))
        j = int(np.argmin(cost))  # first minimum: ties to the earliest member
        return float(cost[j]), int(m[j])

    best_cost = np.empty(len(rest))
    best_from = np.empty(len(rest), dtype=np.int64)
    m0 = np.array(members, dtype=np.int64)
    e0 = nxt[m0]
    full = (_norm(rx[:, None] - xs[m0][None, :], ry[:, None] - ys[m0][None, :])
            + _norm(rx[:, None] - xs[e0][None, :], ry[:, None] - ys[e0][None, :])
            - _norm(xs[m0] - xs[e0], ys[m0] - ys[e0])[None, :])
    j0 = np.argmin(full, axis=1)
    best_cost[:] = full[np.arange(len(rest)), j0]
    best_from[:] = m0[j0]
    stale = np.zeros(len(rest), dtype=bool)
    done = np.zeros(len(rest), dtype=bool)
    inserted = 0
    total = len(rest)
    while inserted < total:
        if 2 * (total - inserted) < len(rest) and len(rest) > 64:
            # Compact: later steps only touch sensors still to insert.
            keep = ~done
            rest, rx, ry = rest[keep], rx[keep], ry[keep]
            best_cost, best_from = best_cost[keep], best_from[keep]
            stale, done = stale[keep], done[keep]
        t = int(np.argmin(best_cost))
        if stale[t]:
            best_cost[t], best_from[t] = exact(t)
            stale[t] = False
            continue
        q, a = int(rest[t]), int(best_from[t])
        b = int(nxt[a])
        nxt[a], nxt[q] = q, b
        members.append(q)
        best_cost[t] = np.inf
        done[t] = True
        rx[t] = ry[t] = np.nan  # a placed sensor's insertion costs are NaN: never "better"
        inserted += 1
        # Edge a->b is gone: costs that used it become lower bounds (stale).
        stale |= best_from == a
        ax, ay, qx, qy, bx, by = xs[a], ys[a], xs[q], ys[q], xs[b], ys[b]
        dq = to_point(qx, qy)
        c1 = to_point(ax, ay) + dq - float(_norm(ax - qx, ay - qy))
        c2 = dq + to_point(bx, by) - float(_norm(qx - bx, qy - by))
        # The new edges a->q and q->b; on a tie a->q wins, as if tried first.
        cmin = np.minimum(c1, c2)
        better = cmin < best_cost
        np.copyto(best_cost, cmin, where=better)
        np.copyto(best_from, np.where(c2 < c1, q, a), where=better)
        stale &= ~better
    order = [start[0]]
    for _ in range(n - 1):
        order.append(int(nxt[order[-1]]))
    return order


def subnet_path(xy: FloatArray) -> list[int]:
    """A closed path through a subnet: its convex hull, then cheapest insertion (paper 2.1)."""
    return insertion_path(xy, hull_order(xy))


def split_subnet(xy: FloatArray, members: list[int], seed: int) -> tuple[list[int], list[int]]:
    """Two closed paths through `members` (2-means, hull, insertion); the larger one first
    (paper 2.2, exception 2: a new UAV splits the longest path)."""
    sub = xy[members]
    labels = kmeans(sub, maximin_seeds(sub, 2, seed), 60)
    parts = []
    for c in (0, 1):
        local = np.flatnonzero(labels == c)
        order = subnet_path(sub[local])
        parts.append([members[int(local[t])] for t in order])
    parts.sort(key=lambda p: (-len(p), min(p)))
    return parts[0], parts[1]
