"""Make the benchmark scripts importable: they live in benchmarks/, a folder of scripts, not a package."""

from __future__ import annotations

import sys

from tests.conftest import REPO

BENCH_DIR = REPO / "benchmarks"
if str(BENCH_DIR) not in sys.path:
    sys.path.insert(0, str(BENCH_DIR))
