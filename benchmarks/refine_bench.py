"""The fleet flies the planner's best: first plan, agreed refinement, kill -9 while refining.

    .venv/bin/python benchmarks/refine_bench.py [--case field124:8] [--case field124:16]
        [--case cluster1000:16] [--watch-s 25] [--out FILE] [--figure PNG] [--redraw]

Real agents, watched from outside (the one Observer, its definition of convergence). Per
case: the time from the last spawn to one covering plan in every agent; the cost C (a = 4)
of the plan the fleet holds over time, over the planner's default plan (`uav-plan plan`)
for the same field and fleet; the refinement epochs and the sensors each moved; then a
kill -9 of the replan leader's neighbour while the refiner searches, its latency, and the
cost over a fresh default plan for the survivors 30 s later; idle CPU and RSS per agent at
the end. Writes JSON (default benchmarks/results/refine.json) and a figure of the ratio
over time with the exceptions marked.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from convergence_bench import cpu_ticks, rss_mb  # noqa: E402

from agent.verify import cost  # noqa: E402
from planner import PlannerParams, plan  # noqa: E402
from planner.fileio import read_sensors  # noqa: E402
from planner.record import to_record  # noqa: E402
from sim_harness.fleet import Fleet  # noqa: E402

FIELD124 = REPO / "sim_harness" / "data" / "field124.csv"


def clustered(n: int, seed: int = 7) -> dict[str, tuple[float, float]]:
    """`n` sensors in 12 clusters over 10 km (a deterministic generator, no global RNG)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    centres = rng.uniform(500.0, 9500.0, size=(12, 2))
    pts = centres[rng.integers(0, 12, size=n)] + rng.normal(0.0, 350.0, size=(n, 2))
    return {f"c{i:04d}": (round(float(x), 1), round(float(y), 1)) for i, (x, y) in enumerate(pts)}


def field_file(name: str, workdir: Path) -> Path:
    if name == "field124":
        return FIELD124
    n = int(name.removeprefix("cluster"))
    path = workdir / f"{name}.csv"
    path.write_text("id,x,y\n" + "".join(f"{k},{x},{y}\n" for k, (x, y) in
                                          sorted(clustered(n).items())))
    return path


def default_cost(sensors: dict[str, tuple[float, float]], uavs: list[str]) -> tuple[float, float]:
    """C of the planner's default plan for the field and fleet, and the seconds it took."""
    t = time.perf_counter()
    p = plan(sensors, uavs, PlannerParams())
    return cost(to_record(p)), time.perf_counter() - t


