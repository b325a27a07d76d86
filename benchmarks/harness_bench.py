"""Harness benchmarks (JSON out): 32 agents converge (CPU, RSS per agent), heal-to-one-plan, soak.

    .venv/bin/python benchmarks/harness_bench.py converge --uavs 32
    .venv/bin/python benchmarks/harness_bench.py heal --trials 3
    .venv/bin/python benchmarks/harness_bench.py soak --runs 50 [--first-seed 100]
    .venv/bin/python benchmarks/harness_bench.py sites --sites 4 --per-site 12 --trials 3
    .venv/bin/python benchmarks/harness_bench.py sites --per-site 25 --trials 2 --lease-ms 3000 \
        --set time_scale=1.0 --set status_timeout_s=20.0 --first-wait 300 --wait 120 --router-nice -10

sites runs the FAST preset by default; --lease-ms (agents and routers), --first-wait, --wait
and --set KEY=VALUE (any agent config field) give it a slower time scale for fleets that
saturate the machine, --router-nice runs the routers ahead of the agents, and the JSON's
"settings" says which was run (benchmarks/RESULTS.md, Sites, says why for 100 agents).

Each part writes benchmarks/out/harness_<part>.json (or --out) and prints it. Nothing here is a
timed test: the numbers come from the outside observer's history and from /proc.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent.config import FAST, AgentConfig  # noqa: E402
from sim_harness.checkers import check_all, quantile  # noqa: E402
from sim_harness.net import SitesNet, is_root  # noqa: E402
from sim_harness.run import Run, run_scenario  # noqa: E402
from sim_harness.scenario import Fault, Scenario, random_scenario  # noqa: E402

TICK_S = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process in seconds (None when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICK_S


def proc_rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MB."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def stats(xs: list[float]) -> dict[str, float]:
    return {"p50": round(quantile(xs, 0.5), 4), "p90": round(quantile(xs, 0.9), 4),
            "max": round(max(xs), 4), "mean": round(sum(xs) / len(xs), 4)} if xs else {}


def bench_converge(uavs: int, window_s: float, workdir: Path) -> dict[str, Any]:
    """N agents over field124 from cold start to one covering plan; then idle CPU and RSS."""
    sc = Scenario(name=f"converge{uavs}", uavs=uavs, converge_timeout_s=90.0, recovery_s=0.0,
                  netns="off")
    run = Run(sc, workdir / sc.name)
    t0 = time.time()
    try:
        run.start()
        spawned = time.time()
        converged = run.wait(t0 + sc.converge_timeout_s, stop_when_converged=True)
        t_conv = time.time()
        pids = {a.uav: a.child.pid for a in run.agents.values()}
        cpu0 = {u: proc_cpu_s(p) for u, p in pids.items()}
        w0 = time.time()
        run.wait(w0 + window_s)
        w1 = time.time()
        cpu1 = {u: proc_cpu_s(p) for u, p in pids.items()}
        rss = [r for r in (proc_rss_mb(p) for p in pids.values()) if r is not None]
        history = run.finish()
    finally:
        run.close()
    cpu_pct = [100.0 * (b - a) / (w1 - w0) for u in pids
               if (a := cpu0[u]) is not None and (b := cpu1[u]) is not None]
    checks = check_all(history)
    by = {c.name: c for c in checks}
    return {
        "uavs": uavs, "sensors": len(run.sensors), "converged": converged,
        "spawn_s": round(spawned - t0, 3),
        "observed_convergence_s": by["convergence"].detail.get("initial_s"),
        "harness_wall_to_converge_s": round(t_conv - t0, 3),
        "steady_window_s": round(w1 - w0, 2),
        "cpu_percent_per_agent": stats(cpu_pct), "rss_mb_per_agent": stats(rss),
        "checks": {c.name: c.valid for c in checks if c.name in ("agreement", "coverage")},
    }


def bench_heal(trials: int, workdir: Path, uavs: int) -> dict[str, Any]:
    """Split the fleet in half, let both sides replan, heal: time to one covering plan."""
    netns = "on" if is_root() else "off"
    half = uavs // 2
    groups = [[f"uav-{i}" for i in range(half)], [f"uav-{i}" for i in range(half, uavs)]]
    out: list[dict[str, Any]] = []
    for k in range(trials):
        sc = Scenario(name=f"heal{k}", uavs=uavs, sensors=40, netns=netns, recovery_s=12.0,
                      seed=k, faults=(Fault(1.0, "partition", args={"groups": groups}),
                                      Fault(5.0, "heal")))
        res = run_scenario(sc, workdir / sc.name, draw=False)
        by = {c.name: c for c in res.checks}
        heal = [lat for kind, _, lat in by["convergence"].detail.get("by_change", [])
                if kind == "heal"]
        out.append({"trial": k, "valid": res.valid, "heal_to_one_plan_s": heal[0] if heal else None})
    lats = [t["heal_to_one_plan_s"] for t in out if t["heal_to_one_plan_s"] is not None]
    return {"uavs": uavs, "netns": netns == "on", "trials": out, "heal_s": stats(lats),
            "within_1s": sum(1 for x in lats if x <= 1.0), "measured": len(lats)}


@dataclass(frozen=True)
class SitesSettings:
    """The time scale of a sites run. The defaults are the FAST preset's, as every sites
    figure before this option; a slower one (a longer lease, more waiting) is what issue #25
    allows when 100 Python agents saturate two cores."""

    lease_ms: int = FAST.lease_ms  # the agents' and the routers' zenoh lease
    first_wait_s: float = 120.0  # spawn -> one covering plan of every UAV
    wait_s: float = 30.0  # a cut (each side), a heal or a kill -9 -> one plan
    agent: tuple[tuple[str, Any], ...] = ()  # other AgentConfig fields (--set KEY=VALUE)
    router_nice: int = 0  # the routers' niceness (negative: ahead of the agents)
    router_zenoh: Path | None = None  # zenoh settings for the routers (--zenoh-config)
    router_only: bool = False  # agents dial only their router (not their site's peers too)

    def config(self) -> AgentConfig:
        """FAST with the lease and every --set applied (ValueError on a bad key or value)."""
        return FAST.with_values(lease_ms=self.lease_ms, **dict(self.agent))

    def record(self, uavs: int) -> dict[str, Any]:
        """What the JSON says about the run's time scale: every agent field not FAST's."""
        cfg = self.config()
        changed = {f.name: getattr(cfg, f.name) for f in fields(cfg)
                   if f.name != "mavlink" and getattr(cfg, f.name) != getattr(FAST, f.name)}
        return {"preset": "fast", "agent_changed": changed, "lease_ms": cfg.lease_ms,
                "keep_alive": cfg.keep_alive, "router_lease_ms": cfg.lease_ms,
                "status_period_s": round(cfg.status_period_s(uavs), 3),
                "first_wait_s": self.first_wait_s, "wait_s": self.wait_s,
                "router_nice": self.router_nice, "router_only": self.router_only,
                "router_zenoh": None if self.router_zenoh is None
                else json.loads(self.router_zenoh.read_text())}


def parse_set(item: str) -> tuple[str, Any]:
    """KEY=VALUE with VALUE in TOML syntax (0.5, 3, true, "x"): one AgentConfig field."""
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {item!r}")
    try:
        return key.strip(), tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError as e:
        raise argparse.ArgumentTypeError(f"bad value in {item!r}: {e}") from None


def proc_age_s(pid: int) -> float | None:
    """Seconds since the process started (None when it is gone)."""
    try:
        start = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except OSError:
        return None
    return uptime - start / TICK_S


class CpuLedger:
    """CPU seconds and seconds alive of each agent at its last reading (a killed agent keeps
    the reading taken just before its kill), for CPU-seconds per agent-second."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.age: dict[str, float] = {}

    def read(self, pids: dict[str, int]) -> None:
        for u, pid in pids.items():
            if (c := proc_cpu_s(pid)) is not None and (a := proc_age_s(pid)) is not None:
                self.cpu[u], self.age[u] = c, a

    def snapshot(self) -> tuple[float, float]:
        return sum(self.cpu.values()), sum(self.age.values())

    @staticmethod
    def rate(since: tuple[float, float], now: tuple[float, float]) -> float | None:
        d_age = now[1] - since[1]
        return round((now[0] - since[0]) / d_age, 5) if d_age > 0 else None


