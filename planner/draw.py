"""PNG figures of plans like the paper's figures 2-6 (matplotlib, imported lazily: extra `plot`).

A figure explains itself: axes in metres (or latitude/longitude ticks when the plan has an
origin), a legend (each UAV with its sensors and length up to LEGEND_MAX_UAVS, else the marker
kinds only, the paths labelled on the map), titles wrapped to the panel, and only the sensors
a plan covers drawn (plus, after a change, the sensors that came and went).
"""

from __future__ import annotations

import io
import itertools
import math
import textwrap
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

from planner.geodesy import from_enu, to_enu
from planner.model import Plan, Point

LEGEND_MAX_UAVS = 12  # a legend line per UAV with its sensors and length up to here,
COMPACT_MAX_UAVS = 40  # then a compact one (id, sensors, km) in columns; beyond, the map labels
TITLE_CHARS = 58  # a title line at fontsize 10 across a 6.5-inch panel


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


def natural_key(uav: str) -> tuple[str, int, str]:
    """uav-2 before uav-10: the id's text, then its trailing number."""
    stem = uav.rstrip("0123456789")
    tail = uav[len(stem):]
    return (stem, int(tail) if tail else -1, uav)


def _colours(*plans: Plan) -> dict[str, str]:
    # One colour per UAV id across every panel, so a UAV keeps its colour before and after.
    import colorsys

    import matplotlib
    import matplotlib.colors as mcolors

    uavs = sorted({u for p in plans for u in p.uavs}, key=natural_key)
    if len(uavs) <= 10:
        palette = [str(c) for c in mcolors.TABLEAU_COLORS.values()]
    elif len(uavs) <= 20:
        cmap = matplotlib.colormaps["tab20"]
        palette = [str(mcolors.to_hex(cmap(i))) for i in range(20)]
    else:  # hues a golden angle apart, alternating brightness: neighbouring ids differ
        palette = [str(mcolors.to_hex(colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.85,
                                                          0.62 if i % 2 else 0.9)))
                   for i in range(len(uavs))]
    return {u: palette[i % len(palette)] for i, u in enumerate(uavs)}


def distance_text(m: float) -> str:
    """1234.5 -> '1.2 km', 420.0 -> '420 m'."""
    return f"{m / 1000:.1f} km" if m >= 1000 else f"{m:.0f} m"


@dataclass(frozen=True, slots=True)
class _Style:
    """Sizes that keep a map readable from 2 to 64 UAVs."""

    lw: float
    ms: float
    label_size: float
    boxed: bool

    @staticmethod
    def of(k: int) -> _Style:
        if k <= LEGEND_MAX_UAVS:
            return _Style(1.4, 4.0, 8.0, True)
        if k <= 32:
            return _Style(1.1, 3.0, 6.5, True)
        return _Style(0.9, 2.4, 5.5, False)


def _bounds(points: list[Point]) -> tuple[float, float, float, float]:
    """Square-ish limits around the points, 6 % margin (never zero-sized)."""
    xs = [p[0] for p in points] or [0.0]
    ys = [p[1] for p in points] or [0.0]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    pad = max(x1 - x0, y1 - y0, 1.0) * 0.06
    return (x0 - pad, x1 + pad, y0 - pad, y1 + pad)


def _degree_ticks(ax: Any, origin: Point, lim: tuple[float, float, float, float]) -> None:
    """Latitude/longitude tick labels on a map in metres, read along the centre lines."""
    from matplotlib.ticker import FixedLocator, MaxNLocator

    x0, x1, y0, y1 = lim
    xc, yc = (x0 + x1) / 2, (y0 + y1) / 2
    lat_c, lon_c = from_enu(xc, yc, origin)
    lons = (from_enu(x0, yc, origin)[1], from_enu(x1, yc, origin)[1])
    lats = (from_enu(xc, y0, origin)[0], from_enu(xc, y1, origin)[0])

    def ticks(lo: float, hi: float) -> tuple[list[float], int]:
        values = [v for v in MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
                  if lo <= v <= hi]
        step = min((b - a for a, b in itertools.pairwise(values)), default=1.0)
        exp = math.floor(math.log10(step))
        mantissa = round(step / 10.0**exp, 6)  # 1, 2, 2.5 or 5: 2.5 needs one digit more
        return values, max(0, -exp + (1 if mantissa not in (1.0, 2.0, 5.0) else 0))

    lon_ticks, lon_digits = ticks(*lons)
    lat_ticks, lat_digits = ticks(*lats)
    ax.xaxis.set_major_locator(FixedLocator([to_enu(lat_c, v, origin)[0] for v in lon_ticks]))
    ax.xaxis.set_ticklabels([f"{v:.{lon_digits}f}" for v in lon_ticks])
    ax.yaxis.set_major_locator(FixedLocator([to_enu(v, lon_c, origin)[1] for v in lat_ticks]))
    ax.yaxis.set_ticklabels([f"{v:.{lat_digits}f}" for v in lat_ticks])
    ax.set_xlabel("longitude (°)", fontsize=8)
    ax.set_ylabel("latitude (°)", fontsize=8)


