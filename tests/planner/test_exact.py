"""Determinism across machines: decisions use exact arithmetic, exact tie-breaks, and golden plans.

The golden digests in tests/data/planner_golden.json were made on one machine; any other
platform (CPU, libm, compiler, Python 3.11+) must reproduce them bit for bit. To refresh them
after a deliberate change of the planner: `python -m tests.planner.test_exact --update`.
"""

from __future__ import annotations

import ast
import hashlib
import json
import math
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.random import PCG64, Generator
from scipy.spatial import ConvexHull, cKDTree

from planner import FAST, PlannerParams, adapt, plan, to_record
from planner.fileio import plan_json
from planner.geometry import hull_order, nearest, neighbour_lists, orientation
from planner.model import hyp, power_fn
from planner.rng import Stream
from tests.conftest import FIELD124

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "data" / "planner_golden.json"

# --- exact arithmetic --------------------------------------------------------------------------

# Coordinate differences: 0 or between a micrometre and 2e12 m (no subnormal squares).
magnitude = st.floats(min_value=1e-6, max_value=2e12)
finite = st.one_of(st.just(0.0), magnitude, magnitude.map(lambda v: -v))


@given(finite, finite)
def test_hyp_is_sqrt_of_the_sum_of_squares_and_near_hypot(dx: float, dy: float) -> None:
    d = hyp(dx, dy)
    assert d == math.sqrt(dx * dx + dy * dy)
    assert abs(d - math.hypot(dx, dy)) <= 2 * math.ulp(max(d, 1e-300))


@given(st.one_of(st.just(0.0), st.floats(min_value=1e-6, max_value=1e6)), st.integers(1, 12))
def test_integer_powers_are_accurate_multiplication_chains(x: float, k: int) -> None:
    got = power_fn(float(k))(x)
    exact = Fraction(x) ** k
    # Each of at most 2 log2(k) + 1 roundings loses half an ulp of the running product.
    assert abs(Fraction(got) - exact) <= exact * Fraction(2 * k, 2**53)
    if k <= 2:
        assert got == float(exact)  # x and x*x are correctly rounded


def test_a_fractional_exponent_falls_back_to_pow() -> None:
    assert power_fn(2.5)(4.0) == 32.0
    assert power_fn(4.0)(3.0) == 81.0


# The decision modules may not call a function whose last bit depends on the platform.
DECISION_MODULES = ["adapt", "construct", "geometry", "inter", "intra", "model", "perturb",
                    "rng", "routes", "solve", "tours"]
BANNED = {("math", "hypot"), ("math", "dist"), ("math", "pow"), ("math", "exp"),
          ("math", "log"), ("np", "hypot"), ("np", "power"), ("np", "exp"), ("np", "log")}


@pytest.mark.parametrize("module", DECISION_MODULES)
def test_decision_code_uses_no_libm_functions(module: str) -> None:
    tree = ast.parse((ROOT / "planner" / f"{module}.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            assert (node.value.id, node.attr) not in BANNED, f"{module}: {node.value.id}.{node.attr}"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            # sum() of floats compensates from Python 3.12 on: a loop or math.fsum instead.
            assert node.func.id != "sum", f"{module}.py line {node.lineno}: sum()"
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            # Only power_fn's documented fallback for a fractional exponent may use **.
            where = f"{module}.py line {node.lineno}"
            assert module == "model" and isinstance(node.right, ast.Name), where


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32), st.integers(1, 60), st.data())
def test_stream_draws_are_in_range_and_reproducible(seed: int, n: int, data: st.DataObject) -> None:
    a, b = Stream([seed, n]), Stream([seed, n])
    k = data.draw(st.integers(0, n))
    sample = a.sample(n, k)
    assert sample == sorted(set(sample)) and len(sample) == k and all(0 <= v < n for v in sample)
    perm = a.permutation(n)
    assert sorted(perm) == list(range(n))
    assert all(0 <= a.below(n) < n for _ in range(20)) and 0.0 <= a.random() < 1.0
    assert b.sample(n, k) == sample and b.permutation(n) == perm  # a function of the seed alone


