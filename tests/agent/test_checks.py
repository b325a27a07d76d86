"""The agent's pure defences, each on its own: plan verdicts, row admission, budgets, members."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.admission import Caps, admit, planned
from agent.budget import Bucket, Budgets
from agent.membership import Membership
from agent.planning import PaperPlanner
from agent.verify import Limits, cost, judge, mismatch, moved, path_length
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord

PLANNER = PaperPlanner()
FIELD = {f"s{i:02d}": (float((i * 37) % 100) * 10.0, float((i * 61) % 100) * 10.0)
         for i in range(24)}
UAVS = ("uav-0", "uav-1", "uav-2")


def skewed(plan: PlanRecord) -> PlanRecord:
    """Every sensor on the first UAV, in the plan's own order: a lying proposer's favourite."""
    ids = tuple(s for p in plan.paths for s in p.sensors)
    paths = (PathRecord(plan.paths[0].uav, ids, path_length(ids, FIELD)),
             *(PathRecord(p.uav, (), 0.0) for p in plan.paths[1:]))
    return PlanRecord(plan.epoch, plan.exponent, paths,
                      sum(p.length ** plan.exponent for p in paths), parent=plan.parent)


# ---- verify -------------------------------------------------------------------------


def test_the_planners_own_plans_match_the_view_they_were_made_for() -> None:
    first = PLANNER.first(FIELD, UAVS)
    assert mismatch(first, FIELD, UAVS, 4.0) is None
    assert mismatch(first, FIELD, UAVS[:2], 4.0) == "other UAVs"
    assert mismatch(first, {**FIELD, "s99": (1.0, 1.0)}, UAVS, 4.0) == "other sensors"
    moved_field = {**FIELD, "s03": (FIELD["s03"][0] + 50.0, FIELD["s03"][1])}
    assert mismatch(first, moved_field, UAVS, 4.0) == "other lengths"
    assert mismatch(first, FIELD, UAVS, 2.0) == "other objective"
    lied = replace(first, cost=first.cost * 0.5, digest="")
    assert mismatch(lied, FIELD, UAVS, 4.0) == "other cost"


def test_a_recomputed_plan_is_adopted_and_a_different_child_is_blamed() -> None:
    base = PLANNER.first(FIELD, UAVS)
    view = ("uav-0", "uav-1")
    ours = PLANNER.adapt(base, FIELD, view)
    assert judge(ours, ours, base, Limits()).adopt
    lie = skewed(ours)
    v = judge(lie, ours, base, Limits())
    assert not v.adopt and v.blame and v.rule == "not the recomputed plan"
    assert v.ratio is not None and v.ratio > 2.0


def test_a_first_plan_must_be_the_one_we_compute() -> None:
    ours = PLANNER.first(FIELD, UAVS)
    assert judge(ours, ours, None, Limits()).adopt
    other = PLANNER.first(FIELD, UAVS[::-1])  # same sets, same plan: the planner sorts ids
    assert judge(other, ours, None, Limits()).adopt
    v = judge(skewed(ours), ours, None, Limits())
    assert not v.adopt and v.blame


def test_a_plan_whose_parent_we_do_not_hold_is_bounded_by_cost() -> None:
    ours = PLANNER.first(FIELD, UAVS)
    elsewhere = PLANNER.adapt(PLANNER.first(FIELD, ("uav-0", "uav-1")), FIELD, UAVS)
    v = judge(elsewhere, ours, ours, Limits())
    assert v.rule in ("cost bound", "recomputed") and v.adopt and not v.blame
    bad = judge(skewed(elsewhere), ours, ours, Limits())
    assert not bad.adopt and not bad.blame and bad.rule == "cost bound"
    assert judge(skewed(elsewhere), ours, ours, Limits(cost_bound=1e9)).adopt


def test_a_refinement_must_cut_the_cost_and_move_few_sensors() -> None:
    held = PLANNER.first(FIELD, UAVS)
    paths = list(held.paths)
    # swap the first sensor of two paths: worse or better, it is no recomputed plan
    a, b = paths[0], paths[1]
    a2 = (b.sensors[0], *a.sensors[1:])
    b2 = (a.sensors[0], *b.sensors[1:])
    paths[0] = PathRecord(a.uav, a2, path_length(a2, FIELD))
    paths[1] = PathRecord(b.uav, b2, path_length(b2, FIELD))
    child = PlanRecord(held.epoch + 1, 4.0, tuple(paths),
                       sum(p.length ** 4.0 for p in paths), parent=held.digest)
    v = judge(child, held, held, Limits())
    assert v.rule == "refinement" and v.adopt == (cost(child) <= 0.995 * cost(held))
    assert moved(held, child) == 2
    assert not judge(child, held, held, Limits(min_gain=0.0, moved_share=0.0, moved_min=1)).adopt
    assert Limits().max_moved(124) == 62 and Limits().max_moved(4) == 8


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="cost_bound >= 1"):
        Limits(cost_bound=0.5)
    with pytest.raises(ValueError, match="min_gain"):
        Limits(min_gain=1.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 5), st.sets(st.sampled_from(sorted(FIELD)), min_size=1, max_size=24))
def test_planner_output_always_matches_its_view_and_skews_are_refused(
        k: int, ids: set[str]) -> None:
    sensors = {s: FIELD[s] for s in sorted(ids)}
    uavs = tuple(f"uav-{i}" for i in range(k))
    plan = PLANNER.first(sensors, uavs)
    assert mismatch(plan, sensors, uavs, 4.0) is None
    assert judge(plan, plan, None, Limits()).adopt
    lie = skewed(plan)
    if k > 1 and cost(lie) > 1.5 * cost(plan):
        assert not judge(lie, plan, plan, Limits()).adopt


# ---- admission ----------------------------------------------------------------------


def row(sid: str, present: bool = True, wall: int = 1, node: str = "uav-1",
        x: float = 0.0) -> SensorRecord:
    return SensorRecord(sid, x, 0.0, present, Hlc(wall, 0, node), node)


def uav_row(uid: str, inc: int = 5) -> UavRecord:
    return UavRecord(uid, "active", 0.0, 0.0, 1.0, inc, 0)


def test_uav_rows_are_taken_from_their_owner_only() -> None:
    delta = FleetState.of([], [uav_row("uav-1"), uav_row("uav-2", 2**61)])
    got = admit(FleetState(), delta, "uav-1", 1000)
    assert list(got.delta.uavs) == ["uav-1"] and got.foreign_uavs == 1


def test_the_planner_counts_a_writers_first_changes_only_and_operators_always() -> None:
    initial = {"a": (0.0, 0.0), "b": (0.0, 0.0), "c": (0.0, 0.0)}
    state = FleetState.of([
        row("a", present=False, wall=3), row("b", present=False, wall=5),  # uav-1 removes two
        row("c", wall=1, x=7.0),  # moves one: a change too
        row("n1", wall=2), row("n2", wall=4),  # and adds two
        row("o1", wall=9, node="ops"), row("o2", present=False, wall=9, node="ops"),
    ])
    view, over = planned(state, initial, Caps(additions=2, removals=1))
    # uav-1's changes in stamp order: c (1), n1 (2), a- (3), n2 (4), b- (5): c and n1 are
    # its two additions, a its one removal; n2 and the removal of b are left out
    assert view == {"b": (0.0, 0.0), "c": (7.0, 0.0), "n1": (0.0, 0.0), "o1": (0.0, 0.0)}
    assert over == {"uav-1": 2}
    assert planned(state, initial, Caps(10, 10))[0].keys() == {"c", "n1", "n2", "o1"}


def test_planned_views_agree_whenever_the_states_do() -> None:
    initial = {f"s{i}": (float(i), 0.0) for i in range(5)}
    rows = [row(f"s{i}", present=i % 2 == 0, wall=10 + i, node=f"uav-{i % 3}", x=float(i))
            for i in range(5)] + [row(f"n{i}", wall=i, node="uav-1") for i in range(8)]
    a = FleetState.of(rows)
    b = FleetState.of(list(reversed(rows)))
    assert planned(a, initial, Caps(3, 1)) == planned(b, initial, Caps(3, 1))


def test_a_sensor_reported_far_outside_the_field_is_left_out() -> None:
    from agent.admission import Area

    area = Area.around([(0.0, 0.0), (1000.0, 0.0)], 0.5, 100.0)
    assert area is not None and area.holds(-499.0, 0.0) and not area.holds(-501.0, 0.0)
    assert Area.around([], 0.5, 100.0) is None
    delta = FleetState.of([row("near", x=1200.0), row("far", x=1e8),
                           row("op", x=1e8, node="ops")])
    got = admit(FleetState(), delta, "uav-1", 1000, area=area)
    assert set(got.delta.sensors) == {"near", "op"} and got.far == 1, \
        "an operator may add anywhere"


def test_rows_from_the_future_and_beyond_the_cap_are_left_out(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import agent.admission as adm

    monkeypatch.setattr(adm, "MAX_SENSORS", 3)
    held = FleetState.of([row("a"), row("b")])
    delta = FleetState.of([row("c", wall=2), row("d", wall=2), row("z", wall=10**9)])
    got = admit(held, delta, "uav-1", 1000)
    assert set(got.delta.sensors) == {"c"} and got.over_cap == 1 and got.future == 1
    assert got.refused == 2


# ---- budgets ------------------------------------------------------------------------


def test_a_bucket_bursts_then_refills_at_its_rate() -> None:
    b = Bucket(rate=2.0, burst=3.0, tokens=3.0, at=0.0)
    assert [b.take(0.0) for _ in range(4)] == [True, True, True, False]
    assert b.take(0.5) and not b.take(0.5), "one token after half a second at 2 per second"
    assert b.take(10.0, 3.0) and not b.take(10.0), "refilled to the burst, not beyond"


def test_budgets_keep_at_most_max_keys() -> None:
    bs = Budgets(1.0, 1, max_keys=2)
    assert bs.take("a", 0.0) and bs.take("b", 0.0) and not bs.take("a", 0.0)
    assert bs.take("c", 0.0) and list(bs.buckets) == ["a", "c"] and bs.refused == 1


# ---- membership ---------------------------------------------------------------------

STEPS = [
    # (action, uav, arg, now, live after)
    ("token", "u1", 0, 0.0, ()),  # a token alone: nobody
    ("status", "u1", 7, 0.1, ("u1",)),
    ("status", "u1", 6, 0.2, ("u1",)),  # an older life: ignored
    ("leaving", "u1", 6, 0.3, ("u1",)),  # an older life's leave: ignored
    ("lost", "u1", 0, 0.4, ()),  # its token vanished: its heartbeats are void
    ("token", "u1", 0, 0.5, ()),  # back, but no heartbeat since
    ("status", "u1", 7, 0.6, ("u1",)),
    ("planned", "", 0, 0.7, ()),  # a plan without u1 (we still hold its token)
    ("status", "u1", 7, 0.8, ("u1",)),  # evidence newer than that plan
    ("leaving", "u1", 7, 0.9, ()),
    ("status", "u1", 7, 20.0, ("u1",)),
    ("tick", "", 0, 25.1, ()),  # no heartbeat for status_timeout_s
]


def test_membership_rules_step_by_step() -> None:
    m = Membership("me", status_timeout_s=5.0)
    for action, uav, arg, now, want in STEPS:
        if action == "token":
            m.token_appeared(uav, now)
        elif action == "lost":
            m.token_vanished(uav)
        elif action in ("status", "leaving"):
            m.heard(uav, arg, action == "leaving", now)
        elif action == "planned":
            m.planned(("me",), now)
        assert m.live({}, False, now) == ("me", *want), (action, uav, now)
    assert m.live({}, True, 25.1) == ()
