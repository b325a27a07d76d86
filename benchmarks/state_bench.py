"""Shared-state benchmarks: encode/decode/merge/digest rates and message sizes for a 1000-sensor, 16-UAV view.

usage: state_bench.py [--quick] [--out FILE] [--compare OLD.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import statistics
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from shared_state.merge import apply_all, merge
from shared_state.messages import Gossip, PlanMsg, StateQuery, StateReply, Status, view_digest
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord
from shared_state.sync import delta_since, state_digest, version_vector
from shared_state.wire import decode, encode

BENCH = Path(__file__).resolve().parent
N_SENSORS, N_UAVS = 1000, 16
T0 = 1_700_000_000_000  # a fixed epoch in ms: the view does not depend on today's date


def build_view(seed: int = 1) -> FleetState:
    """A 1000-sensor, 16-UAV view: every UAV wrote some sensors, 5 % are tombstones."""
    rng = random.Random(seed)
    uavs = [f"uav-{i}" for i in range(N_UAVS)]
    sensors = []
    for i in range(N_SENSORS):
        w = uavs[i % N_UAVS]
        sensors.append(SensorRecord(
            f"s{i:04d}", round(rng.uniform(0, 5000), 3), round(rng.uniform(0, 5000), 3),
            rng.random() > 0.05, Hlc(T0 + i, rng.randrange(3), w), w))
    recs = [UavRecord(u, "active", rng.uniform(0, 5000), rng.uniform(0, 5000), rng.random(),
                      T0, 1000 + i, T0 + 5000) for i, u in enumerate(uavs)]
    return FleetState.of(sensors, recs)


def typical_delta(view: FleetState) -> FleetState:
    """What one gossip usually carries: the sender's own UAV record and two sensor writes."""
    u = view.uavs["uav-3"]
    me = UavRecord(u.id, u.status, u.x + 10, u.y, u.fuel - 0.01, u.incarnation, u.seq + 1,
                   u.time_ms + 500)
    s = [view.sensors["s0100"], view.sensors["s0517"]]
    writes = [SensorRecord(r.id, r.x, r.y, not r.present, Hlc(T0 + 10_000, 0, "uav-3"), "uav-3")
              for r in s]
    return FleetState.of(writes, [me])


def build_plan(view: FleetState) -> PlanRecord:
    """A plan over the view: sensors dealt to the 16 UAVs round-robin (the size is what counts)."""
    uavs = sorted(view.uavs)
    ids = [k for k, r in view.sensors.items() if r.present]
    paths = tuple(PathRecord(u, tuple(ids[i::len(uavs)]), 12345.678) for i, u in enumerate(uavs))
    return PlanRecord(epoch=7, exponent=4.0, paths=paths, cost=1.23e17, parent="ab" * 16)


def rate(fn: Callable[[], object], budget_s: float) -> dict[str, float]:
    """Calls per second (median of 5 rounds) and the median time per call in microseconds."""
    n = 1
    while True:  # grow the batch until one batch takes >= budget/5
        t = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t
        if dt >= budget_s / 5 or n >= 1 << 20:
            break
        n *= 2
    per_call = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        per_call.append((time.perf_counter() - t) / n)
    med = statistics.median(per_call)
    return {"per_s": round(1 / med, 1), "us": round(med * 1e6, 2)}


