"""Both subtour separations give every pricing call the same answer; the bench's command runs end to
end on stored calls and refuses bad flags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ortools")
pytest.importorskip("pyscipopt")
import nodepot_bound as nb  # after the skips: CP-SAT and SCIP are [bench] extras
import pricing_bench as pb


def test_both_separations_answer_every_captured_call_alike() -> None:
    rng = np.random.default_rng(5)
    dist = nb.distances(rng.uniform(0, 100, size=(18, 2)))
    calls = pb.capture(dist, 2, 260.0, seconds=8.0)
    assert calls  # the tiny case needs exact pricing too
    rows = pb.time_calls(dist, 260.0, calls[:6], limit=60.0)
    for row in rows:
        assert row["tree"]["status"] == row["roots"]["status"]
        assert row["tree"]["status"] in ("FEASIBLE", "INFEASIBLE")


def test_the_command_times_stored_calls_and_refuses_bad_flags(tmp_path: Path) -> None:
    dist, cap = pb.case_data("eil51", 3)
    assert dist.shape == (51, 51) and cap == pytest.approx(json.loads(pb.DEFAULT_CALLS.read_text())["cap"])
    stored = json.loads(pb.DEFAULT_CALLS.read_text())
    calls = tmp_path / "calls.json"
    calls.write_text(json.dumps({**stored, "calls": stored["calls"][:1]}))
    out = tmp_path / "out.json"
    assert pb.main(["--calls", str(calls), "--out", str(out), "--limit", "2"]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["rows"]) == 1 and set(doc["total_seconds"]) == {"tree", "roots"}
    assert doc["case"] == "eil51/3"
    for bad in (["--limit", "0"], ["--case", "nowhere/2"], ["--case", "eil51/2"], ["--calls", str(tmp_path / "none")]):
        with pytest.raises(SystemExit) as exc:
            pb.main([*bad, *([] if "--calls" in bad else ["--calls", str(calls)]), "--out", str(out)])
        assert exc.value.code == 2