def history_counts(paths: list[Path], t0: float, t1: float, spawned: float,
                   kinds: tuple[str, ...] = ("uav_lost", "uav_alive", "replan", "adopt",
                                             "plan_refused", "plan_stale")) -> dict[str, Any]:
    """How many records of each kind the agents wrote in wall time [t0, t1), and when the
    last agent's session came up (its `start` record) after `spawned` (the last spawn)."""
    from sim_harness.proc import read_jsonl

    counts = dict.fromkeys(kinds, 0)
    starts: list[float] = []
    for path in paths:
        for rec in read_jsonl(path):
            t = rec.get("t")
            if not isinstance(t, int | float):
                continue
            if rec.get("kind") == "start":
                starts.append(t)
            if t0 <= t < t1 and rec.get("kind") in counts:
                counts[rec["kind"]] += 1
    return {"records": counts,
            "last_start_after_spawn_s": round(max(starts) - spawned, 2) if starts else None}


def site_received(net: SitesNet) -> dict[tuple[int, str], int]:
    """`tcp_received` of every site's namespace: each agent's TCP bytes so far, by socket."""
    from convergence_bench import tcp_received

    got: dict[tuple[int, str], int] = {}
    for s in range(net.sites):
        got.update(tcp_received(net.ns_of(s)))
    return got