def run(budget_s: float) -> dict[str, Any]:
    view = build_view()
    delta = typical_delta(view)
    other = apply_all(view, [  # a peer that differs in 10 % of the sensors
        SensorRecord(r.id, r.x, r.y, not r.present, Hlc(T0 + 20_000, 0, "uav-9"), "uav-9")
        for r in list(view.sensors.values())[::10]])
    plan = build_plan(view)
    status = Status("uav-3", T0, 123456, T0 + 60_000, 1234.5, 2345.5, 0.66, "active",
                    (plan.epoch, plan.digest), state_digest(view), 0, len(view.uavs),
                    view_digest(view.uavs))
    full = StateReply("uav-3", view, True, state_digest(view))
    gossip = Gossip("uav-3", delta)
    plan_msg = PlanMsg("uav-3", plan)
    query = StateQuery("uav-5", version_vector(view))
    msgs = {"status": status, "gossip_delta": gossip, "state_full": full, "plan": plan_msg,
            "state_query_vv": query}
    data = {k: encode(m) for k, m in msgs.items()}
    older = FleetState(dict(list(view.sensors.items())[:900]), view.uavs)
    vv_older = version_vector(older)
    results: dict[str, Any] = {
        "bytes": {k: len(v) for k, v in data.items()},
        "encode": {k: rate(lambda m=m: encode(m), budget_s) for k, m in msgs.items()},  # type: ignore[misc]
        "decode": {k: rate(lambda k=k: decode(data[k], type(msgs[k])), budget_s)  # type: ignore[misc]
                   for k in msgs},
        "merge": {
            "full_with_delta": rate(lambda: merge(view, delta), budget_s),
            "full_with_10pct_different_peer": rate(lambda: merge(view, other), budget_s),
            "full_with_itself_copy": rate(lambda: merge(view, FleetState(dict(view.sensors),
                                                                          view.uavs)), budget_s),
        },
        "state_digest_full": rate(lambda: state_digest(view), budget_s),
        "version_vector_full": rate(lambda: version_vector(view), budget_s),
        "delta_since_100_missing": rate(lambda: delta_since(view, vv_older), budget_s),
    }
    results["bytes"]["delta_since_100_missing"] = len(
        encode(StateReply("uav-3", delta_since(view, vv_older), False, state_digest(view))))
    return results


def run_large(n: int = 100_000) -> dict[str, Any]:
    """One timing each at the view size limit (100 000 sensors): the cost of a full sync."""
    rng = random.Random(2)
    view = FleetState.of([
        SensorRecord(f"s{i:06d}", round(rng.uniform(0, 5e4), 3), round(rng.uniform(0, 5e4), 3),
                     True, Hlc(T0 + i, 0, f"uav-{i % N_UAVS}"), f"uav-{i % N_UAVS}")
        for i in range(n)])
    delta = FleetState.of([SensorRecord("s000005", 1.0, 1.0, False,
                                        Hlc(T0 + 10**7, 0, "uav-1"), "uav-1")])
    out: dict[str, Any] = {"sensors": n}

    def once(name: str, fn: Callable[[], object]) -> object:
        t = time.perf_counter()
        result = fn()
        out[name + "_s"] = round(time.perf_counter() - t, 4)
        return result

    digest = once("state_digest", lambda: state_digest(view))
    data = once("encode_full", lambda: encode(StateReply("uav-0", view, True, str(digest))))
    assert isinstance(data, bytes)
    out["full_bytes"] = len(data)
    once("decode_full", lambda: decode(data, StateReply))
    once("merge_delta", lambda: merge(view, delta))
    once("delta_since_self", lambda: delta_since(view, version_vector(view)))
    return out


def compare(new: dict[str, Any], old: dict[str, Any]) -> list[str]:
    """Lines "metric old -> new (ratio)" for every rate in both results."""
    lines = []
    for group in ("encode", "decode", "merge"):
        for k, v in new["results"].get(group, {}).items():
            o = old["results"].get(group, {}).get(k)
            if o:
                lines.append(f"{group}.{k}: {o['per_s']:.0f} -> {v['per_s']:.0f} /s "
                             f"(x{v['per_s'] / o['per_s']:.2f})")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="short timing budget (a smoke run)")
    p.add_argument("--out", type=Path, default=BENCH / "out" / "state_bench.json")
    p.add_argument("--compare", type=Path, help="an earlier JSON result to compare with")
    p.add_argument("--large", action="store_true", help="also time one full sync of 100 000 sensors")
    args = p.parse_args(argv)
    t = time.perf_counter()
    out: dict[str, Any] = {
        "bench": "state_bench", "when": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(), "machine": platform.machine(),
        "view": {"sensors": N_SENSORS, "uavs": N_UAVS},
        "results": run(0.05 if args.quick else 0.5),
    }
    if args.large:
        out["results"]["large"] = run_large()
    out["wall_s"] = round(time.perf_counter() - t, 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    sys.stdout.write(json.dumps(out["results"], indent=1) + "\n")
    if args.compare:
        sys.stdout.write("\n".join(compare(out, json.loads(args.compare.read_text()))) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
