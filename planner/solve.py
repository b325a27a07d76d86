"""plan(): paper 2.1 initialisation, then balancing and local search under a move budget."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from planner.construct import kmeans, maximin_seeds, subnet_path
from planner.geometry import neighbour_lists
from planner.model import Plan, Point, make_plan, objective_key
from planner.params import PlannerParams
from planner.perturb import ruin_and_recreate
from planner.tours import Tours
from shared_state.checks import MAX_COORD_M as MAX_COORD  # the one bound, files and wire
from shared_state.plan import ID_RE


def check_inputs(sensors: Mapping[str, Point], uavs: Sequence[str]) -> tuple[list[str], list[str]]:
    """Validate ids and coordinates; return sorted sensor ids and sorted UAV ids."""
    if isinstance(uavs, str):
        raise ValueError(f"Expected a sequence of UAV ids, got the string {uavs!r}")
    if len(uavs) < 1:
        raise ValueError(f"Expected k >= 1 UAVs, got {len(uavs)}")
    ulist = sorted(uavs)
    if len(set(ulist)) != len(ulist):
        raise ValueError("Expected distinct UAV ids, got duplicates")
    for u in ulist:
        if not isinstance(u, str) or not ID_RE.match(u):
            raise ValueError(f"Expected a UAV id matching {ID_RE.pattern}, got {u!r}")
    ids = sorted(sensors)
    for s in ids:
        if not isinstance(s, str) or not ID_RE.match(s):
            raise ValueError(f"Expected a sensor id matching {ID_RE.pattern}, got {s!r}")
        x, y = sensors[s]
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"Expected finite coordinates for sensor {s!r}, got ({x}, {y})")
        if abs(x) > MAX_COORD or abs(y) > MAX_COORD:
            raise ValueError(f"Expected |coordinates| <= {MAX_COORD:g} for sensor {s!r}, got ({x}, {y})")
    return ids, ulist


def build_tours(
    xy: np.ndarray, routes: list[list[int]], params: PlannerParams, depot_first: bool = False
) -> Tours:
    """Wrap sensor routes (global indices) into Tours, adding a depot node per route if any.

    The depot goes where it adds least, or first (a previous plan's paths start there).
    """
    n = len(xy)
    xs = [float(v) for v in xy[:, 0]] if n else []
    ys = [float(v) for v in xy[:, 1]] if n else []
    if params.depot is not None:
        xs += [params.depot[0]] * len(routes)
        ys += [params.depot[1]] * len(routes)
    tours = Tours(xs, ys, n, [list(r) for r in routes], neighbour_lists(xy, params.neighbours),
                  params.exponent, params.minmax, params.max_evaluations)
    if params.depot is not None:
        for r in range(len(routes)):
            dep = n + r
            route = tours.routes[r]
            if depot_first:
                route.insert(0, dep)
            elif len(route) <= 1:
                route.append(dep)
            else:
                best_at, best_cost = 0, math.inf
                for t in range(len(route)):
                    u, w = route[t - 1], route[t]
                    c = tours.d(u, dep) + tours.d(dep, w) - tours.d(u, w)
                    if c < best_cost:
                        best_at, best_cost = t, c
                route.insert(best_at, dep)
            tours.reindex(r)
    if not math.isfinite(tours.cost()):
        raise OverflowError  # lengths**a beyond the float range (the callers say so in words)
    return tours


def improve(
    tours: Tours, routes: set[int], seeds: set[int] | None, params: PlannerParams,
    active: set[int] | None = None,
) -> set[int]:
    """Alternate intra-path 2-opt/Or-opt from `seeds` in `routes` and balancing between paths
    from `active` (both default to every sensor), until neither helps; returns routes changed."""
    touched: set[int] = set()
    dirty = set(routes)
    k = params.neighbours
    if active is None:
        active = set(range(tours.n)) if seeds is None else set(seeds)
    intra = seeds
    for _ in range(max(1, params.rounds)):
        for r in sorted(dirty):
            if tours.optimise_route(r, k, intra):
                touched.add(r)
        changed: set[int] = set()
        woken: set[int] = set()
        moves = tours.balance(active, changed, woken)
        moves += tours.two_opt_star(active | woken, changed, woken)
        touched |= changed
        if moves == 0 or tours.budget <= 0:
            return touched
        dirty, active, intra = changed, woken, woken
    for r in sorted(dirty):
        if tours.optimise_route(r, k, intra):
            touched.add(r)
    return touched


def tours_to_plan(
    tours: Tours, ids: list[str], ulist: list[str], sensors: Mapping[str, Point],
    params: PlannerParams,
) -> Plan:
    """Turn the tours back into a Plan (depot first, then the sensors in flying order)."""
    out: dict[str, list[str]] = {}
    for r, uav in enumerate(ulist):
        route = tours.routes[r]
        if params.depot is not None:
            at = next(t for t, v in enumerate(route) if v >= tours.n)
            route = route[at + 1:] + route[:at]
        out[uav] = [ids[v] for v in route]
    result = make_plan(out, sensors, params.exponent, params.depot, params.minmax)
    if not math.isfinite(result.cost):
        raise OverflowError
    return result


def plan(
    sensors: Mapping[str, Point], uavs: Sequence[str], params: PlannerParams | None = None
) -> Plan:
    """A fresh plan: K subnets and closed paths that (locally) minimise sum D_k^a (paper 2.1)."""
    params = params if params is not None else PlannerParams()
    try:
        return _plan(sensors, uavs, params)
    except OverflowError:
        raise overflow(params) from None


def overflow(params: PlannerParams) -> ValueError:
    """The error for fields whose path lengths**exponent exceed the float range."""
    return ValueError(
        f"Expected path lengths**{params.exponent:g} to stay finite; use min-max or a smaller "
        "exponent (or coordinates in larger units)"
    )


def _plan(sensors: Mapping[str, Point], uavs: Sequence[str], params: PlannerParams) -> Plan:
    ids, ulist = check_inputs(sensors, uavs)
    n = len(ids)
    xy = np.array([sensors[s] for s in ids], dtype=np.float64).reshape(n, 2)
    starts, rounds, evaluations = params.search_starts(n)
    each = replace(params, max_evaluations=evaluations)
    best = tours_to_plan(_search(xy, len(ulist), each, rounds), ids, ulist, sensors, params)
    for start in range(1, starts):
        tours = _search(xy, len(ulist), replace(each, seed=params.seed + start), rounds)
        candidate = tours_to_plan(tours, ids, ulist, sensors, params)
        # Compared on the lengths the plan states (recomputed from coordinates, so equal
        # plans compare equal); strict, so on a tie the lower seed stays.
        if (objective_key(candidate.lengths, params.exponent, params.minmax)
                < objective_key(best.lengths, params.exponent, params.minmax)):
            best = candidate
    return best


def _search(xy: np.ndarray, k: int, params: PlannerParams, rounds: int) -> Tours:
    """One start: seeds, K-means, hulls and insertion, local search, ruin and recreate."""
    n = len(xy)
    routes: list[list[int]] = [[] for _ in range(k)]
    if n:
        ke = min(k, n)
        seeds = maximin_seeds(xy, ke, params.seed, params.seed_swaps)
        labels = kmeans(xy, seeds, params.kmeans_iterations)
        # Cluster c goes to the c-th UAV in order of its lowest sensor index (deterministic).
        firsts = sorted((int(np.flatnonzero(labels == c)[0]), c) for c in range(ke))
        for r, (_, c) in enumerate(firsts):
            members = np.flatnonzero(labels == c)
            local = subnet_path(xy[members])
            routes[r] = [int(members[t]) for t in local]
    tours = build_tours(xy, routes, params)
    improve(tours, set(range(k)), None, params)
    if rounds:
        quick = replace(params, rounds=2)
        ruin_and_recreate(
            tours, rounds, params.seed,
            lambda t, routes, active: improve(t, routes, active, quick),
            params.acceptance_threshold(),
        )
    return tours
