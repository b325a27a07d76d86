"""benchmarks/state_bench.py runs and writes sane JSON (a smoke run; numbers are not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO


def test_state_bench_quick_run_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "state.json"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "state_bench.py"), "--quick",
                    "--out", str(out)], check=True, capture_output=True, timeout=120, cwd=REPO)
    r = json.loads(out.read_text())["results"]
    assert r["bytes"]["status"] < 4096 < r["bytes"]["state_full"]
    assert r["bytes"]["gossip_delta"] < r["bytes"]["delta_since_100_missing"] < r["bytes"]["state_full"]
    assert set(r["encode"]) == set(r["decode"]) == {
        "status", "gossip_delta", "state_full", "plan", "state_query_vv"}
    assert all(v["per_s"] > 0 for g in ("encode", "decode", "merge") for v in r[g].values())
