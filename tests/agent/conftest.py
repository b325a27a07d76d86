"""Fixtures for agent tests: real agent processes that are always reaped, and an observer."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from shared_state.plan import PlanRecord
from sim_harness.fleet import Fleet
from sim_harness.observer import Observer
from tests.conftest import FIELD124, wait_until


@pytest.fixture
def field124_ids() -> list[str]:
    from planner.fileio import read_sensors

    return sorted(read_sensors(FIELD124)[0])


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    """An empty fleet on field124; every agent it spawns is killed and reaped at the end."""
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=200.0, insecure=True)
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def sim_fleet(tmp_path: Path) -> Iterator[Fleet]:
    """Like `fleet`, with --sim-control on every agent (in-agent faults)."""
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=200.0, sim_control=True, insecure=True)
    try:
        yield f
    finally:
        f.close()


def observe(f: Fleet) -> Observer:
    """An observer with one client session on every live agent of `f` (close it in a finally)."""
    return f.observe()


def converged(obs: Observer, uavs: Sequence[str], sensors: Sequence[str], timeout_s: float,
              since: float = 0.0, what: str = "agreement") -> PlanRecord:
    """Wait until every one of `uavs` reports (since `since`) one plan that covers `sensors`
    with `uavs` only: the harness's definition, sim_harness.checkers.FleetView.converged."""
    found: list[PlanRecord] = []

    def check() -> bool:
        plan = obs.converged(uavs, sensors, since)
        if plan is not None:
            found.append(plan)
        return plan is not None

    wait_until(check, timeout_s, f"{what}: one covering plan held by {list(uavs)}", poll_s=0.05)
    return found[-1]
