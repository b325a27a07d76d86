"""Mutual TLS with every message signed against plain tcp/: kill -9, partition, heal, idle cost.

    .venv/bin/python benchmarks/tls_bench.py [--agents 8 [16 ...]] [--trials 10] [--rounds 2]
        [--partition-trials 2] [--idle-s 10] [--workdir DIR] [--smoke] [--out FILE]
    .venv/bin/python benchmarks/tls_bench.py --costs [--out FILE]     # one signed status's cost
    .venv/bin/python benchmarks/tls_bench.py --resummarize OLD.json --out FILE

Writes JSON (default benchmarks/results/tls_vs_plain.json). For each fleet size the same
experiment runs in both modes in one invocation: plain (`Fleet(tls=None)`, tcp/, no ACL) and
mutual TLS from a throwaway CA (`agent.pki.make_fleet`, `Fleet(tls=DIR, pki=True)`: the ACL,
and every status, gossip, plan, state reply and operator command signed with its sender's
Ed25519 certificate and verified by every receiver, agent/identity.py). Each round runs both
modes on a fresh fleet, plain first in even rounds and TLS first in odd ones, so that the
machine's load weighs on both alike; the trials of a mode pool over the rounds.

In each mode, measured from outside by the harness's observer (CN `observer` under TLS) with
its definition of convergence (`Observer.converged`, `convergence_s`, as in
convergence_bench.py): the first covering plan after the agents are spawned; the idle
footprint (CPU, RSS, PSS, TCP bytes received per agent per second, convergence_bench's
functions); kill -9 of one agent until every survivor holds one covering plan of the
survivors (the victim is respawned and the fleet quiet before each trial); a partition into
two halves by the agents' in-agent fault filter (`--sim-control`, SimControl `blocked` lists
on `sim/<uav>`, which under TLS only CN `operator` may write: a second observer holds that
certificate) until each side holds a covering plan of its own UAVs; and the heal (empty lists)
until all hold one covering plan of all. `ratios` = tls / plain for each headline pooled,
`round_ratios` the same within each round (its two modes ran back to back) and
`round_ratios_median` their median; `signature_costs` what one status costs to seal and open
in this process (`--costs` measures only that). Plain agents run `--insecure`
(`Fleet(insecure=True)`). Every agent is reaped (`Fleet.close` in a finally).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from convergence_bench import (  # noqa: E402
    FIELD,
    TICK,
    cpu_ticks,
    obs_messages,
    pss_mb,
    quantile,
    received_per_s,
    rss_mb,
    tcp_received,
    trial,
    wait_converged,
    wait_quiet,
)

from agent.pki import make_fleet  # noqa: E402
from planner.fileio import read_sensors  # noqa: E402
from shared_state.links import SimControl  # noqa: E402
from sim_harness.fleet import Fleet  # noqa: E402
from sim_harness.observer import Observer  # noqa: E402

MODES = ("plain", "tls")
TARGET_RATIO = 1.2  # issue #24: every TLS headline within 1.2 x plain
KILL_TIMEOUT_S = 10.0
SPLIT_TIMEOUT_S = 15.0
RESEND_S = 1.0  # a SimControl lost with a link is repeated (idempotent), as sim_harness.faults does


def thread_ticks(pid: int) -> dict[str, tuple[str, int]]:
    """tid -> (thread kind, CPU ticks so far) of every thread of `pid`: the Python loop (the
    main thread), other Python threads, zenoh's receive workers (`rx-*`, where the callbacks
    and so the signature checks run) and zenoh's other threads."""
    out: dict[str, tuple[str, int]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended
            continue
        kind = ("python_main" if task.name == str(pid) else "python_other" if comm == "python"
                else "zenoh_rx" if comm.startswith("rx-") else "zenoh_other")
        out[task.name] = (kind, int(fields[11]) + int(fields[12]))
    return out


def idle_footprint(fleet: Fleet, obs: Observer, seconds: float) -> dict[str, Any]:
    """CPU (by thread kind too), memory and TCP bytes received of every agent over `seconds`
    of a quiet fleet."""
    pids = {u: a.proc.pid for u, a in fleet.agents.items()}
    t0 = {u: thread_ticks(pid) for u, pid in pids.items()}
    c0, w0 = {u: cpu_ticks(pid) for u, pid in pids.items()}, time.monotonic()
    m0, rx0 = obs_messages(obs), tcp_received()
    time.sleep(seconds)
    c1, w1 = {u: cpu_ticks(pid) for u, pid in pids.items()}, time.monotonic()
    rx = received_per_s(rx0, tcp_received(), pids, w1 - w0)
    t1 = {u: thread_ticks(pid) for u, pid in pids.items()}
    cpu = [100.0 * (c1[u] - c0[u]) / TICK / (w1 - w0) for u in pids]
    threads: dict[str, float] = {}
    for u in pids:
        for tid, (kind, ticks) in t1[u].items():
            threads[kind] = threads.get(kind, 0.0) + ticks - t0[u].get(tid, (kind, 0))[1]
    rss = [rss_mb(pid) for pid in pids.values()]
    pss = [pss_mb(pid) for pid in pids.values()]
    return {"window_s": round(w1 - w0, 2), "cpu_pct_mean": statistics.fmean(cpu),
            "cpu_pct_median": statistics.median(cpu), "cpu_pct_max": max(cpu),
            # % of a core per agent, by thread kind (mean over the agents)
            **{f"cpu_pct_{k}": 100.0 * v / TICK / (w1 - w0) / len(pids)
               for k, v in sorted(threads.items())},
            "rss_mb_mean": statistics.fmean(rss), "rss_mb_max": max(rss),
            "pss_mb_mean": statistics.fmean(pss),
            "status_per_s_fleet": (obs_messages(obs) - m0) / (w1 - w0),
            "rx_bytes_per_s_mean": statistics.fmean(rx.values()),
            "rx_bytes_per_s_max": max(rx.values())}


def set_sides(ctl: Observer, halves: Sequence[Sequence[str]], split: bool) -> None:
    """Every agent blocks the ids of the other half (`split`), or nothing (a heal)."""
    for side in halves:
        other = tuple(sorted(u for s in halves if s is not side for u in s)) if split else ()
        for u in side:
            ctl.sim(u, SimControl(blocked=other))


def wait_all(obs: Observer, groups: Sequence[Sequence[str]], sensors: list[str], since: float,
             timeout_s: float, resend: Callable[[], None]) -> bool:
    """Poll until every group holds a covering plan of its own UAVs since `since`; repeat the
    SimControls every RESEND_S meanwhile."""
    deadline = last = time.monotonic()
    deadline += timeout_s
    while time.monotonic() < deadline:
        if all(obs.converged(g, sensors, since) is not None for g in groups):
            return True
        if time.monotonic() - last > RESEND_S:
            resend()
            last = time.monotonic()
        time.sleep(0.01)
    return False


def split_trial(fleet: Fleet, obs: Observer, ctl: Observer, sensors: list[str],
                halves: tuple[list[str], list[str]], quiet: bool = True) -> dict[str, Any]:
    """Once quiet, split the fleet into `halves`, time each side's own covering plan; once
    quiet again, heal and time one covering plan of all (`quiet` False: no waiting)."""
    out: dict[str, Any] = {"quiet_wait_s": wait_quiet(fleet.agents) if quiet else None}
    t0 = time.monotonic()
    set_sides(ctl, halves, True)
    ok = wait_all(obs, halves, sensors, t0, SPLIT_TIMEOUT_S, lambda: set_sides(ctl, halves, True))
    for name, side in zip(("side_a_s", "side_b_s"), halves, strict=True):
        out[name] = obs.convergence_s(t0, side, sensors) if ok else None
    out["split_quiet_wait_s"] = wait_quiet(fleet.agents) if quiet else None
    everyone = sorted(u for h in halves for u in h)
    t1 = time.monotonic()
    set_sides(ctl, halves, False)
    ok = wait_all(obs, [everyone], sensors, t1, SPLIT_TIMEOUT_S,
                  lambda: set_sides(ctl, halves, False))
    out["heal_s"] = obs.convergence_s(t1, everyone, sensors) if ok else None
    return out


def signature_costs(pki: Path, n: int = 2000) -> dict[str, Any]:
    """What one status costs under TLS on this machine, in this process: the envelope's size
    with and without the certificate, sealing (sign) and opening (decode, checks, Ed25519
    verify) per message, wall and CPU, and whether two threads verify in parallel (the
    agents verify on zenoh's receive threads: a verify that holds the GIL stalls the loop)."""
    import threading

    from agent.identity import Identity, Signer, Verifier
    from shared_state.keys import Keys

    keys = Keys("costs")
    signer = Signer(Identity.load(pki / "uav-1.pem", pki / "uav-1.key"))
    key, body = keys.of("status", "uav-1"), bytes(264)  # a status of a 16-fleet: 264 B
    with_cert = signer.seal(key, body, True)  # first: sequences must rise
    t, c = time.perf_counter(), time.process_time()
    plain = [signer.seal(key, body, False) for _ in range(n)]
    seal_wall, seal_cpu = time.perf_counter() - t, time.process_time() - c
    verifier = Verifier.load(pki / "ca.pem", keys)
    verifier.open(key, with_cert)  # learns the certificate (once per signer)
    t, c = time.perf_counter(), time.process_time()
    opened = sum(verifier.open(key, e) is not None for e in plain)
    open_wall, open_cpu = time.perf_counter() - t, time.process_time() - c
    # a zenoh callback enters Python once (time.sleep(0) stands for that hand-off); under TLS
    # it also opens the envelope, whose Ed25519 verify releases the GIL and takes it back:
    # while another thread of the process computes (the plan check, the refiner) every take
    # waits up to one switch interval
    stop = threading.Event()
    sink: list[object] = []

    def spin() -> None:
        x = 0
        while not stop.is_set():
            x += 1

    def per_message(check: bool, envs: list[bytes]) -> float:
        t = time.perf_counter()
        for e in envs:
            time.sleep(0)
            sink.append(verifier.open(key, e) if check else e)
        return 1e6 * (time.perf_counter() - t) / len(envs)

    short = 0.0005  # a shorter switch interval, measured against Python's (RESULTS.md)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    python_default = sys.getswitchinterval()
    busy_at: dict[str, dict[str, float]] = {}
    try:  # five rounds of 60 messages each, the two kinds alternating (the OS's noise), at
        # Python's default switch interval and at a shorter one
        for interval in (python_default, short):
            sys.setswitchinterval(interval)
            more = [signer.seal(key, body, False) for _ in range(5 * 60)]
            busy: dict[str, list[float]] = {"plain": [], "tls": []}
            for r in range(5):
                busy["plain"].append(per_message(False, more[60 * r:60 * r + 30]))
                busy["tls"].append(per_message(True, more[60 * r + 30:60 * r + 60]))
            busy_at[f"{interval:g}"] = {m: statistics.median(v) for m, v in busy.items()}
    finally:
        sys.setswitchinterval(python_default)
        stop.set()
        spinner.join()
    busy_plain, busy_tls = busy_at[f"{python_default:g}"]["plain"], \
        busy_at[f"{python_default:g}"]["tls"]
    return {"status_body_bytes": len(body), "envelope_bytes": len(plain[0]),
            "envelope_with_cert_bytes": len(with_cert), "cert_der_bytes": len(signer.identity.der),
            "seal_us": 1e6 * seal_wall / n, "seal_cpu_us": 1e6 * seal_cpu / n,
            "open_us": 1e6 * open_wall / n, "open_cpu_us": 1e6 * open_cpu / n,
            "opened": opened, "switch_interval_s": python_default,
            # median of the five rounds, at Python's switch interval, and by interval
            "busy_process_callback_us": {"plain": busy_plain, "tls": busy_tls},
            "busy_process_callback_us_by_switch_interval": busy_at,
            "load": os.getloadavg()}


def refused_of(fleet: Fleet) -> dict[str, int]:
    """Envelopes the agents refused, by reason, summed over every `stop` record (TLS only)."""
    total: dict[str, int] = {}
    for a in fleet.agents.values():
        for h in a.history_lines():
            if h.get("kind") == "stop":
                for why, n in (h.get("refused") or {}).items():
                    total[why] = total.get(why, 0) + int(n)
    return total


def run_mode(mode: str, n: int, workdir: Path, pki: Path, sensors: list[str],
             kill_ids: Sequence[int], args: argparse.Namespace, plain_extra: Sequence[str]
             ) -> dict[str, Any]:
    """One fleet of `n` agents in `mode`: first plan, idle, kill -9 trials, partitions."""
    tls = mode == "tls"
    out: dict[str, Any] = {"mode": mode, "load_before": os.getloadavg()}
    fleet = Fleet(workdir, FIELD, timeout_s=1800.0, rx_workers=min(32, max(16, n // 2)),
                  sim_control=True, tls=pki if tls else None, pki=tls,
                  tls_peers=f"uav-{{0..{n - 1}}}", insecure=not tls)
    obs = ctl = None
    kills: list[dict[str, Any]] = []
    splits: list[dict[str, Any]] = []
    try:
        fleet.start(n)
        t0 = time.monotonic()  # before the observer: it waits for every agent to listen
        obs = fleet.observe(tls=fleet.tls_spec("observer") if tls else None)
        first = wait_converged(obs, fleet.live(), sensors, 0.0, max(60.0, 3.0 * n), None)
        out["first_plan_s"] = time.monotonic() - t0 if first else None
        # three calm windows in a row: the refiner pauses ~1 s between two epochs, and one
        # calm window let a search still running into the idle figures
        out["refined_quiet_s"] = wait_quiet(fleet.agents, 90.0, calm=1 if args.smoke else 3)
        time.sleep(1.0)
        out["idle"] = idle_footprint(fleet, obs, args.idle_s)
        for i in kill_ids:
            kills.append(trial(fleet, obs, sensors, f"uav-{(i * 5 + 3) % n}", signal.SIGKILL,
                               KILL_TIMEOUT_S))
            print(json.dumps({"mode": mode, **kills[-1]}), file=sys.stderr)
        # SimControl on sim/<uav>: under TLS the ACL lets only CN operator put there
        ctl = fleet.observe(tls=fleet.tls_spec("operator") if tls else None)
        half = n // 2
        halves = ([f"uav-{i}" for i in range(half)], [f"uav-{i}" for i in range(half, n)])
        for _ in range(args.partition_trials):
            splits.append(split_trial(fleet, obs, ctl, sensors, halves, not args.smoke))
            print(json.dumps({"mode": mode, **splits[-1]}), file=sys.stderr)
        out["observer_refused"] = obs.refused
    finally:
        for o in (ctl, obs):
            if o is not None:
                o.close()
        fleet.close()
    out["kills"], out["splits"] = kills, splits
    out["agents_refused"] = refused_of(fleet)
    out["load_after"] = os.getloadavg()
    return out


def ms(xs: list[float], q: float) -> float | None:
    return round(1000 * quantile(xs, q), 1) if xs else None


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One mode's headlines pooled over its rounds."""
    kills = [r["latency_s"] for run in runs for r in run["kills"] if r.get("latency_s") is not None]
    splits = [s for run in runs for s in run["splits"]]
    out: dict[str, Any] = {
        "kill9": {"trials": sum(len(run["kills"]) for run in runs), "converged": len(kills),
                  "p50_ms": ms(kills, 0.5), "p99_ms": ms(kills, 0.99),
                  "max_ms": ms(kills, 1.0)},
        "first_plan_s": [run["first_plan_s"] for run in runs],
        "first_plan_s_median": statistics.median(x for run in runs
                                                 if (x := run["first_plan_s"]) is not None)
        if any(run["first_plan_s"] is not None for run in runs) else None,
    }
    for name in ("side_a_s", "side_b_s", "heal_s"):
        xs = [s[name] for s in splits if s.get(name) is not None]
        out[name.removesuffix("_s")] = {"trials": len(splits), "converged": len(xs),
                                        "p50_ms": ms(xs, 0.5), "max_ms": ms(xs, 1.0)}
    idle = [run["idle"] for run in runs]
    out["idle"] = {k: statistics.fmean(i.get(k, 0.0) for i in idle)
                   for k in sorted({k for i in idle for k in i})}
    refused: dict[str, int] = {}
    for run in runs:
        for why, n in run["agents_refused"].items():
            refused[why] = refused.get(why, 0) + n
    out["agents_refused"] = refused
    return out


HEADLINES: dict[str, tuple[str, ...]] = {
    "kill9_p50_ms": ("kill9", "p50_ms"), "kill9_p99_ms": ("kill9", "p99_ms"),
    "partition_side_a_p50_ms": ("side_a", "p50_ms"),
    "partition_side_b_p50_ms": ("side_b", "p50_ms"),
    "partition_side_a_max_ms": ("side_a", "max_ms"),
    "partition_side_b_max_ms": ("side_b", "max_ms"),
    "heal_p50_ms": ("heal", "p50_ms"), "heal_max_ms": ("heal", "max_ms"),
    "first_plan_s": ("first_plan_s_median",), "idle_cpu_pct": ("idle", "cpu_pct_mean"),
    "idle_cpu_pct_median": ("idle", "cpu_pct_median"),
    "rx_bytes_per_s": ("idle", "rx_bytes_per_s_mean"), "rss_mb": ("idle", "rss_mb_mean"),
}


def dig(d: dict[str, Any], path: tuple[str, ...]) -> Any:
    for k in path:
        d = d.get(k) if isinstance(d, dict) else None  # type: ignore[assignment]
    return d


def ratios(plain: dict[str, Any], tls: dict[str, Any]) -> dict[str, float | None]:
    """tls / plain for each headline (None where either is missing)."""
    out: dict[str, float | None] = {}
    for name, path in HEADLINES.items():
        a, b = dig(plain, path), dig(tls, path)
        out[name] = round(b / a, 3) if a and b is not None else None
    return out


def fleet_summary(runs: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Both modes pooled over their rounds, tls / plain of the pooled headlines, and the same
    ratio within each round (its two modes ran back to back, so under the same load) with the
    median over the rounds."""
    summary = {m: summarize(runs[m]) for m in MODES}
    rat = ratios(summary["plain"], summary["tls"])
    per_round = [ratios(summarize([p]), summarize([t]))
                 for p, t in zip(runs["plain"], runs["tls"], strict=True)]
    paired: dict[str, float | None] = {}
    for k in HEADLINES:
        xs = [x for r in per_round if (x := r[k]) is not None]
        paired[k] = round(statistics.median(xs), 3) if xs else None
    return {**summary, "ratios": rat,
            "over_target": sorted(k for k, v in rat.items() if v is not None and v > TARGET_RATIO),
            "round_ratios": per_round, "round_ratios_median": paired,
            "rounds": {m: runs[m] for m in MODES}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, nargs="+", default=[8], help="fleet sizes (default 8)")
    p.add_argument("--trials", type=int, default=10, help="kill -9 trials per mode (pooled)")
    p.add_argument("--rounds", type=int, default=2,
                   help="rounds per size; the modes alternate their order between rounds")
    p.add_argument("--partition-trials", type=int, default=2,
                   help="partitions and heals per mode and round")
    p.add_argument("--idle-s", type=float, default=10.0)
    p.add_argument("--smoke", action="store_true",
                   help="check the script, not the numbers: no waiting for a quiet fleet "
                        "before the idle window and the partitions")
    p.add_argument("--workdir", type=Path, help="keep agent histories here (default: temp)")
    p.add_argument("--out", type=Path,
                   default=REPO / "benchmarks" / "results" / "tls_vs_plain.json")
    p.add_argument("--costs", action="store_true",
                   help="measure only what one signed status costs (size, sign, verify), to --out")
    p.add_argument("--resummarize", type=Path, metavar="JSON",
                   help="recompute the summaries and ratios of an earlier run's rounds, "
                        "written to --out; nothing is run")
    args = p.parse_args(argv)
    if args.resummarize is not None:
        old = json.loads(args.resummarize.read_text())
        old["fleets"] = {n: fleet_summary(f["rounds"]) for n, f in old["fleets"].items()}
        args.out.write_text(json.dumps(old, indent=2, sort_keys=True) + "\n")
        return 0
    if args.costs:
        with tempfile.TemporaryDirectory() as tmp:
            make_fleet(Path(tmp), ["uav-1"])
            costs = signature_costs(Path(tmp))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(costs, indent=2, sort_keys=True) + "\n")
        print(json.dumps(costs, indent=2, sort_keys=True))
        return 0
    if min(args.agents) < 2 or args.rounds < 1 or args.trials < 0:
        p.error("Expected --agents >= 2, --rounds >= 1, --trials >= 0")
    # SIGTERM unwinds like Ctrl-C: every agent is reaped
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    sensors = sorted(read_sensors(FIELD)[0])
    plain_extra = ["--insecure"]  # what Fleet(insecure=True) gives the plain agents
    result: dict[str, Any] = {
        "command": " ".join(["benchmarks/tls_bench.py",
                             *(argv if argv is not None else sys.argv[1:])]),
        "machine_cpus": os.cpu_count(), "sensors": len(sensors), "plain_extra": plain_extra,
        "target_ratio": TARGET_RATIO, "smoke": args.smoke, "load_start": os.getloadavg(),
        "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()), "fleets": {}}
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.workdir or Path(tmp)
        for n in args.agents:
            pki = root / f"pki{n}"
            make_fleet(pki, [*(f"uav-{i}" for i in range(n)), "operator", "observer"])
            result.setdefault("signature_costs", signature_costs(pki))
            runs: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
            for r in range(args.rounds):
                order = MODES if r % 2 == 0 else MODES[::-1]
                kill_ids = [i for i in range(args.trials) if i % args.rounds == r]
                for mode in order:
                    print(f"# {n} agents, round {r}, {mode}, load {os.getloadavg()}",
                          file=sys.stderr)
                    runs[mode].append(run_mode(mode, n, root / f"{mode}{n}r{r}", pki, sensors,
                                               kill_ids, args, plain_extra))
            result["fleets"][str(n)] = fleet_summary(runs)
    result["load_end"] = os.getloadavg()
    result["wall_s"] = round(time.monotonic() - t_start, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    brief = {n: {k: v for k, v in f.items() if k != "rounds"} for n, f in result["fleets"].items()}
    print(json.dumps({**{k: v for k, v in result.items() if k != "fleets"}, "fleets": brief},
                     indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
