"""Hypothesis strategies and checks shared by the planner tests."""

from __future__ import annotations

import itertools
import math

from hypothesis import strategies as st

from planner import Plan

coord = st.integers(min_value=0, max_value=1000).map(float)


@st.composite
def fields(draw: st.DrawFn, min_size: int = 0, max_size: int = 25) -> dict[str, tuple[float, float]]:
    """Small sensor fields on an integer grid (duplicates and collinear sets included)."""
    n = draw(st.integers(min_value=min_size, max_value=max_size))
    pts = draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n))
    return {f"s{i:03d}": p for i, p in enumerate(pts)}


def uav_ids(k: int, prefix: str = "uav-") -> list[str]:
    return [f"{prefix}{i}" for i in range(k)]


def check_valid(p: Plan, sensors: dict[str, tuple[float, float]], uavs: list[str]) -> None:
    """Every invariant of the plan contract that can be checked from the outside."""
    assert [x.uav for x in p.paths] == sorted(uavs)
    seen = [s for x in p.paths for s in x.sensors]
    assert sorted(seen) == sorted(sensors), "every sensor exactly once"
    for x in p.paths:
        pts = [sensors[s] for s in x.sensors]
        if p.depot is not None and pts:
            seq = [p.depot, *pts, p.depot]
        else:
            seq = [*pts, pts[0]] if pts else []
        expected = sum(math.dist(a, b) for a, b in itertools.pairwise(seq))
        assert math.isclose(x.length, expected, rel_tol=1e-9, abs_tol=1e-9)
    lengths = [x.length for x in p.paths]
    if p.minmax:
        assert math.isclose(p.cost, max(lengths, default=0.0))
    else:
        assert math.isclose(p.cost, math.fsum(v**p.exponent for v in lengths), rel_tol=1e-9)


def crossings(pts: list[tuple[float, float]]) -> int:
    """Proper crossings between non-adjacent edges of a closed path (touching does not count)."""

    def orient(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    m = len(pts)
    if m < 4:
        return 0
    edges = [(pts[i], pts[(i + 1) % m]) for i in range(m)]
    count = 0
    for i in range(m):
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue
            (a, b), (c, d) = edges[i], edges[j]
            o1, o2 = orient(a, b, c), orient(a, b, d)
            o3, o4 = orient(c, d, a), orient(c, d, b)
            if o1 * o2 < 0 and o3 * o4 < 0:
                count += 1
    return count
