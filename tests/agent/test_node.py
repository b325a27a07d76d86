"""The pure node: detection, settle, rank delay, adoption, re-entry, servicing (no zenoh)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import events as ev
from agent.config import FAST
from agent.node import PEER_EPOCH_LEAD, REPLAN, Node, initial_state
from agent.planning import PaperPlanner, compute
from shared_state.exceptions import exceptions
from shared_state.links import MAX_READINGS, DataMsg, Reading
from shared_state.model import present_sensors
from shared_state.sync import version_vector
from tests.agent.sim import Cluster

FIELD = {f"s{i:02d}": (float((i * 37) % 100) * 10.0, float((i * 61) % 100) * 10.0)
         for i in range(24)}
PLANNER = PaperPlanner()


def step(n: Node, event: ev.Event, now: float) -> list[ev.Effect]:
    """`n.handle(event, now)`, with every planner job answered at once (like a fast worker)."""
    out = n.handle(event, now)
    for e in list(out):
        if isinstance(e, ev.Compute):
            out += step(n, compute(PLANNER, e.job), now)
    return out


def settled(c: Cluster) -> None:
    """Every live node holds one plan that matches its view of sensors and UAVs."""
    keys = c.plan_keys()
    assert len(keys) == 1 and None not in keys, keys
    live = sorted(c.nodes)
    for n in c.nodes.values():
        assert n.adopted is not None
        assert not exceptions(n.adopted, present_sensors(n.state), live)


def cluster(n: int, sensors: dict[str, tuple[float, float]] | None = None) -> Cluster:
    c = Cluster(dict(sensors or FIELD), planner=PLANNER)
    for i in range(n):
        c.add(f"uav-{i}")
    c.run(3.0)
    return c


def test_first_plan_waits_for_a_stable_view_then_everyone_agrees_on_epoch_0() -> None:
    c = Cluster(dict(FIELD), planner=PLANNER)
    for i in range(3):
        c.add(f"uav-{i}")
    c.run(FAST.initial_settle_s * 0.9)
    assert c.plan_keys() == {None}, "no plan before the initial settle time"
    c.run(2.0)
    settled(c)
    assert next(iter(c.nodes.values())).adopted.epoch == 0  # type: ignore[union-attr]


def test_kill_replans_once_by_the_lowest_rank_and_others_cancel() -> None:
    c = cluster(4)
    before = c.nodes["uav-0"].plan_key()
    assert before is not None
    replans = {u: n.counters["replans"] for u, n in c.nodes.items()}
    c.kill("uav-0")
    c.run(2.0)
    settled(c)
    after = c.nodes["uav-1"].adopted
    assert after is not None and after.epoch == before[0] + 1 and after.parent == before[1]
    assert "uav-0" not in after.uavs()
    new = {u: n.counters["replans"] - replans[u] for u, n in c.nodes.items()}
    assert new == {"uav-1": 1, "uav-2": 0, "uav-3": 0}, "rank delay: one planner, others cancel"


def test_replan_timer_is_settle_plus_rank_delay() -> None:
    n = Node("uav-2", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 10.0)
    for u in ("uav-0", "uav-1"):
        step(n, ev.UavAlive(u), 10.0)
        step(n, ev.StatusReceived(u, 1, "active", None, n.state_digest()), 10.0)
    plan = PLANNER.first(FIELD, ["uav-0", "uav-1", "uav-2"])
    step(n, ev.PlanReceived(plan, "uav-0"), 10.1)
    assert n.replan_at is None
    out = step(n, ev.UavLost("uav-0"), 11.0)
    timers = [e for e in out if isinstance(e, ev.SetTimer) and e.name == REPLAN]
    # rank of uav-2 among the live (uav-1, uav-2) is 1
    assert timers and timers[0].at_s == pytest.approx(11.0 + FAST.settle_s + FAST.rank_delay_s)
    # a newer plan that matches the view cancels the pending replan
    child = PLANNER.adapt(plan, FIELD, ["uav-1", "uav-2"])
    step(n, ev.PlanReceived(child, "uav-1"), 11.01)
    assert n.replan_at is None and n.plan_key() == child.key
    assert step(n, ev.TimerFired(REPLAN), 12.0) == []


def test_the_status_period_grows_with_the_fleet_and_a_newcomer_hears_us_at_once() -> None:
    from agent.node import GREET, STATUS

    assert FAST.status_period_s(16) == FAST.status_interval_s  # 2 Hz each up to 16 UAVs
    assert FAST.status_period_s(64) == pytest.approx(2.0)  # then 32 statuses/s fleet-wide
    assert FAST.with_values(status_fleet_hz=0).status_period_s(64) == FAST.status_interval_s
    n = Node("uav-00", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    peers = [f"uav-{i:02d}" for i in range(1, 64)]
    for u in peers:
        out = step(n, ev.UavAlive(u), 0.0)
        step(n, ev.StatusReceived(u, 1, "active", None, n.state_digest()), 0.0)
    assert len(n.view) == 64
    # the timeout stretches with the period: 10 missed beats, not 10 x 0.5 s
    assert n.members.status_timeout_s == pytest.approx(FAST.status_timeout_s * 4)
    out = step(n, ev.TimerFired(STATUS), 1.0)
    timers = [e for e in out if isinstance(e, ev.SetTimer) and e.name == STATUS]
    assert [t.at_s for t in timers] == [pytest.approx(3.0)]
    # a peer whose token appears gets a status within status_min_gap_s, not a period later
    out = step(n, ev.UavAlive("uav-64"), 1.5)
    assert any(isinstance(e, ev.PublishStatus) for e in out)
    # a member flapping its token gets at most one such status per status_interval_s
    greets = []
    for k in range(20):
        t = 1.51 + 0.01 * k
        step(n, ev.UavLost("uav-64"), t)
        out = step(n, ev.UavAlive("uav-64"), t)
        assert not any(isinstance(e, ev.PublishStatus) for e in out)
        greets += [e.at_s for e in out if isinstance(e, ev.SetTimer) and e.name == GREET]
    assert greets and all(g == pytest.approx(1.5 + FAST.status_interval_s) for g in greets)
    # at 10 s without a beat from uav-01 it is still live (timeout 20 s), at 21.1 s it is not
    for t in (10.0, 21.1):
        for u in peers[1:]:
            step(n, ev.StatusReceived(u, 1, "active", n.plan_key(), n.state_digest()), t)
        step(n, ev.TimerFired("tick"), t)
        assert ("uav-01" in n.view) is (t < 20.0)


@pytest.mark.parametrize("witnesses", [True, False])
def test_a_peers_new_life_gets_our_own_row_where_peers_keep_it_as_a_witness(
        witnesses: bool) -> None:
    from agent.node import GREET, OWN_ROW

    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1, witnesses=witnesses)
    n.handle(ev.Started(), 0.0)
    own = {"uav-0": n.state.uavs["uav-0"]}

    def rows(out: list[ev.Effect]) -> list[object]:
        return [e.delta.uavs for e in out if isinstance(e, ev.PublishGossip)]

    def heard(uav: str, incarnation: int, now: float) -> list[ev.Effect]:
        return step(n, ev.StatusReceived(uav, incarnation, "active", None, n.state_digest()), now)

    # a token appearing is greeted with a status at once, then by the greeting timer
    for out in (step(n, ev.UavAlive("uav-1"), 1.0),
                step(n, ev.UavAlive("uav-2"), 1.01) + step(n, ev.TimerFired(GREET), 1.5)):
        assert sum(isinstance(e, ev.PublishStatus) for e in out) == 1 and rows(out) == []
    # a life heard for the first time gets our row, at most one a status interval
    assert rows(heard("uav-1", 7, 1.6)) == ([own] if witnesses else [])
    later = heard("uav-2", 7, 1.7)
    timers = [e for e in later if isinstance(e, ev.SetTimer) and e.name == OWN_ROW]
    assert rows(later) == [] and timers == ([ev.SetTimer(OWN_ROW, 1.6 + FAST.status_interval_s)]
                                            if witnesses else [])
    assert rows(step(n, ev.TimerFired(OWN_ROW), 2.1)) == ([own] if witnesses else [])
    # the same life again (a healed side) gets nothing; a restart (a new life) does
    assert rows(heard("uav-1", 7, 3.0)) == []
    assert rows(heard("uav-1", 8, 3.1)) == ([own] if witnesses else [])


def test_adopts_only_higher_plans() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    a = PLANNER.first(FIELD, ["uav-0"])
    b = PLANNER.adapt(a, FIELD, ["uav-0", "uav-1"])
    step(n, ev.UavAlive("uav-1"), 0.5)
    step(n, ev.StatusReceived("uav-1", 1, "active", None, n.state_digest()), 0.5)
    step(n, ev.PlanReceived(b, "uav-1"), 1.0)
    out = step(n, ev.PlanReceived(a, "uav-1"), 1.1)
    assert n.plan_key() == b.key and not any(isinstance(e, ev.Adopt) for e in out)


def join(n: Node, uav: str, now: float) -> None:
    """`uav`'s token and one heartbeat reach `n` (a token alone makes nobody a member)."""
    step(n, ev.UavAlive(uav), now)
    step(n, ev.StatusReceived(uav, 1, "active", None, n.state_digest()), now)


