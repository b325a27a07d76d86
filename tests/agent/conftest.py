"""Fixtures for agent tests: real agent processes that are always reaped, and an observer."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.testing import Fleet, Observer
from tests.conftest import FIELD124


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
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=200.0, extra=("--sim-control",))
    try:
        yield f
    finally:
        f.close()


def observe(f: Fleet) -> Observer:
    """An observer connected to every agent of `f` (close it in a finally)."""
    return Observer(f.name, f.endpoints())
