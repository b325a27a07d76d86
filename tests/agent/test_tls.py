"""Integration: agents over mutual TLS with the ACL (DESIGN.md 7), real processes on loopback."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from agent.pki import make_ca, make_cert, make_fleet
from agent.testing import Fleet, Observer, covers
from agent.zenoh_transport import SessionSpec, TlsSpec, open_session
from shared_state import wire
from shared_state.messages import PlanMsg, Status
from shared_state.plan import PlanRecord
from tests.conftest import FIELD124, wait_until

pytestmark = pytest.mark.integration

UAVS = ("uav-0", "uav-1", "uav-2")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The fleet's CA and certificates, and a rogue CA's certificate for CN uav-1."""
    fleet_dir = tmp_path_factory.mktemp("pki")
    make_fleet(fleet_dir, [*UAVS, "operator"])
    rogue_dir = tmp_path_factory.mktemp("rogue")
    make_cert(rogue_dir, "uav-1", make_ca(rogue_dir, "rogue-ca"))
    return fleet_dir, rogue_dir


@pytest.fixture(scope="module")
def tls_fleet(pki: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    f = Fleet(tmp_path_factory.mktemp("fleet"), FIELD124, timeout_s=120.0, tls=pki[0],
              tls_peers="uav-{0..15}")
    try:
        f.start(len(UAVS))
        yield f
    finally:
        f.close()


@pytest.fixture(scope="module")
def obs(tls_fleet: Fleet) -> Iterator[Observer]:
    with Observer(tls_fleet.name, tls_fleet.endpoints(), tls=tls_fleet.tls_spec()) as o:
        yield o


@pytest.fixture(scope="module")
def sensor_ids() -> list[str]:
    from planner.fileio import read_sensors

    return sorted(read_sensors(FIELD124)[0])


def agreed_plan(obs: Observer, uavs: Sequence[str], sensors: Sequence[str],
                timeout_s: float, since: float = 0.0) -> PlanRecord:
    """Wait until every one of `uavs` reports one plan that covers `sensors` with `uavs`."""
    found: list[PlanRecord] = []

    def check() -> bool:
        key = obs.agreed(uavs, since)
        plan = obs.plans(uavs[0]).get(uavs[0]) if key is not None else None
        if plan is None or plan.key != key or not covers(plan, sensors, uavs):
            return False
        found.append(plan)
        return True

    wait_until(check, timeout_s, f"one covering plan held by {list(uavs)}", poll_s=0.05)
    return found[-1]


def outside(f: Fleet, tls: TlsSpec) -> Any:
    """A zenoh session that dials every agent of `f` with the given certificate."""
    return open_session(SessionSpec(connect=tuple(f.endpoints()), tls=tls))


def adopted_digests(f: Fleet) -> set[str]:
    return {line["digest"] for a in f.agents.values() for line in a.history_lines()
            if line.get("kind") == "adopt"}


def test_three_agents_converge_over_mutual_tls(tls_fleet: Fleet, obs: Observer,
                                               sensor_ids: list[str]) -> None:
    assert all(ep.startswith("tls/127.0.0.1:") for ep in tls_fleet.endpoints())
    plan = agreed_plan(obs, UAVS, sensor_ids, 30.0)
    assert {u: p.digest for u, p in obs.plans().items()} == {u: plan.digest for u in UAVS}
    for u in UAVS:
        st = obs.status(u)
        assert st is not None and st.live == UAVS


def test_peer_with_a_rogue_ca_cert_cannot_connect_or_inject(
        tls_fleet: Fleet, obs: Observer, pki: tuple[Path, Path], sensor_ids: list[str]) -> None:
    plan = agreed_plan(obs, UAVS, sensor_ids, 30.0)
    rogue_dir = pki[1]
    # the attacker knows the public fleet CA, but its own certificate is from another CA
    rogue = outside(tls_fleet, tls_fleet.tls_spec("uav-1", rogue_dir))
    # a valid fleet certificate dialling at the same moment: the control that links come up
    honest = outside(tls_fleet, tls_fleet.tls_spec("uav-2"))
    try:
        forged = dataclasses.replace(plan, epoch=plan.epoch + 300, digest="")
        control = dataclasses.replace(plan, epoch=plan.epoch + 100, digest="")
        since = time.monotonic()

        def control_adopted() -> bool:
            # the rogue keeps trying while the honest session's plan propagates
            rogue.put(obs.prefix + "plan/uav-1", wire.encode(PlanMsg("uav-1", forged)))
            if len(list(honest.info.peers_zid())) < len(UAVS):
                return False
            honest.put(obs.prefix + "plan/uav-2", wire.encode(PlanMsg("uav-2", control)))
            return obs.agreed(UAVS, since) == control.key

        wait_until(control_adopted, 20.0, "the honest session's plan adopted", poll_s=0.1)
        assert list(rogue.info.peers_zid()) == []
        wait_until(lambda: control.digest in adopted_digests(tls_fleet), 5.0, "adopt lines")
        assert forged.digest not in adopted_digests(tls_fleet)
    finally:
        rogue.close()
        honest.close()


def test_valid_cert_cannot_publish_under_another_uavs_id(
        tls_fleet: Fleet, obs: Observer, sensor_ids: list[str]) -> None:
    plan = agreed_plan(obs, UAVS, sensor_ids, 30.0)
    # a session holding uav-2's genuine certificate speaks for uav-1 and a made-up uav-9
    spoof = outside(tls_fleet, tls_fleet.tls_spec("uav-2"))
    token = None
    try:
        wait_until(lambda: len(list(spoof.info.peers_zid())) == len(UAVS), 10.0,
                   "the uav-2 session linked to every agent")
        st = obs.status("uav-1")
        assert st is not None
        forged_status = dataclasses.replace(st, seq=st.seq + 10**6, state="leaving")
        forged = dataclasses.replace(plan, epoch=plan.epoch + 200, digest="")
        control = dataclasses.replace(plan, epoch=plan.epoch + 100, digest="")
        since = time.monotonic()
        token = spoof.liveliness().declare_token(obs.prefix + "alive/uav-9")
        spoof.put(obs.prefix + "status/uav-1", wire.encode(forged_status))
        spoof.put(obs.prefix + "plan/uav-1", wire.encode(PlanMsg("uav-1", forged)))
        # the same link, after the forgeries: its own key is allowed, and a lower epoch, so
        # its adoption proves the higher forged plan never arrived
        spoof.put(obs.prefix + "plan/uav-2", wire.encode(PlanMsg("uav-2", control)))
        wait_until(lambda: obs.agreed(UAVS, since) == control.key, 10.0,
                   "uav-2's own plan adopted by every agent")
        assert forged.digest not in adopted_digests(tls_fleet)
        for u in UAVS:
            got = obs.status_since(u, since)
            assert isinstance(got, Status) and got.plan == control.key
            # a leaving status for uav-1 would suppress it; a uav-9 token would add it
            assert got.live == UAVS, (u, got.live)
        assert all(a.alive() for a in tls_fleet.agents.values())
    finally:
        if token is not None:
            token.undeclare()
        spoof.close()