def test_stream_words_are_pcg64s() -> None:
    # The raw words are PCG64's, which NumPy keeps stable; the mapping is ours.
    assert Stream(0).word() == int(PCG64(0).random_raw())
    with pytest.raises(ValueError, match="n >= 1"):
        Stream(0).below(0)


# --- exact nearest neighbours and hulls --------------------------------------------------------

def brute_nearest(data: np.ndarray, queries: np.ndarray, k: int) -> list[list[int]]:
    out = []
    for qx, qy in queries:
        d = [(math.sqrt((x - qx) * (x - qx) + (y - qy) * (y - qy)), i)
             for i, (x, y) in enumerate(data)]
        out.append([i for _, i in sorted(d)[:k]])
    return out


tied_points = st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=1, max_size=60)


@settings(max_examples=150, deadline=None)
@given(tied_points, st.integers(1, 20))
def test_nearest_breaks_ties_by_index_like_a_brute_force(pts: list[tuple[int, int]], k: int) -> None:
    # Small integer grids: exact ties everywhere, and many coincident points.
    data = np.array(pts, dtype=np.float64) * 0.1
    want = brute_nearest(data, data, k)
    assert nearest(data, data, k).tolist() == want, "the brute force of small inputs"
    assert nearest(data, data, k, tree=cKDTree(data)).tolist() == want, "the KD-tree path"


def test_nearest_ranks_many_coincident_points_by_index() -> None:
    # 200 sensors at one spot and 40 around it: more ties than the tree is ever asked for.
    rng = Generator(PCG64(3))
    data = np.vstack([np.zeros((200, 2)), rng.random((40, 2))])
    data = data[rng.permutation(len(data))]
    want = brute_nearest(data, data, 13)
    assert nearest(data, data, 13).tolist() == want
    assert nearest(data, data, 13, tree=cKDTree(data)).tolist() == want


@settings(max_examples=100, deadline=None)
@given(tied_points, st.integers(1, 14))
def test_neighbour_lists_are_the_k_nearest_others(pts: list[tuple[int, int]], k: int) -> None:
    data = np.array(pts, dtype=np.float64)
    lists = neighbour_lists(data, k)
    full = brute_nearest(data, data, len(data))
    for i, row in enumerate(lists):
        others = [j for j in full[i] if j != i]
        assert row == others[:k]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(-50, 50), st.integers(-50, 50)), min_size=1, max_size=80))
def test_hull_order_is_the_ccw_hull(pts: list[tuple[int, int]]) -> None:
    xy = np.array(pts, dtype=np.float64)
    hull = hull_order(xy)
    assert len(set(hull)) == len(hull)
    distinct = {tuple(p) for p in xy.tolist()}
    if len(distinct) == 1:
        assert hull == [0]
        return
    (x0, y0), far = pts[0], max(pts, key=lambda p: (p[0] - pts[0][0]) ** 2 + (p[1] - pts[0][1]) ** 2)
    collinear = all((far[0] - x0) * (y - y0) == (far[1] - y0) * (x - x0) for x, y in pts)  # exact ints
    if collinear:
        assert len(hull) == 2
        ends = sorted(tuple(xy[i]) for i in hull)
        assert ends == [min(distinct), max(distinct)]
        return
    expected = {tuple(xy[i]) for i in ConvexHull(xy).vertices}
    assert {tuple(xy[i]) for i in hull} == expected
    m = len(hull)
    for t in range(m):
        (ax, ay), (bx, by), (cx, cy) = (xy[hull[t]], xy[hull[(t + 1) % m]], xy[hull[(t + 2) % m]])
        assert (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) > 0  # strictly left: counter-clockwise


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 5000.0), min_size=3, max_size=30, unique=True),
       st.floats(-3.0, 3.0), st.floats(-1e4, 1e4))
