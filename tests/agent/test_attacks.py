"""Attacks on real agents (SECURITY.md): no message may kill, freeze or steer the fleet."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import msgpack
import pytest

from shared_state import wire
from shared_state.links import OpsCommand
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery
from shared_state.model import FleetState
from shared_state.plan import MAX_EPOCH
from sim_harness.fleet import Fleet
from sim_harness.observer import Observer
from tests.agent.conftest import converged, observe
from tests.conftest import wait_until

pytestmark = pytest.mark.integration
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
                   ("ops", OpsCommand("op-1", "remove_sensors", ids=("s000",)), "op")]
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
