"""Attacks on real agents (SECURITY.md): no message may kill, freeze or steer the fleet."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import pytest

from shared_state import wire
from shared_state.links import Beacon, OpsCommand, SensorSpec
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply
from shared_state.model import FleetState
from shared_state.plan import MAX_EPOCH, PlanRecord
from sim_harness.attacks import Liar, fake_uavs, forged_row, gossip, new_sensors, skewed, tombstones
from sim_harness.fleet import Fleet
from sim_harness.observer import Observer
from tests.agent.conftest import converged, observe
from tests.conftest import FIELD124, REPO, now_ms, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.serial]
MAX_GAP_S = 2.0  # the longest silence between two statuses of a UAV under attack


def nested(depth: int) -> list[object]:
    """A list nested `depth` deep: about `depth` bytes of msgpack."""
    out: list[object] = []
    for _ in range(depth):
        out = [out]
    return out


def deep(msg: Message, field: str) -> bytes:
    """`msg` with its `field` replaced by a list nested 1010 deep (about 1 KB): every other
    field is valid, so the validators reach the nested value (its repr once raised
    RecursionError, which is not a DecodeError, and ended the agent)."""
    body = msgpack.unpackb(wire.encode(msg))
    body[field] = nested(1010)
    return bytes(msgpack.packb(body))


def status_gaps(obs: Observer, uavs: list[str], since: float) -> dict[str, float]:
    """The longest time between two statuses of each of `uavs` seen after `since`, until now."""
    now = time.monotonic()
    out = {}
    for u in uavs:
        times = [since, *obs.status_times(u, since), now]
        out[u] = max(b - a for a, b in itertools.pairwise(times))
    return out


def test_deeply_nested_messages_on_every_key_kill_nobody(fleet: Fleet,
                                                         field124_ids: list[str]) -> None:
    fleet.start(3)
    live = fleet.live()
    with observe(fleet) as obs:
        plan = converged(obs, live, field124_ids, 30.0)
        t = time.monotonic()
        st0 = obs.status("uav-0")
        assert st0 is not None
        attacks = [("status", st0, "uav"), ("plan", PlanMsg("uav-0", plan), "proposer"),
                   ("gossip", Gossip("uav-0", FleetState()), "sender"),
                   ("ops", OpsCommand("op-1", "remove_sensors", ids=("s000",), time_ms=now_ms()), "op")]
        for u in live:
            for key, msg, field in attacks:
                obs.put_raw(f"{key}/{u}", deep(msg, field))
        # the queryables decode query payloads too
        obs.query("state", payload=deep(StateQuery("uav-0", None), "sender"), timeout_s=1.0)
        wait_until(lambda: all((st := obs.status_since(u, t)) is not None and st.bad_messages >= 4
                               for u in live), 10.0, "every agent counted the nested payloads")
        assert all(fleet.agents[u].alive() for u in live)
        # still working: a kill -9 is adapted to as before
        t_kill = time.monotonic()
        fleet.kill("uav-2")
        after = converged(obs, ["uav-0", "uav-1"], field124_ids, 10.0, t_kill, "kill after")
        assert after.epoch == plan.epoch + 1
        gaps = status_gaps(obs, ["uav-0", "uav-1"], t)
        assert max(gaps.values()) < MAX_GAP_S, gaps


def test_a_plan_at_the_last_epoch_is_refused_and_the_fleet_goes_on(
        fleet: Fleet, field124_ids: list[str]) -> None:
    fleet.start(3)
    live = fleet.live()
    with observe(fleet) as obs:
        plan = converged(obs, live, field124_ids, 30.0)
        # well-formed and covering, on its proposer's own key (no ACL without TLS)
        last = replace(plan, epoch=MAX_EPOCH - 1, digest="")
        t = time.monotonic()
        for _ in range(3):
            obs.put_raw("plan/uav-0", wire.encode(PlanMsg("uav-0", last)))
        wait_until(lambda: all(obs.status_since(u, t + 1.0) is not None for u in live),
                   10.0, "statuses after the attack")
        assert {u: p.key for u, p in obs.plans().items()} == {u: plan.key for u in live}
        t_kill = time.monotonic()
        fleet.kill("uav-1")
        after = converged(obs, ["uav-0", "uav-2"], field124_ids, 10.0, t_kill, "kill after")
        assert after.epoch == plan.epoch + 1
        t_after = time.monotonic()
        wait_until(lambda: all(obs.status_since(u, t_after) is not None
                               for u in ("uav-0", "uav-2")), 5.0, "heartbeats after the replan")
        gaps = status_gaps(obs, ["uav-0", "uav-2"], t)
        assert max(gaps.values()) < MAX_GAP_S, gaps


# ---- a member that lies (a stolen certificate), with and without TLS --------------------

LIAR = "uav-9"
HONEST = ["uav-0", "uav-1", "uav-2", "uav-3"]


@pytest.fixture(params=["plain", "tls"])
def lied_to(request: pytest.FixtureRequest, tmp_path: Path,
            field124_ids: list[str]) -> Iterator[tuple[Fleet, Observer, Liar, dict[str, Any]]]:
    """Four honest agents and the liar uav-9, a member like any other (token, heartbeats);
    with TLS it holds a valid certificate of the fleet CA, so the ACL lets it write its own
    keys only. Yields the fleet, an observer, the liar and a dict the test fills with
    measures (written to measures.json)."""
    from agent.pki import make_fleet

    tls_dir = None
    if request.param == "tls":
        tls_dir = tmp_path / "pki"
        make_fleet(tls_dir, [*HONEST, LIAR, "operator"])
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=240.0, tls=tls_dir,
              tls_peers="uav-{0..9}", insecure=tls_dir is None)
    measures: dict[str, Any] = {"mode": request.param}
    try:
        f.start(len(HONEST))
        spec = f.tls_spec() if tls_dir else None
        with f.observe(tls=spec) as obs, \
                Liar(f.name, f.endpoints(), LIAR,
                     f.tls_spec(LIAR) if tls_dir else None) as liar:
            yield f, obs, liar, measures
    finally:
        f.close()
        (tmp_path / "measures.json").write_text(json.dumps(measures, indent=1) + "\n")


def held_by(obs: Observer, holders: list[str], members: list[str], sensors: list[str],
            timeout_s: float, since: float = 0.0, what: str = "agreement") -> PlanRecord:
    """Wait until `holders` report one plan for exactly `members` covering `sensors`."""
    found: list[PlanRecord] = []

    def check() -> bool:
        key = obs.agreed(holders, since)
        plan = obs.plans(holders[0]).get(holders[0]) if key is not None else None
        if plan is None or plan.key != key or sorted(plan.uavs()) != sorted(members):
            return False
        found.append(plan)
        return sorted(s for p in plan.paths for s in p.sensors) == sorted(sensors)

    wait_until(check, timeout_s, f"{what}: {holders} on one plan for {members}", poll_s=0.05)
    return found[-1]


def planned_ids(field: list[str]) -> list[str]:
    """field124's sensors less the liar's first 16 removals (in id order: one stamp for all),
    plus its first 64 fake additions: what the capped view of docs/SECURITY.md plans for."""
    return sorted(set(field) - set(sorted(field)[:16])) + [f"fake{i:05d}" for i in range(64)]


def holding(obs: Observer, uavs: list[str]) -> PlanRecord | None:
    """The one plan `uavs` hold now (their plan queryables), None while they differ."""
    plans = obs.plans()
    keys = {plans[u].key for u in uavs if u in plans}
    return plans[uavs[0]] if len(keys) == 1 and all(u in plans for u in uavs) else None


def flown(obs: Observer, uavs: list[str]) -> PlanRecord:
    """The one plan `uavs` hold now (waiting a little for a query reply that was missed)."""
    got: list[PlanRecord | None] = [None]

    def held() -> bool:
        got[0] = holding(obs, uavs)
        return got[0] is not None

    wait_until(held, 5.0, f"one plan held by {uavs}")
    assert got[0] is not None
    return got[0]


def state_of(obs: Observer, uav: str, timeout_s: float) -> StateReply:
    """`uav`'s full state from its queryable, asked again until one reply comes."""
    got: list[StateReply] = []

    def answered() -> bool:
        reply = obs.states(uav).get(uav)
        if reply is not None:
            got.append(reply)
        return reply is not None

    wait_until(answered, timeout_s, f"the state of {uav}", poll_s=0.2)
    return got[-1]


