"""PNG figures of a run: paths before and after each exception (planner.draw), and a timeline."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from planner.draw import DrawError, draw_pair, draw_plan
from planner.record import from_record
from shared_state.plan import PlanError, PlanRecord, plan_from_map
from sim_harness.checkers import CHANGE_KINDS, FleetView, convergence_times


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DrawError("Expected matplotlib for figures: pip install 'uavfleet[plot]'") from None
    return plt


def converged_plans(history: Sequence[Mapping[str, Any]]) -> list[tuple[float, PlanRecord, str]]:
    """Each plan the whole fleet converged on, when, and the changes that led to it."""
    view = FleetView()
    records: dict[str, PlanRecord] = {}
    out: list[tuple[float, PlanRecord, str]] = []
    why: list[str] = []
    for e in sorted(history, key=lambda e: float(e["t"])):
        view.apply(e)
        if e["kind"] == "plan" and "record" in e:
            try:
                records[e["digest"]] = plan_from_map(e["record"])
            except PlanError:
                continue
        if e["kind"] in CHANGE_KINDS and e["kind"] != "run":
            why.append(f"{e['kind']} {e.get('uav', e.get('sensor', ''))}".strip())
        key = view.converged()
        if key is not None and key[1] in records and (not out or out[-1][1].key != key):
            out.append((float(e["t"]), records[key[1]], ", ".join(why[:4]) + ("..." if len(why) > 4 else "")))
            why = []
    return out


def draw_timeline(history: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Adopted plan epoch per UAV over time, faults as vertical lines, convergence shaded."""
    plt = _pyplot()
    events = sorted(history, key=lambda e: float(e["t"]))
    t0 = float(events[0]["t"]) if events else 0.0
    fig, ax = plt.subplots(figsize=(11, 5), dpi=100)
    series: dict[str, tuple[list[float], list[int]]] = {}
    for e in events:
        if e["kind"] in ("status", "plan") and e.get("epoch") is not None:
            xs, ys = series.setdefault(e["uav"], ([], []))
            best = max(ys[-1] if ys else -1, int(e["epoch"]))
            xs.append(float(e["t"]) - t0)
            ys.append(best)
    for uav in sorted(series):
        xs, ys = series[uav]
        ax.step(xs, ys, where="post", lw=1, label=uav)
    for e in events:
        if (e["kind"] in CHANGE_KINDS and e["kind"] != "run") or e["kind"] == "partition":
            ax.axvline(float(e["t"]) - t0, color="red", lw=0.8, ls="--")
            ax.text(float(e["t"]) - t0, ax.get_ylim()[1], f" {e['kind']}", rotation=90,
                    va="top", fontsize=7, color="red")
    for c, lat in convergence_times(events):
        if lat is not None:
            ax.axvspan(float(c["t"]) - t0, float(c["t"]) - t0 + lat, color="orange", alpha=0.2)
    ax.set_xlabel("wall time since start (s)")
    ax.set_ylabel("adopted plan epoch")
    ax.set_title("Plan epochs per UAV; faults (red), fault-to-agreement (orange)")
    if len(series) <= 20:
        ax.legend(fontsize=6, ncol=2, loc="upper left")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def draw_run(history: Sequence[Mapping[str, Any]], sensors: Sequence[tuple[str, float, float]],
             out: Path) -> list[str]:
    """Write the run's figures into `out`; return their file names (none without matplotlib)."""
    points = {sid: (x, y) for sid, x, y in sensors}
    names: list[str] = []
    try:
        plans = converged_plans(history)
        if plans:
            draw_plan(from_record(plans[0][1]), points, out / "plan-initial.png",
                      title=f"initial plan (epoch {plans[0][1].epoch})")
            names.append("plan-initial.png")
        for i, ((_, a, _), (_, b, why)) in enumerate(itertools.pairwise(plans), 1):
            name = f"change-{i:02d}.png"
            draw_pair(from_record(a), from_record(b), points, out / name,
                      (f"before: epoch {a.epoch}", f"after {why}: epoch {b.epoch}"))
            names.append(name)
        draw_timeline(history, out / "timeline.png")
        names.append("timeline.png")
    except DrawError:
        return names
    return names
