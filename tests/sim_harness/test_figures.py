"""The run's figures: fault labels in words, merged recoveries, a timeline that scales to 64 UAVs."""

from __future__ import annotations

import itertools
import struct
from pathlib import Path
from typing import Any

import pytest

from planner import plan
from planner.params import FAST
from planner.record import to_record

pytest.importorskip("matplotlib")

from sim_harness.figures import (
    _fault_groups,
    _rows,
    _spans,
    converged_plans,
    describe,
    draw_run,
    draw_timeline,
    figure_timeline,
)

GRID = {f"s{i:02d}": (float(i % 6) * 100.0, float(i // 6) * 100.0) for i in range(24)}


def history(k: int) -> list[dict[str, Any]]:
    """k UAVs agree on a plan, one leaves, the rest agree on the next; a sensor is added."""
    uavs = [f"uav-{i}" for i in range(k)]
    r0 = to_record(plan(GRID, uavs, FAST))
    r1 = to_record(plan(GRID, uavs[1:], FAST), epoch=1, parent=r0.digest)
    grid2 = {**GRID, "new": (250.0, 450.0)}
    r2 = to_record(plan(grid2, uavs[1:], FAST), epoch=2, parent=r1.digest)
    ev: list[dict[str, Any]] = [{"t": 100.0, "kind": "run", "uavs": uavs, "sensors": sorted(GRID),
                                 "scenario": "figs"}]

    def adopt(rec: Any, who: list[str], t: float) -> None:
        m = rec.to_map()
        for i, u in enumerate(who):
            ev.append({"t": t + 0.01 * i, "kind": "plan", "uav": u, "epoch": rec.epoch,
                       "digest": rec.digest, "record": m,
                       "paths": {p["uav"]: p["sensors"] for p in m["paths"]}})

    adopt(r0, uavs, 101.0)
    ev.append({"t": 103.0, "kind": "uav_down", "uav": "uav-0", "how": "kill9"})
    adopt(r1, uavs[1:], 103.5)
    ev.append({"t": 105.0, "kind": "sensor_up", "sensor": "new", "x": 250.0, "y": 450.0})
    adopt(r2, uavs[1:], 105.4)
    return ev


def test_changes_in_words_grouped_by_kind() -> None:
    evs = [{"kind": "uav_down", "uav": "uav-10", "how": "leave"},
           {"kind": "sensor_up", "sensor": "n0"}, {"kind": "sensor_up", "sensor": "n1"},
           {"kind": "sensor_up", "sensor": "n2"}, {"kind": "sensor_up", "sensor": "n3"}]
    assert describe(evs) == "uav-10 down (leave), 4 sensors added (n0, n1, n2, ...)"
    assert describe([{"kind": "heal"}]) == "heal"
    assert describe([]) == ""


def test_recoveries_merge_and_close_faults_share_a_label() -> None:
    h = history(3)
    spans = _spans(h, 100.0)
    assert all(a < b for a, b in spans)
    # merged: no two overlap, so the shading never stacks
    assert all(b1 < a2 for (_, b1), (a2, _) in itertools.pairwise(spans))
    assert _fault_groups(h, 100.0, gap_s=0.5) == [(3.0, "uav-0 down (kill9)"),
                                                  (5.0, "sensor new added")]
    assert _fault_groups(h, 100.0, gap_s=5.0) == [(3.0, "uav-0 down (kill9), sensor new added")]


def test_each_uav_row_holds_its_epochs_until_it_goes_down() -> None:
    rows, down = _rows(history(3), 100.0)
    assert down == {"uav-0": 3.0}
    assert [e for _, _, e in rows["uav-0"]] == [0] and rows["uav-0"][0][1] == 3.0
    assert [e for _, _, e in rows["uav-2"]] == [0, 1, 2]


def test_converged_plans_name_their_changes() -> None:
    plans = converged_plans(history(3))
    assert [p.epoch for _, p, _ in plans] == [0, 1, 2]
    assert [why for _, _, why in plans] == ["", "uav-0 down (kill9)", "sensor new added"]


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head.startswith(b"\x89PNG\r\n\x1a\n")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def test_the_timeline_grows_a_row_per_uav_instead_of_a_legend(tmp_path: Path) -> None:
    sizes = {}
    for k in (16, 64):
        draw_timeline(history(k), tmp_path / f"t{k}.png")
        sizes[k] = png_size(tmp_path / f"t{k}.png")
    assert sizes[16][0] == pytest.approx(sizes[64][0], rel=0.1)  # same width
    assert sizes[64][1] > 1.5 * sizes[16][1]  # rows stay readable: the figure grows instead


def test_draw_run_writes_every_figure_in_degrees_too(tmp_path: Path) -> None:
    rows = [(s, x, y) for s, (x, y) in sorted(GRID.items())] + [("new", 250.0, 450.0)]
    names = draw_run(history(4), rows, tmp_path, origin=(46.5, 6.6))
    assert names == ["plan-initial.png", "change-01.png", "change-02.png", "timeline.png"]
    assert all(png_size(tmp_path / n)[0] > 500 for n in names)


@pytest.mark.parametrize(("k", "labels"), [(16, 16), (64, 32)])
def test_the_timeline_has_a_legend_units_and_readable_rows(k: int, labels: int) -> None:
    import matplotlib.pyplot as plt

    fig = figure_timeline(history(k))
    try:
        top, rows = fig.axes[0], fig.axes[1]
        assert [t.get_text() for t in top.get_legend().get_texts()] == [
            "UAVs alive", "UAVs holding the newest plan", "fault (labelled)", "fault to agreement"]
        assert top.get_ylabel() == "UAVs"
        assert rows.get_xlabel() == "time since the run started (s)"
        assert rows.get_ylabel() == "UAV (x: down)"
        assert fig.axes[2].get_ylabel() == "adopted plan epoch"  # the colorbar, not a legend
        ticks = [t.get_text() for t in rows.get_yticklabels()]
        assert len(ticks) == labels and ticks[0] == "uav-0"  # at 64, every second UAV named
        assert all(t.get_fontsize() >= 5.5 for t in rows.get_yticklabels())
    finally:
        plt.close(fig)


def test_a_long_scenario_name_wraps_inside_the_timeline() -> None:
    import matplotlib.pyplot as plt

    h = history(4)
    h[0] = {**h[0], "scenario": "a-scenario-with-a-rather-long-name " * 4}
    fig = figure_timeline(h)
    try:
        fig.canvas.draw()
        title = fig.axes[0].title
        assert "\n" in title.get_text()
        box = title.get_window_extent()
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width  # on the page, not cut off
    finally:
        plt.close(fig)


def test_refinements_are_marked_on_the_timeline() -> None:
    import matplotlib.pyplot as plt

    from planner import PlannerParams
    from sim_harness.checkers import refinements

    h = history(4)
    last = next(e for e in reversed(h) if e["kind"] == "plan")
    grid2 = {**GRID, "new": (250.0, 450.0)}
    better = to_record(plan(grid2, ["uav-1", "uav-2", "uav-3"], PlannerParams()), epoch=3,
                       parent=last["digest"])
    m = better.to_map()
    for i, u in enumerate(["uav-1", "uav-2", "uav-3"]):  # no fault before it: a refinement
        h.append({"t": 107.0 + 0.01 * i, "kind": "plan", "uav": u, "epoch": 3,
                  "digest": better.digest, "record": m,
                  "paths": {p["uav"]: p["sensors"] for p in m["paths"]}})
    got = refinements(h)
    assert [(round(t, 2), e) for t, e, _ in got] == [(107.0, 3)]  # its first adoption
    assert refinements(history(4)) == []  # plans after faults are not refinements
    fig = figure_timeline(h)
    try:
        top = fig.axes[0]
        labels = [t.get_text() for t in top.get_legend().get_texts()]
        assert labels[-1] == "refinement (sensors moved)"
        assert any(t.get_text() == f"epoch 3: {got[0][2]} moved" for t in top.texts)
    finally:
        plt.close(fig)