def _panel(ax: Any, plan: Plan, sensors: Mapping[str, Point], title: str | None,
           colours: Mapping[str, str], origin: Point | None = None,
           new: Collection[str] = (), gone: Collection[str] = (),
           lim: tuple[float, float, float, float] | None = None) -> list[Any]:
    """Draw one plan; return the legend handles of what it shows."""
    from matplotlib.lines import Line2D

    style = _Style.of(len(colours))
    handles: list[Any] = []
    drawn: list[Point] = []
    for p in sorted(plan.paths, key=lambda p: natural_key(p.uav)):
        colour = colours[p.uav]
        pts = [sensors[s] for s in p.sensors if s in sensors]
        if len(colours) <= COMPACT_MAX_UAVS:
            label = (f"{p.uav}: {len(p.sensors)} sensors, {distance_text(p.length)}"
                     if len(colours) <= LEGEND_MAX_UAVS else
                     f"{p.uav} ({len(p.sensors)}, {distance_text(p.length)})")
            handles.append(Line2D([], [], color=colour, lw=2, marker="o", ms=4, label=label))
        if not pts:
            continue
        drawn += pts
        seq = [plan.depot, *pts, plan.depot] if plan.depot is not None else [*pts, pts[0]]
        ax.plot([q[0] for q in seq], [q[1] for q in seq], "-", color=colour, lw=style.lw)
        ax.plot([q[0] for q in pts], [q[1] for q in pts], "o", color=colour, ms=style.ms)
        cx = sum(q[0] for q in pts) / len(pts)
        cy = sum(q[1] for q in pts) / len(pts)
        # Black text on a box edged in the path's colour: readable for light colours too.
        box = ({"boxstyle": "round,pad=0.15", "fc": "white", "ec": colour, "lw": 1.2,
                "alpha": 0.8} if style.boxed else
               {"boxstyle": "square,pad=0.05", "fc": "white", "ec": "none", "alpha": 0.6})
        # a path of one or two sensors: the label just above them, not on them
        lift = style.ms + 3.0 if len(pts) <= 2 else 0.0
        ax.annotate(p.uav, (cx, cy), xytext=(0.0, lift), textcoords="offset points",
                    color="black", fontsize=style.label_size, ha="center",
                    va="bottom" if lift else "center", fontweight="bold", bbox=box)
    fresh = [sensors[s] for s in sorted(new) if s in sensors]
    if fresh:
        ax.plot([q[0] for q in fresh], [q[1] for q in fresh], "o", mfc="none", mec="black",
                mew=1.2, ms=style.ms * 2.4)
        handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="black", ms=8,
                              label=f"new sensor ({len(fresh)})"))
    lost = [sensors[s] for s in sorted(gone) if s in sensors]
    if lost:
        ax.plot([q[0] for q in lost], [q[1] for q in lost], "x", color="red", mew=1.5,
                ms=style.ms * 2)
        handles.append(Line2D([], [], ls="", marker="x", color="red", mew=1.5, ms=7,
                              label=f"sensor removed ({len(lost)})"))
    if len(colours) > COMPACT_MAX_UAVS:
        handles.insert(0, Line2D([], [], color="grey", lw=1.2, marker="o", ms=3,
                                 label=f"each UAV's closed path and its sensors "
                                       f"({len(plan.paths)} UAVs, labelled on the map)"))
    if plan.depot is not None:
        ax.plot([plan.depot[0]], [plan.depot[1]], "s", color="black", ms=8)
        handles.append(Line2D([], [], ls="", marker="s", color="black", ms=7, label="depot"))
        drawn.append(plan.depot)
    longest = max(plan.lengths, default=0.0)
    head = title or (f"{len(plan.paths)} UAVs, {sum(len(p.sensors) for p in plan.paths)} sensors, "
                     f"longest path {distance_text(longest)}")
    ax.set_title(textwrap.fill(head, TITLE_CHARS), fontsize=10)
    limits = lim or _bounds(drawn + fresh + lost)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=7)
    if origin is not None:
        _degree_ticks(ax, origin, limits)
    else:
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("north (m)", fontsize=8)
    ax.grid(True, lw=0.3, alpha=0.4)
    return handles


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()


