"""adapt(): paper 2.2, the four exceptions applied in one fixed order, then a local rebalance.

The order is: UAVs leave, sensors leave, sensors enter (the orphans of departed UAVs with
them, as the paper's exception 1 says), UAVs enter. Removals go first so that nothing is
inserted next to, or costed against, a sensor or a path that is about to vanish; entering
sensors go before entering UAVs so that the path a new UAV splits is the longest one of the
full new field, and the new UAV takes a fair share of the newcomers too. Then only the paths
a change touched are re-optimised and balancing starts from their sensors (don't-look bits),
so paths far from the change stay exactly as they were (the paper's figures 4-6).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from planner.construct import split_subnet
from planner.geometry import nearest
from planner.model import AdaptResult, Plan, Point
from planner.params import PlannerParams
from planner.solve import build_tours, check_inputs, improve, overflow, plan, tours_to_plan

UAV_LEFT = "uav_left"
SENSORS_LEFT = "sensors_left"
SENSORS_ENTERED = "sensors_entered"
UAV_ENTERED = "uav_entered"
ORDER = (UAV_LEFT, SENSORS_LEFT, SENSORS_ENTERED, UAV_ENTERED)


def params_of(previous: Plan) -> PlannerParams:
    """Default parameters that keep the previous plan's objective (exponent, min-max, depot)."""
    return PlannerParams(exponent=previous.exponent, minmax=previous.minmax, depot=previous.depot)


def _churn(previous: Plan, new: Plan) -> tuple[str, ...]:
    before, after = previous.assignment(), new.assignment()
    return tuple(sorted(s for s in after if s in before and before[s] != after[s]))


def adapt(
    previous: Plan,
    sensors: Mapping[str, Point],
    uavs: Sequence[str],
    params: PlannerParams | None = None,
) -> AdaptResult:
    """The previous plan adapted to new sensors and UAVs (any difference at all, all at once).

    Without `params` the previous plan's exponent, min-max flag and depot are kept. The result
    is a pure function of its arguments.
    """
    params = params if params is not None else params_of(previous)
    try:
        return _adapt(previous, sensors, uavs, params)
    except OverflowError:
        raise overflow(params) from None


def _adapt(
    previous: Plan, sensors: Mapping[str, Point], uavs: Sequence[str], params: PlannerParams
) -> AdaptResult:
    ids, ulist = check_inputs(sensors, uavs)
    index = {s: i for i, s in enumerate(ids)}
    live = set(ulist)
    old_uavs = set(previous.uavs)
    before = previous.assignment()
    left = [u for u in previous.uavs if u not in live]
    entered = [u for u in ulist if u not in old_uavs]
    gone = sorted(s for s in before if s not in index)
    orphans = sorted(s for s in before if before[s] not in live and s in index)
    fresh = [s for s in ids if s not in before]
    applied = tuple(
        name for name, hit in zip(
            ORDER, (left, gone, fresh or orphans, entered), strict=True
        ) if hit
    )
    old_routes = {p.uav: [index[s] for s in p.sensors if s in index] for p in previous.paths}
    kept = [u for u in ulist if u in old_uavs]
    before_count = {p.uav: len(p.sensors) for p in previous.paths}
    if not any(old_routes[u] for u in kept):
        # Nothing survives to adapt from (an empty or fully replaced plan): plan afresh.
        new = plan(sensors, ulist, params)
        moved = _churn(previous, new)
        return AdaptResult(new, len(moved), moved, applied)

    n = len(ids)
    xy = np.array([sensors[s] for s in ids], dtype=np.float64).reshape(n, 2)
    routes = [old_routes.get(u, []) for u in ulist]
    touched = {r for r, u in enumerate(ulist) if u in old_uavs and len(routes[r]) != before_count[u]}
    tours = build_tours(xy, routes, params, depot_first=True)
    # Intra-path search restarts only where a path changed: the rest is still locally optimal.
    seeds: set[int] = set()
    for p in previous.paths:
        if p.uav in live and len(old_routes[p.uav]) != len(p.sensors):
            # The sensors on either side of each gap are the ends of a new edge.
            alive = [s in index for s in p.sensors]
            m = len(p.sensors)
            for t in range(m):
                if alive[t] and not (alive[(t + 1) % m] and alive[t - 1]):
                    seeds.add(index[p.sensors[t]])
    # A sensor that kept its id but moved shows as a whole path whose length no longer matches
    # the plan's: that path is re-optimised, and balanced from all of its sensors.
    stated = {p.uav: p.length for p in previous.paths}
    for r, u in enumerate(ulist):
        if (u in old_uavs and r not in touched and routes[r]
                and not math.isclose(tours.lengths[r], stated[u], rel_tol=1e-9, abs_tol=1e-6)):
            touched.add(r)
            seeds.update(tours.routes[r])

    # Exceptions 1 and 4: orphans and new sensors go to the nearest path, cheapest position.
    incoming = sorted(orphans + fresh, key=lambda s: index[s])
    if incoming:
        placed = np.array(sorted(v for r in routes for v in r if v < n), dtype=np.int64)
        near = nearest(xy[placed], xy[[index[s] for s in incoming]], 1)[:, 0]
        for s, t in zip(incoming, near.tolist(), strict=True):
            j = index[s]
            r = tours.route_of[int(placed[t])]
            tours.insert_cheapest(j, r)
            touched.add(r)
            route = tours.routes[r]
            at = tours.pos[j]
            seeds.update((j, route[at - 1], route[(at + 1) % len(route)]))

    # Exception 2: each new UAV (in id order) splits the longest path in two. A UAV whose
    # sensors all left is idle, so it takes half of the longest path the same way.
    emptied = [u for u in kept if not old_routes[u] and before_count[u] > 0]
    for u in sorted(entered + emptied):
        r_new = ulist.index(u)
        r_long = max(range(len(ulist)), key=lambda r: (tours.lengths[r], -r))
        members = tours.sensors_of(r_long)
        if len(members) < 2:
            continue
        stay, go = split_subnet(xy, members, params.seed)
        for r, part in ((r_long, stay), (r_new, go)):
            tours.set_sensors(r, part)
            touched.add(r)
            seeds.update(tours.routes[r])

    # Balancing starts from every sensor of a changed path, as the paper rebalances after each
    # exception; paths no move reaches keep their exact order.
    active = {v for r in touched for v in tours.sensors_of(r)}
    improve(tours, touched, seeds, params, active)
    new = tours_to_plan(tours, ids, ulist, sensors, params)
    moved = _churn(previous, new)
    return AdaptResult(new, len(moved), moved, applied)
