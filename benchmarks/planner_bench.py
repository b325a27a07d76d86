"""Planner benchmarks: the paper's examples, speed, adaptation and quality against baselines (JSON out).

usage: planner_bench.py [--quick | --smoke] [--only SECTION,...] [--out FILE] [--compare OLD.json]
                        [--figures DIR] [--summary FILE] [--param KEY=VALUE ...]
                        [--no-ortools] [--no-baselines]
       planner_bench.py --render RESULT.json      (the RESULTS.md tables of a result file)
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import baselines as bl
import numpy as np
from planner_report import LARGE, compare, render_markdown, summarise, targets

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
DATA = REPO / "tests" / "data"  # one copy of the instances for tests and benchmarks (README there)
TSPLIB = DATA / "tsplib"
REFERENCE = DATA / "mtsp_reference"
FIELD124 = REPO / "sim_harness" / "data" / "field124.csv"
SECTIONS = ("paper", "speed", "adapt", "depot", "nodepot")
EXPONENTS = (3.0, 4.0, 6.0)
SMALL = ("eil51", "berlin52", "eil76", "rat99")

Json = dict[str, Any]


# ---------------------------------------------------------------- the planner, behind one seam


@dataclass(frozen=True)
class Solved:
    """A planner result as the benchmark sees it: paths by UAV, the record and the wall time."""

    uavs: tuple[str, ...]
    paths: tuple[tuple[str, ...], ...]
    record: Any  # shared_state.plan.PlanRecord
    plan: Any  # planner.Plan
    wall_s: float
    phases_s: Mapping[str, float]

    def assignment(self) -> dict[str, str]:
        """Sensor id -> UAV id."""
        return {s: u for u, p in zip(self.uavs, self.paths, strict=True) for s in p}

    def subnet(self, uav: str) -> frozenset[str]:
        """The sensors of one UAV."""
        return frozenset(self.paths[self.uavs.index(uav)])


EXTRA_PARAMS: dict[str, Any] = {}  # --param KEY=VALUE: PlannerParams fields for every call


def _params(exponent: float, minmax: bool, depot: bl.Point | None, **extra: Any) -> Any:
    from planner import PlannerParams

    kwargs: dict[str, Any] = {"exponent": exponent, "depot": depot, **EXTRA_PARAMS, **extra}
    if minmax:
        kwargs["minmax"] = True
    return PlannerParams(**kwargs)


def _solved(result: Any, wall_s: float, phases_s: Mapping[str, float] | None = None) -> Solved:
    from planner import to_record

    plan = getattr(result, "plan", result)  # an AdaptResult carries its Plan
    record = to_record(plan)
    uavs = tuple(p.uav for p in record.paths)
    paths = tuple(tuple(p.sensors) for p in record.paths)
    return Solved(uavs, paths, record, plan, wall_s, dict(phases_s or {}))


# The planner reports no phase timings (it may not read the clock), so the benchmark wraps the
# functions that plan() calls for each phase and times them from outside.
PHASES = (
    ("planner.solve", "maximin_seeds", "seeding"),
    ("planner.solve", "kmeans", "kmeans"),
    ("planner.solve", "subnet_path", "hull_insertion"),
    ("planner.solve", "neighbour_lists", "neighbours"),
    ("planner.tours:Tours", "balance", "balancing"),
    ("planner.tours:Tours", "optimise_route", "local_search"),
    ("planner.tours:Tours", "two_opt_star", "local_search"),
    ("planner.solve", "ruin_and_recreate", "ruin_recreate"),
)


@contextmanager
def phase_timer() -> Iterator[dict[str, float]]:
    """Time the planner's phases by wrapping its functions; yields phase -> seconds."""
    import importlib

    spent: dict[str, float] = {}
    undo: list[tuple[Any, str, Any]] = []
    depth = [0]  # phases nest (ruin-and-recreate runs local search): the outermost one owns the time

    def wrap(fn: Callable[..., Any], phase: str) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            if depth[0]:
                return fn(*args, **kwargs)
            depth[0] += 1
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= 1
                spent[phase] = spent.get(phase, 0.0) + time.perf_counter() - start

        return timed

    for where, attr, phase in PHASES:
        module_name, _, cls = where.partition(":")
        owner: Any = importlib.import_module(module_name)
        if cls:
            owner = getattr(owner, cls, None)
        original = getattr(owner, attr, None) if owner is not None else None
        if original is None:
            spent.setdefault("missing_hooks", 0.0)
            spent["missing_hooks"] += 1  # renamed in the planner: that phase lands in "other"
            continue
        # A method may be inherited: shadow it on the class, then remove the shadow again.
        own = isinstance(owner, type) and attr not in vars(owner)
        undo.append((owner, attr, None if own else original))
        setattr(owner, attr, wrap(original, phase))
    try:
        yield spent
    finally:
        for owner, attr, original in reversed(undo):
            if original is None:
                delattr(owner, attr)
            else:
                setattr(owner, attr, original)


