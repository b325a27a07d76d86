"""Planner test fixtures: the shared 124-sensor field."""

from __future__ import annotations

import csv

import pytest

from planner import Plan, plan
from tests.conftest import FIELD124


@pytest.fixture(scope="session")
def field124() -> dict[str, tuple[float, float]]:
    """The paper-like field of 124 sensors in a 10 km square."""
    with FIELD124.open() as f:
        return {r["id"]: (float(r["x"]), float(r["y"])) for r in csv.DictReader(f)}


@pytest.fixture(scope="session")
def plan16(field124: dict[str, tuple[float, float]]) -> Plan:
    """The paper's figure 4: field124 planned for 16 UAVs with the default parameters."""
    return plan(field124, [f"uav-{i}" for i in range(16)])
