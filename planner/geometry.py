"""Exact geometry for decisions: distances, k nearest points and convex hulls, the same bits and
the same tie-breaks on every platform (see planner.model on why only basic IEEE operations)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_MARGIN = 1e-9  # relative: a KD-tree's own distances are within a few ulps of the exact ones
_GROW_LIMIT = 8  # fetch at most this many times k + 4 points before trusting the tree's ties


def norm(dx: FloatArray | float, dy: FloatArray | float) -> FloatArray:
    """sqrt(dx^2 + dy^2) with IEEE-exact operations only (np.hypot is libm's and may differ in
    the last bit between platforms; a decision must not)."""
    out: FloatArray = np.sqrt(np.multiply(dx, dx) + np.multiply(dy, dy))
    return out


def nearest(tree: cKDTree, data: FloatArray, queries: FloatArray, k: int) -> IntArray:
    """The k data points nearest each query, ordered by (exact distance, index).

    A KD-tree proposes candidates; exact distances rank them. A row whose k-th distance comes
    within a rounding margin of the farthest candidate might have a tied point the tree left
    out, so it is asked again with twice the candidates (up to 8 (k + 4): only dozens of
    coincident points at one spot leave a tie to the tree).
    """
    n, q = len(data), len(queries)
    k = min(k, n)
    out = np.empty((q, k), dtype=np.int64)
    if q == 0 or k == 0:
        return out
    todo = np.arange(q)
    fetch = min(n, k + 2 if k == 1 else k + 4)
    while len(todo):
        _, idx = tree.query(queries[todo], k=fetch)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(todo), fetch)
        dist = norm(data[idx, 0] - queries[todo, 0:1], data[idx, 1] - queries[todo, 1:2])
        if k == 1:
            # The nearest alone (K-means' hot path): the least distance, then the least index.
            kth = dist.min(axis=1)
            out[todo, 0] = np.where(dist == kth[:, None], idx, n).min(axis=1)
        else:
            # Each row by (distance, index): by index, then stably by distance (two row-wise
            # sorts are several times quicker than one lexsort over all the rows).
            by_index = np.argsort(idx, axis=1, kind="stable")
            idx = np.take_along_axis(idx, by_index, axis=1)
            dist = np.take_along_axis(dist, by_index, axis=1)
            order = np.argsort(dist, axis=1, kind="stable")
            out[todo] = np.take_along_axis(idx, order[:, :k], axis=1)
            kth = np.take_along_axis(dist, order[:, k - 1:k], axis=1)[:, 0]
        if fetch >= n or fetch >= _GROW_LIMIT * (k + 4):
            break
        unsafe = kth >= dist.max(axis=1) * (1.0 - _MARGIN)
        todo = todo[unsafe]
        fetch = min(n, 2 * fetch)
    return out


def neighbour_lists(xy: FloatArray, k: int) -> list[list[int]]:
    """The k nearest other sensors of every sensor, nearest first (ties by index)."""
    n = len(xy)
    if n < 2:
        return [[] for _ in range(n)]
    kk = min(n, k + 1)
    idx = nearest(cKDTree(xy), xy, xy, kk)
    # A sensor is not its own neighbour: a stable sort moves it last, and the last is cut (if
    # many sensors share its point it may not be among the kk; then the farthest is cut).
    own = idx == np.arange(n)[:, None]
    keep = np.argsort(own, axis=1, kind="stable")[:, : kk - 1]
    ranked: list[list[int]] = np.take_along_axis(idx, keep, axis=1).tolist()
    return ranked


def hull_order(xy: FloatArray) -> list[int]:
    """Local indices of the convex hull, counter-clockwise from the lowest (x, y) point; the two
    extremes if all are collinear, one index if all coincide.

    Andrew's monotone chain with the orientation in IEEE arithmetic: points on a hull edge are
    left out, and the result depends on no library's tolerances.
    """
    n = len(xy)
    if n <= 2:
        if n == 2 and xy[0, 0] == xy[1, 0] and xy[0, 1] == xy[1, 1]:
            return [0]
        return list(range(n))
    order = [int(v) for v in np.lexsort((np.arange(n), xy[:, 1], xy[:, 0]))]
    xs = [float(v) for v in xy[:, 0]]
    ys = [float(v) for v in xy[:, 1]]

    def turn(o: int, a: int, b: int) -> float:
        return (xs[a] - xs[o]) * (ys[b] - ys[o]) - (ys[a] - ys[o]) * (xs[b] - xs[o])

    def chain(points: list[int]) -> list[int]:
        out: list[int] = []
        for p in points:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0.0:
                out.pop()
            if out and xs[out[-1]] == xs[p] and ys[out[-1]] == ys[p]:
                continue  # a duplicate of the last hull point
            out.append(p)
        return out

    lower, upper = chain(order), chain(order[::-1])
    hull = lower[:-1] + upper[:-1]
    if len(hull) < 2:
        return [order[0]] if len(lower) == 1 else lower
    return hull