def figure_plan(plan: Plan, sensors: Mapping[str, Point], title: str | None = None,
                origin: Point | None = None) -> Any:
    """The matplotlib figure of one plan: one colour per UAV, its sensors, a legend, axis units.

    Only the sensors on the plan's paths are drawn; `origin` (lat, lon of the frame) turns the
    axes into latitude and longitude. The caller closes it (render_plan does).
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    colours = _colours(plan)
    handles = _panel(ax, plan, sensors, title, colours, origin)
    if handles and len(colours) > COMPACT_MAX_UAVS:  # no per-UAV lines: under the map
        ax.legend(handles=handles, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.08),
                  ncol=min(4, len(handles)), frameon=False)
    elif handles:
        compact = LEGEND_MAX_UAVS < len(colours) <= COMPACT_MAX_UAVS
        ax.legend(handles=handles, fontsize=6 if compact else 7, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False,
                  ncol=2 if len(handles) > 24 else 1,
                  title="UAV (sensors, path length)" if compact else None, title_fontsize=7)
    return fig


def render_plan(plan: Plan, sensors: Mapping[str, Point], title: str | None = None,
                origin: Point | None = None) -> bytes:
    """The PNG bytes of figure_plan."""
    fig = figure_plan(plan, sensors, title, origin)
    data = _png(fig)
    _pyplot().close(fig)
    return data


def figure_pair(
    before: Plan, after: Plan, sensors: Mapping[str, Point],
    titles: tuple[str, str] = ("before", "after"), origin: Point | None = None,
) -> Any:
    """The figure of two plans side by side (an adaptation: before and after).

    Both panels share their limits; the after panel rings the sensors that entered and
    crosses out (in red) those that left, where their coordinates are known.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5), dpi=110)
    colours = _colours(before, after)
    had = {s for p in before.paths for s in p.sensors}
    has = {s for p in after.paths for s in p.sensors}
    pts = [sensors[s] for s in sorted(had | has) if s in sensors]
    pts += [d for d in (before.depot, after.depot) if d is not None]
    lim = _bounds(pts)
    _panel(axes[0], before, sensors, titles[0], colours, origin, lim=lim)
    handles = _panel(axes[1], after, sensors, titles[1], colours, origin, new=has - had,
                     gone=had - has, lim=lim)
    if handles:  # under the panels, just below the lower of their axis labels
        for ax in axes:
            ax.apply_aspect()
        low = min(ax.get_position().y0 for ax in axes)
        k = len(colours)
        fig.legend(handles=handles, fontsize=7, loc="upper center",
                   bbox_to_anchor=(0.5, low - 0.07), ncol=min(4, len(handles)), frameon=False,
                   title=None if k > COMPACT_MAX_UAVS else
                   "after: UAV (sensors, path length)" if k > LEGEND_MAX_UAVS else "after",
                   title_fontsize=7)
    return fig


def render_pair(
    before: Plan, after: Plan, sensors: Mapping[str, Point],
    titles: tuple[str, str] = ("before", "after"), origin: Point | None = None,
) -> bytes:
    """The PNG bytes of figure_pair."""
    fig = figure_pair(before, after, sensors, titles, origin)
    data = _png(fig)
    _pyplot().close(fig)
    return data


def draw_plan(plan: Plan, sensors: Mapping[str, Point], path: str | FilePath,
              title: str | None = None, origin: Point | None = None) -> None:
    """Write one plan as a PNG figure like the paper's figures 2-4."""
    FilePath(path).write_bytes(render_plan(plan, sensors, title, origin))


def draw_pair(before: Plan, after: Plan, sensors: Mapping[str, Point], path: str | FilePath,
              titles: tuple[str, str] = ("before", "after"), origin: Point | None = None) -> None:
    """Write a before/after pair as one PNG figure like the paper's figures 4-6."""
    FilePath(path).write_bytes(render_pair(before, after, sensors, titles, origin))
