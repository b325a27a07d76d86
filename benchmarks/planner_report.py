"""Planner benchmark results: the targets, markdown tables, trimming and comparing result files."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Json = dict[str, Any]
LARGE = ("rat783", "pr1002", "pcb1173")  # the ~1000-node cases, m = 10


def targets(r: Json) -> list[Json]:
    """Each planner target (speed, adaptation, churn, quality) with its measured value, met or not."""
    rows: list[Json] = []

    def add(name: str, value: float | None, limit: float, unit: str = "") -> None:
        met = value is not None and value <= limit
        rows.append({"target": name, "value": value, "limit": limit, "unit": unit, "met": met})

    speed = r.get("speed")
    if speed:
        by = {(x["series"], x["n"]): x for x in speed["runs"] if "wall_s" in x}
        if ("K=10", 1000) in by:
            add("plan N=1000 K=10", by[("K=10", 1000)]["wall_s"], 0.5, "s")
        if ("K=N/100", 10000) in by:
            add("plan N=10000 K=100", by[("K=N/100", 10000)]["wall_s"], 10.0, "s")
        for label in ("K=10", "K=N/100"):
            e = speed.get(f"exponent_1000plus_{label}")
            core = speed.get(f"exponent_core_1000plus_{label}")
            lo_hi = speed.get(f"exponent_1000plus_range_{label}")
            if e is not None and lo_hi:
                add(f"time exponent N={lo_hi[0]}..{lo_hi[1]} ({label})", e, 1.3)
            if core is not None and lo_hi:
                add(f"time exponent N={lo_hi[0]}..{lo_hi[1]} ({label}), without ruin-and-recreate", core, 1.3)
    adapt = r.get("adapt")
    if adapt:
        for name, c in adapt["cases"].items():
            add(f"adapt {name} N={adapt['n']} K={adapt['k']} (median)", c["wall_s_median"], 0.05, "s")
        for name, c in adapt["cases"].items():
            if c["voluntary_over_forced"] is not None:
                add(f"churn {name}: voluntary / forced", c["voluntary_over_forced"], 2.0)
    paper = r.get("paper")
    for section in ("depot", "nodepot", "paper"):
        for case, c in (r.get(section) or {}).get("crosscheck", {}).items():
            ok = bool(c.get("valid") and c.get("max_agrees") and c.get("sum_agrees"))
            rows.append({"target": f"contract checker agrees ({section} {case})", "value": float(ok),
                         "limit": 1.0, "unit": "", "met": ok})
    if paper and "leave" in paper and paper["leave"]["voluntary_over_forced"] is not None:
        add("churn field124 K=16 UAV leaves: voluntary / forced", paper["leave"]["voluntary_over_forced"], 2.0)
    depot = r.get("depot")
    if depot:
        if "mean_ratio_to_reference_mtsplib" in depot:
            add("depot min-max mTSPLib mean ratio to reference", depot["mean_ratio_to_reference_mtsplib"], 1.03)
        if "worst_ratio_to_ortools" in depot:
            add("depot min-max worst ratio to OR-Tools at equal time", depot["worst_ratio_to_ortools"], 1.0)
        for c in depot["cases"]:
            if c["instance"] in LARGE:
                add(f"depot {c['instance']} m=10 ratio to reference (default)", c["ratio_to_reference"], 1.05)
                add(f"depot {c['instance']} m=10 wall time (default)", c["planner_wall_s"], 30.0, "s")
                b = c.get("planner_budget")
                if b:
                    add(f"depot {c['instance']} m=10 ratio to reference ({b['perturbations']} R&R rounds)",
                        b["ratio_to_reference"], 1.05)
                    add(f"depot {c['instance']} m=10 wall time ({b['perturbations']} R&R rounds)", b["wall_s"], 30.0, "s")
    nodepot = r.get("nodepot")
    if nodepot and nodepot["cases"]:
        for a in ("4", "minmax", "minmaxq", "minmax8"):
            vals = [
                c["planner"][a]["longest_over_better_baseline"] for c in nodepot["cases"]
                if a in c["planner"] and c["planner"][a]["longest_over_better_baseline"] is not None
            ]
            if vals:
                add(f"no depot ({label_name(a)}) worst longest / better baseline", max(vals), 0.95)
    return rows


def label_name(label: str) -> str:
    """A no-depot planner configuration as the tables name it."""
    if label == "minmax8":
        return "minmax, 8 starts"
    if label == "minmaxq":
        return "minmax, quality"
    return label if label.startswith("minmax") else f"a={label}"


def _is_exponent(label: str) -> bool:
    return not label.startswith("minmax")


def _item_key(v: Any, i: int) -> str:
    if isinstance(v, dict) and "series" in v:
        return f"{v['series']}/n{v['n']}"
    if isinstance(v, dict) and "instance" in v:
        return "/".join([str(v["instance"]), *(f"{x}{v[x]}" for x in ("m", "k") if x in v)])
    return str(i)


def _flatten(prefix: str, value: Any, out: dict[str, float]) -> None:
    """Numeric leaves by dotted key; lists of numbers (sensors per path) are left out."""
    if isinstance(value, bool):
        return
    if isinstance(value, int | float):
        out[prefix] = float(value)
    elif isinstance(value, dict):
        for k in sorted(value):
            _flatten(f"{prefix}.{k}" if prefix else str(k), value[k], out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            if isinstance(v, dict):
                _flatten(f"{prefix}[{_item_key(v, i)}]", v, out)


IDENTITY_KEYS = frozenset({"n", "k", "m", "changes", "limit", "limit_s", "cap_s"})


def compare(new: Json, old: Json) -> list[str]:
    """Lines `metric old new new/old` for every numeric result present in both files."""
    a: dict[str, float] = {}
    b: dict[str, float] = {}
    _flatten("", old.get("results", old), a)
    _flatten("", new.get("results", new), b)
    lines = []
    for key in sorted(set(a) & set(b)):
        if key.rsplit(".", 1)[-1] in IDENTITY_KEYS:
            continue  # sizes that name a case, not results
        ratio = b[key] / a[key] if a[key] else float("nan")
        lines.append(f"{key}\t{a[key]:.6g}\t{b[key]:.6g}\t{ratio:.3f}")
    return lines


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}" if abs(v) < 1e5 else f"{v:.4g}"
    return str(v)


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_f(v) if not isinstance(v, str) else v for v in row) + " |" for row in rows]
    return [*lines, ""]


def render_markdown(doc: Json) -> str:
    """The result file as the markdown tables of the RESULTS.md Planner section."""
    r = doc["results"]
    out = [f"Command: `{doc['command']}` ({doc['preset']} preset), {doc['date']}, commit {doc['machine'].get('commit')},"
           f" {doc['machine'].get('cpus')} CPUs shared (load {_f(doc['machine']['load_avg_at_start'][0], 2)} at start),"
           f" total {doc['wall_s']:.0f} s"
           + (" (planner/ had uncommitted changes)" if doc["machine"].get("planner_dirty") else "")
           + (f", PlannerParams overrides {doc['planner_params']}" if doc.get("planner_params") else "") + ".", ""]
    out += ["### Targets", ""]
    out += _table(["target", "measured", "limit", ""], [
        [t["target"], _f(t["value"], 3) + t["unit"], f"{t['limit']:g}{t['unit']}", "met" if t["met"] else "**not met**"]
        for t in doc["targets"]
    ])
    if "paper" in r:
        p = r["paper"]
        out += ["### The paper's examples (field124)", ""]
        out += _table(["K", "sensors per path", "longest m", "shortest m", "longest/shortest", "C (a=4)", "time s"], [
            [k, f"{v['sensors_per_path_range'][0]}-{v['sensors_per_path_range'][1]}", v["longest"], v["shortest"],
             v["longest"] / v["shortest"] if v["shortest"] else None, v["cost"]["4"], v["wall_s"]]
            for k, v in sorted(p["plans"].items(), key=lambda kv: int(kv[0]))
        ])
        out.append("Paper: 7-18 sensors per path for K=10, 5-11 for K=16.")
        if "leave" in p:
            lv = p["leave"]
            out += ["", f"UAV {lv['uav']} of 16 leaves ({lv['forced']} sensors to re-home):", ""]
            out += _table(["", "subnets changed (of 15)", "sensors that changed UAV", "C (a=4)", "longest m"], [
                ["before", "-", "-", lv["cost_before"]["4"], lv["longest_before"]],
                ["absorbed, not rebalanced (fig. 5)", lv["immediate"]["subnets_changed"],
                 lv["immediate"]["sensors_changed_uav"], "-", "-"],
                ["after rebalancing (fig. 6)", lv["subnets_changed"], lv["sensors_changed_uav"],
                 lv["cost_after"]["4"], lv["longest_after"]],
            ])
            la = p["leave_any"]
            out.append(f"Paper: all but 2 of the 15 subnets changed. Over all 16 possible departures: "
                       f"{la['subnets_changed_min']}-{la['subnets_changed_max']} subnets changed "
                       f"(median {la['subnets_changed_median']}).")
            if "crosscheck" in p:
                ok = all(c.get("valid") and c.get("max_agrees") and c.get("sum_agrees") for c in p["crosscheck"].values())
                out.append(f"`planner.check` on the K={','.join(p['crosscheck'])} plans: "
                           f"{'valid, same max and sum as our evaluator' if ok else 'DISAGREES: see JSON'}.")
            out.append("")
    if "speed" in r:
        sp = r["speed"]
        phases = ["seeding", "kmeans", "hull_insertion", "neighbours", "balancing", "local_search",
                  "ruin_recreate", "other"]
        out += ["### Speed (uniform random fields, seconds)", ""]
        out += _table(["series", "N", "K", "wall", *phases], [
            [x["series"], x["n"], x["k"], x.get("wall_s", x.get("skipped")), *[x.get("phases_s", {}).get(ph) for ph in phases]]
            for x in sp["runs"]
        ])
        out.append("Fitted exponent of time vs N: " + ", ".join(
            f"{lab}: {_f(sp.get('exponent_' + lab), 2)} overall, {_f(sp.get('exponent_1000plus_' + lab), 2)} for N >= 1000"
            for lab in ("K=10", "K=N/100")) + ".")
        out.append("Without ruin-and-recreate (its default round count falls as N grows), N >= 1000: " + ", ".join(
            f"{lab}: {_f(sp.get('exponent_core_1000plus_' + lab), 2)}" for lab in ("K=10", "K=N/100")) + ".")
        out.append("")
    if "adapt" in r:
        ad = r["adapt"]
        out += [f"### Adaptation (N={ad['n']}, K={ad['k']}, {ad['changes']} sensors per sensor exception)", ""]
        out += _table(["exception", "median ms", "max ms", "had to move", "moved by choice", "choice/forced",
                       "subnets changed"], [
            [name, c["wall_s_median"] * 1e3, c["wall_s_max"] * 1e3, c["forced"], c["voluntary"],
             c["voluntary_over_forced"], f"{c['subnets_changed']}/{c['subnets_kept']}"]
            for name, c in ad["cases"].items()
        ])
    if "depot" in r:
        dp = r["depot"]
        out += ["### Depot, min-max (longest path; depot = node 1; unrounded Euclidean)", ""]
        out += _table(["instance", "m", "reference", "planner", "planner/ref", "planner s", "OR-Tools same time",
                       "planner/OR", "OR-Tools fixed time", "planner/OR"], [
            [c["instance"], c["m"], c["reference"], c["planner"], c["ratio_to_reference"], c["planner_wall_s"],
             c.get("ortools_equal_time", {}).get("longest"), c.get("ratio_to_ortools"),
             (f"{_f(c['ortools_long']['longest'])} ({c['ortools_long']['limit_s']:g} s)" if c.get("ortools_long") else "-"),
             c.get("ortools_long", {}).get("planner_over")]
            for c in dp["cases"]
        ])
        budget = [c for c in dp["cases"] if c.get("planner_budget")]
        if budget:
            out += ["With a larger ruin-and-recreate budget (`perturbations`):", ""]
            out += _table(["instance", "m", "rounds", "planner", "planner/ref", "planner s"], [
                [c["instance"], c["m"], c["planner_budget"]["perturbations"], c["planner_budget"]["longest"],
                 c["planner_budget"]["ratio_to_reference"], c["planner_budget"]["wall_s"]]
                for c in budget
            ])
    if "nodepot" in r:
        nd = r["nodepot"]
        labels = sorted({lab for c in nd["cases"] for lab in c["planner"]},
                        key=lambda x: (not _is_exponent(x), float(x) if _is_exponent(x) else 0.0, x))
        out += ["### No depot (the paper's problem): longest path, planner / better baseline", ""]
        out += _table(["instance", "K", "cut tour", "K-means+LKH", *[label_name(lab) for lab in labels]], [
            [c["instance"], c["k"], c.get("cut", {}).get("longest"), c.get("kmeans_elkai", {}).get("longest"),
             *[c["planner"][lab]["longest_over_better_baseline"] if lab in c["planner"] else None for lab in labels]]
            for c in nd["cases"]
        ])
        with_base = [c for c in nd["cases"] if "cut" in c]
        if with_base:
            def met(lab: str) -> str:
                have = [c for c in with_base if lab in c["planner"]]
                ok = sum(c["planner"][lab]["longest_over_better_baseline"] <= 0.95 for c in have)
                return f"{ok}/{len(have)} ({label_name(lab)})"
            out.append("Longest <= 0.95 of the better baseline on: " + ", ".join(map(met, labels)) + ".")
            out.append("")
        exps = [lab for lab in labels if _is_exponent(lab)]
        out += ["Total length and C, planner (at that a) / better baseline (at that a):", ""]
        out += _table(["instance", "K", *[f"total a={a}" for a in exps], *[f"C a={a}" for a in exps]], [
            [c["instance"], c["k"],
             *[c["planner"][a]["total"] / min(c["cut"]["total"], c["kmeans_elkai"]["total"]) if "cut" in c else None for a in exps],
             *[c["planner"][a]["cost"][a] / min(c["cut"]["cost"][a], c["kmeans_elkai"]["cost"][a]) if "cut" in c else None for a in exps]]
            for c in nd["cases"]
        ])
    return "\n".join(out)


def summarise(doc: Json) -> Json:
    """The result file without per-path lists outside the paper's section (for committing)."""

    def trim(value: Any, keep: bool) -> Any:
        if isinstance(value, dict):
            return {
                k: trim(v, keep or k == "paper") for k, v in value.items()
                if keep or k not in ("sensors_per_path", "unchanged_uavs")
            }
        if isinstance(value, list):
            return [trim(v, keep) for v in value]
        return value

    return {**trim(doc, False), "summary_of": "full result JSON minus per-path lists"}