def run_case(case: str, watch_s: float, workdir: Path) -> dict[str, Any]:
    name, k = case.split(":")
    path = field_file(name, workdir)
    sensors = read_sensors(path)[0]
    uavs = [f"uav-{i}" for i in range(int(k))]
    c_default, t_default = default_cost(sensors, uavs)
    out: dict[str, Any] = {"case": case, "sensors": len(sensors), "uavs": len(uavs),
                           "default_plan_s": round(t_default, 3)}
    f = Fleet(workdir / case.replace(":", "-"), path, timeout_s=watch_s + 120.0, insecure=True)
    try:
        f.start(len(uavs))
        t_last = time.monotonic()
        with f.observe() as obs:
            first = None
            while first is None and time.monotonic() - t_last < 60.0:
                first = obs.converged(uavs, list(sensors))
                time.sleep(0.02)
            out["first_plan_s"] = round(time.monotonic() - t_last, 3) if first else None
            series: list[tuple[float, float]] = []
            marks: list[tuple[float, str]] = []

            def sample(live: list[str], c_ref: float) -> None:
                key = obs.agreed(live)
                held = obs.plans(live[0]).get(live[0]) if key else None
                if held is not None and held.key == key:
                    series.append((round(time.monotonic() - t_last, 3),
                                   round(cost(held) / c_ref, 5)))

            end = time.monotonic() + watch_s
            while time.monotonic() < end:
                sample(uavs, c_default)
                time.sleep(0.5)
            out["ratio_at_watch_end"] = series[-1][1] if series else None
            # kill -9 the second UAV while the last one (the refiner) searches again: the
            # kill is a change, so the refiner starts over once the view is quiet
            victim = uavs[1]
            survivors = [u for u in uavs if u != victim]
            c_fresh, _ = default_cost(sensors, survivors)
            t0 = time.monotonic()
            marks.append((round(t0 - t_last, 3), f"kill -9 {victim}"))
            f.kill(victim)
            while obs.converged(survivors, list(sensors), t0) is None \
                    and time.monotonic() - t0 < 10.0:
                time.sleep(0.005)
            out["kill9_s"] = obs.convergence_s(t0, survivors, list(sensors))
            end = time.monotonic() + 30.0
            while time.monotonic() < end:
                sample(survivors, c_fresh)
                time.sleep(0.5)
            out["ratio_after_kill_30s"] = series[-1][1] if series else None
            out["series"] = series
            out["marks"] = marks
            # idle: the refiner has settled; CPU over 5 s and RSS per agent
            procs = {u: f.agents[u].proc.pid for u in survivors}
            ticks0, t = {u: cpu_ticks(p) for u, p in procs.items()}, time.monotonic()
            time.sleep(5.0)  # a measurement window, not a wait for a condition
            span = time.monotonic() - t
            import os

            cpu = [(cpu_ticks(p) - ticks0[u]) / os.sysconf("SC_CLK_TCK") / span * 100
                   for u, p in procs.items()]
            out["idle_cpu_pct_max"] = round(max(cpu), 2)
            out["idle_rss_mb_max"] = round(max(rss_mb(p) for p in procs.values()), 1)
        epochs = []
        for u in uavs:
            for h in f.agents[u].history_lines():
                if h.get("kind") == "refine":
                    epochs.append({"uav": u, "epoch": h["epoch"], "moved": h["moved"],
                                   "cost_ratio": h["cost_ratio"], "t": h["t"]})
        out["refinements"] = sorted(epochs, key=lambda e: e["t"])
    finally:
        f.close()
    return out


def draw(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(9, 2.2 * len(results) + 0.6), dpi=100,
                             sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results, strict=True):
        xs = [t for t, _ in r["series"]]
        ys = [v for _, v in r["series"]]
        ax.step(xs, ys, where="post", color="tab:blue", label="the fleet's plan")
        for t, what in r["marks"]:
            ax.axvline(t, color="red", lw=0.7, ls="--")
            ax.annotate(what, (t, 0.95), xycoords=("data", "axes fraction"), fontsize=7,
                        color="darkred", ha="right", va="top", rotation=90)
        ax.axhline(1.0, color="grey", lw=0.8, label="the planner's default plan")
        ax.set_title(f"{r['case']}: {r['sensors']} sensors, {r['uavs']} UAVs", fontsize=9)
        ax.set_ylabel("C / C default", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("seconds since the last agent started")
    fig.suptitle("Refinement as agreed epochs: the cost of the plan the fleet flies", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--case", action="append", help="FIELD:UAVS (field124 or clusterN)")
    p.add_argument("--watch-s", type=float, default=25.0)
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "refine.json")
    p.add_argument("--figure", type=Path,
                   default=REPO / "benchmarks" / "results" / "figures" / "refine.png")
    p.add_argument("--redraw", action="store_true", help="only draw the figure from --out")
    a = p.parse_args()
    # SIGTERM unwinds like Ctrl-C: every agent is reaped
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    if a.redraw:
        draw(json.loads(a.out.read_text())["cases"], a.figure)
        return 0
    cases = a.case or ["field124:8", "field124:16", "cluster1000:16"]
    with tempfile.TemporaryDirectory() as tmp:
        results = [run_case(c, a.watch_s, Path(tmp)) for c in cases]
    for r in results:
        print(json.dumps({k: v for k, v in r.items() if k not in ("series", "marks")}))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"cases": results}, indent=1) + "\n")
    a.figure.parent.mkdir(parents=True, exist_ok=True)
    draw(results, a.figure)
    return 0 if all(r.get("first_plan_s") is not None for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
