"""Re-check the certificates of nodepot_bp.py's closed leaves with a second, stricter SCIP solve.

(Also those of nodepot_bound.py's proven LP attempts: one per cap, no cuts, no branching rules.)

A leaf's certificate is integer prizes p, subset-row cut duals q and a bound U with
sum(p) - sum(q) > K U, and the claim that no legal closed path <= T is worth more than U (its prize
sum less q of every cut it holds two points of). The arithmetic is exact; the claim is SCIP's, a
floating-point proof. This re-runs that claim independently of the run that made it: a fresh model
with the other linearisation of the cut penalties ("pairs": w >= y_a + y_b - 1 only, where the run
used the convex hull) and numerics a hundred times tighter than SCIP's defaults (feasibility 1e-8,
dual feasibility 1e-9), asking for a path worth U + 1. INFEASIBLE confirms the leaf; FEASIBLE
(a path the run missed) or UNKNOWN (the time limit) does not. Also checked: the sum, and that no
one-point column beats U (the pricer only answers for paths of two or more points).

JSON: per leaf its cap, rules, the arithmetic margin, the status and the solve's time, nodes and
final dual bound (how far off a re-check that ran out of time was; -1e20, SCIP's minus infinity,
once proven).

usage: python benchmarks/nodepot_verify.py [--bp benchmarks/results/nodepot_bp_sr40.json]
           [--cases eil51/3,...] [--seconds S] [--out benchmarks/results/nodepot_verify.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import nodepot_reference as nr
import numpy as np
from nodepot_bound import instance_distances, parse_case
from nodepot_bp import json_rules
from op_scip import ScipPricer

BENCH = Path(__file__).resolve().parent
DEFAULT_BP = BENCH / "results" / "nodepot_bp_sr40.json"
DEFAULT_OUT = BENCH / "results" / "nodepot_verify.json"
STRICT = {"numerics/feastol": 1e-8, "numerics/dualfeastol": 1e-9}

Json = dict[str, Any]


def verify_leaf(dist: np.ndarray, k: int, cap: float, leaf: Json, seconds: float) -> Json:
    """One leaf's certificate re-checked: 'verified', or why not."""
    prize, upper, cut_prize = list(leaf["prize"]), int(leaf["upper"]), list(leaf["cut_prize"])
    cuts = [(int(a), int(b), int(c)) for a, b, c in leaf["cuts"]]
    rules = json_rules(leaf)
    margin = sum(prize) - sum(cut_prize) - k * upper
    row: Json = {"depth": leaf["depth"], "together": leaf["together"], "apart": leaf["apart"],
                 "upper": upper, "margin_units": margin, "margin_share": margin / max(1, k * upper)}
    singles = [prize[i] for i in range(len(prize)) if len(rules.group(i)) == 1]
    if margin <= 0 or len(cuts) != len(cut_prize) or min(cut_prize, default=0) < 0:
        return {**row, "status": "bad arithmetic", "verdict": "refused"}
    if max(singles, default=0) > upper:
        return {**row, "status": "a one-point column beats U", "verdict": "refused"}
    pricer = ScipPricer(dist, cap, penalty_rows="pairs", settings=dict(STRICT))
    began = time.perf_counter()
    status, tour = pricer.find(prize, upper + 1, seconds, rules, list(zip(cuts, cut_prize, strict=True)))
    row.update(status=status, seconds=time.perf_counter() - began, nodes=pricer.stats["nodes"],
               scip_status=pricer.last_status, scip_bound=pricer.last_bound, path=tour)
    return {**row, "verdict": "verified" if status == "INFEASIBLE" else "refused"}


def certificates(case: Json, bench: str) -> list[tuple[float, Json]]:
    """A case's certificates as (cap, leaf): nodepot_bp's closed leaves (at its cap: the target unless
    the run had --cap-share), or nodepot_bound's proven LP attempts (one per cap it proved: no cuts, no
    rules)."""
    if bench == "nodepot_bp":
        cap = float(case["cap"] if "cap" in case else case["target_longest"])
        return [(cap, leaf) for leaf in case["leaves"]]
    return [(float(a["cap"]), {"depth": 0, "together": [], "apart": [], "prize": a["lp"]["certificate_prize"],
                               "upper": a["lp"]["certificate_upper"], "cuts": [], "cut_prize": []})
            for a in case["attempts"] if a.get("lp") and a["lp"].get("proven")]


def verify(doc: Json, seconds: float, only: Sequence[tuple[str, int]] = ()) -> list[Json]:
    """Every certificate of every case in a nodepot_bp or nodepot_bound JSON (of the cases in
    `only`, if given)."""
    out: list[Json] = []
    for case in doc["cases"]:
        if only and (case["instance"], int(case["k"])) not in only:
            continue
        _, dist = instance_distances(case["instance"])
        leaves = [{"cap": cap, **verify_leaf(dist, int(case["k"]), cap, leaf, seconds)}
                  for cap, leaf in certificates(case, doc["bench"])]
        out.append({"instance": case["instance"], "k": case["k"], "target_longest": case["target_longest"],
                    "leaves": leaves,
                    "all_verified": bool(leaves) and all(v["verdict"] == "verified" for v in leaves)})
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, re-check every leaf, write the JSON and print one line per case."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--bp", type=Path, default=DEFAULT_BP, help="a nodepot_bp.py or nodepot_bound.py JSON")
    ap.add_argument("--cases", default="", help="comma-separated NAME/K (default: every case in the JSON)")
    ap.add_argument("--seconds", type=float, default=3600.0, help="time per leaf")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(args_list)
    if args.seconds <= 0:
        ap.error(f"Expected --seconds > 0, got {args.seconds}")
    try:
        doc = json.loads(args.bp.read_text())
        cases = doc["cases"]
        if doc["bench"] not in ("nodepot_bp", "nodepot_bound"):
            raise ValueError(f"bench {doc['bench']!r}")
    except (OSError, ValueError, KeyError) as exc:
        ap.error(f"Expected a nodepot_bp or nodepot_bound JSON at {args.bp}: {exc}")
    only = [parse_case(c) for c in args.cases.split(",") if c]
    present = {(c["instance"], int(c["k"])) for c in cases}
    for case in only:
        if case not in present:
            ap.error(f"Expected a case of {args.bp.name}, got {case[0]}/{case[1]}")
    result = {"bench": "nodepot_verify", **nr.provenance(args_list, "benchmarks/nodepot_verify.py",
                                                          ("benchmarks/nodepot_verify.py", "benchmarks/op_scip.py")),
              "source": str(args.bp), "source_commit": doc.get("commit"), "settings": STRICT,
              "seconds_per_leaf": args.seconds, "cases": verify(doc, args.seconds, only)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for case in result["cases"]:
        done = sum(v["verdict"] == "verified" for v in case["leaves"])
        print(f"{case['instance']} K={case['k']}: {done} of {len(case['leaves'])} certificates verified")
    return 0


if __name__ == "__main__":
    sys.exit(main())
