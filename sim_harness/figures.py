"""PNG figures of a run: paths before and after each exception (planner.draw), and a timeline.

The timeline reads at any fleet size: an agreement panel (how many live UAVs hold the newest
plan) above one row per UAV coloured by the plan epoch it holds, with a colorbar, so 64 UAVs
need no 64-entry legend; faults are labelled once, grouped when they fall together.
"""

from __future__ import annotations

import itertools
import math
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from planner.draw import DrawError, draw_pair, draw_plan, natural_key
from planner.record import from_record
from shared_state.plan import PlanError, PlanRecord, plan_from_map
from sim_harness.checkers import CHANGE_KINDS, FleetView, convergence_times, refinements

TIMELINE_TITLE_CHARS = 100  # a title line at fontsize 10 across the timeline's 11 inches
FAULT_KINDS = (*[k for k in CHANGE_KINDS if k != "run"], "partition")
# what a change is called in titles and labels: (one, several)
_WORDS = {"uav_down": ("{} down", "{n} UAVs down"), "uav_up": ("{} up", "{n} UAVs up"),
          "sensor_down": ("sensor {} lost", "{n} sensors lost"),
          "sensor_up": ("sensor {} added", "{n} sensors added"),
          "partition": ("partition", "partition"), "heal": ("heal", "heal")}


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DrawError("Expected matplotlib for figures: pip install 'uavfleet[plot]'") from None
    return plt


def describe(changes: Sequence[Mapping[str, Any]], names: int = 3) -> str:
    """Changes in words, grouped by kind: 'uav-10 down (leave), 3 sensors added (n0, n1, n2)'."""
    parts: list[str] = []
    for kind, group in itertools.groupby(changes, key=lambda e: str(e["kind"])):
        evs = list(group)
        one, several = _WORDS.get(kind, (kind + " {}", "{n} " + kind))
        targets = [str(e.get("uav", e.get("sensor", ""))) for e in evs]
        if len(evs) == 1:
            how = f" ({evs[0]['how']})" if kind == "uav_down" and evs[0].get("how") else ""
            parts.append(one.format(targets[0]) + how)
        else:
            shown = ", ".join(targets[:names]) + (", ..." if len(targets) > names else "")
            parts.append(several.format(n=len(evs)) + (f" ({shown})" if kind not in
                                                        ("partition", "heal") else ""))
    return ", ".join(parts)


def converged_plans(history: Sequence[Mapping[str, Any]]) -> list[tuple[float, PlanRecord, str]]:
    """Each plan the whole fleet converged on, when, and the changes that led to it (in words)."""
    view = FleetView()
    records: dict[str, PlanRecord] = {}
    out: list[tuple[float, PlanRecord, str]] = []
    why: list[Mapping[str, Any]] = []
    for e in sorted(history, key=lambda e: float(e["t"])):
        view.apply(e)
        if e["kind"] == "plan" and "record" in e:
            try:
                records[e["digest"]] = plan_from_map(e["record"])
            except PlanError:
                continue
        if e["kind"] in FAULT_KINDS:
            why.append(e)
        key = view.converged()
        if key is not None and key[1] in records and (not out or out[-1][1].key != key):
            out.append((float(e["t"]), records[key[1]], describe(why)))
            why = []
    return out


def _spans(history: Sequence[Mapping[str, Any]], t0: float) -> list[tuple[float, float]]:
    """Fault-to-agreement intervals, merged where they overlap (so shading never stacks)."""
    raw = sorted((float(c["t"]) - t0, float(c["t"]) - t0 + lat)
                 for c, lat in convergence_times(history) if lat is not None)
    merged: list[tuple[float, float]] = []
    for a, b in raw:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def _fault_groups(events: Sequence[Mapping[str, Any]], t0: float,
                  gap_s: float) -> list[tuple[float, str]]:
    """Faults as (time, label), those closer than `gap_s` to the previous one in one label."""
    groups: list[list[Mapping[str, Any]]] = []
    for e in events:
        if e["kind"] not in FAULT_KINDS:
            continue
        if groups and float(e["t"]) - float(groups[-1][-1]["t"]) <= gap_s:
            groups[-1].append(e)
        else:
            groups.append([e])
    return [(float(g[0]["t"]) - t0, describe(g, names=2)) for g in groups]


def _t_end(events: Sequence[Mapping[str, Any]], t0: float) -> float:
    """The timeline's right edge: a little past the last event, so the last change shows."""
    last = float(events[-1]["t"]) - t0 if events else 0.0
    return last + max(0.05, 0.02 * last)