def test_a_plan_dropping_a_uav_we_still_see_waits_and_a_token_alone_brings_nobody_back(
        ) -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    for u in ("uav-1", "uav-2"):
        join(n, u, 0.0)
    three = PLANNER.first(FIELD, ["uav-0", "uav-1", "uav-2"])
    step(n, ev.PlanReceived(three, "uav-1"), 1.0)
    assert n.plan_key() == three.key
    # another agent timed uav-2 out first; we still hold its token: not our view yet
    two = PLANNER.adapt(three, FIELD, ["uav-0", "uav-1"])
    step(n, ev.PlanReceived(two, "uav-1"), 1.5)
    assert n.plan_key() == three.key and two.digest in n.candidates, "held, not adopted"
    step(n, ev.UavLost("uav-2"), 1.7)  # our own DELETE: now the plan is one of our view
    assert n.plan_key() == two.key and n.replan_at is None and not n.candidates
    step(n, ev.UavAlive("uav-2"), 2.0)  # a token without heartbeats (an old one, a forgery)
    assert n.view == ("uav-0", "uav-1") and n.replan_at is None
    step(n, ev.StatusReceived("uav-2", 1, "active", None, n.state_digest()), 2.1)
    assert tuple(n.view) == ("uav-0", "uav-1", "uav-2") and n.replan_at is not None


