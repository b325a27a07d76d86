"""Fleet convergence on this machine: kill -9 and SIGSTOP latency, idle CPU and RSS, messages.

    .venv/bin/python benchmarks/convergence_bench.py [--agents 16] [--trials 20] [--out FILE]
        [--baseline OLD.json]

Writes JSON (default benchmarks/results/convergence.json); with --baseline, the headline
numbers of an earlier run and the ratios new / old are added. Latency is measured by the
harness's outside observer and its definition of convergence (sim_harness.checkers.FleetView,
replayed by convergence_times as `uav-sim` measures it): from the signal to the first moment
every survivor reports, since the signal, the same plan, one that covers every sensor with the
survivors only. Every trial and the idle window start once the fleet is quiet: no agent busier
than 20 % of a core over 1.5 s (after a change the last UAV refines the plan for a few
seconds; benchmarks/refine_bench.py measures a kill during that search).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from planner.fileio import read_sensors  # noqa: E402
from shared_state.wire import encode  # noqa: E402
from sim_harness.fleet import Fleet  # noqa: E402
from sim_harness.observer import Observer  # noqa: E402
from sim_harness.spawn import AgentProc  # noqa: E402

FIELD = REPO / "sim_harness" / "data" / "field124.csv"
TICK = os.sysconf("SC_CLK_TCK")


def quantile(xs: list[float], q: float) -> float:
    """Nearest-rank quantile (q in [0, 1])."""
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * len(s) + 0.5) - 1))]


def wait_converged(obs: Observer, uavs: list[str], sensors: list[str], since: float,
                   timeout_s: float, old: tuple[int, str] | None) -> tuple[int, str] | None:
    """Poll until the survivors converged on a new plan since `since`; its key, or None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        plan = obs.converged(uavs, sensors, since)
        if plan is not None and plan.key != old:
            return plan.key
        time.sleep(0.01)
    return None


def cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def pss_mb(pid: int) -> float:
    """Proportional set size: shared library pages divided among the processes mapping them."""
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def wait_quiet(agents: Mapping[str, AgentProc], timeout_s: float = 30.0,
               busy_pct: float = 20.0, window_s: float = 1.5, calm: int = 1) -> float | None:
    """Poll until no agent uses more than `busy_pct` of a core over `calm` windows of
    `window_s` in a row (the refiner has finished its search after a change; two windows
    also skip the 1 s pause between two refinement epochs); the seconds it took, or None."""
    t0 = time.monotonic()
    quiet = 0
    while time.monotonic() - t0 < timeout_s:
        pids = {u: a.proc.pid for u, a in agents.items() if a.proc.poll() is None}
        c0, w0 = {u: cpu_ticks(p) for u, p in pids.items()}, time.monotonic()
        time.sleep(window_s)
        busy = [100.0 * (cpu_ticks(p) - c0[u]) / TICK / (time.monotonic() - w0)
                for u, p in pids.items()]
        quiet = quiet + 1 if max(busy, default=0.0) < busy_pct else 0
        if quiet >= calm:
            return time.monotonic() - t0
    return None


def trial(fleet: Fleet, obs: Observer, sensors: list[str], victim: str, sig: int,
          timeout_s: float) -> dict[str, Any]:
    """Once the fleet is quiet (no refinement searching), signal `victim`, measure the
    convergence of the rest, then bring it back and reconverge."""
    quiet_s = wait_quiet(fleet.agents)
    live = fleet.live()
    before = obs.agreed(live)  # the plan they hold now: the new one must differ
    survivors = [u for u in live if u != victim]
    t0 = time.monotonic()
    fleet.kill(victim, sig)
    key = wait_converged(obs, survivors, sensors, t0, timeout_s, before)
    out: dict[str, Any] = {"victim": victim, "signal": signal.Signals(sig).name,
                           "quiet_wait_s": quiet_s}
    if key is None:
        out["latency_s"] = None
        # what each survivor reported when it did not converge (for the record)
        out["stuck"] = {u: {"plan": list(st.plan) if st.plan else None, "live_n": st.live_n}
                        for u in survivors if (st := obs.status(u)) is not None}
    else:
        latency = obs.convergence_s(t0, survivors, sensors)
        out["latency_s"] = latency
        out["epoch"] = key[0]
        # puts from the fault to one lease after the agreement (stragglers included)
        settle_end = (time.monotonic() if latency is None else t0 + latency) + 1.0
        while time.monotonic() < settle_end:
            time.sleep(0.05)
        out["puts"] = obs.puts_between(t0, settle_end)
    # recover: SIGCONT, or respawn the killed UAV (a new incarnation of the same id)
    t2 = time.monotonic()
    if sig == signal.SIGSTOP:
        fleet.kill(victim, signal.SIGCONT)
    else:
        fleet.agents[victim].proc.wait(5)
        # same id and port: the observer's client for it reconnects on its own
        fleet.spawn(fleet.agents[victim].index, victim)
    back = wait_converged(obs, fleet.live(), sensors, t2, 30.0, key)
    out["recovered"] = back is not None
    return out