def solve(
    points: bl.Points,
    uavs: Sequence[str],
    exponent: float = 4.0,
    minmax: bool = False,
    depot: bl.Point | None = None,
    phases: bool = False,
    **extra: Any,
) -> Solved:
    """Plan from scratch with the project's planner and time it from outside."""
    from planner import plan

    params = _params(exponent, minmax, depot, **extra)
    sensors = dict(points)
    if not phases:
        start = time.perf_counter()
        result = plan(sensors, list(uavs), params)
        return _solved(result, time.perf_counter() - start)
    with phase_timer() as spent:
        start = time.perf_counter()
        result = plan(sensors, list(uavs), params)
        wall = time.perf_counter() - start
    missing = spent.pop("missing_hooks", 0.0)
    timed = {**spent, "other": wall - sum(spent.values())}
    return _solved(result, wall, {**timed, "missing_hooks": missing} if missing else timed)


def readapt(
    previous: Solved, points: bl.Points, uavs: Sequence[str], exponent: float = 4.0, **extra: Any
) -> Solved:
    """Adapt a previous plan to new sensors and UAVs with the project's planner, timed from outside."""
    from planner import adapt, from_record

    params = _params(exponent, False, None, **extra)
    prev = from_record(previous.record)  # as an agent would: from the plan file contract
    sensors = dict(points)
    start = time.perf_counter()
    result = adapt(prev, sensors, list(uavs), params)
    return _solved(result, time.perf_counter() - start)


def read_points(path: Path) -> dict[str, bl.Point]:
    """Sensors from a CSV / GeoJSON / TSPLIB file through the planner's own reader."""
    from planner.fileio import read_sensors

    sensors, _origin = read_sensors(path)
    return {str(k): (float(v[0]), float(v[1])) for k, v in sensors.items()}


def uav_ids(k: int) -> list[str]:
    """`--uavs K` naming: uav-0 .. uav-(K-1)."""
    return [f"uav-{i}" for i in range(k)]


def measure(points: bl.Points, s: Solved, depot: bl.Point | None = None) -> Json:
    """Independent measures of a planner result (and a check that the planner's lengths agree)."""
    ev = bl.evaluate(points, s.paths, depot)
    claimed = [p.length for p in s.record.paths]
    worst = max(abs(a - b) / max(1.0, b) for a, b in zip(claimed, ev.lengths, strict=True))
    return {**ev.to_map(EXPONENTS), "wall_s": s.wall_s, "length_claim_rel_err": worst}


# ---------------------------------------------------------------- instances


def tsplib_instance(name: str) -> tuple[dict[str, bl.Point], bl.Point]:
    """A TSPLIB instance split into its sensors (nodes 2..n) and its depot (node 1)."""
    pts = read_points(TSPLIB / f"{name}.tsp")
    depot = pts.pop("1")
    return pts, depot


def nodepot_points(name: str) -> dict[str, bl.Point]:
    """A TSPLIB instance as the no-depot sections see it: node 1 is an ordinary sensor."""
    pts, depot = tsplib_instance(name)
    return {**pts, "1": depot}


def uniform_field(n: int, side_m: float = 10_000.0) -> dict[str, bl.Point]:
    """N sensors uniform in a square, seeded by N so every run sees the same field."""
    xy = np.random.default_rng(n).uniform(0.0, side_m, size=(n, 2))
    width = len(str(n - 1))
    return {f"s{i:0{width}d}": (float(x), float(y)) for i, (x, y) in enumerate(xy)}