def test_a_heartbeat_of_an_older_life_is_ignored() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    step(n, ev.UavAlive("uav-1"), 0.0)
    step(n, ev.StatusReceived("uav-1", 200, "active", None, n.state_digest()), 0.1)
    assert n.view == ("uav-0", "uav-1")
    # a "leaving" status replayed from uav-1's previous life (incarnation 100)
    step(n, ev.StatusReceived("uav-1", 100, "leaving", None, n.state_digest()), 0.2)
    assert n.view == ("uav-0", "uav-1")
    step(n, ev.StatusReceived("uav-1", 200, "leaving", None, n.state_digest()), 0.3)
    assert tuple(n.view) == ("uav-0",)


def test_a_status_saying_leaving_drops_the_uav_at_once() -> None:
    c = cluster(3)
    leaving = c.nodes["uav-2"]
    c.run(0.0)
    n = c.nodes["uav-0"]
    step(n, ev.StatusReceived("uav-2", leaving.incarnation, "leaving", leaving.plan_key(),
                                 n.state_digest()), c.now)
    assert "uav-2" not in n.view


def test_graceful_leave_by_ops_replans_without_waiting_for_a_lease() -> None:
    c = cluster(3)
    c.ops("uav-1", home=("uav-1",))
    c.run(1.0)
    assert sorted(c.nodes) == ["uav-0", "uav-2"]
    settled(c)


def test_join_gets_a_path() -> None:
    c = cluster(2)
    c.add("uav-9")
    c.run(3.0)
    settled(c)
    plan = c.nodes["uav-9"].adopted
    assert plan is not None and next(p for p in plan.paths if p.uav == "uav-9").sensors


def test_sensor_silent_on_two_visits_is_lost_and_replanned() -> None:
    c = cluster(2)
    plan = c.nodes["uav-0"].adopted
    assert plan is not None
    mine = next(p.sensors for p in plan.paths if p.uav == "uav-0")[0]
    theirs = next(p.sensors for p in plan.paths if p.uav == "uav-1")[0]
    for s in (mine, theirs):
        c.at(c.now, "uav-0", ev.FieldSilent(s))
    c.run(0.5)
    assert c.nodes["uav-1"].state.sensors[mine].present, "one silent visit is not enough"
    for s in (mine, theirs):
        c.at(c.now, "uav-0", ev.FieldSilent(s))
    c.run(1.0)
    settled(c)
    after = c.nodes["uav-1"].adopted
    assert after is not None and mine not in after.assignment()
    assert theirs in after.assignment(), "a sensor of another UAV's path is not ours to lose"