def tcp_received(netns: str | None = None) -> dict[tuple[int, str], int]:
    """Bytes received so far on every established TCP socket, by (pid, addresses): the
    kernel's own count (tcp_info bytes_received via `ss`), zenoh's framing and keep-alives
    included. `netns`: the sockets of that network namespace (a site) instead of ours."""
    argv = ["ss", "-tinpH", "state", "established"]
    if netns is not None:
        argv = ["ip", "netns", "exec", netns, *argv]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=30, check=False).stdout
    return parse_ss(out)


def parse_ss(text: str) -> dict[tuple[int, str], int]:
    """`ss -tinpH state established` as {(pid, "local peer"): bytes received}.

    A socket is its two addresses: the queue columns before them (Recv-Q, Send-Q) change
    from one snapshot to the next, and a key holding them made a socket with bytes queued
    look new, so that all it had ever received counted as one window's (up to 800 kB/s
    for an agent receiving 10 kB/s, in `rx_busiest_sockets`)."""
    got: dict[tuple[int, str], int] = {}
    sock: tuple[int, str] | None = None
    for line in text.splitlines():
        pid = re.search(r"pid=(\d+)", line)
        if pid is not None:
            sock = (int(pid.group(1)), " ".join(line.split()[2:4]))
            continue
        rx = re.search(r"bytes_received:(\d+)", line)
        if rx is not None and sock is not None:
            got[sock] = int(rx.group(1))
            sock = None
    return got


def received_per_s(before: Mapping[tuple[int, str], int], after: Mapping[tuple[int, str], int],
                   pids: Mapping[str, int], seconds: float) -> dict[str, float]:
    """Bytes per second each agent received over TCP between two `tcp_received` snapshots."""
    by_pid = {pid: 0 for pid in pids.values()}
    for (pid, key), n in after.items():
        if pid in by_pid:
            by_pid[pid] += n - before.get((pid, key), 0)
    return {u: by_pid[pid] / seconds for u, pid in pids.items()}


def obs_messages(obs: Observer) -> int:
    """Statuses the observer has seen so far (every agent's heartbeats)."""
    return len(obs.events(("status",)))


HEADLINES = (("idle", "cpu_pct_mean"), ("idle", "cpu_pct_max"), ("idle", "rss_mb_mean"),
             ("idle", "rss_mb_max"), ("idle", "pss_mb_mean"), ("kill9", "p50_ms"),
             ("kill9", "p99_ms"), ("sigstop", "p50_ms"), ("sigstop", "max_ms"))