def references() -> dict[tuple[str, int], Json]:
    """The best known min-max depot solution per (instance, m), validated by our evaluator."""
    best: dict[tuple[str, int], Json] = {}
    for name in ("minmax_depot1_mtsplib.json", "minmax_depot1_large_m10.json"):
        for sol in json.loads((REFERENCE / name).read_text())["solutions"]:
            key = (str(sol["instance"]), int(sol["m"]))
            if key not in best or sol["max_len"] < best[key]["max_len"]:
                best[key] = sol
    return best


def check_reference(sol: Json, pts: bl.Points, depot: bl.Point) -> float:
    """Re-measure a reference solution; raise if its stated lengths are not reproduced."""
    routes = [[str(v) for v in r[1:-1]] for r in sol["routes"]]
    ev = bl.evaluate(pts, routes, depot)
    for got, stated in zip(ev.lengths, sol["lengths"], strict=True):
        if abs(got - stated) > 1e-3:
            raise RuntimeError(f"{sol['instance']} m={sol['m']}: route length {got} vs stated {stated}")
    return ev.longest


# ---------------------------------------------------------------- sections


def _range(counts: Sequence[int]) -> list[int]:
    return [min(counts), max(counts)]


def _churn(before: Solved, after: Solved) -> Json:
    """Who moved: subnets changed among the UAVs in both plans, and sensors that changed UAV."""
    a, b = before.assignment(), after.assignment()
    common = sorted(set(a) & set(b))
    moved = [s for s in common if a[s] != b[s]]
    kept_uavs = sorted(set(before.uavs) & set(after.uavs))
    changed = [u for u in kept_uavs if before.subnet(u) != after.subnet(u)]
    return {
        "subnets_kept": len(kept_uavs),
        "subnets_changed": len(changed),
        "unchanged_uavs": [u for u in kept_uavs if u not in changed],
        "sensors_changed_uav": len(moved),
        "moved_sensor_ids": moved,
    }


def paper_section(points: dict[str, bl.Point], ks: Sequence[int], leave: str, figures: Path | None) -> Json:
    """The paper's examples on the 124-sensor field: K = 1, 10, 16, then one UAV of 16 leaves."""
    out: Json = {"n": len(points), "plans": {}}
    solved: dict[int, Solved] = {}
    for k in ks:
        s = solve(points, uav_ids(k))
        solved[k] = s
        m = measure(points, s)
        m["sensors_per_path_range"] = _range(m["sensors_per_path"])
        out["plans"][str(k)] = m
        out.setdefault("crosscheck", {})[str(k)] = cross_check(points, s, k)
    if 16 in solved:
        before = solved[16]
        survivors = [u for u in before.uavs if u != leave]
        after = readapt(before, points, survivors)
        m = measure(points, after)
        forced = len(before.subnet(leave))
        churn = _churn(before, after)
        voluntary = churn["sensors_changed_uav"] - forced
        out["leave"] = {
            "uav": leave,
            "forced": forced,
            "voluntary": voluntary,
            "voluntary_over_forced": voluntary / forced if forced else None,
            "cost_before": {f"{a:g}": bl.evaluate(points, before.paths).cost(a) for a in EXPONENTS},
            "cost_after": m["cost"],
            "longest_before": out["plans"]["16"]["longest"],
            "longest_after": m["longest"],
            "wall_s": after.wall_s,
            **{k: v for k, v in churn.items() if k != "moved_sensor_ids"},
        }
        immediate = _immediate(before, points, survivors)
        out["leave"]["immediate"] = {
            k: v for k, v in _churn(before, immediate).items() if k != "moved_sensor_ids"
        }
        # Every departure, not just the paper's: how many of the 15 subnets change.
        spread = []
        for gone in before.uavs:
            rest = [u for u in before.uavs if u != gone]
            spread.append(_churn(before, readapt(before, points, rest))["subnets_changed"])
        out["leave_any"] = {
            "subnets_changed_min": min(spread),
            "subnets_changed_median": statistics.median(spread),
            "subnets_changed_max": max(spread),
        }
        if figures is not None:
            _figures(figures, points, solved, immediate, after)
    return out


def _immediate(before: Solved, points: bl.Points, survivors: Sequence[str]) -> Solved:
    """The paper's figure 5: the departed UAV's sensors absorbed, before any rebalancing.

    A move budget of zero stops the planner right after the nearest-path insertion.
    """
    return readapt(before, points, survivors, max_evaluations=0)


