"""planner.refine: never worse, within its churn limit, deterministic, and stoppable."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import FAST, PlannerParams, plan
from planner.perturb import Stopped
from planner.refine import refine

FIELD = {f"s{i:02d}": (float((i * 37) % 101) * 10.0, float((i * 61) % 97) * 10.0)
         for i in range(60)}
UAVS = ["uav-0", "uav-1", "uav-2", "uav-3"]


def test_refinement_improves_a_fast_plan_within_its_limit_and_repeats_exactly() -> None:
    fast = plan(FIELD, UAVS, FAST)
    a = refine(fast, FIELD, UAVS, PlannerParams(), max_moved=10)
    b = refine(fast, FIELD, UAVS, PlannerParams(), max_moved=10)
    assert a.plan == b.plan, "the same inputs give the same plan"
    assert a.plan.cost < fast.cost and a.churn <= 10 and a.applied == ("refined",)
    free = refine(fast, FIELD, UAVS, PlannerParams(), max_moved=len(FIELD))
    assert free.plan.cost <= a.plan.cost


def test_a_plan_that_cannot_improve_is_given_back_and_bad_inputs_are_refused() -> None:
    best = plan(FIELD, UAVS, PlannerParams())
    again = refine(best, FIELD, UAVS, PlannerParams(), max_moved=0)
    assert again.plan == best and again.churn == 0 and again.applied == ()
    with pytest.raises(ValueError, match="exactly the given sensors"):
        refine(best, {**FIELD, "x": (1.0, 1.0)}, UAVS, PlannerParams(), 5)
    with pytest.raises(ValueError, match="max_moved >= 0"):
        refine(best, FIELD, UAVS, PlannerParams(), -1)


def test_a_refinement_told_to_stop_stops() -> None:
    fast = plan(FIELD, UAVS, FAST)
    asked: list[int] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 3

    with pytest.raises(Stopped):
        refine(fast, FIELD, UAVS, PlannerParams(), 10, stop)
    assert len(asked) == 4


@settings(max_examples=15, deadline=None)
@given(st.integers(1, 4), st.integers(0, 8), st.integers(5, 40))
def test_refinement_is_never_worse_and_moves_at_most_its_limit(k: int, limit: int,
                                                               n: int) -> None:
    sensors = dict(list(FIELD.items())[:n])
    uavs = UAVS[:k]
    fast = plan(sensors, uavs, FAST)
    r = refine(fast, sensors, uavs, PlannerParams(perturbations=60), limit)
    assert r.plan.cost <= fast.cost and r.churn <= limit
    assert sorted(s for p in r.plan.paths for s in p.sensors) == sorted(sensors)