def test_beacon_from_an_unknown_sensor_adds_it() -> None:
    c = cluster(2)
    c.at(c.now, "uav-1", ev.BeaconReceived("new-1", 123.0, 456.0))
    c.run(1.0)
    settled(c)
    assert "new-1" in c.nodes["uav-0"].adopted.assignment()  # type: ignore[union-attr]


def flying(sensors: list[str]) -> Node:
    """A started node flying a one-UAV plan of `sensors` (nearest first from the origin)."""
    field = {s: FIELD[s] for s in sensors}
    n = Node("uav-0", FAST, initial_state(field), incarnation=1)
    n.handle(ev.Started(), 0.0)
    step(n, ev.PlanReceived(PLANNER.first(field, ["uav-0"]), "uav-9"), 0.0)
    return n


def test_arrival_uplinks_and_flies_on_and_store_and_forward_keeps_readings_until_acked() -> None:
    n = flying(["s01"])
    cur = n.servicing.follower.current()
    assert cur is not None and cur[0] == "s01"
    out = n.handle(ev.VehicleStepped(FIELD["s01"], 0.9, arrived=True), 1.0)
    assert ev.QueryField("s01", -1) in out and ev.Goto(FIELD["s01"]) in out, "a closed path"
    r = (Reading(1, 10, 1.0), Reading(2, 20, 2.0))
    fwd = [e for e in n.handle(ev.FieldReplied("s01", r), 1.1) if isinstance(e, ev.ForwardData)]
    assert fwd == [ev.ForwardData("s01", r)]
    n.handle(ev.DataAcked("s01", 1), 1.2)
    assert ev.QueryField("s01", 1) in n.handle(ev.VehicleStepped(FIELD["s01"], 0.9, True), 5.0)
    again = n.handle(ev.FieldReplied("s01", (Reading(2, 20, 2.0), Reading(3, 30, 3.0))), 5.1)
    assert [e for e in again if isinstance(e, ev.ForwardData)] == [
        ev.ForwardData("s01", (Reading(2, 20, 2.0), Reading(3, 30, 3.0)))]
    assert not [e for e in n.handle(ev.VehicleStepped((1.0, 1.0), 0.9), 6.0)
                if isinstance(e, ev.QueryField)], "no arrival, no uplink"


def test_reaching_the_fuel_reserve_leaves_the_fleet_once() -> None:
    n = flying(["s01", "s02"])
    reserve = FAST.fuel_reserve_s / FAST.fuel_s
    assert not any(isinstance(e, ev.Leave)
                   for e in n.handle(ev.VehicleStepped((0.0, 0.0), reserve + 0.01), 1.0))
    out = n.handle(ev.VehicleStepped((0.0, 0.0), reserve), 2.0)
    assert [e.reason for e in out if isinstance(e, ev.Leave)] == ["low fuel"]
    assert ev.Goto(None) in out and n.status_view().state == "leaving"
    assert not any(isinstance(e, ev.Leave)
                   for e in n.handle(ev.VehicleStepped((0.0, 0.0), reserve / 2), 3.0))


def test_an_unhealthy_vehicle_leaves_the_fleet_once_and_visits_nothing() -> None:
    # health is membership (issue #26): a landed, disarmed or overridden vehicle leaves
    n = flying(["s01", "s02"])
    out = n.handle(ev.VehicleStepped(FIELD["s01"], 0.9, arrived=True, unhealthy="landed"), 1.0)
    assert [e.reason for e in out if isinstance(e, ev.Leave)] == ["vehicle landed"]
    assert not [e for e in out if isinstance(e, ev.QueryField)]  # no visit from the ground
    assert ev.Goto(None) in out and n.status_view().state == "leaving"
    assert not any(isinstance(e, ev.Leave)
                   for e in n.handle(ev.VehicleStepped((0.0, 0.0), 0.9, unhealthy="landed"), 2.0))