def bench_sites(sites: int, per_site: int, trials: int, workdir: Path,
                settings: SitesSettings | None = None) -> dict[str, Any]:
    """Sites joined by uav-routers (netns, root): first plan, links, kill -9, cut and heal.

    Judged from the agents' histories (sim_harness/sites.py): agreement is every agent's
    last adopted plan the same, for exactly the UAVs expected.
    """
    from convergence_bench import received_per_s, wait_quiet  # a sibling (mypy_path)

    from sim_harness.sites import start_sites, wait_for
    from sim_harness.spawn import Children

    st = settings or SitesSettings()
    cfg = st.config()
    wait_s = st.wait_s
    field = ROOT / "sim_harness" / "data" / "field124.csv"
    if sites < 2:
        raise ValueError(f"Expected at least 2 sites, got {sites}")
    net = SitesNet(sites)
    n = sites * per_site
    children = Children(workdir / "logs", timeout_s=600.0 + st.first_wait_s + 3 * wait_s * trials)
    rx_workers = max(16, per_site + 8)
    out: dict[str, Any] = {"sites": sites, "per_site": per_site, "uavs": n,
                           "cores": os.cpu_count(), "rx_workers": rx_workers,
                           "settings": st.record(n)}
    ledger = CpuLedger()
    load: dict[str, float] = {}
    marks: dict[str, float] = {}  # wall times of the phases, for the histories' counts
    fleet = None
    routers: dict[str, int] = {}
    router_cpu: dict[str, float] = {}  # CPU seconds and age of each router, last read
    router_age: dict[str, float] = {}

    def read_routers() -> None:
        for r, pid in routers.items():
            if (c := proc_cpu_s(pid)) is not None and (a := proc_age_s(pid)) is not None:
                router_cpu[r], router_age[r] = c, a

    try:
        t0, marks["spawn"] = time.monotonic(), time.time()
        fleet = start_sites(net, children, workdir, per_site, cfg, field,
                            f"sites{os.getpid()}", rx_workers=rx_workers, insecure=True,
                            router_nice=st.router_nice, router_zenoh=st.router_zenoh,
                            dial_peers=not st.router_only)
        out["spawn_s"] = round(time.monotonic() - t0, 2)
        marks["spawned"] = time.time()
        routers.update({r: c.pid for r, c in children.all.items() if r.startswith("router-")})
        everyone = sorted(fleet.agents)
        pids = {u: a.proc.pid for u, a in fleet.agents.items()}
        first = wait_for(fleet.agreeing(everyone), st.first_wait_s)
        marks["first_plan"] = time.time()
        ledger.read(pids)
        read_routers()
        at_first = ledger.snapshot()
        load["first_plan"] = os.getloadavg()[0]
        out["first_plan_after_spawn_s"] = None if first is None else round(first, 2)
        out["cpu_s_per_agent_s"] = {"spawn_to_first_plan": CpuLedger.rate((0.0, 0.0), at_first)}
        if first is None:
            # what each agent held at the deadline: epoch, digest prefix, UAVs planned for
            out["stuck"] = {u: None if (h := fleet.last_adopted(u)) is None
                            else [h[0], h[1][:8], len(h[2])] for u in everyone}
            return out
        out["links"] = fleet.links()
        out["quiet_wait_s"] = wait_quiet(fleet.agents, 90.0, calm=2)  # refinement over
        ledger.read(pids)
        s0, w0 = ledger.snapshot(), time.monotonic()
        cpu0 = {u: proc_cpu_s(pid) for u, pid in pids.items()}
        rx0 = site_received(net)
        time.sleep(10.0)
        cpu1, w1 = {u: proc_cpu_s(pid) for u, pid in pids.items()}, time.monotonic()
        rx1 = site_received(net)
        rx = received_per_s(rx0, rx1, pids, w1 - w0)
        ledger.read(pids)
        s1 = ledger.snapshot()
        load["idle"] = os.getloadavg()[0]
        marks["idle_end"] = time.time()
        out["idle_cpu_pct_per_agent"] = stats(
            [100.0 * (b - a) / (w1 - w0) for u in pids
             if (a := cpu0[u]) is not None and (b := cpu1[u]) is not None])
        out["cpu_s_per_agent_s"]["idle"] = CpuLedger.rate(s0, s1)
        out["rx_bytes_per_s_per_agent"] = stats(list(rx.values()))
        out["rx_bytes_per_s_top"] = {u: round(v) for u, v in
                                     sorted(rx.items(), key=lambda kv: -kv[1])[:8]}
        if rx:  # where the busiest agent's bytes come from: its sockets (addresses, B/s)
            top = pids[max(rx, key=lambda u: rx[u])]
            out["rx_busiest_sockets"] = sorted(
                ((k, round((n - rx0.get((pid, k), 0)) / (w1 - w0))) for (pid, k), n in rx1.items()
                 if pid == top), key=lambda kv: -kv[1])[:6]
        out["rss_mb_per_agent"] = stats(
            [r for r in (proc_rss_mb(p) for p in pids.values()) if r is not None])
        cuts, heals, kills, settled = [], [], [], []
        # the agents' CPU-seconds from each fault to its one plan, over the wall time: how many
        # of the machine's cores the fleet's work for that fault kept busy
        busy: dict[str, list[float | None]] = {"cut": [], "heal": [], "kill9": []}

        def fleet_cpu() -> float:
            ledger.read({u: pids[u] for u in everyone if fleet.agents[u].alive()})
            return ledger.snapshot()[0]

        def cores(kind: str, c0: float, took: float | None) -> None:
            busy[kind].append(None if took is None or took <= 0
                              else round((fleet_cpu() - c0) / took, 2))

        for k in range(trials):
            live = sorted(u for u in everyone if fleet.agents[u].alive())
            # each fault starts from one agreed plan (at once where the last one healed)
            settled.append(None if k == 0 else wait_for(fleet.agreeing(live), wait_s))
            site = 1 + k % (sites - 1)
            c0 = fleet_cpu()
            marks[f"cut{k}"] = time.time()
            net.cut(site)
            mine = fleet.side(site)
            others = sorted(u for s in range(sites) if s != site for u in fleet.side(s))
            cut = wait_for(fleet.agreeing(mine, others), wait_s)
            cores("cut", c0, cut)
            c0 = fleet_cpu()
            marks[f"heal{k}"] = time.time()
            net.heal(site)
            heal = wait_for(fleet.agreeing(live), wait_s)
            cores("heal", c0, heal)
            cuts.append(cut)
            heals.append(heal)
        marks["cuts_end"] = time.time()
        for k in range(trials):
            alive = sorted(u for u in everyone if fleet.agents[u].alive())
            settled.append(wait_for(fleet.agreeing(alive), wait_s))
            victim = alive[k * 5 % len(alive)]
            ledger.read(pids)  # the victim's last reading
            c0 = ledger.snapshot()[0]
            marks[f"kill{k}"] = time.time()
            fleet.agents[victim].signal(9)
            live = sorted(u for u in everyone if u != victim and fleet.agents[u].alive())
            kills.append(wait_for(fleet.agreeing(live), wait_s))
            everyone = live
            cores("kill9", c0, kills[-1])
        # before each cut (the first: agreed above) and each kill, how long until one plan
        out["agreed_before_fault_s"] = settled
        out["cores_busy_to_one_plan"] = busy
        ledger.read({u: pids[u] for u in everyone})
        read_routers()
        load["end"] = os.getloadavg()[0]
        out["cpu_s_per_agent_s"]["faults"] = CpuLedger.rate(s1, ledger.snapshot())
        out["cut_each_side_s"] = cuts
        out["heal_to_one_plan_s"] = heals
        out["kill9_s"] = kills
        ok = [x for x in kills if x is not None]
        out["kill9_p50_s"] = round(quantile(ok, 0.5), 3) if ok else None
        return out
    finally:
        children.close()
        net.close()
        out["load_avg_1m_at"] = {k: round(v, 1) for k, v in load.items()}
        out["phases_after_spawn_s"] = {k: round(v - marks["spawned"], 1) for k, v in marks.items()
                                       if "spawned" in marks and k not in ("spawn", "spawned")}
        if routers:
            out["router_cpu_pct"] = {r: round(100.0 * c / a, 1) for r in routers
                                     if (c := router_cpu.get(r)) is not None
                                     and (a := router_age.get(r))}
        if fleet is not None:
            out.setdefault("cpu_s_per_agent_s", {})["whole_run"] = CpuLedger.rate(
                (0.0, 0.0), ledger.snapshot())
            paths = [a.history for a in fleet.agents.values() if a.history is not None]
            out["before_first_plan"] = history_counts(
                paths, marks["spawn"], marks.get("first_plan", time.time()),
                marks.get("spawned", marks["spawn"]))


