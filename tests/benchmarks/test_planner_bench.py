"""The planner benchmark runs end to end on tiny instances, so the script cannot rot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import planner_bench as pb
import planner_report as pr
import pytest

from tests.benchmarks.conftest import needs
from tests.conftest import REPO

SCRIPT = REPO / "benchmarks" / "planner_bench.py"


def _run(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout_s,
        check=False, cwd=REPO,
    )


def test_smoke_run_writes_every_section_targets_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "smoke.json"
    # No ruin-and-recreate rounds: a fast run that still goes through every section and flag.
    # Without the baselines, so it runs the same whether or not the [bench] extra is installed.
    proc = _run("--smoke", "--out", str(out), "--figures", str(tmp_path / "fig"), "--param", "perturbations=0",
                "--no-ortools", "--no-baselines")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert set(doc["results"]) == set(pb.SECTIONS)
    paper = doc["results"]["paper"]
    assert paper["n"] == 124
    assert all(c["valid"] and c["max_agrees"] and c["sum_agrees"] for c in paper["crosscheck"].values())
    assert paper["leave"]["subnets_kept"] == 15
    assert doc["planner_params"] == {"perturbations": 0}
    # every plan the bench measured covers all sensors (the evaluator raises otherwise) and its
    # lengths agree with the planner's own
    assert all(v["length_claim_rel_err"] < 1e-9 for v in paper["plans"].values())
    assert {t["target"].split(" ")[0] for t in doc["targets"]} >= {"adapt", "churn", "depot"}
    for num in (3, 4, 5, 6):
        assert (tmp_path / "fig" / f"paper_fig{num}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rendered = _run("--render", str(out))
    assert rendered.returncode == 0, rendered.stderr
    assert "### Targets" in rendered.stdout and "### Depot" in rendered.stdout


@pytest.mark.bench
def test_smoke_run_against_the_baselines(tmp_path: Path) -> None:
    needs("ortools")
    needs("elkai")
    out = tmp_path / "smoke.json"
    proc = _run("--smoke", "--only", "depot,nodepot", "--out", str(out), "--param", "perturbations=0")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["ortools"] and doc["elkai"]
    depot = doc["results"]["depot"]["cases"]
    assert depot and all(c["ortools_equal_time"]["longest"] is not None for c in depot)
    nodepot = doc["results"]["nodepot"]["cases"]
    assert nodepot and all(c["better_baseline_longest"] > 0 for c in nodepot)
    assert all(c["valid"] and c["max_agrees"] for sec in ("depot", "nodepot")
               for c in doc["results"][sec]["crosscheck"].values())


def test_compare_prints_ratios_of_one_for_the_same_file(tmp_path: Path) -> None:
    doc = {"results": {"depot": {"cases": [{"instance": "eil51", "m": 3, "planner": 170.0}]},
                       "speed": {"runs": [{"series": "K=10", "n": 125, "wall_s": 0.5}]}}}
    lines = pr.compare(doc, doc)
    assert "depot.cases[eil51/m3].planner\t170\t170\t1.000" in lines
    assert "speed.runs[K=10/n125].wall_s\t0.5\t0.5\t1.000" in lines
    slower = {"results": {"speed": {"runs": [{"series": "K=10", "n": 125, "wall_s": 1.0}]}}}
    assert pr.compare(slower, doc) == ["speed.runs[K=10/n125].wall_s\t0.5\t1\t2.000"]


def test_bad_flags_exit_2(tmp_path: Path) -> None:
    assert _run("--only", "nonsense", "--out", str(tmp_path / "x.json")).returncode == 2
    assert _run("--param", "no_equals_sign").returncode == 2