def compare(old: dict[str, Any], new: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The headline numbers of an earlier run, and new / old for each (None if missing)."""
    base: dict[str, Any] = {"note": old.get("note")} if old.get("note") else {}
    ratios: dict[str, Any] = {}
    for section, key in HEADLINES:
        name = f"{section}.{key}"
        a = old.get(section, {}).get(key)
        b = new.get(section, {}).get(key)
        base[name] = a
        ratios[name] = round(b / a, 3) if a and b is not None else None
    return base, ratios


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--agents", type=int, default=16)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--stop-trials", type=int, default=5)
    p.add_argument("--idle-s", type=float, default=10.0)
    p.add_argument("--workdir", type=Path, help="keep agent histories here (default: temp)")
    p.add_argument("--baseline", type=Path, help="an earlier result JSON to compare against")
    p.add_argument("--out", type=Path,
                   default=REPO / "benchmarks" / "results" / "convergence.json")
    args = p.parse_args(argv)
    # SIGTERM unwinds like Ctrl-C: every agent is reaped and every namespace deleted
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    sensors = sorted(read_sensors(FIELD)[0])
    result: dict[str, Any] = {"agents": args.agents, "sensors": len(sensors),
                              "machine_cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp, \
            Fleet(args.workdir or Path(tmp), FIELD, timeout_s=900.0,
                  rx_workers=min(32, max(16, args.agents // 2)), insecure=True) as fleet:
        fleet.start(args.agents)
        t0 = time.monotonic()  # before the observer: it waits for every agent to listen
        obs = fleet.observe()
        try:
            first = wait_converged(obs, fleet.live(), sensors, 0.0, max(60.0, 3.0 * args.agents),
                                   None)
            result["initial_convergence_s"] = time.monotonic() - t0 if first else None
            # idle footprint: a converged fleet doing nothing but heartbeats (the refiner's
            # search after the first plan is over)
            result["refined_quiet_s"] = wait_quiet(fleet.agents, 60.0)
            time.sleep(2.0)
            pids = {u: a.proc.pid for u, a in fleet.agents.items()}
            c0, w0 = {u: cpu_ticks(pid) for u, pid in pids.items()}, time.monotonic()
            m0, rx0 = obs_messages(obs), tcp_received()
            time.sleep(args.idle_s)
            c1, w1 = {u: cpu_ticks(pid) for u, pid in pids.items()}, time.monotonic()
            rx = received_per_s(rx0, tcp_received(), pids, w1 - w0)
            cpu = [100.0 * (c1[u] - c0[u]) / TICK / (w1 - w0) for u in pids]
            rss = [rss_mb(pid) for pid in pids.values()]
            pss = [pss_mb(pid) for pid in pids.values()]
            result["idle"] = {
                "window_s": round(w1 - w0, 2), "cpu_pct_mean": statistics.fmean(cpu),
                "cpu_pct_max": max(cpu), "rss_mb_mean": statistics.fmean(rss),
                "rss_mb_max": max(rss), "pss_mb_mean": statistics.fmean(pss),
                "pss_mb_max": max(pss),
                "status_per_s_fleet": (obs_messages(obs) - m0) / (w1 - w0),
                "rx_bytes_per_s_mean": statistics.fmean(rx.values()),
                "rx_bytes_per_s_max": max(rx.values()),
                "status_bytes_mean": statistics.fmean(
                    len(encode(st)) for u in pids if (st := obs.status(u)) is not None)}
            kills = []
            for i in range(args.trials):
                victim = f"uav-{(i * 5 + 3) % args.agents}"
                kills.append(trial(fleet, obs, sensors, victim, signal.SIGKILL, 10.0))
                print(json.dumps(kills[-1]), file=sys.stderr)
            stops = []
            for i in range(args.stop_trials):
                victim = f"uav-{(i * 7 + 2) % args.agents}"
                stops.append(trial(fleet, obs, sensors, victim, signal.SIGSTOP, 10.0))
                print(json.dumps(stops[-1]), file=sys.stderr)
        finally:
            obs.close()
    for name, runs in (("kill9", kills), ("sigstop", stops)):
        lat = [r["latency_s"] for r in runs if r.get("latency_s") is not None]
        result[name] = {
            "trials": len(runs), "converged": len(lat),
            "p50_ms": 1000 * quantile(lat, 0.5) if lat else None,
            "p99_ms": 1000 * quantile(lat, 0.99) if lat else None,
            "max_ms": 1000 * max(lat) if lat else None,
            "runs": runs}
    measured = [r["puts"] for r in kills + stops if "puts" in r]
    kinds = sorted({k for m in measured for k in m})
    result["puts_per_exception"] = {
        k: statistics.fmean(m.get(k, 0) for m in measured) for k in kinds} if measured else {}
    result["puts_window"] = "from the fault to 1 s after agreement, every agent, every kind"
    result["targets"] = {"kill9_p50_ms": 150, "kill9_p99_ms": 500, "sigstop_ms": 1300,
                         "idle_cpu_pct": 2.0, "rss_mb": 80}
    if args.baseline is not None:
        result["baseline"], result["ratios"] = compare(json.loads(args.baseline.read_text()), result)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    summary = {k: v for k, v in result.items() if k not in ("kill9", "sigstop")}
    summary["kill9"] = {k: v for k, v in result["kill9"].items() if k != "runs"}
    summary["sigstop"] = {k: v for k, v in result["sigstop"].items() if k != "runs"}
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
