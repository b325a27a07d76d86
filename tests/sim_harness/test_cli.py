"""uav-sim's command line: exit codes 0/1/2 by verdict, one clear line on bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sim_harness.cli import demo_scenario, main
from tests.sim_harness.test_checkers import converged_two, finals


def write(path: Path, events: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(e) + "\n" for e in events))
    return path


def visits() -> list[dict[str, Any]]:
    return [{"t": 2.0 + i, "kind": "visit", "sensor": s, "uav": "uav-0"} for i, s in enumerate("abcd")]


def test_check_exits_0_valid_1_invalid_2_unknown(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = [*converged_two(), *visits(), *finals(3, [3], [1, 2])]
    assert main(["check", str(write(tmp_path / "good.jsonl", good))]) == 0
    assert "VALID" in capsys.readouterr().out
    lost = [*converged_two(), *visits(), *finals(3, [], [1])]
    assert main(["check", str(write(tmp_path / "lost.jsonl", lost))]) == 1
    assert main(["check", str(write(tmp_path / "unknown.jsonl", converged_two()))]) == 2


def test_bad_input_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uav-sim: error:") and err.count("\n") == 1
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nuavs = 0\n')
    assert main(["run", str(bad)]) == 2
    assert "Expected uavs in [1, 64], got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["nonsense"])
    assert e.value.code == 2
    capsys.readouterr()
    assert main(["demo", "--view", "8080"]) == 2  # not HOST:PORT: refused before any process
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected --view HOST:PORT" in err, err


def test_the_demo_is_the_papers_sequence_on_field124() -> None:
    sc = demo_scenario()
    assert (sc.uavs, sc.field, sc.sensors) == (16, "field124", 0)
    assert [f.kind for f in sc.faults] == ["leave", "join", "sensors_die", "sensors_add"]
    assert sc.faults[0].target == "uav-10"


def test_bad_vehicle_flags_exit_2_with_one_line(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    cases = [
        (["--sitl", str(tmp_path / "arducopter")], "Expected --sitl to name an executable"),
        # the mavlink scenario's pilot_mode and battery faults need autopilots
        (["--vehicle", "sim"], "Expected vehicle = \"mavlink\" for faults"),
    ]
    for flags, message in cases:
        assert main(["run", str(scenarios / "mavlink.toml"), "--out", str(tmp_path / "o"),
                     *flags]) == 2
        err = capsys.readouterr().err
        assert err.startswith("uav-sim: error:") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "o").exists()  # refused before any process or file
