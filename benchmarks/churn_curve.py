"""The refinement's trade-off: cost ratio against sensors moved, for a few churn limits.

    .venv/bin/python benchmarks/churn_curve.py [--case field124:8] [--case field124:16]
        [--case cluster1000:16] [--share 0.05 --share 0.1 ...] [--out FILE] [--figure PNG]

In process, on the agents' own planner seam (agent.planning.PaperPlanner) and their rules
(agent.verify.Limits: a refinement epoch is kept only if it cuts C by min_gain; at most
refine_max_epochs of them per change). Two starting points per case, as in a fleet:
- "first": the fast first plan the agents fly at start;
- "kill": the default plan of the whole fleet, adapted (the paper's local, minimal-disruption
  repair) to the loss of its first UAV, the plan survivors fly 50-300 ms after a kill -9.
From each, for every limit (a share of the sensors one epoch may move between UAVs), the
chain of refinement epochs the fleet would agree on: after each, C (a = 4) over the
planner's default plan for the same fleet, and the sensors moved so far. Writes JSON
(default benchmarks/results/churn_curve.json) and a figure of ratio against moved.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from refine_bench import clustered  # noqa: E402

from agent.planning import PaperPlanner  # noqa: E402
from agent.verify import Limits, cost  # noqa: E402
from planner import PlannerParams, plan  # noqa: E402
from planner.fileio import read_sensors  # noqa: E402
from planner.record import to_record  # noqa: E402
from shared_state.plan import PlanRecord  # noqa: E402

FIELD124 = REPO / "sim_harness" / "data" / "field124.csv"
SHARES = (0.05, 0.1, 0.2, 0.5, 1.0)
MAX_EPOCHS = 3  # agent/config.py refine_max_epochs


def field(name: str) -> dict[str, tuple[float, float]]:
    if name == "field124":
        return {k: (float(x), float(y)) for k, (x, y) in read_sensors(FIELD124)[0].items()}
    return clustered(int(name.removeprefix("cluster")))


def moved(a: PlanRecord, b: PlanRecord) -> int:
    """Sensors on another UAV's path in `b` than in `a` (those in both)."""
    pa, pb = a.assignment(), b.assignment()
    return sum(1 for s, u in pb.items() if s in pa and pa[s] != u)


def chain(planner: PaperPlanner, start: PlanRecord, sensors: dict[str, tuple[float, float]],
          uavs: list[str], limit: int, c_ref: float, min_gain: float) -> list[dict[str, Any]]:
    """The refinement epochs from `start` at `limit` moved per epoch, as the fleet keeps them."""
    steps = [{"epoch": 0, "ratio": cost(start) / c_ref, "moved": 0, "s": 0.0}]
    held, total = start, 0
    for i in range(1, MAX_EPOCHS + 1):
        t = time.perf_counter()
        new = planner.refine(held, sensors, uavs, limit)
        dt = time.perf_counter() - t
        if new is held or cost(new) > (1.0 - min_gain) * cost(held):
            break  # not published: too small a gain
        total += moved(held, new)
        held = new
        steps.append({"epoch": i, "ratio": cost(held) / c_ref, "moved": total, "s": round(dt, 2)})
    return steps


def run_case(case: str, shares: tuple[float, ...]) -> dict[str, Any]:
    name, k = case.split(":")
    sensors = field(name)
    uavs = [f"uav-{i}" for i in range(int(k))]
    planner = PaperPlanner()
    limits = Limits()
    t = time.perf_counter()
    full = to_record(plan(sensors, uavs, PlannerParams()))
    default_s = time.perf_counter() - t
    survivors = uavs[1:]
    c_full = cost(full)
    c_surv = cost(to_record(plan(sensors, survivors, PlannerParams())))
    first = planner.first(sensors, uavs)
    adapted = planner.adapt(full, sensors, survivors)
    out: dict[str, Any] = {"case": case, "sensors": len(sensors), "uavs": len(uavs),
                           "default_s": round(default_s, 2),
                           "kill_adapt_moved": moved(full, adapted), "starts": {}}
    for label, start, members, c_ref in (("first", first, uavs, c_full),
                                         ("kill", adapted, survivors, c_surv)):
        curves = []
        for share in shares:
            limit = max(limits.moved_min, math.ceil(share * len(sensors)))
            steps = chain(planner, start, sensors, members, limit, c_ref, limits.min_gain)
            curves.append({"share": share, "limit": limit, "steps": steps})
            print(json.dumps({"case": case, "start": label, "share": share, "limit": limit,
                              "end_ratio": round(steps[-1]["ratio"], 4),
                              "moved": steps[-1]["moved"], "epochs": len(steps) - 1}),
                  flush=True)
        out["starts"][label] = curves
    return out


def draw(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.4), dpi=100,
                             squeeze=False)
    for col, r in enumerate(results):
        for row, label in enumerate(("first", "kill")):
            ax = axes[row, col]
            for c in r["starts"][label]:
                xs = [s["moved"] for s in c["steps"]]
                ys = [s["ratio"] for s in c["steps"]]
                ax.plot(xs, ys, marker="o", ms=3, lw=1,
                        label=f"<= {c['limit']} moved per epoch ({c['share']:.0%})")
            ax.axhline(1.0, color="grey", lw=0.8)
            what = "fast first plan" if label == "first" else "plan adapted after a kill"
            ax.set_title(f"{r['case']}: from the {what}", fontsize=9)
            ax.set_xlabel("sensors moved between UAVs (cumulative)", fontsize=8)
            ax.set_ylabel("C / C of the default plan", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=6, loc="upper right")
    fig.suptitle("Refinement: cost against churn, up to 3 epochs per change", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--case", action="append", help="FIELD:UAVS (field124 or clusterN)")
    p.add_argument("--share", action="append", type=float,
                   help="a churn limit as a share of the sensors (repeatable)")
    p.add_argument("--out", type=Path,
                   default=REPO / "benchmarks" / "results" / "churn_curve.json")
    p.add_argument("--figure", type=Path,
                   default=REPO / "benchmarks" / "results" / "figures" / "churn_curve.png")
    p.add_argument("--redraw", action="store_true", help="only draw the figure from --out")
    a = p.parse_args()
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    if a.redraw:
        draw(json.loads(a.out.read_text())["cases"], a.figure)
        return 0
    shares = tuple(a.share) if a.share else SHARES
    if not all(0.0 < s <= 1.0 for s in shares):
        p.error("--share takes values in (0, 1]")
    cases = a.case or ["field124:8", "field124:16", "cluster1000:16"]
    results = [run_case(c, shares) for c in cases]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"cases": results}, indent=1) + "\n")
    a.figure.parent.mkdir(parents=True, exist_ok=True)
    draw(results, a.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
