"""The pure checkers on tiny hand-written histories: each law has a passing and a failing case."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_harness.checkers import (
    SPREAD_S,
    check_agreement,
    check_all,
    check_churn,
    check_convergence,
    check_coverage,
    check_kill_targets,
    check_messages,
    check_nothing_lost,
    check_partition_sides,
    check_revisits,
    check_separation,
    convergence_times,
    exit_code,
    measure_all,
    quantile,
    verdict,
)

P1 = {"uav-0": ["a", "b"], "uav-1": ["c", "d"]}  # square4 split between two UAVs
P2 = {"uav-0": ["a", "b", "c", "d"]}  # after uav-1 is gone: uav-0 takes everything
P3 = {"uav-0": ["a", "d"], "uav-1": ["b", "c"]}  # a reshuffle: 2 sensors move


def run(t: float = 0.0) -> dict[str, Any]:
    return {"t": t, "kind": "run", "uavs": ["uav-0", "uav-1"], "sensors": ["a", "b", "c", "d"]}


def plan(t: float, uav: str, epoch: int, digest: str, paths: dict[str, list[str]]) -> dict[str, Any]:
    return {"t": t, "kind": "plan", "uav": uav, "epoch": epoch, "digest": digest, "paths": paths,
            "source": "put"}


def status(t: float, uav: str, epoch: int, digest: str) -> dict[str, Any]:
    return {"t": t, "kind": "status", "uav": uav, "epoch": epoch, "digest": digest}


def converged_two() -> list[dict[str, Any]]:
    """Both UAVs adopt plan e1 one second after the start."""
    return [run(), plan(1.0, "uav-0", 1, "e1", P1), status(1.2, "uav-1", 1, "e1")]


def test_agreement_true_when_every_live_uav_holds_one_plan() -> None:
    c = check_agreement(converged_two())
    assert c.valid is True and c.detail["plans"] == [[1, "e1"]]


def test_agreement_false_on_two_plans_and_unknown_on_a_silent_uav() -> None:
    h = [*converged_two(), plan(2.0, "uav-0", 2, "e2", P3)]
    assert check_agreement(h).valid is False
    assert check_agreement([run(), status(1.0, "uav-0", 1, "e1")]).valid is None


def test_a_plan_still_spreading_at_the_end_is_judged_from_just_before_it() -> None:
    # uav-0 adopts a refinement 30 ms before the final mark; uav-1's status with it is not out
    h = [*converged_two(), status(3.0, "uav-1", 1, "e1"), plan(3.97, "uav-0", 2, "e2", P3),
         {"t": 4.0, "kind": "phase", "name": "final"}, status(4.01, "uav-1", 1, "e1")]
    for check in (check_agreement, check_coverage):
        assert check(h).valid is True, check(h)
    assert check_agreement(h).detail["plans"] == [[1, "e1"]]
    # the same plan out for longer than SPREAD_S before the end: a disagreement
    mark = 3.97 + SPREAD_S + 0.01
    late = [*h[:-2], {"t": mark, "kind": "phase", "name": "final"}, status(mark, "uav-1", 1, "e1")]
    assert check_agreement(late).valid is False


def test_agreement_ignores_dead_uavs_and_uses_the_highest_key_reported() -> None:
    h = [*converged_two(), {"t": 3.0, "kind": "uav_down", "uav": "uav-1"},
         plan(3.5, "uav-0", 2, "e2", P2), status(3.6, "uav-0", 1, "e1")]  # a late, stale status
    c = check_agreement(h)
    assert c.valid is True and c.detail["plans"] == [[2, "e2"]]


def test_coverage_true_false_unknown() -> None:
    assert check_coverage(converged_two()).valid is True
    dead = [*converged_two(), {"t": 2.0, "kind": "sensor_down", "sensor": "d"}]
    c = check_coverage(dead)
    assert c.valid is False and "dead or unknown sensors on a path: ['d']" in c.detail["errors"]
    assert check_coverage([run(), status(1, "uav-0", 1, "x"), status(1, "uav-1", 1, "x")]).valid is None


def test_coverage_false_when_a_plan_still_has_a_dead_uav() -> None:
    h = [*converged_two(), {"t": 2.0, "kind": "uav_down", "uav": "uav-1"}]
    c = check_coverage(h)
    assert c.valid is False and "plan UAVs ['uav-0', 'uav-1'] != live UAVs ['uav-0']" in c.detail["errors"]


def test_coverage_false_on_a_sensor_on_two_paths_or_none() -> None:
    bad = {"uav-0": ["a", "b", "c"], "uav-1": ["c"]}
    h = [run(), plan(1.0, "uav-0", 1, "e1", bad), status(1.0, "uav-1", 1, "e1")]
    errors = check_coverage(h).detail["errors"]
    assert "sensors on two paths: ['c']" in errors and "live sensors on no path: ['d']" in errors


def finals(produced: int, held: list[int], delivered: list[int]) -> list[dict[str, Any]]:
    return [{"t": 9.0, "kind": "field_final", "sensors": {"a": {"produced": produced, "held": held}}},
            {"t": 9.0, "kind": "ground_final", "delivered": {"a": delivered}}]


def test_nothing_lost_counts_delivered_and_held() -> None:
    c = check_nothing_lost(finals(5, [4, 5], [1, 2, 3]))
    assert c.valid is True and (c.detail["produced"], c.detail["delivered"], c.detail["held"]) == (5, 3, 2)
    lost = check_nothing_lost(finals(5, [5], [1, 2]))
    assert lost.valid is False and lost.detail["lost_by_sensor"] == {"a": [3, 4]}
    assert check_nothing_lost(finals(5, [], [])[:1]).valid is None


def test_convergence_latency_from_each_change_to_the_next_agreement() -> None:
    h = [*converged_two(), {"t": 5.0, "kind": "uav_down", "uav": "uav-1"},
         plan(5.25, "uav-0", 2, "e2", P2)]
    c = check_convergence(h)
    assert c.valid is True and c.detail["initial_s"] == pytest.approx(1.2)
    assert c.detail["p50_s"] == pytest.approx(0.25) and c.detail["by_change"] == [["uav_down", "uav-1", 0.25]]


def test_convergence_false_when_the_last_change_never_converged() -> None:
    h = [*converged_two(), {"t": 5.0, "kind": "uav_down", "uav": "uav-1"}]
    c = check_convergence(h)
    assert c.valid is False and c.detail["never_converged"] == ["uav_down"]


def test_no_convergence_during_a_partition_only_after_heal() -> None:
    h = [*converged_two(), {"t": 3.0, "kind": "partition", "groups": [["uav-0"], ["uav-1"]]},
         plan(3.5, "uav-0", 2, "e2", P2), status(3.6, "uav-1", 1, "e1"), {"t": 4.0, "kind": "heal"},
         plan(4.4, "uav-0", 3, "e3", P3), status(4.6, "uav-1", 3, "e3")]
    times = convergence_times(h)
    assert [(c["kind"], round(lat or -1, 3)) for c, lat in times] == [("run", 1.2), ("heal", 0.6)]


def test_each_partition_side_agrees_on_its_own_plan() -> None:
    split = {"t": 3.0, "kind": "partition", "groups": [["uav-0"], ["uav-1"]]}
    alone0, alone1 = {"uav-0": ["a", "b", "c", "d"]}, {"uav-1": ["a", "b", "c", "d"]}
    h = [*converged_two(), split, plan(3.5, "uav-0", 2, "s0", alone0),
         plan(3.8, "uav-1", 2, "s1", alone1), {"t": 5.0, "kind": "heal"}]
    c = check_partition_sides(h)
    assert c.valid is True and c.detail["partitions"][0]["latency_s"] == [0.5, 0.8]
    one_side = [*converged_two(), split, plan(3.5, "uav-0", 2, "s0", alone0), {"t": 5.0, "kind": "heal"}]
    assert check_partition_sides(one_side).detail["never_agreed"] == [["uav-1"]]
    assert check_partition_sides(converged_two()).valid is None


def test_messages_counted_between_change_and_convergence() -> None:
    h = [*converged_two(), {"t": 5.0, "kind": "uav_down", "uav": "uav-1"},
         {"t": 5.1, "kind": "gossip", "uav": "uav-0"}, plan(5.25, "uav-0", 2, "e2", P2),
         {"t": 7.0, "kind": "gossip", "uav": "uav-0"}]
    c = check_messages(h)
    # initial: plan at 1.0 (one message); after the loss: gossip + plan = 2
    assert c.valid is True and c.detail["max"] == 2 and c.detail["mean"] == 1.5
    assert c.detail["totals"] == {"plan": 2, "gossip": 2}


def test_churn_counts_sensors_that_changed_uav_split_by_cause() -> None:
    # e1 -> e2 keeps the sensors and the UAVs: a refinement; e2 -> e3 follows a new sensor.
    p4 = {"uav-0": ["a", "e"], "uav-1": ["b", "c", "d"]}
    h = [*converged_two(), plan(3.0, "uav-0", 2, "e2", P3), status(3.1, "uav-1", 2, "e2"),
         {"t": 4.0, "kind": "sensor_up", "sensor": "e"},
         plan(5.0, "uav-0", 3, "e3", p4), status(5.1, "uav-1", 3, "e3")]
    c = check_churn(h)
    assert c.valid is True
    assert c.detail["refinements"] == [2] and c.detail["refinement_churn"] == 2
    assert c.detail["transitions"] == [1] and c.detail["total"] == 1
    assert c.detail["most_refinements_per_change"] == 1
    assert check_churn([run()]).valid is None


def test_churn_false_when_the_fleet_refines_more_than_allowed_after_one_change() -> None:
    h = converged_two()
    for i, paths in enumerate([P3, P1, P3, P1], start=2):
        h += [plan(2.0 + i, "uav-0", i, f"e{i}", paths), status(2.1 + i, "uav-1", i, f"e{i}")]
    assert check_churn(h).valid is False
    assert check_churn(h, max_refinements=4).valid is True


def test_revisits_interval_and_unvisited_sensors() -> None:
    visits = [{"t": t, "kind": "visit", "sensor": s, "uav": "uav-0"}
              for t, s in [(1, "a"), (2, "b"), (3, "c"), (4, "d"), (5, "a"), (7, "a")]]
    c = check_revisits([run(), *visits])
    assert c.valid is True and c.detail["mean_interval_s"] == {"a": 3.0}
    assert c.detail["max_interval_s"] == 4.0
    missing = check_revisits([run(), *visits[:3]])
    assert missing.valid is False and missing.detail["unvisited"] == ["d"]
    dead = check_revisits([run(), *visits[:3], {"t": 9, "kind": "sensor_down", "sensor": "d"}])
    assert dead.valid is True
    assert check_revisits([run()]).valid is None


def test_verdict_and_exit_codes() -> None:
    checks = check_all([*converged_two(), *finals(1, [1], [])])
    assert verdict(checks) is None  # no visits: revisits unknown
    assert verdict([c for c in checks if c.name != "revisits"]) is True
    assert [exit_code(v) for v in (True, False, None)] == [0, 1, 2]


def test_history_order_does_not_matter() -> None:
    h = converged_two()
    assert check_agreement(list(reversed(h))).to_map() == check_agreement(h).to_map()


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=50), st.floats(0, 1))
def test_quantile_is_between_min_and_max(xs: list[float], q: float) -> None:
    v = quantile(xs, q)
    assert min(xs) <= v <= max(xs)
    assert quantile(xs, 0.0) == min(xs) and quantile(xs, 1.0) == max(xs)


@given(st.lists(st.sampled_from([True, False, None]), max_size=8))
def test_verdict_is_false_dominant_then_unknown(vs: list[bool | None]) -> None:
    from sim_harness.checkers import Check
    v = verdict([Check(str(i), x) for i, x in enumerate(vs)])
    assert v is (False if False in vs else None if None in vs else True)


@st.composite
def histories(draw: st.DrawFn) -> list[dict[str, Any]]:
    """Random small histories over square4: plans, statuses, losses and sensor deaths."""
    events: list[dict[str, Any]] = [run()]
    plans = {"e1": (1, P1), "e2": (2, P2), "e3": (3, P3)}
    n = draw(st.integers(0, 12))
    for i in range(n):
        t = 1.0 + i * 0.5
        kind = draw(st.sampled_from(["plan", "status", "uav_down", "sensor_down"]))
        if kind in ("plan", "status"):
            uav = draw(st.sampled_from(["uav-0", "uav-1"]))
            d = draw(st.sampled_from(sorted(plans)))
            e, paths = plans[d]
            events.append(plan(t, uav, e, d, paths) if kind == "plan" else status(t, uav, e, d))
        elif kind == "uav_down":
            events.append({"t": t, "kind": "uav_down", "uav": "uav-1"})
        else:
            events.append({"t": t, "kind": "sensor_down", "sensor": draw(st.sampled_from("abcd"))})
    if draw(st.booleans()):  # the harness's end of the run, somewhere among the records
        events.append({"t": 0.75 + 0.5 * draw(st.integers(0, n)), "kind": "phase", "name": "final"})
    return events


@given(histories(), st.randoms(use_true_random=False))
def test_every_checker_ignores_the_order_records_arrive_in(h: list[dict[str, Any]], rnd: Any) -> None:
    shuffled = list(h)
    rnd.shuffle(shuffled)
    assert [c.to_map() for c in check_all(shuffled)] == [c.to_map() for c in check_all(h)]


@given(histories())
def test_each_change_gets_one_nonnegative_latency_or_none(h: list[dict[str, Any]]) -> None:
    times = convergence_times(h)
    changes = [e for e in h if e["kind"] in ("run", "uav_down", "sensor_down")]
    assert len(times) == len(changes)
    assert all(lat is None or lat >= 0 for _, lat in times)
    # the last change converged exactly when the end state is converged (or it never did)
    c = check_convergence(h)
    assert c.valid is (times[-1][1] is not None)


@given(histories())
def test_agreement_true_iff_all_live_uavs_hold_the_same_highest_plan(h: list[dict[str, Any]]) -> None:
    marks = [e["t"] for e in h if e["kind"] == "phase"]
    if marks:  # judged before the first report of a plan first reported after end - SPREAD_S
        first: dict[tuple[int, str], float] = {}
        for e in sorted(h, key=lambda e: e["t"]):
            if e["kind"] in ("plan", "status"):
                first.setdefault((e["epoch"], e["digest"]), e["t"])
        cut = min((t for t in first.values() if t > marks[0] - SPREAD_S), default=float("inf"))
        h = [e for e in h if e["t"] < cut]
    live = {"uav-0"} | ({"uav-1"} if not any(e["kind"] == "uav_down" for e in h) else set())
    best: dict[str, tuple[int, str]] = {}
    for e in h:
        if e["kind"] in ("plan", "status"):
            best[e["uav"]] = max(best.get(e["uav"], (-1, "")), (e["epoch"], e["digest"]))
    expected = None if any(u not in best for u in live) else len({best[u] for u in live}) == 1
    assert check_agreement(h).valid is expected


@given(st.integers(0, 30), st.sets(st.integers(1, 30)), st.sets(st.integers(1, 30)))
def test_nothing_lost_iff_every_reading_is_delivered_or_held(
        produced: int, held: set[int], delivered: set[int]) -> None:
    c = check_nothing_lost(finals(produced, sorted(held), sorted(delivered)))
    assert c.valid is all(q in held or q in delivered for q in range(1, produced + 1))


# ---- copters: minimum 3-D separation, kill -9 to a new target ------------------------------

def pos(t: float, uav: str, x: float, y: float, z: float) -> dict[str, Any]:
    return {"t": t, "kind": "position", "uav": uav, "x": x, "y": y, "z": z}


def mav_run(limit: float = 3.0) -> dict[str, Any]:
    return {**run(), "vehicle": "mavlink", "min_separation_m": limit}


def track(uav: str, points: list[tuple[float, float, float, float]]) -> list[dict[str, Any]]:
    return [pos(t, uav, x, y, z) for t, x, y, z in points]


# (case, track of uav-0, track of uav-1, least distance, valid at a 3 m limit)
SEPARATION_CASES = [
    ("hovering 10 m apart", [(0, 0, 0, 30), (1, 0, 0, 30)], [(0, 10, 0, 30), (1, 10, 0, 30)],
     10.0, True),
    # crossing at the same point between two samples: the exact minimum, not the samples'
    ("crossing at one altitude", [(0, -10, 0, 30), (1, 10, 0, 30)],
     [(0, 0, -10, 30), (1, 0, 10, 30)], 0.0, False),
    ("crossing one layer apart", [(0, -10, 0, 30), (1, 10, 0, 30)],
     [(0, 0, -10, 35), (1, 0, 10, 35)], 5.0, True),
    # samples not aligned: uav-1 sampled at 0.5 s only in the middle, still a straight line
    ("unaligned samples", [(0, -10, 0, 30), (1, 10, 0, 30)],
     [(0, 0, -10, 34), (0.5, 0, 0, 34), (1, 0, 10, 34)], 4.0, True),
    # one copter landed under the other's path: on the ground is not a conflict
    ("landed below", [(0, 0, 0, 0.0), (1, 0, 0, 0.0)], [(0, -5, 0, 30), (1, 5, 0, 30)],
     None, None),
    # a gap longer than TRACK_GAP_S is not a straight line: no distance is claimed in it
    ("gap in a track", [(0, -10, 0, 30), (5, 10, 0, 30)], [(0, 0, -10, 30), (5, 0, 10, 30)],
     None, None),
]


@pytest.mark.parametrize(("case", "a", "b", "least", "valid"), SEPARATION_CASES,
                         ids=[c[0] for c in SEPARATION_CASES])
def test_separation_table(case: str, a: list[tuple[float, float, float, float]],
                          b: list[tuple[float, float, float, float]], least: float | None,
                          valid: bool | None) -> None:
    c = check_separation([mav_run(), *track("uav-0", a), *track("uav-1", b)])
    assert c.valid is valid, c.detail
    if least is None:
        assert "min_m" not in c.detail
    else:
        assert c.detail["min_m"] == pytest.approx(least, abs=1e-6)
        assert c.detail["pair"] == ["uav-0", "uav-1"] and c.detail["limit_m"] == 3.0


def test_separation_is_the_least_over_every_pair_and_the_limit_comes_from_the_run() -> None:
    h = [mav_run(limit=6.0), *track("uav-0", [(0, 0, 0, 30), (1, 0, 0, 30)]),
         *track("uav-1", [(0, 0, 0, 35), (1, 0, 0, 35)]),
         *track("uav-2", [(0, 0, 0, 45), (1, 0, 0, 45)])]
    c = check_separation(h)
    assert (c.valid, c.detail["min_m"], c.detail["pair"]) == (False, 5.0, ["uav-0", "uav-1"])
    assert c.detail["pairs"] == {"uav-0|uav-1": 5.0, "uav-0|uav-2": 15.0, "uav-1|uav-2": 10.0}


def test_separation_unknown_with_fewer_than_two_copters() -> None:
    c = check_separation([mav_run(), *track("uav-0", [(0, 0, 0, 30), (1, 0, 0, 30)])])
    assert c.valid is None and c.detail["reason"] == "fewer than two copters tracked"


def test_separation_and_kill_targets_judge_only_runs_with_copters() -> None:
    sim = check_all(converged_two())
    assert "separation" not in [c.name for c in sim]
    assert "kill_to_new_target" not in [m.name for m in measure_all(converged_two())]
    h = [mav_run(), *converged_two()[1:]]
    assert check_all(h)[-1].name == "separation" and check_all(h)[-1].valid is None


def target(t: float, uav: str, sensor: str | None) -> dict[str, Any]:
    return {"t": t, "kind": "autopilot", "event": "target", "uav": uav, "sensor": sensor}


def test_kill_to_new_target_times_the_first_target_and_the_first_at_an_orphan() -> None:
    h = [mav_run(), *converged_two()[1:], target(1.5, "uav-0", "a"),
         {"t": 2.0, "kind": "uav_down", "uav": "uav-1", "how": "kill9"},
         target(2.1, "uav-0", "c"),  # before uav-0 holds a plan without uav-1: not counted
         target(2.15, "uav-1", "c"),  # the dead UAV's own autopilot: not a survivor
         plan(2.2, "uav-0", 2, "e2", P2),
         target(2.4, "uav-0", "b"), target(3.0, "uav-0", "d")]
    m = check_kill_targets(h)
    assert m.valid is True
    assert m.detail["kills"] == [{"uav": "uav-1", "first_target_s": 0.4, "orphan_target_s": 1.0,
                                  "by": "uav-0", "orphans": ["c", "d"]}]
    no_orphan = check_kill_targets(h[:-1])
    assert no_orphan.valid is False and no_orphan.detail["kills"][0]["orphan_target_s"] is None
    assert check_kill_targets(converged_two()).valid is None