def fair(plan: PlanRecord, reference: PlanRecord) -> float:
    """The longest path of `plan` over the longest of `reference` (the planner's own)."""
    return max(p.length for p in plan.paths) / max(p.length for p in reference.paths)


@pytest.mark.slow
def test_a_member_that_lies_cannot_kill_freeze_or_steer_the_fleet(
        lied_to: tuple[Fleet, Observer, Liar, dict[str, Any]], field124_ids: list[str]) -> None:
    from agent.planning import PaperPlanner
    from planner.fileio import read_sensors

    f, obs, liar, measures = lied_to
    coords = read_sensors(FIELD124)[0]
    members = [*HONEST, LIAR]
    t0 = time.monotonic()
    plan = held_by(obs, HONEST, members, field124_ids, 40.0, what="a fleet with the liar in it")

    # 1. a well-formed child of the fleet's plan with every sensor on the liar
    lie = skewed(plan, coords, LIAR)
    for _ in range(3):
        liar.put("plan", PlanMsg(LIAR, lie))
    wait_until(lambda: all(any(h.get("kind") == "plan_refused" and h.get("digest") == lie.digest
                               for h in f.agents[u].history_lines()) for u in HONEST),
               10.0, "every honest agent refused the skewed plan")
    assert flown(obs, HONEST).key == plan.key
    # ... and after a real kill -9 the survivors adapt their own plan, not the lie
    t = time.monotonic()
    f.kill("uav-3")
    after = held_by(obs, HONEST[:3], [*HONEST[:3], LIAR], field124_ids, 10.0, t,
                    "kill -9 after the lie")
    measures["kill_after_lie_s"] = round(time.monotonic() - t, 3)
    reference = PaperPlanner().first(coords, [*HONEST[:3], LIAR])
    measures["fair_share_ratio"] = round(fair(after, reference), 3)
    assert fair(after, reference) < 1.5, "a balanced plan, not the liar's"
    survivors = HONEST[:3]

    # 2. another UAV's row at the largest incarnation, a field of tombstones, 20,000 new
    # sensors in one 1 MB gossip and 5,000 UAVs that do not exist: the planner counts 64
    # additions and 16 removals of one writer, whatever it sends
    t = time.monotonic()
    liar.put("gossip", gossip(LIAR, FleetState.of([], [forged_row("uav-1")])))
    liar.put("gossip", gossip(LIAR, tombstones(field124_ids, LIAR)))
    liar.put("gossip", gossip(LIAR, new_sensors(20_000, LIAR)))
    liar.put("gossip", gossip(LIAR, fake_uavs(5000)))
    after_gossip = held_by(obs, survivors, [*survivors, LIAR], planned_ids(field124_ids), 30.0,
                           t, "one plan of the capped view")
    measures["gossip_to_plan_s"] = round(time.monotonic() - t, 3)
    on_paths = {s for p in after_gossip.paths for s in p.sensors}
    measures["fake_sensors_planned"] = sum(1 for s in on_paths if s.startswith("fake"))
    measures["sensors_removed"] = len(set(field124_ids) - on_paths)
    for u in survivors:
        # a 1 MB state reply can miss one query's deadline on a busy machine: ask again
        reply = state_of(obs, u, 15.0)
        assert not any(k.startswith("ghost") for k in reply.state.uavs)
    plans = obs.plans()
    assert "uav-1" in plans["uav-0"].uavs(), "the forged row did not drop uav-1"

    # 4. floods of valid messages on its own keys, 20,000 in 10 s (10,000 plans, 10,000
    # one-sensor gossips), from a process of its own (not to slow the observer here)
    argv = [sys.executable, "-m", "sim_harness.attacks", "--fleet", f.name, "--uav", LIAR,
            "--plans", "10000", "--gossips", "10000", "--rate", "2000"]
    argv += [x for ep in f.endpoints() for x in ("--connect", ep)]
    if f.tls is not None:
        argv += ["--tls", str(f.tls / "ca.pem"), str(f.tls / f"{LIAR}.pem"),
                 str(f.tls / f"{LIAR}.key"), "--tls-peers", f.tls_peers]
    t_flood = time.monotonic()
    sent = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert sent.returncode == 0, sent.stderr
    measures["flood"] = json.loads(sent.stdout)
    assert measures["flood"]["sent"] == 20_000
    measures["flood_wall_s"] = round(time.monotonic() - t_flood, 3)
    t = time.monotonic()
    f.kill("uav-2")
    rest = ["uav-0", "uav-1"]
    wait_until(lambda: obs.agreed(rest, t) is not None
               and (p := holding(obs, rest)) is not None and "uav-2" not in p.uavs(), 30.0,
               "one plan after a kill -9 following the floods")
    measures["recovery_after_flood_s"] = round(time.monotonic() - t, 3)
    assert all(f.agents[u].alive() for u in rest)
    gaps = status_gaps(obs, rest, t0)
    measures["max_status_gap_s"] = round(max(gaps.values()), 3)
    assert max(gaps.values()) < MAX_GAP_S, gaps
    final = flown(obs, rest)
    assert fair(final, PaperPlanner().first(coords, [*rest, LIAR])) < 1.5


