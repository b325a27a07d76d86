"""planner.draw: the figures the CLI and the harness write."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from planner import PlannerParams, adapt, plan
from planner.fileio import read_sensors
from planner.params import FAST

pytest.importorskip("matplotlib")

from planner.draw import TITLE_CHARS, draw_pair, draw_plan, figure_pair, figure_plan

PNG = b"\x89PNG\r\n\x1a\n"


def test_draw_plan_and_pair_write_pngs(tmp_path: Path, square4: dict[str, tuple[float, float]]) -> None:
    before = plan(square4, ["u0", "u1"], PlannerParams(depot=(50.0, 50.0)))
    after = adapt(before, square4, ["u0"]).plan
    draw_plan(before, square4, tmp_path / "one.png", title="square4")
    draw_pair(before, after, square4, tmp_path / "pair.png", titles=("two UAVs", "one left"))
    for name in ("one.png", "pair.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG)


def _lines_xy(ax: Any) -> set[tuple[float, float]]:
    return {(float(x), float(y)) for ln in ax.get_lines() for x, y in zip(ln.get_xdata(),
                                                                       ln.get_ydata(), strict=True)}


def _legend_texts(fig: Any) -> list[str]:
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
    return [t.get_text() for lg in legends for t in lg.get_texts()]


def test_a_map_draws_only_its_plans_sensors_with_units_and_a_legend(
    square4: dict[str, tuple[float, float]]
) -> None:
    import matplotlib.pyplot as plt

    p = plan(square4, ["u0", "u1"])
    field = {**square4, "later": (500.0, 500.0)}  # a sensor that is not in the plan yet
    fig = figure_plan(p, field)
    ax = fig.axes[0]
    assert (500.0, 500.0) not in _lines_xy(ax) and (0.0, 0.0) in _lines_xy(ax)
    assert ax.get_xlabel() == "east (m)" and ax.get_ylabel() == "north (m)"
    texts = _legend_texts(fig)
    assert any(t.startswith("u0: ") and t.endswith(" m") for t in texts), texts
    plt.close(fig)


def test_a_plan_with_an_origin_has_latitude_and_longitude_ticks(
    square4: dict[str, tuple[float, float]]
) -> None:
    import matplotlib.pyplot as plt

    fig = figure_plan(plan(square4, ["u0"]), square4, origin=(46.5, 6.6))
    fig.canvas.draw()
    ax = fig.axes[0]
    assert ax.get_xlabel() == "longitude (°)" and ax.get_ylabel() == "latitude (°)"
    lons = [float(t.get_text()) for t in ax.get_xticklabels() if t.get_text()]
    lats = [float(t.get_text()) for t in ax.get_yticklabels() if t.get_text()]
    assert len(lons) >= 2 and all(6.59 < v < 6.61 for v in lons), lons
    assert len(lats) >= 2 and all(46.49 < v < 46.51 for v in lats), lats
    assert len(set(lons)) == len(lons)  # enough digits to tell the ticks apart
    plt.close(fig)


@pytest.mark.parametrize(("k", "per_uav"), [(6, True), (16, True), (64, False)])
def test_legends_scale_with_the_fleet(k: int, per_uav: bool) -> None:
    import matplotlib.pyplot as plt

    from tests.conftest import FIELD124

    sensors, _ = read_sensors(FIELD124)
    p = plan(sensors, [f"uav-{i}" for i in range(k)], FAST)
    fig = figure_plan(p, sensors)
    texts = _legend_texts(fig)
    if per_uav:
        assert len(texts) == k and texts[0].startswith("uav-0") and texts[2].startswith("uav-2")
    else:  # 64 entries would be taller than the map: one line, the paths labelled on the map
        assert len(texts) == 1 and "64 UAVs" in texts[0]
    labels = [t.get_text() for t in fig.axes[0].texts]
    assert sorted(labels) == sorted(p.uavs)
    plt.close(fig)


def test_a_pair_marks_the_sensors_that_came_and_went_and_wraps_long_titles(
    square4: dict[str, tuple[float, float]]
) -> None:
    import matplotlib.pyplot as plt

    before = plan(square4, ["u0", "u1"])
    now = {s: v for s, v in square4.items() if s != "a"} | {"e": (50.0, 150.0)}
    after = adapt(before, now, ["u0", "u1"]).plan
    long = "after " + ", ".join(f"sensor s{i:03d} lost" for i in range(12)) + ": epoch 9"
    fig = figure_pair(before, after, {**square4, **now}, ("before", long))
    texts = _legend_texts(fig)
    assert "new sensor (1)" in texts and "sensor removed (1)" in texts
    title = fig.axes[1].get_title()
    assert "\n" in title and max(len(line) for line in title.split("\n")) <= TITLE_CHARS
    assert (50.0, 150.0) not in _lines_xy(fig.axes[0])  # not yet there before
    plt.close(fig)
