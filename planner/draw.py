"""PNG figures of plans like the paper's figures 2-6 (matplotlib, imported lazily: extra `plot`)."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path as FilePath
from typing import Any

from planner.model import Plan, Point


class DrawError(RuntimeError):
    """Drawing is impossible here (matplotlib is missing)."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DrawError(
            "Expected matplotlib for --png: pip install 'uavfleet[plot]'"
        ) from None
    return plt


def _colours(*plans: Plan) -> dict[str, str]:
    # One colour per UAV id across every panel, so a UAV keeps its colour before and after.
    import matplotlib.colors as mcolors

    uavs = sorted({u for p in plans for u in p.uavs})
    if len(uavs) <= 10:
        palette = [str(c) for c in mcolors.TABLEAU_COLORS.values()]
    else:
        import matplotlib

        cmap = matplotlib.colormaps["tab20"]
        palette = [str(mcolors.to_hex(cmap(i))) for i in range(20)]
    return {u: palette[i % len(palette)] for i, u in enumerate(uavs)}


def _panel(ax: Any, plan: Plan, sensors: Mapping[str, Point], title: str | None,
           colours: Mapping[str, str]) -> None:
    on_path: set[str] = set()
    for p in plan.paths:
        colour = colours[p.uav]
        pts = [sensors[s] for s in p.sensors if s in sensors]
        on_path.update(p.sensors)
        if not pts:
            continue
        seq = [plan.depot, *pts, plan.depot] if plan.depot is not None else [*pts, pts[0]]
        ax.plot([q[0] for q in seq], [q[1] for q in seq], "-", color=colour, lw=1.2)
        ax.plot([q[0] for q in pts], [q[1] for q in pts], "o", color=colour, ms=3.5)
        cx = sum(q[0] for q in pts) / len(pts)
        cy = sum(q[1] for q in pts) / len(pts)
        # Black text on a box edged in the path's colour: readable for light colours too.
        ax.annotate(p.uav, (cx, cy), color="black", fontsize=8, ha="center", va="center",
                    fontweight="bold", bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                             "ec": colour, "lw": 1.5, "alpha": 0.85})
    stray = [sensors[s] for s in sorted(sensors) if s not in on_path]
    if stray:
        ax.plot([q[0] for q in stray], [q[1] for q in stray], "x", color="grey", ms=4)
    if plan.depot is not None:
        ax.plot([plan.depot[0]], [plan.depot[1]], "s", color="black", ms=8, label="depot")
    longest = max(plan.lengths, default=0.0)
    ax.set_title(title or f"{len(plan.paths)} UAVs, {sum(len(p.sensors) for p in plan.paths)} "
                 f"sensors, longest {longest:.0f}", fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=7)


def render_plan(plan: Plan, sensors: Mapping[str, Point], title: str | None = None) -> bytes:
    """The PNG bytes of one plan: one colour per UAV, sensors marked, UAV ids labelled."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    _panel(ax, plan, sensors, title, _colours(plan))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def render_pair(
    before: Plan, after: Plan, sensors: Mapping[str, Point],
    titles: tuple[str, str] = ("before", "after"),
) -> bytes:
    """The PNG bytes of two plans side by side (an adaptation: before and after)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5), dpi=110)
    colours = _colours(before, after)
    _panel(axes[0], before, sensors, titles[0], colours)
    _panel(axes[1], after, sensors, titles[1], colours)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def draw_plan(plan: Plan, sensors: Mapping[str, Point], path: str | FilePath,
              title: str | None = None) -> None:
    """Write one plan as a PNG figure like the paper's figures 2-4."""
    FilePath(path).write_bytes(render_plan(plan, sensors, title))


def draw_pair(before: Plan, after: Plan, sensors: Mapping[str, Point], path: str | FilePath,
              titles: tuple[str, str] = ("before", "after")) -> None:
    """Write a before/after pair as one PNG figure like the paper's figures 4-6."""
    FilePath(path).write_bytes(render_pair(before, after, sensors, titles))