def _rows(events: Sequence[Mapping[str, Any]], t0: float,
          ) -> tuple[dict[str, list[tuple[float, float, int]]], dict[str, float]]:
    """Per UAV: (start, end, epoch) segments of the plan it held; and when each went down."""
    held: dict[str, tuple[float, int]] = {}
    rows: dict[str, list[tuple[float, float, int]]] = {}
    down: dict[str, float] = {}
    t_end = _t_end(events, t0)

    def close(uav: str, t: float) -> None:
        if uav in held:
            start, epoch = held.pop(uav)
            if t > start:
                rows.setdefault(uav, []).append((start, t, epoch))

    for e in events:
        t = float(e["t"]) - t0
        if e["kind"] in ("status", "plan") and e.get("epoch") is not None:
            uav, epoch = str(e["uav"]), int(e["epoch"])
            rows.setdefault(uav, [])
            last = held.get(uav)
            if last is None or epoch > last[1]:  # an agent only ever moves to a higher plan
                close(uav, t)
                held[uav] = (t, epoch)
            down.pop(uav, None)
        elif e["kind"] == "uav_down":
            close(str(e["uav"]), t)
            down[str(e["uav"])] = t
    for uav in list(held):
        close(uav, t_end)
    return rows, down


def _agreement(events: Sequence[Mapping[str, Any]], t0: float,
               ) -> tuple[list[float], list[int], list[int]]:
    """Over time: live UAVs, and how many of them hold the newest plan any live UAV holds."""
    view = FleetView()
    ts: list[float] = []
    live: list[int] = []
    agree: list[int] = []
    for e in events:
        view.apply(e)
        keys = [view.latest[u] for u in view.uavs if u in view.latest]
        newest = max(keys, default=None)
        ts.append(float(e["t"]) - t0)
        live.append(len(view.uavs))
        agree.append(sum(1 for k in keys if k == newest) if newest is not None else 0)
    return ts, live, agree