def _figures(
    figures: Path, points: bl.Points, solved: Mapping[int, Solved], immediate: Solved, after: Solved
) -> None:
    figures.mkdir(parents=True, exist_ok=True)
    titles = {
        2: (solved.get(1), "Figure 2: one UAV"),
        3: (solved.get(10), "Figure 3: paths and subnets for ten UAVs"),
        4: (solved.get(16), "Figure 4: paths and subnets for sixteen UAVs"),
        5: (immediate, "Figure 5: after the departure of the UAV of subnet 10 (before rebalancing)"),
        6: (after, "Figure 6: final paths after the departure"),
    }
    for num, (s, title) in titles.items():
        if s is not None:
            draw(points, s, title, figures / f"paper_fig{num}.png")
    if 16 in solved:
        from planner import draw as pdraw

        pdraw.draw_pair(solved[16].plan, after.plan, dict(points), figures / "paper_fig4_vs_6.png",
                        titles=("sixteen UAVs (fig. 4)", "after UAV 10 left, rebalanced (fig. 6)"))


def draw(points: bl.Points, s: Solved, title: str, path: Path) -> None:
    """One PNG in the paper's style: one colour per UAV, sensors marked, UAV ids labelled."""
    try:
        from planner import draw as pdraw

        pdraw.draw_plan(s.plan, dict(points), path, title=title)
        return
    except ImportError:
        pass  # no planner.draw (or no matplotlib behind it): draw it here instead
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    cmap = plt.get_cmap("tab20")
    for i, (uav, seq) in enumerate(zip(s.uavs, s.paths, strict=True)):
        if not seq:
            continue
        xy = np.array([points[p] for p in (*seq, seq[0])])
        ax.plot(xy[:, 0], xy[:, 1], "-o", color=cmap(i % 20), ms=3, lw=1.2)
        cx, cy = xy[:-1].mean(axis=0)
        ax.annotate(uav.removeprefix("uav-"), (cx, cy), ha="center", fontsize=9, weight="bold")
    ax.set_title(title, fontsize=10)
    ax.set_aspect("equal")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fit_exponent(ns: Sequence[int], ts: Sequence[float]) -> float | None:
    pairs = [(math.log(n), math.log(t)) for n, t in zip(ns, ts, strict=True) if t > 0]
    if len(pairs) < 2:
        return None
    x, y = np.array(pairs).T
    return float(np.polyfit(x, y, 1)[0])


def speed_section(ns: Sequence[int], cap_s: float, repeats: int = 3) -> Json:
    """Wall time per phase on uniform fields (best of `repeats` up to N=2000), and its exponent in N."""
    out: Json = {"cap_s": cap_s, "repeats_up_to_2000": repeats, "runs": []}
    series: tuple[tuple[str, Callable[[int], int]], ...] = (
        ("K=10", lambda n: 10), ("K=N/100", lambda n: max(1, round(n / 100))))
    for label, kfun in series:
        last: tuple[int, float] | None = None
        times: list[tuple[int, float]] = []
        for n in ns:
            k = kfun(n)
            if last is not None and last[1] * (n / last[0]) ** 2 > cap_s:
                out["runs"].append({"series": label, "n": n, "k": k, "skipped": "projected over cap"})
                continue
            pts = uniform_field(n)
            # Best of a few runs: the machine is shared, and contention only ever adds time.
            runs = [solve(pts, uav_ids(k), phases=True) for _ in range(repeats if n <= 2000 else 1)]
            s = min(runs, key=lambda r: r.wall_s)
            ev = bl.evaluate(pts, s.paths)
            out["runs"].append(
                {"series": label, "n": n, "k": k, "wall_s": s.wall_s, "phases_s": dict(s.phases_s),
                 "wall_s_runs": [r.wall_s for r in runs], "longest": ev.longest, "total": ev.total}
            )
            last = (n, s.wall_s)
            times.append(last)
        big = [(n, t) for n, t in times if n >= 1000]
        out[f"exponent_{label}"] = _fit_exponent([n for n, _ in times], [t for _, t in times])
        out[f"exponent_1000plus_{label}"] = _fit_exponent([n for n, _ in big], [t for _, t in big])
        out[f"exponent_1000plus_range_{label}"] = [big[0][0], big[-1][0]] if big else None
        # Without the ruin-and-recreate rounds, whose default number shrinks as N grows.
        core = [(x["n"], x["wall_s"] - x["phases_s"].get("ruin_recreate", 0.0)) for x in out["runs"]
                if x["series"] == label and "wall_s" in x and x["n"] >= 1000]
        out[f"exponent_core_1000plus_{label}"] = _fit_exponent([n for n, _ in core], [t for _, t in core])
    return out


