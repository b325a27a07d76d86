"""The TLS-against-plain benchmark runs end to end on the smallest fleet, so the script cannot rot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import tls_bench as tb

from tests.conftest import REPO

pytestmark = pytest.mark.integration

SCRIPT = REPO / "benchmarks" / "tls_bench.py"


def test_smallest_run_reports_both_modes_and_every_ratio(tmp_path: Path) -> None:
    out = tmp_path / "tls.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--agents", "2", "--trials", "1", "--rounds", "1",
         "--partition-trials", "1", "--idle-s", "0.5", "--smoke", "--out", str(out)],
        capture_output=True, text=True, timeout=150, check=False, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(out.read_text())
    fleet = doc["fleets"]["2"]
    for mode in tb.MODES:
        got = fleet[mode]
        assert got["kill9"]["trials"] == 1 and got["kill9"]["converged"] == 1, got["kill9"]
        for part in ("side_a", "side_b", "heal"):
            assert got[part]["converged"] == 1, (mode, part, got[part])
        assert got["idle"]["cpu_pct_mean"] >= 0.0 and got["idle"]["rx_bytes_per_s_mean"] > 0.0
        assert len(fleet["rounds"][mode]) == 1
    # both modes measured: every ratio is there, and a number for every latency (an idle
    # CPU of 0 ticks in half a second has none)
    assert set(fleet["ratios"]) == set(tb.HEADLINES)
    assert all(isinstance(v, float) for k, v in fleet["ratios"].items() if "_ms" in k or k in (
        "first_plan_s", "rx_bytes_per_s", "rss_mb")), fleet["ratios"]
    # under TLS the agents checked signatures and refused nothing forged (none was sent)
    refused = fleet["tls"]["agents_refused"]
    assert refused and refused.get("bad_signature", 0) == 0 and refused.get("not_allowed", 0) == 0
