"""A scenario run is mutual TLS by default: a throwaway CA in the run folder, every session
over it (`uav-sim --insecure` opts out: tests/sim_harness/test_secure_default.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from agent.pki import read_roster
from sim_harness.cli import build_parser
from sim_harness.proc import read_jsonl
from sim_harness.run import run_scenario
from sim_harness.scenario import load_scenario
from tests.sim_harness.test_faults import SCENARIOS, TIME_SCALE, explain

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


@pytest.mark.integration
def test_kill_scenario_over_mutual_tls_recovers_and_loses_nothing(tmp_path: Path) -> None:
    sc = replace(load_scenario(SCENARIOS / "kill.toml"), netns="off", time_scale=TIME_SCALE)
    res = run_scenario(sc, tmp_path / "kill", draw=False)  # the default: TLS
    assert res.valid is True, explain(res)
    assert res.summary["readings"]["lost"] == 0 and res.summary["readings"]["delivered"] > 0
    roster = read_roster(res.out / "pki")
    assert {u for u, role in roster.items() if role == "uav"} == set(sc.uav_ids())
    assert {"field", "ground", "operator", "observer"} <= set(roster)
    results = json.loads((res.out / "results.json").read_text())
    assert results["scenario"]["tls"] is True
    field = next(e for e in read_jsonl(res.out / "field.jsonl") if e["kind"] == "field_final")
    ground = next(e for e in read_jsonl(res.out / "ground.jsonl") if e["kind"] == "ground_final")
    # honest UAVs over TLS: no ack went past the ground's own, no reading lacked a voucher
    assert field["unbacked_acks"] == 0 and ground["unvouched"] == 0


def test_tls_is_still_accepted_and_means_the_default() -> None:
    for cmd in (["demo"], ["run", "x.toml"], ["random", "--seed", "1"]):
        a = build_parser().parse_args([*cmd, "--tls"])
        assert a.tls and not a.insecure
        assert build_parser().parse_args([*cmd, "--insecure"]).insecure