def test_without_tls_replays_stale_commands_far_beacons_and_ghosts_change_nothing(
        fleet: Fleet, field124_ids: list[str]) -> None:
    """What an outsider can try without TLS (then anyone is a member: issue of the secure
    default) and a member's captured messages: none of it is believed."""
    fleet.start(3)
    live = fleet.live()
    with observe(fleet) as obs:
        converged(obs, live, field124_ids, 30.0)
        # an operator's removal, the sensor added back, then the removal replayed
        t = time.monotonic()
        remove = OpsCommand("op-rm", "remove_sensors", ids=("s007",), time_ms=now_ms())
        obs.ops(remove)
        less = [s for s in field124_ids if s != "s007"]
        converged(obs, live, less, 10.0, t, "the removal")
        t = time.monotonic()
        obs.ops(OpsCommand("op-add", "add_sensors", (SensorSpec("s007", 1.0, 2.0),),
                           time_ms=now_ms()))
        converged(obs, live, field124_ids, 10.0, t, "the sensor back")
        obs.ops(remove)  # the same op id again
        obs.ops(replace(remove, op="op-old", time_ms=now_ms() - 120_000))  # two minutes old
        obs.ops(replace(remove, op="op-new", time_ms=now_ms() + 120_000))  # from the future
        # a beacon 1e8 m out, a ghost's token, and a status of uav-1's earlier life
        obs.put_raw("field/far", wire.encode(Beacon("far", 1e8, 1e8)))
        ghost = Liar(fleet.name, fleet.endpoints(), "ghost-1", heartbeat=False)  # a token only
        old = obs.status("uav-1")
        assert old is not None
        obs.put_raw("status/uav-1", wire.encode(replace(old, incarnation=old.incarnation - 1,
                                                        state="leaving", seq=old.seq + 1)))
        t = time.monotonic()
        wait_until(lambda: all(any(h.get("kind") == "ops_refused"
                                   for h in fleet.agents[u].history_lines()) for u in live),
                   10.0, "every agent refusing the replayed and stale commands")
        plan = converged(obs, live, field124_ids, 5.0, t, "the same fleet, the same field")
        assert "far" not in plan.assignment() and "ghost-1" not in plan.uavs()
        refused = [h["why"] for h in fleet.agents["uav-0"].history_lines()
                   if h.get("kind") == "ops_refused"]
        assert sorted(refused) == sorted(["repeated", *(["120 s from our clock"] * 2)]), refused
        ghost.close()
