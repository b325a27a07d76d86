"""Planner test fixtures: the shared 124-sensor field."""

from __future__ import annotations

import csv

import pytest

from tests.conftest import FIELD124


@pytest.fixture(scope="session")
def field124() -> dict[str, tuple[float, float]]:
    """The paper-like field of 124 sensors in a 10 km square."""
    with FIELD124.open() as f:
        return {r["id"]: (float(r["x"]), float(r["y"])) for r in csv.DictReader(f)}
