"""Tiny fixtures a person can check by hand, and the one polling helper every test uses."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "tests" / "data"  # the instances and references tests and benchmarks read
TSPLIB = DATA / "tsplib"
MTSP_REFERENCE = DATA / "mtsp_reference"
FIELD124 = REPO / "sim_harness" / "data" / "field124.csv"


def now_ms() -> int:
    """The wall clock in ms: operator commands carry it (agents refuse stale ones)."""
    return int(time.time() * 1000)


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll `predicate` until it is true; fail the test naming `what` was awaited, never sleep blindly."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return
        if time.monotonic() >= deadline:
            pytest.fail(f"timed out after {timeout_s:.1f} s waiting for {what}")
        time.sleep(poll_s)


@pytest.fixture
def square4() -> dict[str, tuple[float, float]]:
    """Four corners of a 100 m square: one UAV's optimal path is the perimeter, 400 m."""
    return {"a": (0.0, 0.0), "b": (100.0, 0.0), "c": (100.0, 100.0), "d": (0.0, 100.0)}


@pytest.fixture
def line3() -> dict[str, tuple[float, float]]:
    """Three collinear sensors 10 m apart: the closed path goes out and back, 40 m."""
    return {"p": (0.0, 0.0), "q": (10.0, 0.0), "r": (20.0, 0.0)}


@pytest.fixture
def one_point() -> dict[str, tuple[float, float]]:
    """A single sensor: its path has length 0."""
    return {"only": (5.0, 5.0)}


@pytest.fixture
def two_uavs_one_sensor() -> tuple[dict[str, tuple[float, float]], list[str]]:
    """More UAVs than sensors: one path holds the sensor, the other is empty."""
    return {"s": (1.0, 2.0)}, ["uav-0", "uav-1"]
