"""Make the benchmark scripts importable (a folder of scripts, not a package); skip what needs [bench]."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import REPO

BENCH_DIR = REPO / "benchmarks"
if str(BENCH_DIR) not in sys.path:
    sys.path.insert(0, str(BENCH_DIR))


def needs(module: str) -> None:
    """Import a [bench] extra or skip the test saying how to get it (`make test` does not install it)."""
    pytest.importorskip(
        module, reason=f"{module} is a [bench] extra: make bench-test, or pip install -e '.[bench]' && pytest -m bench"
    )