def test_hull_of_a_nearly_collinear_road_has_no_repeats(
    xs: list[float], slope: float, offset: float
) -> None:
    # Points on a float line y = slope x + offset: every orientation is within rounding of 0.
    xy = np.array([(x, slope * x + offset) for x in xs])
    hull = hull_order(xy)
    assert len(set(hull)) == len(hull)
    m = len(hull)
    for t in range(m if m > 2 else 0):
        p, q, r = (xy[hull[t]], xy[hull[(t + 1) % m]], xy[hull[(t + 2) % m]])
        assert orientation(*p, *q, *r) == 1


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[st.floats(-1e6, 1e6)] * 6))
def test_orientation_is_the_exact_sign(c: tuple[float, ...]) -> None:
    ox, oy, ax, ay, bx, by = (Fraction(v) for v in c)
    exact = (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)
    assert orientation(*c) == (exact > 0) - (exact < 0)


def test_a_road_field_plans_every_sensor_once() -> None:
    # Found by review: four sensors on y = 0.1 x + 7.7 made a hull with one sensor twice.
    road = {f"r{j}": (100.0 * j * j + 1.5, 0.1 * (100.0 * j * j + 1.5) + 7.7) for j in range(4)}
    for params in (PlannerParams(), FAST):
        p = plan(road, ["u"], params)
        assert sorted(s for x in p.paths for s in x.sensors) == sorted(road)


# --- golden plans ------------------------------------------------------------------------------

def _field124() -> dict[str, tuple[float, float]]:
    lines = FIELD124.read_text().splitlines()[1:]
    return {r[0]: (float(r[1]), float(r[2])) for r in (line.split(",") for line in lines)}


def _uniform(n: int, seed: int) -> dict[str, tuple[float, float]]:
    xy = Generator(PCG64(seed)).random((n, 2)) * 5000.0
    return {f"s{i:04d}": (float(x), float(y)) for i, (x, y) in enumerate(xy)}


def _grid(side: int) -> dict[str, tuple[float, float]]:
    return {f"g{i:02d}-{j:02d}": (10.0 * i, 10.0 * j) for i in range(side) for j in range(side)}


def _cases() -> dict[str, str]:
    """Name -> plan JSON for a fixed set of inputs covering every phase of the planner."""
    field = _field124()
    uavs = [f"uav-{i}" for i in range(10)]
    some = PlannerParams(neighbours=8, kmeans_iterations=20, rounds=3, perturbations=150)
    out: dict[str, str] = {}
    base = plan(field, uavs, some)
    out["field124 K=10 a=4"] = plan_json(to_record(base))
    grown = dict(field)
    grown.update({f"new-{i}": (1000.0 * i + 37.0, 500.0 * i + 11.0) for i in range(5)})
    gone = sorted(field)[::9]
    for s in gone:
        grown.pop(s)
    res = adapt(base, grown, [u for u in uavs if u != "uav-3"] + ["uav-x"], some)
    out["field124 adapt: UAV leaves and enters, sensors leave and enter"] = plan_json(
        to_record(res.plan, epoch=1))
    out["grid 15x15 K=4 a=3 (ties)"] = plan_json(to_record(
        plan(_grid(15), [f"u{i}" for i in range(4)], PlannerParams(exponent=3, perturbations=100))))
    depot = PlannerParams(depot=(2500.0, 2500.0), minmax=True, neighbours=8, rounds=3,
                          perturbations=100)
    out["uniform 600 K=8 depot min-max"] = plan_json(to_record(
        plan(_uniform(600, 7), [f"u{i}" for i in range(8)], depot)))
    # 49 sensors, 600 rounds: auto shares them among 3 starts (seeds 0-2, 200 rounds each).
    out["uniform 49 K=3 min-max, auto starts"] = plan_json(to_record(
        plan(_uniform(49, 3), ["u0", "u1", "u2"], PlannerParams(minmax=True, perturbations=600))))
    out["uniform 3000 K=30 FAST"] = plan_json(to_record(
        plan(_uniform(3000, 11), [f"u{i:02d}" for i in range(30)], FAST)))
    return out


def _digests() -> dict[str, str]:
    return {name: hashlib.sha256(text.encode()).hexdigest() for name, text in _cases().items()}


def test_golden_plans_are_reproduced_bit_for_bit() -> None:
    want = json.loads(GOLDEN.read_text())
    assert _digests() == want


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: python -m tests.planner.test_exact --update")
    GOLDEN.write_text(json.dumps(_digests(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