def adapt_section(n: int, k: int, changes: int, repeats: int) -> Json:
    """Time and churn of each of the four exceptions at N sensors and K UAVs."""
    pts = uniform_field(n)
    uavs = uav_ids(k)
    base = solve(pts, uavs)
    rng = np.random.default_rng(n * 1000 + k)
    gone_sensors = sorted(rng.choice(sorted(pts), size=changes, replace=False).tolist())
    fresh_xy = rng.uniform(0.0, 10_000.0, size=(changes, 2))
    fresh = {f"new{i:03d}": (float(x), float(y)) for i, (x, y) in enumerate(fresh_xy)}
    leaving = uavs[len(uavs) // 2]
    cases: dict[str, tuple[dict[str, bl.Point], list[str]]] = {
        "uav_leaves": (pts, [u for u in uavs if u != leaving]),
        "uav_enters": (pts, [*uavs, "uav-new"]),
        "sensors_leave": ({s: p for s, p in pts.items() if s not in gone_sensors}, uavs),
        "sensors_enter": ({**pts, **fresh}, uavs),
        # Several exceptions at once (the planner applies them in its fixed order).
        "combined": (
            {**{s: p for s, p in pts.items() if s not in gone_sensors}, **fresh},
            [u for u in uavs if u != leaving] + ["uav-new"],
        ),
    }
    out: Json = {"n": n, "k": k, "changes": changes, "plan_wall_s": base.wall_s, "cases": {}}
    for name, (new_pts, new_uavs) in cases.items():
        walls = []
        after = base
        for _ in range(repeats):
            after = readapt(base, new_pts, new_uavs)
            walls.append(after.wall_s)
        churn = _churn(base, after)
        # Sensors that had to move: the departed UAV's that are still there, and the newcomer's.
        # Added or removed sensors are not in both plans, so they never count as moved.
        must: set[str] = set()
        if leaving not in new_uavs:
            must |= base.subnet(leaving) & set(new_pts)
        if "uav-new" in new_uavs:
            must |= after.subnet("uav-new") & set(pts)
        forced = len(must) if name in ("uav_leaves", "uav_enters", "combined") else changes
        voluntary = len(set(churn["moved_sensor_ids"]) - must)
        ev = bl.evaluate(new_pts, after.paths)
        out["cases"][name] = {
            "wall_s_median": statistics.median(walls),
            "wall_s_max": max(walls),
            "forced": forced,
            "voluntary": voluntary,
            "voluntary_over_forced": voluntary / forced if forced else None,
            "subnets_changed": churn["subnets_changed"],
            "subnets_kept": churn["subnets_kept"],
            "cost_before": bl.evaluate(pts, base.paths).cost(4.0),
            "cost_after": ev.cost(4.0),
            "longest_after": ev.longest,
        }
    return out


def available(module: str) -> bool:
    """Whether an optional [bench] dependency can be imported."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def _ortools_row(pts: bl.Points, depot: bl.Point, m: int, limit_s: float, ours: float) -> Json:
    start = time.perf_counter()
    routes = bl.ortools_minmax_depot(pts, depot, m, limit_s)
    row: Json = {"limit_s": limit_s, "wall_s": time.perf_counter() - start}
    if routes is None:
        return {**row, "longest": None, "planner_over": None}
    theirs = bl.evaluate(pts, routes, depot).longest
    return {**row, "longest": theirs, "planner_over": ours / theirs}


def depot_section(
    small: Sequence[str], ms: Sequence[int], large: Sequence[str], ortools: bool,
    long_s: tuple[float, float] | None, budget: int = 0,
) -> Json:
    """Min-max with depot node 1: planner vs the best known solution and vs OR-Tools at equal time.

    With `long_s` = (small, large) OR-Tools also gets that fixed time, to show what time buys;
    with `budget` the planner runs the large cases again with that many ruin-and-recreate rounds.
    """
    refs = references()
    out: Json = {"cases": []}
    todo = [(name, m) for name in small for m in ms] + [(name, 10) for name in large]
    cache: dict[str, tuple[dict[str, bl.Point], bl.Point]] = {}
    for name, m in todo:
        if name not in cache:
            cache[name] = tsplib_instance(name)
        pts, depot = cache[name]
        ref = refs[(name, m)]
        ref_longest = check_reference(ref, pts, depot)
        s = solve(pts, uav_ids(m), minmax=True, depot=depot)
        ours = bl.evaluate(pts, s.paths, depot)
        row: Json = {
            "instance": name, "m": m, "reference": ref_longest,
            "reference_found_by": ref.get("found_by"), "planner": ours.longest,
            "planner_wall_s": s.wall_s, "ratio_to_reference": ours.longest / ref_longest,
            "planner_total": ours.total,
        }
        if budget and name in LARGE:
            # The target allows 30 s on these: what a larger ruin-and-recreate budget buys.
            sb = solve(pts, uav_ids(m), minmax=True, depot=depot, perturbations=budget)
            longest = bl.evaluate(pts, sb.paths, depot).longest
            row["planner_budget"] = {"perturbations": budget, "longest": longest, "wall_s": sb.wall_s,
                                     "ratio_to_reference": longest / ref_longest}
        if ortools:
            # OR-Tools' own clock starts after the model is built: give it the planner's time.
            row["ortools_equal_time"] = _ortools_row(pts, depot, m, s.wall_s, ours.longest)
            row["ratio_to_ortools"] = row["ortools_equal_time"]["planner_over"]
            if long_s is not None:
                limit = long_s[1] if name in LARGE else long_s[0]
                row["ortools_long"] = _ortools_row(pts, depot, m, limit, ours.longest)
        if not out["cases"]:
            out["crosscheck"] = {f"{name}/m{m}": cross_check(pts, s, m, depot)}
        out["cases"].append(row)
        print(f"  depot {name} m={m}: {row['ratio_to_reference']:.3f} of ref", file=sys.stderr)
    small_rows = [r for r in out["cases"] if r["instance"] in SMALL]
    if small_rows:
        out["mean_ratio_to_reference_mtsplib"] = statistics.fmean(r["ratio_to_reference"] for r in small_rows)
    vs = [r["ratio_to_ortools"] for r in out["cases"] if r.get("ratio_to_ortools") is not None]
    if vs:
        out["worst_ratio_to_ortools"] = max(vs)
    missing = [r for r in out["cases"] if "ortools_equal_time" in r and r["ratio_to_ortools"] is None]
    out["ortools_no_solution"] = len(missing)
    return out


def nodepot_section(
    instances: Sequence[tuple[str, Sequence[int]]], exponents: Sequence[float], runs: int,
    baselines: bool, budget: int = 0,
) -> Json:
    """The paper's problem (no depot) against K-means+elkai and one elkai tour cut into K paths."""
    out: Json = {"cases": [], "baselines": baselines}
    configs: list[tuple[str, dict[str, Any]]] = [(f"{a:g}", {"exponent": a}) for a in exponents]
    configs.append(("minmax", {"minmax": True}))
    for name, ks in instances:
        pts = nodepot_points(name)
        tour: list[str] | None = None
        tour_s = None
        if baselines:
            start = time.perf_counter()
            tour = bl.elkai_tour(pts, sorted(pts), runs=runs)
            tour_s = time.perf_counter() - start
        for k in ks:
            row: Json = {"instance": name, "n": len(pts), "k": k, "tour_s": tour_s, "planner": {}}
            better = None
            if tour is not None:
                start = time.perf_counter()
                cut = bl.evaluate(pts, bl.cut_tour(pts, tour, k))
                cut_s = time.perf_counter() - start
                start = time.perf_counter()
                km = bl.evaluate(pts, bl.kmeans_elkai(pts, k, runs=runs))
                km_s = time.perf_counter() - start
                better = min(cut.longest, km.longest)
                row["cut"] = {**cut.to_map(EXPONENTS), "wall_s": cut_s}
                row["kmeans_elkai"] = {**km.to_map(EXPONENTS), "wall_s": km_s}
                row["better_baseline_longest"] = better
            # Min-max also with `budget` R&R rounds (6000: `--effort quality`), and small fields
            # with 8 starts (PlannerParams.starts): where one start misses the best known min-max
            # value, more rounds or the best of eight seeds reach it (at 3-8x the time).
            extra = [("minmaxq", {"minmax": True, "perturbations": budget})] if budget else []
            if len(pts) <= 100:
                extra.append(("minmax8", {"minmax": True, "starts": 8}))
            for label, kwargs in configs + extra:
                s = solve(pts, uav_ids(k), **kwargs)
                m = measure(pts, s)
                m["longest_over_better_baseline"] = m["longest"] / better if better else None
                row["planner"][label] = m
                if not out["cases"] and label == configs[0][0]:
                    out["crosscheck"] = {f"{name}/k{k}": cross_check(pts, s, k)}
            out["cases"].append(row)
            r4 = row["planner"].get("4", row["planner"][configs[0][0]])
            if better:
                print(f"  nodepot {name} K={k}: {r4['longest_over_better_baseline']:.3f} of baseline", file=sys.stderr)
    return out


def cross_check(points: bl.Points, s: Solved, k: int, depot: bl.Point | None = None) -> Json:
    """The project's contract checker on one plan, and its lengths against our evaluator's."""
    from planner.check import check_plan, closed_length

    violations = check_plan(s.record.to_map(), dict(points), uav_ids(k))
    if violations:
        return {"valid": False, "violations": violations}
    theirs = [closed_length([points[x] for x in p], depot) for p in s.paths]
    ours = bl.evaluate(points, s.paths, depot)
    return {
        "valid": True,
        "max_agrees": abs(max(theirs) - ours.longest) <= 1e-6 * max(1.0, ours.longest),
        "sum_agrees": abs(sum(theirs) - ours.total) <= 1e-6 * max(1.0, ours.total),
    }


@dataclass(frozen=True)
class Preset:
    """What one run covers."""

    paper_ks: tuple[int, ...]
    speed_ns: tuple[int, ...]
    speed_cap_s: float
    adapt: tuple[int, int, int, int]  # n, k, changes, repeats
    depot_small: tuple[str, ...]
    depot_ms: tuple[int, ...]
    depot_large: tuple[str, ...]
    nodepot: tuple[tuple[str, tuple[int, ...]], ...]
    exponents: tuple[float, ...]
    lkh_runs: int
    ortools_long_s: tuple[float, float] | None  # extra OR-Tools runs at a fixed time (small, large)
    speed_repeats: int = 3  # best of this many runs per size up to N = 2000
    # Ruin-and-recreate rounds for a second run of the large depot cases and a min-max column of
    # the no-depot cases (`--effort quality`: QUALITY.perturbations); 0 skips both.
    quality_rounds: int = 0


PRESETS: dict[str, Preset] = {
    "full": Preset(
        paper_ks=(1, 10, 16), speed_ns=(125, 250, 500, 1000, 2000, 5000, 10000), speed_cap_s=120.0,
        adapt=(1000, 16, 10, 5), depot_small=SMALL, depot_ms=(2, 3, 5, 7), depot_large=LARGE,
        nodepot=tuple((n, (2, 3, 5, 7, 10)) for n in SMALL) + tuple((n, (10,)) for n in LARGE),
        exponents=EXPONENTS, lkh_runs=1, ortools_long_s=(2.0, 30.0), quality_rounds=6000,
    ),
    "quick": Preset(
        paper_ks=(1, 10, 16), speed_ns=(125, 250, 500, 1000, 2000), speed_cap_s=10.0,
        adapt=(1000, 16, 10, 3), depot_small=("eil51", "rat99"), depot_ms=(2, 5), depot_large=("pr1002",),
        nodepot=(("eil51", (3, 7)), ("berlin52", (5,)), ("pr1002", (10,))), exponents=(4.0,), lkh_runs=1,
        ortools_long_s=None, quality_rounds=2000,
    ),
    "smoke": Preset(
        paper_ks=(10, 16), speed_ns=(125, 250), speed_cap_s=5.0,
        adapt=(250, 4, 3, 1), depot_small=("eil51",), depot_ms=(3,), depot_large=(),
        nodepot=(("eil51", (3,)),), exponents=(4.0,), lkh_runs=1, ortools_long_s=None,
        speed_repeats=1,
    ),
}


def run(
    preset: Preset, sections: Sequence[str], figures: Path | None, ortools: bool, baselines: bool
) -> Json:
    """Run the chosen sections of one preset and return the results map."""
    results: Json = {}
    long_s = preset.ortools_long_s
    steps: dict[str, Callable[[], Json]] = {
        "paper": lambda: paper_section(read_points(FIELD124), preset.paper_ks, "uav-9", figures),
        "speed": lambda: speed_section(preset.speed_ns, preset.speed_cap_s, preset.speed_repeats),
        "adapt": lambda: adapt_section(*preset.adapt),
        "depot": lambda: depot_section(
            preset.depot_small, preset.depot_ms, preset.depot_large, ortools, long_s, preset.quality_rounds
        ),
        "nodepot": lambda: nodepot_section(
            preset.nodepot, preset.exponents, preset.lkh_runs, baselines, preset.quality_rounds
        ),
    }
    for name in sections:
        start = time.perf_counter()
        print(f"section {name} ...", file=sys.stderr)
        results[name] = steps[name]()
        results[name]["section_wall_s"] = time.perf_counter() - start
        print(f"section {name}: {results[name]['section_wall_s']:.1f} s", file=sys.stderr)
    return results


def _parse_param(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"Expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def provenance(watched: Sequence[str] = ("planner",)) -> Json:
    """The machine and commit of a run, and whether the code the numbers depend on was dirty."""
    import os
    import subprocess

    def git(*args: str) -> str:
        proc = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30, check=False)
        return proc.stdout.strip()

    return {
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_avg_at_start": list(os.getloadavg()),
        "commit": git("rev-parse", "--short", "HEAD"),
        "planner_dirty": bool(git("status", "--porcelain", "--", *watched)),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, run, write the JSON, print targets (and ratios against an older file)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a subset in under 2 minutes")
    size.add_argument("--smoke", action="store_true", help="tiny instances, for the test suite")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated sections of {SECTIONS}")
    ap.add_argument("--out", type=Path, default=None, help="result JSON (default benchmarks/out/planner[_quick].json)")
    ap.add_argument("--compare", type=Path, default=None, help="an older result JSON to print ratios against")
    ap.add_argument("--figures", type=Path, default=None, help="where to draw the paper's figures 2-6")
    ap.add_argument("--param", type=_parse_param, action="append", default=[], metavar="KEY=VALUE",
                    help="a PlannerParams field for every planner call (repeatable), e.g. rounds=4")
    ap.add_argument("--no-ortools", action="store_true", help="skip the OR-Tools baseline")
    ap.add_argument("--no-baselines", action="store_true", help="skip the elkai baselines")
    ap.add_argument("--summary", type=Path, default=None, help="also write a trimmed JSON (to commit)")
    ap.add_argument("--render", type=Path, default=None, help="print a result JSON as markdown tables and exit")
    args = ap.parse_args(argv)
    if args.render is not None:
        print(render_markdown(json.loads(args.render.read_text())))
        return 0
    name = "smoke" if args.smoke else "quick" if args.quick else "full"
    sections = [s for s in args.only.split(",") if s]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown sections {unknown}; expected some of {SECTIONS}")
    EXTRA_PARAMS.clear()
    EXTRA_PARAMS.update(dict(args.param))
    _params(4.0, False, None)  # fail now, not mid-run, on a bad --param
    ortools = not args.no_ortools and available("ortools")
    baselines = not args.no_baselines and available("elkai")
    out = args.out or BENCH / "out" / ("planner.json" if name == "full" else f"planner_{name}.json")
    doc: Json = {
        "bench": "planner",
        "preset": name,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(["python", "benchmarks/planner_bench.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": provenance(),
        "planner_params": dict(EXTRA_PARAMS),
        "ortools": ortools,
        "elkai": baselines,
    }
    started = time.perf_counter()
    doc["results"] = run(PRESETS[name], sections, args.figures, ortools, baselines)
    doc["wall_s"] = time.perf_counter() - started
    doc["targets"] = targets(doc["results"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summarise(doc), indent=1, sort_keys=True) + "\n")
    for t in doc["targets"]:
        value = "n/a" if t["value"] is None else f"{t['value']:.4g}"
        print(f"{'met    ' if t['met'] else 'NOT MET'}  {t['target']}: {value} (limit {t['limit']:g}{t['unit']})")
    if args.compare is not None:
        print("metric\told\tnew\tnew/old")
        for line in compare(doc, json.loads(args.compare.read_text())):
            print(line)
    print(f"wrote {out} in {doc['wall_s']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