def test_a_backlog_longer_than_the_wire_cap_is_forwarded_in_batches_oldest_first() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    backlog = tuple(Reading(i, i, 0.0) for i in range(MAX_READINGS + 5))
    (fwd,) = [e for e in n.handle(ev.FieldReplied("s01", backlog), 0.1)
              if isinstance(e, ev.ForwardData)]
    assert fwd.readings == backlog[:MAX_READINGS]
    DataMsg("s01", "uav-0", fwd.readings)  # the batch is one the wire accepts
    n.handle(ev.DataAcked("s01", MAX_READINGS - 1), 0.2)
    (rest,) = [e for e in n.handle(ev.FieldReplied("s01", ()), 5.0)
               if isinstance(e, ev.ForwardData)]
    assert rest.readings == backlog[MAX_READINGS:]


def test_status_with_a_higher_plan_or_other_digest_triggers_rate_limited_queries() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    st_ = ev.StatusReceived("uav-1", 1, "active", (3, "ab" * 16), "cd" * 16)
    queries = (ev.QueryPlans, ev.QueryState)
    qs = [e for e in n.handle(st_, 1.0) if isinstance(e, queries)]
    assert sorted(type(q).__name__ for q in qs) == ["QueryPlans", "QueryState"]
    assert all(q.target == "uav-1" for q in qs)
    assert not [e for e in n.handle(st_, 1.1) if isinstance(e, queries)], "rate-limited"
    assert len([e for e in n.handle(st_, 2.0) if isinstance(e, queries)]) == 2


def test_a_plan_many_peers_announce_is_pulled_from_a_few_and_a_liar_takes_one_turn() -> None:
    # 100 agents: a lagging agent queried every peer that announced the newer plan (62,079
    # plan queries for 157 plans); now at most PLAN_PULLS an interval for a key asked for
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    digest = n.state_digest()

    def pulls(uavs: range, key: tuple[int, str], now: float) -> list[str]:
        out = []
        for i in uavs:
            st_ = ev.StatusReceived(f"uav-{i}", 1, "active", key, digest)
            out += [e.target for e in n.handle(st_, now) if isinstance(e, ev.QueryPlans)]
        return out

    assert pulls(range(1, 11), (3, "ab" * 16), 1.0) == ["uav-1", "uav-2", "uav-3"]
    # a liar announces a huge key: asked once; honest peers still get their turns
    assert pulls(range(20, 21), (2**40, "ff" * 16), 1.01) == ["uav-20"]
    assert pulls(range(11, 13), (3, "ab" * 16), 1.02) == []  # three asked this interval
    assert pulls(range(4, 9), (3, "ab" * 16), 1.0 + FAST.anti_entropy_interval_s) \
        == ["uav-4", "uav-5", "uav-6"]
    assert pulls(range(30, 31), (4, "ab" * 16), 1.6) == ["uav-30"]  # a newer one: at once


def test_plan_and_state_queryables_answer() -> None:
    c = cluster(2)
    n = c.nodes["uav-0"]
    (rp,) = n.handle(ev.PlanQueried("h"), c.now)[:1]
    assert rp == ev.ReplyPlan("h", n.adopted)
    (rs,) = n.handle(ev.StateQueried("h"), c.now)[:1]
    assert isinstance(rs, ev.ReplyState) and rs.full and rs.digest == n.state_digest()
    assert rs.state.sensors == n.state.sensors and list(rs.state.uavs) == ["uav-0"], \
        "every sensor, and of the UAV rows our own only"
    (delta,) = n.handle(ev.StateQueried("h", version_vector(n.state)), c.now)[:1]
    assert isinstance(delta, ev.ReplyState) and delta.digest == n.state_digest()


actions = st.lists(
    st.tuples(st.sampled_from(["kill", "join", "restart", "add", "remove", "lose", "split"]),
              st.integers(0, 50), st.floats(0.0, 0.3)),
    min_size=1, max_size=6)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 4), script=actions)
