"""The exact pricer's speed: op_scip's subtour separation against its previous version, same calls.

A pricing call is (prizes, threshold) from nodepot_bound's column generation at a case's target.
`--capture` records the exact calls of one lp_bound run (its first --seconds) to the calls file;
otherwise the stored file is reused, so the same calls are timed each time. Each call is then solved
with every separation ("tree": Gomory-Hu, the MAX_CUTS most violated; "roots": max-flow from four
roots, every violated cut), in turn, one process. JSON: per call and separation the seconds, status,
SCIP nodes and cuts; the totals and the ratio tree / roots; provenance.

usage: python benchmarks/pricing_bench.py [--case eil51/3] [--capture --seconds S]
           [--calls benchmarks/results/pricing_calls.json] [--out benchmarks/results/pricing_bench.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import nodepot_bound as nb
import op_scip

BENCH = Path(__file__).resolve().parent
DEFAULT_CALLS = BENCH / "results" / "pricing_calls.json"
DEFAULT_OUT = BENCH / "results" / "pricing_bench.json"
SEPARATIONS = ("tree", "roots")

Json = dict[str, Any]


def case_data(name: str, k: int) -> tuple[nb.Matrix, float]:
    """The distance matrix and the 0.95 target of a case, as nodepot_bound reads them."""
    known = {(r["instance"], int(r["k"])): r for r in json.loads(nb.BEST_KNOWN.read_text())["cases"]}
    if (name, k) not in known:
        raise ValueError(f"Expected a case of {nb.BEST_KNOWN.name}, got {name}/{k}")
    _, dist = nb.instance_distances(name)
    return dist, float(known[name, k]["target_longest"])


def capture(dist: nb.Matrix, k: int, cap: float, seconds: float) -> list[Json]:
    """The exact pricing calls of one lp_bound run at the cap."""
    calls: list[Json] = []
    find = op_scip.ScipPricer.find

    def recording(self: op_scip.ScipPricer, prize: Sequence[int], threshold: int, seconds: float,
                  rules: op_scip.Rules = op_scip.NO_RULES,
                  penalties: Sequence[op_scip.Penalty] = ()) -> tuple[str, list[int] | None]:
        calls.append({"prize": [int(v) for v in prize], "threshold": int(threshold)})
        return find(self, prize, threshold, seconds, rules, penalties)

    op_scip.ScipPricer.find = recording  # type: ignore[method-assign]
    try:
        nb.lp_bound(dist, k, cap, seconds)
    finally:
        op_scip.ScipPricer.find = find  # type: ignore[method-assign]
    return calls


def time_calls(dist: nb.Matrix, cap: float, calls: Sequence[Json], limit: float) -> list[Json]:
    """Every call with every separation, in turn; status, seconds, nodes and cuts."""
    rows = []
    for i, call in enumerate(calls):
        row: Json = {"call": i}
        for sep in SEPARATIONS:
            pricer = op_scip.ScipPricer(dist, cap, separation=sep)
            began = time.perf_counter()
            status, _ = pricer.find(call["prize"], call["threshold"], limit)
            row[sep] = {"seconds": time.perf_counter() - began, "status": status, "nodes": pricer.stats["nodes"],
                        "cuts": pricer.stats["fractional_cuts"]}
        rows.append(row)
        print(f"call {i}: " + ", ".join(f"{s} {row[s]['seconds']:.1f} s {row[s]['status']}" for s in SEPARATIONS),
              file=sys.stderr, flush=True)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, capture or load the calls, time them, write the JSON and print the totals."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--case", type=nb.parse_case, default=("eil51", 3), help="NAME/K")
    ap.add_argument("--capture", action="store_true", help="record new calls (else reuse --calls)")
    ap.add_argument("--seconds", type=float, default=300.0, help="lp_bound time to capture calls in")
    ap.add_argument("--limit", type=float, default=300.0, help="time limit of one call")
    ap.add_argument("--calls", type=Path, default=DEFAULT_CALLS)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(args_list)
    if args.seconds <= 0 or args.limit <= 0:
        ap.error(f"Expected --seconds and --limit > 0, got {args.seconds} and {args.limit}")
    name, k = args.case
    try:
        dist, cap = case_data(name, k)
    except ValueError as exc:
        ap.error(str(exc))
    if args.capture:
        stored: Json = {"case": f"{name}/{k}", "cap": cap, "calls": capture(dist, k, cap, args.seconds)}
        args.calls.parent.mkdir(parents=True, exist_ok=True)
        args.calls.write_text(json.dumps(stored) + "\n")
    elif not args.calls.exists():
        ap.error(f"Expected a calls file (or --capture), got no {args.calls}")
    stored = json.loads(args.calls.read_text())
    if stored["case"] != f"{name}/{k}":
        ap.error(f"Expected calls of {name}/{k}, got {stored['case']} in {args.calls}")
    import nodepot_reference as nr

    where = args.calls.resolve()
    calls_name = str(where.relative_to(nb.REPO) if where.is_relative_to(nb.REPO) else args.calls)
    watched = ("benchmarks/op_scip.py", "benchmarks/pricing_bench.py")
    doc: Json = {"bench": "pricing_bench", **nr.provenance(args_list, "benchmarks/pricing_bench.py", watched),
                 "case": stored["case"], "calls_file": calls_name}
    rows = time_calls(dist, cap, stored["calls"], args.limit)
    totals = {s: sum(r[s]["seconds"] for r in rows) for s in SEPARATIONS}
    doc.update({"rows": rows, "total_seconds": totals, "tree_over_roots": totals["tree"] / totals["roots"]})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{len(rows)} calls: tree {totals['tree']:.1f} s, roots {totals['roots']:.1f} s, "
          f"tree / roots {doc['tree_over_roots']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
