"""The measurements behind the planner's auto starts (PlannerParams.starts = -1), as JSON.

Three sweeps, every plan measured by its stated lengths (the planner's own evaluator):
- basins: the six K = 2-3 no-depot min-max cases whose best known values are in
  results/nodepot_best_known.json (eil76 K=3 and the five nearest it), seeds 0-5, one start
  against the rounds shared with 3, 4, 5 or 8 rounds per sensor: how many runs reach the best
  known value (within 1e-4), and each run's longest / best known;
- k5to10: the twelve K = 5, 7, 10 no-depot min-max cases of the four small instances, seeds
  0-3, auto against one start: per case the mean longest over the seeds, auto / one start;
- mixed: the four small instances and uniform fields of 124-300 sensors, K = 3 and 10, sum D^4
  and min-max, seeds 0-2: per case the mean objective (longest or C) over the seeds, auto / one.

usage: python benchmarks/starts_sweep.py [--only basins,k5to10,mixed] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import planner_bench as pb

import planner.params as pp
from planner import PlannerParams, plan

BENCH = Path(__file__).resolve().parent
DEFAULT_OUT = BENCH / "results" / "starts_sweep.json"
BEST_KNOWN = BENCH / "results" / "nodepot_best_known.json"
BASINS = ("eil76/3", "eil51/3", "eil51/2", "berlin52/3", "rat99/2", "eil76/2")
SMALL = ("eil51", "berlin52", "eil76", "rat99")
HIT = 1e-4  # a run reaches the best known value when within this relative margin

Json = dict[str, Any]


@contextmanager
def rounds_per_sensor(value: int | None) -> Iterator[None]:
    """Run with another SPLIT_ROUNDS_PER_SENSOR (None: leave the planner's own)."""
    old = pp.SPLIT_ROUNDS_PER_SENSOR
    if value is not None:
        pp.SPLIT_ROUNDS_PER_SENSOR = value
    try:
        yield
    finally:
        pp.SPLIT_ROUNDS_PER_SENSOR = old


def objective(points: dict[str, tuple[float, float]], k: int, params: PlannerParams) -> float:
    """The plan's objective: its longest path under min-max, else its cost C."""
    p = plan(points, pb.uav_ids(k), params)
    return max(p.lengths) if params.minmax else p.cost


def basins() -> Json:
    best = {(c["instance"], c["k"]): c["best_longest"]
            for c in json.loads(BEST_KNOWN.read_text())["cases"]}
    configs: list[tuple[str, int | None, int]] = [("one start", None, 1), ("3 per sensor", 3, -1),
                                                  ("4 per sensor", 4, -1), ("5 per sensor", 5, -1),
                                                  ("8 per sensor", 8, -1)]
    out: Json = {"seeds": list(range(6)), "configs": {}}
    for label, per, starts in configs:
        rows, hits = [], 0
        with rounds_per_sensor(per):
            for case in BASINS:
                name, k = case.split("/")
                points = pb.nodepot_points(name)
                known = best[(name, int(k))]
                ratios = [objective(points, int(k), PlannerParams(minmax=True, seed=s, starts=starts)) / known
                          for s in range(6)]
                hits += sum(r <= 1 + HIT for r in ratios)
                rows.append({"case": case, "longest_over_best_known": ratios})
        out["configs"][label] = {"hits": hits, "runs": 6 * len(BASINS), "cases": rows}
        print(f"  basins {label}: {hits} of {6 * len(BASINS)}", file=sys.stderr)
    return out


def versus_one_start(cases: Sequence[tuple[str, dict[str, tuple[float, float]], int, bool]],
                     seeds: int) -> Json:
    """Per case: the mean objective over the seeds with auto starts and with one start."""
    rows: list[Json] = []
    ratios: list[float] = []
    for label, points, k, minmax in cases:
        one = statistics.fmean(objective(points, k, PlannerParams(minmax=minmax, seed=s, starts=1))
                               for s in range(seeds))
        auto = statistics.fmean(objective(points, k, PlannerParams(minmax=minmax, seed=s))
                                for s in range(seeds))
        ratios.append(auto / one)
        rows.append({"case": label, "k": k, "objective": "minmax" if minmax else "sum D^4",
                     "auto_over_one_start": auto / one})
    return {"seeds": list(range(seeds)), "mean": statistics.fmean(ratios), "worst": max(ratios),
            "best": min(ratios), "cases": rows}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the chosen sweeps and write one JSON file."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--only", default="basins,k5to10,mixed")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(args_list)
    began = time.perf_counter()
    doc: Json = {"bench": "starts_sweep",
                 "command": " ".join(["python", "benchmarks/starts_sweep.py", *args_list]),
                 "date": datetime.now(UTC).isoformat(timespec="seconds"),
                 "machine": pb.provenance(("planner", "benchmarks/starts_sweep.py")),
                 "max_split": pp.MAX_SPLIT, "rounds_per_sensor": pp.SPLIT_ROUNDS_PER_SENSOR}
    only = set(args.only.split(","))
    if "basins" in only:
        doc["basins"] = basins()
    if "k5to10" in only:
        cases = [(f"{n}/{k}", pb.nodepot_points(n), k, True) for n in SMALL for k in (5, 7, 10)]
        doc["k5to10"] = versus_one_start(cases, 4)
        print(f"  k5to10: mean {doc['k5to10']['mean']:.4f}", file=sys.stderr)
    if "mixed" in only:
        fields = [(n, pb.nodepot_points(n)) for n in SMALL]
        fields += [(f"uniform{n}", pb.uniform_field(n)) for n in (124, 150, 200, 300)]
        cases = [(name, pts, k, mm) for name, pts in fields for k in (3, 10) for mm in (False, True)]
        doc["mixed"] = versus_one_start(cases, 3)
        print(f"  mixed: mean {doc['mixed']['mean']:.4f}", file=sys.stderr)
    doc["wall_s"] = time.perf_counter() - began
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} in {doc['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