def bench_soak(runs: int, first_seed: int, faults: int, workdir: Path,
               out_path: Path) -> dict[str, Any]:
    """`runs` seeded random fault schedules back to back: how many valid, readings lost."""
    rows: list[dict[str, Any]] = []
    t0 = time.time()
    for seed in range(first_seed, first_seed + runs):
        sc = replace(random_scenario(seed, faults), netns="off")
        d = workdir / sc.name
        try:
            res = run_scenario(sc, d, draw=False)
            rows.append({"seed": seed, "valid": res.valid,
                         "checks": {c.name: c.valid for c in res.checks},
                         "lost": res.summary["readings"]["lost"],
                         "produced": res.summary["readings"]["produced"],
                         "faults": [f"{f.kind}:{f.target}" for f in sc.faults]})
            if res.valid is True:
                shutil.rmtree(d, ignore_errors=True)  # keep only the failures' evidence
        except (OSError, TimeoutError, ValueError) as e:
            rows.append({"seed": seed, "valid": None, "error": str(e)[:300]})
        summary = soak_summary(rows, time.time() - t0, faults)
        out_path.write_text(json.dumps(summary, indent=2) + "\n")  # partial results survive
    return soak_summary(rows, time.time() - t0, faults)


def soak_summary(rows: list[dict[str, Any]], wall_s: float, faults: int) -> dict[str, Any]:
    return {"runs": len(rows), "faults_per_run": faults,
            "valid": sum(1 for r in rows if r["valid"] is True),
            "invalid": [r["seed"] for r in rows if r["valid"] is False],
            "unknown": [r["seed"] for r in rows if r["valid"] is None],
            "readings_lost": sum(r.get("lost") or 0 for r in rows),
            "readings_produced": sum(r.get("produced") or 0 for r in rows),
            "wall_s": round(wall_s, 1), "rows": rows}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("part", choices=("converge", "heal", "soak", "sites"))
    ap.add_argument("--sites", type=int, default=4)
    ap.add_argument("--per-site", type=int, default=12)
    ap.add_argument("--uavs", type=int, default=32)
    ap.add_argument("--window", type=float, default=10.0, help="steady-state CPU window (s)")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--faults", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=100)
    d = SitesSettings()
    ap.add_argument("--wait", type=float, default=d.wait_s,
                    help="sites: how long a cut, heal or kill -9 may take to one plan (s)")
    ap.add_argument("--first-wait", type=float, default=d.first_wait_s,
                    help=f"sites: how long the first covering plan may take after the spawn "
                         f"(default {d.first_wait_s:g} s)")
    ap.add_argument("--lease-ms", type=int, default=d.lease_ms,
                    help=f"sites: the agents' and routers' zenoh lease (default {d.lease_ms}, "
                         f"FAST's); a UAV is dropped 0.75-1 lease after it falls silent")
    ap.add_argument("--set", dest="agent_set", action="append", default=[], type=parse_set,
                    metavar="KEY=VALUE",
                    help="sites: another agent config field over FAST (TOML value), e.g. "
                         "status_fleet_hz=16; repeat")
    ap.add_argument("--router-nice", type=int, default=d.router_nice, metavar="N",
                    help="sites: run the routers at niceness N (default 0; negative puts them "
                         "ahead of the agents, as routers with computers of their own)")
    ap.add_argument("--router-zenoh", type=Path, metavar="FILE",
                    help="sites: zenoh settings for the routers (uav-router --zenoh-config, "
                         "JSON)")
    ap.add_argument("--router-only", action="store_true",
                    help="sites: agents are given only their site router's endpoint (they "
                         "find their site's peers through its gossip)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--keep", type=Path, help="keep run directories here (default: a temp dir)")
    return ap


