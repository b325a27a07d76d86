"""The exact pricer's speed: op_scip's configuration against its previous one, same calls, same run.

Three sets of pricing calls, each a (prizes, threshold) question to ScipPricer.find:
- "feasible": the exact calls of nodepot_bound's column generation on eil51 K=3 at its target
  (`--capture` records the first --seconds of one lp_bound run to the calls file; otherwise the
  stored file is reused, so the same calls are timed each time). Each finds a column.
- "proofs": the certificates of the proven cases (nodepot_bound.json's K=2 caps, nodepot_bp's
  berlin52 K=3 leaf) asked for a path worth U + 1, as nodepot_verify does but with the run's own
  settings. Each is INFEASIBLE: these are the calls a proof waits on.
- "hard" (only when asked for): one exact call of eil76 K=2 at its target that no configuration
  settles in hours (`benchmarks/results/pricing_hard_call.json`), run for --hard-seconds each: the
  dual bound SCIP reaches (over the threshold; 1 would be a proof) and the nodes it gets through.
Each call is solved with every configuration (CONFIGS) in turn, one process: "previous" is the
pricer before the change under test (Gomory cuts at the root, op_scip.ROOT_GOMORY), "tree" the
Gomory-Hu separation alone (no component cuts first) with op_scip.TUNED, "current" op_scip's
defaults. JSON: per call and configuration the seconds, status, SCIP nodes and cuts; the totals
per set and the ratios to "previous"; provenance.

usage: python benchmarks/pricing_bench.py [--sets feasible,proofs,hard] [--case eil51/3]
           [--capture --seconds S] [--limit S] [--hard-seconds S]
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
from nodepot_bp import json_rules
from nodepot_verify import certificates

BENCH = Path(__file__).resolve().parent
DEFAULT_CALLS = BENCH / "results" / "pricing_calls.json"
DEFAULT_OUT = BENCH / "results" / "pricing_bench.json"
SETS = ("feasible", "proofs", "hard")
DEFAULT_SETS = ("feasible", "proofs")
HARD_CALL = BENCH / "results" / "pricing_hard_call.json"
# the proven certificates the "proofs" set re-asks: (results file, cases)
PROOF_SOURCES = (("nodepot_bound.json", ("berlin52/2", "eil51/2", "rat99/2", "eil76/2")),
                 ("nodepot_bp_sr40_b52_e76.json", ("berlin52/3",)))
CONFIGS: dict[str, dict[str, Any]] = {
    "previous": {"settings": op_scip.ROOT_GOMORY},
    "tree": {"separation": "tree"},
    "current": {},
}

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


def proof_calls() -> list[Json]:
    """Every proven certificate of PROOF_SOURCES as a call: its prizes, cuts and rules, threshold U + 1."""
    out: list[Json] = []
    for name, cases in PROOF_SOURCES:
        doc = json.loads((BENCH / "results" / name).read_text())
        for case in doc["cases"]:
            label = f"{case['instance']}/{case['k']}"
            if label not in cases:
                continue
            for cap, leaf in certificates(case, doc["bench"]):
                out.append({"set": "proofs", "case": label, "cap": cap, "prize": list(leaf["prize"]),
                            "threshold": int(leaf["upper"]) + 1, "together": leaf["together"],
                            "apart": leaf["apart"], "penalties": [[list(t), int(q)] for t, q in
                                                                  zip(leaf["cuts"], leaf["cut_prize"], strict=True)]})
    return out


def time_calls(calls: Sequence[Json], limit: float, configs: dict[str, dict[str, Any]] = CONFIGS,
               dists: dict[str, nb.Matrix] | None = None) -> list[Json]:
    """Every call with every configuration, in turn; status, seconds, nodes, cuts and SCIP's final dual
    bound over the threshold (a call's own "limit" overrides `limit`). A call's case NAME/K names its
    instance (read once; `dists` may hold matrices by name already)."""
    rows = []
    dists = dict(dists or {})
    for i, call in enumerate(calls):
        name = call["case"].split("/")[0]
        if name not in dists:
            dists[name] = nb.instance_distances(name)[1]
        dist = dists[name]
        rules = json_rules({"together": call.get("together", []), "apart": call.get("apart", [])})
        penalties = [((int(a), int(b), int(c)), int(q)) for (a, b, c), q in call.get("penalties", [])]
        row: Json = {"call": i, "set": call["set"], "case": call["case"], "cap": call["cap"]}
        for label, config in configs.items():
            pricer = op_scip.ScipPricer(dist, call["cap"], **config)
            began = time.perf_counter()
            status, _ = pricer.find(call["prize"], call["threshold"], call.get("limit", limit), rules, penalties)
            row[label] = {"seconds": time.perf_counter() - began, "status": status, "nodes": pricer.stats["nodes"],
                          "cuts": pricer.stats["fractional_cuts"],
                          "bound_over_threshold": pricer.last_bound / call["threshold"] if status == "UNKNOWN" else None}
        rows.append(row)
        print(f"{call['set']} {i} ({call['case']}): "
              + ", ".join(f"{c} {row[c]['seconds']:.1f} s {row[c]['status']}" for c in configs),
              file=sys.stderr, flush=True)
    return rows


def totals(rows: Sequence[Json], configs: Sequence[str] = tuple(CONFIGS)) -> Json:
    """Per set: the seconds of each configuration and its ratio to the first ("previous")."""
    out: Json = {}
    for name in dict.fromkeys(r["set"] for r in rows):
        seconds = {c: sum(r[c]["seconds"] for r in rows if r["set"] == name) for c in configs}
        out[name] = {"seconds": seconds, "over_previous": {c: seconds[c] / seconds[configs[0]] for c in configs}}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, capture or load the calls, time them, write the JSON and print the totals."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--sets", default=",".join(DEFAULT_SETS), help="comma-separated: feasible, proofs, hard")
    ap.add_argument("--case", type=nb.parse_case, default=("eil51", 3), help="NAME/K of the feasible calls")
    ap.add_argument("--capture", action="store_true", help="record new feasible calls (else reuse --calls)")
    ap.add_argument("--seconds", type=float, default=300.0, help="lp_bound time to capture calls in")
    ap.add_argument("--limit", type=float, default=900.0, help="time limit of one call")
    ap.add_argument("--hard-seconds", type=float, default=1200.0, help="time of the hard call, per configuration")
    ap.add_argument("--calls", type=Path, default=DEFAULT_CALLS)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(args_list)
    sets = [s for s in args.sets.split(",") if s]
    if not sets or any(s not in SETS for s in sets):
        ap.error(f"Expected --sets of {', '.join(SETS)}, got {args.sets!r}")
    if min(args.seconds, args.limit, args.hard_seconds) <= 0:
        ap.error(f"Expected --seconds, --limit and --hard-seconds > 0, got {args.seconds}, {args.limit} "
                 f"and {args.hard_seconds}")
    name, k = args.case
    try:
        dist, cap = case_data(name, k)
    except ValueError as exc:
        ap.error(str(exc))
    if args.capture:
        stored: Json = {"case": f"{name}/{k}", "cap": cap, "calls": capture(dist, k, cap, args.seconds)}
        args.calls.parent.mkdir(parents=True, exist_ok=True)
        args.calls.write_text(json.dumps(stored) + "\n")
    elif "feasible" in sets and not args.calls.exists():
        ap.error(f"Expected a calls file (or --capture), got no {args.calls}")
    calls: list[Json] = []
    calls_name = None
    if "feasible" in sets:
        stored = json.loads(args.calls.read_text())
        if stored["case"] != f"{name}/{k}":
            ap.error(f"Expected calls of {name}/{k}, got {stored['case']} in {args.calls}")
        where = args.calls.resolve()
        calls_name = str(where.relative_to(nb.REPO) if where.is_relative_to(nb.REPO) else args.calls)
        calls += [{"set": "feasible", "case": stored["case"], "cap": stored["cap"], **c} for c in stored["calls"]]
    if "proofs" in sets:
        calls += proof_calls()
    if "hard" in sets:
        hard = json.loads(HARD_CALL.read_text())
        calls.append({**{key: v for key, v in hard.items() if key != "source"}, "set": "hard",
                      "limit": args.hard_seconds})
    import nodepot_reference as nr

    watched = ("benchmarks/op_scip.py", "benchmarks/pricing_bench.py")
    doc: Json = {"bench": "pricing_bench", **nr.provenance(args_list, "benchmarks/pricing_bench.py", watched),
                 "calls_file": calls_name, "proof_sources": [s for s, _ in PROOF_SOURCES] if "proofs" in sets else [],
                 "configs": CONFIGS, "tuned": op_scip.TUNED, "limit": args.limit}
    rows = time_calls(calls, args.limit)
    doc.update({"rows": rows, "totals": totals(rows)})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for set_name, t in doc["totals"].items():
        print(f"{set_name}: " + ", ".join(f"{c} {t['seconds'][c]:.1f} s ({t['over_previous'][c]:.3f})" for c in CONFIGS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
