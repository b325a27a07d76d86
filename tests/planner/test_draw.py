"""planner.draw: the figures the CLI and the harness write."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner import PlannerParams, adapt, plan

pytest.importorskip("matplotlib")

from planner.draw import draw_pair, draw_plan

PNG = b"\x89PNG\r\n\x1a\n"


def test_draw_plan_and_pair_write_pngs(tmp_path: Path, square4: dict[str, tuple[float, float]]) -> None:
    before = plan(square4, ["u0", "u1"], PlannerParams(depot=(50.0, 50.0)))
    after = adapt(before, square4, ["u0"]).plan
    draw_plan(before, square4, tmp_path / "one.png", title="square4")
    draw_pair(before, after, square4, tmp_path / "pair.png", titles=("two UAVs", "one left"))
    for name in ("one.png", "pair.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG)