def figure_timeline(history: Sequence[Mapping[str, Any]]) -> Any:
    """The timeline figure: agreement over time above each UAV's adopted plan epoch, faults
    and recoveries marked, a legend, units on the axes. The caller closes it."""
    import matplotlib
    from matplotlib.colors import BoundaryNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _pyplot()
    events = sorted(history, key=lambda e: float(e["t"]))
    t0 = float(events[0]["t"]) if events else 0.0
    rows, down = _rows(events, t0)
    uavs = sorted(rows, key=natural_key)
    n = max(1, len(uavs))
    epochs = sorted({seg[2] for segs in rows.values() for seg in segs}) or [0]
    t_end = _t_end(events, t0)
    fig, (top, ax) = plt.subplots(
        2, 1, sharex=True, figsize=(11, 2.6 + max(2.8, 0.16 * n)), dpi=100,
        gridspec_kw={"height_ratios": [2.0, max(2.8, 0.16 * n)], "hspace": 0.08})
    spans = _spans(events, t0)
    for a, b in spans:
        for axis in (top, ax):
            axis.axvspan(a, b, color="orange", alpha=0.18, lw=0)
    ts, live, agree = _agreement(events, t0)
    if ts:  # hold the last values to the right edge
        ts, live, agree = [*ts, t_end], [*live, live[-1]], [*agree, agree[-1]]
    top.step(ts, live, where="post", color="grey", lw=1.2)
    top.step(ts, agree, where="post", color="tab:blue", lw=1.6)
    # the curves take the lower half; the fault labels, on three staggered lines, the upper
    top.set_ylim(0, max([*live, 1]) * 2.0 + 0.5)
    top.set_ylabel("UAVs", fontsize=8)
    top.yaxis.get_major_locator().set_params(integer=True)
    for k, (t, label) in enumerate(_fault_groups(events, t0, gap_s=max(0.25, t_end / 80))):
        for axis in (top, ax):
            axis.axvline(t, color="red", lw=0.8, ls="--")
        right = t > 0.7 * t_end  # late labels read leftwards, off the colorbar
        top.annotate(label, (t, 0.95 - 0.14 * (k % 3)), xycoords=("data", "axes fraction"),
                     xytext=(-2 if right else 2, 0), textcoords="offset points", va="top",
                     ha="right" if right else "left",
                     fontsize=6.5, color="darkred", annotation_clip=False,
                     bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none",
                           "alpha": 0.75})
    # the fleet improving its plan with no exception (agreed refinement epochs)
    refined = refinements(events)
    for t, epoch, moved in refined:
        for axis in (top, ax):
            axis.axvline(t - t0, color="tab:green", lw=0.9, ls=":")
        top.annotate(f"epoch {epoch}: {moved} moved", (t - t0, 0.03),
                     xycoords=("data", "axes fraction"), rotation=90, fontsize=6,
                     color="darkgreen", ha="right", va="bottom", annotation_clip=False)
    handles = [
        Line2D([], [], color="grey", lw=1.2, label="UAVs alive"),
        Line2D([], [], color="tab:blue", lw=1.6, label="UAVs holding the newest plan"),
        Line2D([], [], color="red", lw=0.8, ls="--", label="fault (labelled)"),
        Patch(color="orange", alpha=0.3, label="fault to agreement"),
    ]
    if refined:
        handles.append(Line2D([], [], color="tab:green", lw=0.9, ls=":",
                              label="refinement (sensors moved)"))
    top.legend(handles=handles, fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.02),
               ncol=len(handles), frameon=False, borderaxespad=0.0)
    scenario = next((str(e.get("scenario")) for e in events if e["kind"] == "run"
                     and e.get("scenario")), "run")
    # wrapped to the figure's 11 inches: a long scenario name must not run off the page
    top.set_title(textwrap.fill(f"{scenario}: agreement and the plan each UAV holds",
                                TIMELINE_TITLE_CHARS), fontsize=10, pad=20)
    # one row per UAV, coloured by the epoch it holds: a discrete colorbar instead of a legend
    cmap = matplotlib.colormaps["viridis"].resampled(max(2, len(epochs)))
    norm = BoundaryNorm([e - 0.5 for e in epochs] + [epochs[-1] + 0.5], cmap.N)
    for i, uav in enumerate(uavs):
        for a, b, epoch in rows[uav]:
            ax.broken_barh([(a, b - a)], (i - 0.4, 0.8), color=cmap(norm(epoch)), lw=0)
        if uav in down:
            ax.plot([down[uav]], [i], "x", color="black", ms=4, mew=1.2)
    step = max(1, math.ceil(n / 32))
    ax.set_yticks(range(0, len(uavs), step), [uavs[i] for i in range(0, len(uavs), step)],
                  fontsize=7 if n <= 20 else 5.5)
    ax.set_ylim(len(uavs) - 0.5, -0.5)
    ax.set_xlim(0, max(t_end, 1e-3))
    ax.set_xlabel("time since the run started (s)", fontsize=8)
    ax.set_ylabel("UAV (x: down)", fontsize=8)
    ax.tick_params(labelsize=7)
    top.tick_params(labelsize=7)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = fig.colorbar(sm, ax=[top, ax], fraction=0.025, pad=0.01,
                       ticks=epochs if len(epochs) <= 12 else None)
    bar.set_label("adopted plan epoch", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    return fig


def draw_timeline(history: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write the timeline figure as a PNG."""
    fig = figure_timeline(history)
    fig.savefig(path, bbox_inches="tight")
    _pyplot().close(fig)


def draw_run(history: Sequence[Mapping[str, Any]], sensors: Sequence[tuple[str, float, float]],
             out: Path, origin: tuple[float, float] | None = None) -> list[str]:
    """Write the run's figures into `out`; return their file names (none without matplotlib).

    `origin` (lat, lon of the field's frame, for a field in degrees) gives the maps latitude
    and longitude axes; each map draws only the sensors its plan covers.
    """
    points = {sid: (x, y) for sid, x, y in sensors}
    names: list[str] = []
    try:
        plans = converged_plans(history)
        if plans:
            first = plans[0][1]
            draw_plan(from_record(first), points, out / "plan-initial.png",
                      title=f"initial plan (epoch {first.epoch}): {len(first.paths)} UAVs, "
                            f"{sum(len(p.sensors) for p in first.paths)} sensors",
                      origin=first.origin or origin)
            names.append("plan-initial.png")
        for i, ((_, a, _), (_, b, why)) in enumerate(itertools.pairwise(plans), 1):
            name = f"change-{i:02d}.png"
            draw_pair(from_record(a), from_record(b), points, out / name,
                      (f"before: epoch {a.epoch}, {len(a.paths)} UAVs",
                       f"after {why or 'no fault'}: epoch {b.epoch}, {len(b.paths)} UAVs"),
                      origin=b.origin or origin)
            names.append(name)
        draw_timeline(history, out / "timeline.png")
        names.append("timeline.png")
    except DrawError:
        return names
    return names
