"""adapt(): each exception, all at once, no change, empty previous, and the paper's locality."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from planner import FAST, Plan, PlannerParams, adapt, plan
from planner.adapt import ORDER
from tests.planner.strategies import check_valid, crossings, fields, uav_ids


def test_no_change_returns_the_same_paths(
    field124: dict[str, tuple[float, float]], plan16: Plan
) -> None:
    p = plan16
    r = adapt(p, field124, uav_ids(16))
    assert r.plan == p
    assert (r.churn, r.moved, r.applied) == (0, (), ())


def test_empty_previous_plans_afresh(square4: dict[str, tuple[float, float]]) -> None:
    empty = Plan(paths=())
    r = adapt(empty, square4, ["u0"])
    assert r.plan == plan(square4, ["u0"])
    assert r.churn == 0 and r.applied == ("sensors_entered", "uav_entered")


def test_uav_leaves_its_sensors_go_to_the_others(square4: dict[str, tuple[float, float]]) -> None:
    p = plan(square4, ["u0", "u1"])
    r = adapt(p, square4, ["u0"])
    assert r.plan.paths[0].length == 400.0 or abs(r.plan.paths[0].length - 400.0) < 1e-9
    gone = next(x for x in p.paths if x.uav == "u1").sensors
    assert r.moved == tuple(sorted(gone)) and r.churn == 2
    assert r.applied == ("uav_left", "sensors_entered")


def test_uav_enters_splits_the_longest_path(square4: dict[str, tuple[float, float]]) -> None:
    p = plan(square4, ["u0"])
    r = adapt(p, square4, ["u0", "u1"])
    assert sorted(len(x.sensors) for x in r.plan.paths) == [2, 2]
    assert r.churn == 2 and r.applied == ("uav_entered",)


def test_sensors_leave_and_enter(field124: dict[str, tuple[float, float]], plan16: Plan) -> None:
    p = plan16
    fewer = {s: v for s, v in field124.items() if s not in {"s000", "s001", "s002"}}
    r = adapt(p, fewer, uav_ids(16))
    check_valid(r.plan, fewer, uav_ids(16))
    assert r.applied == ("sensors_left",)
    more = dict(field124, n1=(5000.0, 5000.0), n2=(5100.0, 5050.0))
    r2 = adapt(p, more, uav_ids(16))
    check_valid(r2.plan, more, uav_ids(16))
    assert r2.applied == ("sensors_entered",)
    nearest = min(field124, key=lambda s: (field124[s][0] - 5000) ** 2 + (field124[s][1] - 5000) ** 2)
    owner = p.assignment()[nearest]
    assert r2.plan.assignment()["n1"] == owner or r2.churn > 0


def test_the_papers_scenario_is_local(
    field124: dict[str, tuple[float, float]], plan16: Plan
) -> None:
    """Figures 4-6: UAV 10 of 16 leaves; far-away subnets keep their paths."""
    uavs = uav_ids(16)
    p = plan16
    r = adapt(p, field124, [u for u in uavs if u != "uav-10"])
    check_valid(r.plan, field124, [u for u in uavs if u != "uav-10"])
    before = {x.uav: x.sensors for x in p.paths}
    unchanged = [x.uav for x in r.plan.paths if before[x.uav] == x.sensors]
    forced = len(before["uav-10"])
    assert r.churn - forced <= 2 * forced, "untouched UAVs move at most twice the forced sensors"
    assert len(unchanged) >= 2, "paths far from the change keep their paths"
    assert r.plan.cost > p.cost  # one UAV fewer for the same field


@settings(max_examples=40, deadline=None)
@given(
    before=fields(max_size=20), after=fields(max_size=20),
    k0=st.integers(min_value=0, max_value=5), k1=st.integers(min_value=1, max_value=5),
    shift=st.integers(min_value=0, max_value=3), depot=st.booleans(), minmax=st.booleans(),
)
def test_adapt_to_arbitrary_changes_is_valid(
    before: dict[str, tuple[float, float]], after: dict[str, tuple[float, float]],
    k0: int, k1: int, shift: int, depot: bool, minmax: bool,
) -> None:
    params = PlannerParams(depot=(500.0, 500.0) if depot else None, minmax=minmax,
                           perturbations=20)
    old_uavs = uav_ids(k0) if k0 else []
    previous = plan(before, old_uavs, params) if old_uavs else Plan(paths=())
    # Overlapping but different UAV sets: some leave, some stay, some are new.
    new_uavs = [f"uav-{i}" for i in range(shift, shift + k1)]
    r = adapt(previous, after, new_uavs, params)
    check_valid(r.plan, after, new_uavs)
    assert list(r.applied) == [a for a in ORDER if a in r.applied]
    assert r.churn == len(r.moved) and list(r.moved) == sorted(r.moved)
    assert adapt(previous, after, list(reversed(new_uavs)), params) == r, "deterministic"


def test_a_uav_whose_sensors_all_left_takes_half_of_the_longest_path(
    square4: dict[str, tuple[float, float]],
) -> None:
    field = dict(square4, e=(1000.0, 0.0), f=(1000.0, 10.0))
    p = plan(field, ["u0", "u1"])
    far = p.assignment()["e"]
    r = adapt(p, square4, ["u0", "u1"])
    assert r.applied == ("sensors_left",)
    assert len(dict((x.uav, x.sensors) for x in r.plan.paths)[far]) == 2, "not left idle"


@settings(max_examples=30, deadline=None)
@given(sensors=fields(max_size=20), k=st.integers(min_value=1, max_value=5),
       depot=st.booleans(), minmax=st.booleans())
def test_adapt_without_a_change_keeps_every_path(
    sensors: dict[str, tuple[float, float]], k: int, depot: bool, minmax: bool,
) -> None:
    params = PlannerParams(depot=(500.0, 500.0) if depot else None, minmax=minmax,
                           perturbations=20)
    p = plan(sensors, uav_ids(k), params)
    r = adapt(p, sensors, uav_ids(k), params)
    assert r.plan.paths == p.paths and r.churn == 0 and r.applied == ()


def test_a_sensor_that_moved_is_replanned_from(field124: dict[str, tuple[float, float]]) -> None:
    # Found by review: same id, new coordinates; the old path kept its order and crossed itself.
    uavs = [f"u{i}" for i in range(4)]
    before = plan(field124, uavs, FAST)
    moved = dict(field124)
    moved[before.paths[0].sensors[3]] = (9900.0, 9900.0)
    after = adapt(before, moved, uavs, FAST).plan
    check_valid(after, moved, uavs)
    for p in after.paths:
        assert crossings([moved[s] for s in p.sensors]) == 0, p.uav
