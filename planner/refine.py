"""refine(): a plan improved by the full search from its own paths, within a churn limit.

The agents fly a fast first plan or a local adaptation at once (the paper's minimal
disruption), then improve it in the background: ruin and recreate started from the plan's
own paths, keeping as the best only states that move at most `max_moved` sensors between
UAVs. Pure and deterministic: the seed derives from the inputs, so every agent that refines
the same plan for the same view gets the same plan, byte for byte.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np

from planner.adapt import _churn
from planner.model import AdaptResult, Plan, Point
from planner.params import PlannerParams
from planner.perturb import ruin_and_recreate
from planner.solve import build_tours, check_inputs, improve, overflow, tours_to_plan
from planner.tours import Tours

REFINED = "refined"


def refine(previous: Plan, sensors: Mapping[str, Point], uavs: Sequence[str],
           params: PlannerParams, max_moved: int,
           stop: Callable[[], bool] | None = None) -> AdaptResult:
    """`previous` (a plan of exactly these sensors and UAVs) improved by `params`' ruin and
    recreate rounds, moving at most `max_moved` sensors to another UAV; never worse.

    `stop` is asked between rounds: when it says so, planner.perturb.Stopped is raised (a
    refinement gives way to a change, and is thrown away)."""
    if max_moved < 0:
        raise ValueError(f"Expected max_moved >= 0, got {max_moved}")
    ids, ulist = check_inputs(sensors, uavs)
    held = previous.assignment()
    if sorted(held) != ids or sorted(p.uav for p in previous.paths) != ulist:
        raise ValueError("Expected a plan of exactly the given sensors and UAVs to refine")
    try:
        return _refine(previous, sensors, ids, ulist, params, max_moved, stop)
    except OverflowError:
        raise overflow(params) from None


def _refine(previous: Plan, sensors: Mapping[str, Point], ids: list[str], ulist: list[str],
            params: PlannerParams, max_moved: int,
            stop: Callable[[], bool] | None) -> AdaptResult:
    n = len(ids)
    index = {s: i for i, s in enumerate(ids)}
    xy = np.array([sensors[s] for s in ids], dtype=np.float64).reshape(n, 2)
    by_uav = {p.uav: p.sensors for p in previous.paths}
    routes = [[index[s] for s in by_uav[u]] for u in ulist]
    tours = build_tours(xy, routes, params, depot_first=True)
    origin = list(tours.route_of[:n])

    def allowed(t: Tours) -> bool:
        moved = 0
        for v in range(n):
            if t.route_of[v] != origin[v]:
                moved += 1
                if moved > max_moved:
                    return False
        return True

    quick = replace(params, rounds=2)
    # the seed from the inputs only: the same plan and view give the same search everywhere
    seed = params.seed + 7919 * n + 104729 * len(ulist)
    ruin_and_recreate(tours, params.perturbation_rounds(n), seed,
                      lambda t, routes, active: improve(t, routes, active, quick),
                      params.acceptance_threshold(), allowed, stop)
    new = tours_to_plan(tours, ids, ulist, sensors, params)
    if not new.cost < previous.cost:
        new = previous  # nothing better within the limit: the plan stays as it was
    moved = _churn(previous, new)
    return AdaptResult(new, len(moved), moved, (REFINED,) if new is not previous else ())