def sites_settings(a: argparse.Namespace) -> SitesSettings:
    """The sites time scale of parsed arguments (ValueError on a value the agent refuses)."""
    st = SitesSettings(lease_ms=a.lease_ms, first_wait_s=a.first_wait, wait_s=a.wait,
                       agent=tuple(a.agent_set), router_nice=a.router_nice,
                       router_zenoh=a.router_zenoh, router_only=a.router_only)
    if not -20 <= st.router_nice <= 19:
        raise ValueError(f"Expected --router-nice in [-20, 19], got {st.router_nice}")
    if "lease_ms" in dict(st.agent):
        raise ValueError("Expected the lease as --lease-ms (the routers run it too), not --set")
    if st.first_wait_s <= 0 or st.wait_s <= 0:
        raise ValueError(f"Expected --first-wait and --wait > 0, got {st.first_wait_s}, {st.wait_s}")
    st.config()  # an unknown key or a value out of range: refused before anything starts
    return st


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        settings = sites_settings(a)
    except ValueError as e:
        ap.error(str(e))
    # SIGTERM unwinds like Ctrl-C: every agent is reaped and every namespace deleted
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    out = a.out or ROOT / "benchmarks" / "out" / f"harness_{a.part}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    work = a.keep or Path(tempfile.mkdtemp(prefix="harness-bench-"))
    t0 = time.time()
    if a.part == "converge":
        result = bench_converge(a.uavs, a.window, work)
    elif a.part == "heal":
        result = bench_heal(a.trials, work, a.uavs if a.uavs != 32 else 6)
    elif a.part == "sites":
        result = bench_sites(a.sites, a.per_site, a.trials, work, settings)
    else:
        result = bench_soak(a.runs, a.first_seed, a.faults, work, out)
    result = {"part": a.part, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "load_avg_1m": os.getloadavg()[0], "wall_s": round(time.time() - t0, 1),
              "workdir": str(work), **result}
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2))
    # The exit code says whether the part met its target, so a script can gate on it.
    if a.part == "soak":
        ok = result["valid"] == result["runs"] and result["readings_lost"] == 0
    elif a.part == "heal":
        ok = result["within_1s"] == result["measured"] == a.trials
    elif a.part == "sites":
        ok = result.get("kill9_p50_s") is not None and None not in (
            *result["cut_each_side_s"], *result["heal_to_one_plan_s"], *result["kill9_s"])
    else:
        ok = bool(result["converged"])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
