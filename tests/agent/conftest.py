"""Fixtures for agent tests: real agent processes that are always reaped, and an observer."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from shared_state.plan import PlanRecord
from sim_harness.fleet import Fleet, Observer, covers
from tests.conftest import FIELD124, wait_until


@pytest.fixture
def field124_ids() -> list[str]:
    from planner.fileio import read_sensors

    return sorted(read_sensors(FIELD124)[0])


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    """An empty fleet on field124; every agent it spawns is killed and reaped at the end."""
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=200.0)
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def sim_fleet(tmp_path: Path) -> Iterator[Fleet]:
    """Like `fleet`, with --sim-control on every agent (in-agent faults)."""
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=200.0, sim_control=True)
    try:
        yield f
    finally:
        f.close()


def observe(f: Fleet) -> Observer:
    """An observer connected to every agent of `f` (close it in a finally)."""
    return Observer(f.name, f.endpoints())


def converged(obs: Observer, uavs: Sequence[str], sensors: Sequence[str], timeout_s: float,
              since: float = 0.0, what: str = "agreement") -> PlanRecord:
    """Wait until every one of `uavs` reports one plan that covers `sensors` with `uavs` only."""
    found: list[PlanRecord] = []

    def check() -> bool:
        key = obs.agreed(uavs, since)
        if key is None:
            return False
        plan = obs.plans(uavs[0]).get(uavs[0])
        if plan is None or plan.key != key or not covers(plan, sensors, uavs):
            return False
        found.append(plan)
        return True

    wait_until(check, timeout_s, f"{what}: one covering plan held by {list(uavs)}", poll_s=0.05)
    return found[-1]
