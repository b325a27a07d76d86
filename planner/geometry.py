"""Exact geometry for decisions: distances, k nearest points and convex hulls, the same bits and
the same tie-breaks on every platform (see planner.model on why only basic IEEE operations)."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
# Up to this many query-point pairs the k nearest are ranked against every point at once;
# beyond it a KD-tree proposes candidates. Both give the same answer (exact distances, ties
# by index); the brute force spares small fields scipy's import, ~0.4 s of every agent start.
BRUTE_PAIRS = 250_000

_MARGIN = 1e-9  # relative: a KD-tree's own distances are within a few ulps of the exact ones
_GROW_LIMIT = 8  # fetch at most this many times k + 4 points, then rank the row by brute force


def norm(dx: FloatArray | float, dy: FloatArray | float) -> FloatArray:
    """sqrt(dx^2 + dy^2) with IEEE-exact operations only (np.hypot is libm's and may differ in
    the last bit between platforms; a decision must not)."""
    out: FloatArray = np.sqrt(np.multiply(dx, dx) + np.multiply(dy, dy))
    return out


def kd_tree(data: FloatArray) -> Any:
    """scipy's KD-tree of `data` (imported here: small fields never need it)."""
    from scipy.spatial import cKDTree

    return cKDTree(data)


def nearest(data: FloatArray, queries: FloatArray, k: int, tree: Any = None) -> IntArray:
    """The k data points nearest each query, ordered by (exact distance, index).

    Few pairs: ranked against every point. Else a KD-tree (`tree`, or one built here)
    proposes candidates; exact distances rank them. A row whose k-th distance comes
    within a rounding margin of the farthest candidate might have a tied point the tree left
    out, so it is asked again with twice the candidates, up to 8 (k + 4); a row still in doubt
    then (dozens of points at one distance) is ranked against every point.
    """
    n, q = len(data), len(queries)
    k = min(k, n)
    out = np.empty((q, k), dtype=np.int64)
    if q == 0 or k == 0:
        return out
    if n * q <= BRUTE_PAIRS:
        dist = norm(data[None, :, 0] - queries[:, 0:1], data[None, :, 1] - queries[:, 1:2])
        if k == 1:
            kth = dist.min(axis=1)
            out[:, 0] = np.where(dist == kth[:, None], np.arange(n)[None, :], n).min(axis=1)
        else:  # the columns are in index order: a stable sort by distance ranks (d, index)
            out[:] = np.argsort(dist, axis=1, kind="stable")[:, :k]
        return out
    if tree is None:
        tree = kd_tree(data)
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
        if fetch >= n:
            break  # every point was a candidate: exact
        todo = todo[kth >= dist.max(axis=1) * (1.0 - _MARGIN)]
        if fetch >= _GROW_LIMIT * (k + 4):
            # Dozens of points tie at one distance: rank these rows against every point.
            for row in todo.tolist():
                out[row] = _brute_nearest(data, queries[row], k)
            break
        fetch = min(n, 2 * fetch)
    return out


def _brute_nearest(data: FloatArray, point: FloatArray, k: int) -> IntArray:
    """The k points of `data` nearest `point` by (exact distance, index), in O(n)."""
    d = norm(data[:, 0] - point[0], data[:, 1] - point[1])
    kth = np.partition(d, k - 1)[k - 1]
    below = np.flatnonzero(d < kth)
    below = below[np.lexsort((below, d[below]))]
    tied = np.flatnonzero(d == kth)[: k - len(below)]  # ascending index
    out: IntArray = np.concatenate([below, tied]).astype(np.int64)
    return out


def neighbour_lists(xy: FloatArray, k: int) -> list[list[int]]:
    """The k nearest other sensors of every sensor, nearest first (ties by index)."""
    n = len(xy)
    if n < 2:
        return [[] for _ in range(n)]
    kk = min(n, k + 1)
    idx = nearest(xy, xy, kk)
    # A sensor is not its own neighbour: a stable sort moves it last, and the last is cut (if
    # many sensors share its point it may not be among the kk; then the farthest is cut).
    own = idx == np.arange(n)[:, None]
    keep = np.argsort(own, axis=1, kind="stable")[:, : kk - 1]
    ranked: list[list[int]] = np.take_along_axis(idx, keep, axis=1).tolist()
    return ranked


_CCW_BOUND = 3.3306690738754716e-16  # Shewchuk's ccwerrboundA, (3 + 16 eps) eps with eps = 2**-53


def orientation(ox: float, oy: float, ax: float, ay: float, bx: float, by: float) -> int:
    """The exact sign of the turn o -> a -> b: 1 left (counter-clockwise), -1 right, 0 collinear.

    Shewchuk's floating-point filter decides it when the rounded determinant is far enough
    from zero; otherwise exact rational arithmetic does (floats are exact dyadic rationals).
    A rounded sign could disagree with itself between the lower and upper hull chains and put
    a nearly collinear point on both.
    """
    left = (ax - ox) * (by - oy)
    right = (ay - oy) * (bx - ox)
    det = left - right
    # The filter's bound holds for products that did not underflow; zeros and tiny products
    # (axis-aligned or coincident points, subnormal ranges) go to the exact branch.
    filtered = left != 0.0 and right != 0.0 and abs(left) + abs(right) > 1e-280
    if filtered and ((left > 0.0) != (right > 0.0) or abs(det) >= _CCW_BOUND * abs(left + right)):
        return 1 if det > 0.0 else -1
    fox, foy, fax, fay = Fraction(ox), Fraction(oy), Fraction(ax), Fraction(ay)
    exact = (fax - fox) * (Fraction(by) - foy) - (fay - foy) * (Fraction(bx) - fox)
    return 1 if exact > 0 else -1 if exact < 0 else 0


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

    def turn(o: int, a: int, b: int) -> int:
        return orientation(xs[o], ys[o], xs[a], ys[a], xs[b], ys[b])

    def chain(points: list[int]) -> list[int]:
        out: list[int] = []
        for p in points:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0:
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