def test_any_schedule_of_exceptions_converges_to_one_matching_plan(
        n: int, script: list[tuple[str, int, float]]) -> None:
    c = cluster(n)
    joined = n
    for kind, pick, gap in script:
        live = sorted(c.nodes)
        if kind == "kill" and len(live) > 1:
            c.kill(live[pick % len(live)])
        elif kind == "join":
            c.add(f"uav-{joined}")
            joined += 1
        elif kind == "restart" and len(live) > 1:
            victim = live[pick % len(live)]
            c.kill(victim)
            c.run(0.01)
            c.add(victim)  # the same id in a new incarnation
        elif kind == "add":
            c.ops(live[pick % len(live)], add=((f"n{pick}", pick * 17.0, pick * 29.0),))
        elif kind == "remove":
            c.ops(live[pick % len(live)], remove=(f"s{pick % 24:02d}",))
        elif kind == "split" and len(live) > 1:
            c.heal()
            c.partition(set(live[: 1 + pick % (len(live) - 1)]))
        elif kind == "lose":
            target = live[pick % len(live)]
            held = c.nodes[target].adopted
            path = next((p.sensors for p in held.paths if p.uav == target), ()) if held else ()
            for _ in range(FAST.silent_visits * bool(path)):
                c.at(c.now, target, ev.FieldSilent(path[pick % len(path)]))
        c.run(gap)
    c.run(2.0)
    c.heal()
    c.run(6.0)
    settled(c)
    assert len({nd.state_digest() for nd in c.nodes.values()}) == 1


def test_a_heal_is_one_replan_when_the_other_side_holds_later_epochs() -> None:
    # tls_bench heal: side B (uav-4..7) had replanned more while cut off; uav-0, lowest in
    # the healed fleet, replanned at B's epoch - 1, which B refused as older, so B waited
    # out uav-4's rank delay (0.4 s) to replan above it. Now uav-0 replans above B's epoch
    c = cluster(8)
    c.partition({f"uav-{i}" for i in range(4)})
    c.run(2.0)
    for k in range(3):  # side B moves on: three operator changes, three epochs
        c.ops("uav-4", add=((f"n{k}", 40.0 + k, 50.0),))
        c.run(1.0)
    a, b = c.nodes["uav-0"].adopted, c.nodes["uav-4"].adopted
    assert a is not None and b is not None
    assert b.epoch > a.epoch, (a.epoch, b.epoch)
    c.heal()
    healed, elapsed = c.now, 0.0
    while elapsed < 2.0:
        c.run(0.01)
        elapsed = c.now - healed
        keys = c.plan_keys()
        if len(keys) == 1 and all(len(nd.adopted.uavs()) == 8 for nd in c.nodes.values()
                                  if nd.adopted is not None):
            break
    settled(c)
    assert elapsed < 0.25, elapsed  # one replan's settle and compute, not a rank delay
    assert c.nodes["uav-0"].adopted.epoch > b.epoch  # type: ignore[union-attr]
    # a liar's huge epoch moves nobody's: a lead beyond PEER_EPOCH_LEAD is not followed
    n = c.nodes["uav-0"]
    held = n.adopted
    assert held is not None
    n.peer_epochs["uav-7"] = held.epoch + PEER_EPOCH_LEAD + 1
    assert n._peers_epoch(held.epoch) < held.epoch + PEER_EPOCH_LEAD


class BrokenPlanner:
    """A planner with a bug: raises on every call."""

    def first(self, sensors: object, uavs: object) -> object:
        raise IndexError("list assignment index out of range")

    adapt = first


def test_a_planner_bug_is_logged_and_retried_later_not_in_a_busy_loop() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    (job,) = [e.job for e in n.handle(ev.TimerFired(REPLAN), 5.0) if isinstance(e, ev.Compute)]
    answer = compute(BrokenPlanner(), job)  # type: ignore[arg-type]
    assert answer.plan is None and answer.error is not None and "IndexError" in answer.error
    out = n.handle(answer, 5.1)
    assert any(isinstance(e, ev.Record) and e.kind == "plan_error" for e in out)
    timers = [e for e in out if isinstance(e, ev.SetTimer) and e.name == REPLAN]
    assert timers and timers[0].at_s >= 6.0


def test_a_replan_is_computed_off_the_loop_and_a_stale_answer_is_dropped() -> None:
    n = Node("uav-0", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    (job,) = [e.job for e in n.handle(ev.TimerFired(REPLAN), 5.0) if isinstance(e, ev.Compute)]
    assert job.parent is None and job.uavs == ("uav-0",) and n.adopted is None
    # the same inputs: no second job while the first is on the worker
    assert not [e for e in n.handle(ev.TimerFired(REPLAN), 5.0) if isinstance(e, ev.Compute)]
    n.handle(ev.UavAlive("uav-1"), 5.01)  # the view changed while the planner ran
    n.handle(ev.StatusReceived("uav-1", 1, "active", None, n.state_digest()), 5.01)
    out = n.handle(compute(PLANNER, job), 5.02)
    assert n.adopted is None and not any(isinstance(e, ev.PublishPlan) for e in out)
    (job2,) = [e.job for e in n.handle(ev.TimerFired(REPLAN), n.replan_at or 9.0)
               if isinstance(e, ev.Compute)]
    assert job2.uavs == ("uav-0", "uav-1") and job2.ticket > job.ticket
    assert n.handle(compute(PLANNER, job), 9.1) == [], "an answer to an older ticket"
    out = n.handle(compute(PLANNER, job2), 9.2)
    assert n.adopted is not None and ev.PublishPlan(n.adopted) in out


def test_a_plan_with_a_uav_we_do_not_see_yet_waits_for_its_token_and_heartbeat() -> None:
    n = Node("uav-3", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    for u in ("uav-0", "uav-1"):
        join(n, u, 0.0)
    base = PLANNER.first(FIELD, ["uav-0", "uav-1", "uav-3"])
    step(n, ev.PlanReceived(base, "uav-0"), 1.0)
    # uav-2 came back and reached uav-0 first; its link to us is still being re-dialled
    joined = PLANNER.adapt(base, FIELD, ["uav-0", "uav-1", "uav-2", "uav-3"])
    step(n, ev.PlanReceived(joined, "uav-0"), 2.0)
    assert n.plan_key() == base.key and n.replan_at is None, "nothing to replan meanwhile"
    join(n, "uav-2", 2.3)
    assert n.plan_key() == joined.key and n.replan_at is None
    # a plan that never fits our view is forgotten after the wait, and never refused
    never = PLANNER.adapt(joined, FIELD, ["uav-0", "uav-1", "uav-2", "uav-3", "uav-9"])
    step(n, ev.PlanReceived(never, "uav-0"), 3.0)
    assert never.digest in n.candidates
    step(n, ev.TimerFired("status"), 3.0 + FAST.candidate_ttl_s + 0.1)
    assert never.digest not in n.candidates and n.counters.get("refused", 0) == 0


def test_a_plan_that_merely_kept_a_killed_uav_is_not_adopted() -> None:
    n = Node("uav-1", FAST, initial_state(FIELD), incarnation=1)
    n.handle(ev.Started(), 0.0)
    for u in ("uav-0", "uav-2"):
        join(n, u, 0.0)
    base = PLANNER.first(FIELD, ["uav-0", "uav-1", "uav-2"])
    step(n, ev.PlanReceived(base, "uav-0"), 1.0)
    step(n, ev.UavLost("uav-2"), 2.0)
    # a plan made at the same moment by someone who had not yet seen the DELETE
    other = PLANNER.adapt(base, {**FIELD, "x": (1.0, 1.0)}, ["uav-0", "uav-1", "uav-2"])
    step(n, ev.PlanReceived(other, "uav-0"), 2.01)
    assert "uav-2" not in n.view and n.replan_at is not None


def test_a_gossiped_leaving_row_drops_the_uav_but_only_from_the_uav_itself() -> None:
    c = cluster(3)
    n = c.nodes["uav-0"]
    own = c.nodes["uav-2"].state.uavs["uav-2"]
    from dataclasses import replace

    from shared_state.model import FleetState

    leaving = replace(own, status="leaving", seq=own.seq + 1)
    # relayed by another UAV (a stolen certificate could forge it): not taken
    step(n, ev.StateReceived(FleetState({}, {"uav-2": leaving}), "uav-1"), c.now)
    assert "uav-2" in n.view and n.state.uavs["uav-2"] == own
    assert n.counters["rows_refused"] == 1
    step(n, ev.StateReceived(FleetState({}, {"uav-2": leaving}), "uav-2"), c.now)
    assert "uav-2" not in n.view
    step(n, ev.StatusReceived("uav-2", own.incarnation, "active", None, n.state_digest()),
         c.now + 1.0)  # a heartbeat after it: fresh evidence
    assert "uav-2" in n.view


def test_a_change_stops_the_refinement_on_the_worker() -> None:
    """The refiner's search holds a core for seconds: a change makes it moot at once."""
    import heapq

    field = {f"r{i:02d}": (float((i * 53) % 97) * 10.0, float((i * 29) % 89) * 10.0)
             for i in range(40)}
    c = Cluster(field, cfg=FAST, planner=PLANNER)
    for i in range(4):
        c.add(f"uav-{i}")
    jobs: list[ev.Job] = []
    while not jobs and c.now < 1030.0:
        c.run(0.001)  # finer than COMPUTE_S: the answer is still queued when we look
        jobs = [e.job for e in c.effects["uav-3"]
                if isinstance(e, ev.Compute) and e.job.refine is not None]
    assert jobs, "uav-3 (last of the sorted ids) started a refinement"
    (job,) = jobs
    # the search is still running: its answer has not come back
    c.queue = [q for q in c.queue if not (q[2] == "uav-3" and isinstance(q[3], ev.PlanComputed)
                                          and q[3].ticket == job.ticket)]
    heapq.heapify(c.queue)
    c.kill("uav-1")
    c.run(0.5)
    assert ev.StopRefinement(job.ticket) in c.effects["uav-3"]
    assert c.nodes["uav-3"].job is None or c.nodes["uav-3"].job.ticket != job.ticket
    c.run(10.0)
    settled(c)
    plan = c.nodes["uav-3"].adopted
    assert plan is not None and "uav-1" not in plan.uavs()


def test_the_last_uav_refines_a_quiet_plan_and_everyone_adopts_it_within_the_limits() -> None:
    field = {f"r{i:02d}": (float((i * 53) % 97) * 10.0, float((i * 29) % 89) * 10.0)
             for i in range(40)}
    c = Cluster(field, cfg=FAST, planner=PLANNER)
    for i in range(4):
        c.add(f"uav-{i}")
    c.run(FAST.initial_settle_s + 0.3)
    first = c.nodes["uav-0"].adopted
    assert first is not None and first.epoch == 0, "the fast first plan, not yet refined"
    c.run(10.0)
    settled(c)
    last = c.nodes["uav-3"]
    plan = last.adopted
    assert plan is not None and plan.key > first.key, "refined: a later epoch"
    refines = [e for e in c.effects["uav-3"] if isinstance(e, ev.Record) and e.kind == "refine"]
    assert refines and all(r.fields["cost_ratio"] <= 1 - FAST.refine_min_gain for r in refines)
    assert not any(isinstance(e, ev.Record) and e.kind == "refine"
                   for u in ("uav-0", "uav-1", "uav-2") for e in c.effects[u]), "one refiner"
    assert len(refines) <= FAST.refine_max_epochs
    from agent.verify import cost

    assert cost(plan) < cost(first)
    # a change resets the count and the first plan after it is the paper's local adaptation
    c.kill("uav-1")
    c.run(10.0)
    settled(c)
    after = c.nodes["uav-0"].adopted
    assert after is not None and "uav-1" not in after.uavs()


def test_after_a_replan_the_uav_goes_on_instead_of_back_to_the_sensor_just_serviced() -> None:
    # issue #26 item 8: the new path starts at the sensor nearest to the UAV, which a moment
    # after an arrival is the sensor it has just serviced: a U-turn (15 s lost on SITL)
    sensors = ["s01", "s02", "s03", "s04", "s05"]
    n = flying(sensors)
    cur = n.servicing.follower.current()
    assert cur is not None
    done, at = cur
    out = n.handle(ev.VehicleStepped(at, 0.9, arrived=True), 1.0)
    (nxt,) = [e.target for e in out if isinstance(e, ev.Goto)]
    assert nxt is not None and nxt != at
    # a few metres on towards the next sensor: the one just serviced is still the nearest
    here = (at[0] + 0.02 * (nxt[0] - at[0]), at[1] + 0.02 * (nxt[1] - at[1]))
    n.handle(ev.VehicleStepped(here, 0.9), 1.1)
    out = step(n, ev.BeaconReceived("new-1", 1200.0, 1100.0), 1.2)
    (replan,) = [e.at_s for e in out if isinstance(e, ev.SetTimer) and e.name == REPLAN]
    out = step(n, ev.TimerFired(REPLAN), replan)
    assert n.adopted is not None and n.adopted.epoch == 1
    goto = [e.target for e in out if isinstance(e, ev.Goto)]
    assert goto and goto[-1] != at, "a U-turn to the sensor serviced a moment ago"
    path = n.adopted.paths[0].sensors
    target = next(s for s in path if FIELD.get(s) == goto[-1])
    i = path.index(done)
    assert target in (path[(i + 1) % len(path)], path[i - 1]), "goes on along the closed path"
