"""Run one scenario: spawn the field, ground station, agents and observer, inject faults, judge.

Phases (maelstrom's): converge (until the fleet first agrees), faults (the schedule, times
relative to the first agreement), recovery (until the fleet has agreed again for a while, or
`recovery_s`), final (stop everything, merge the histories, run the checkers, draw).
"""

from __future__ import annotations

import csv
import json
import logging
import random
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.config import FAST, AgentConfig
from sim_harness.checkers import Check, FleetView, check_all, measure_all, verdict
from sim_harness.faults import FaultInjector
from sim_harness.field import load_field
from sim_harness.net import LoopbackNet, NetnsNet, is_root
from sim_harness.proc import JsonLines, read_jsonl, records
from sim_harness.scenario import Scenario
from sim_harness.spawn import (
    AgentProc,
    AgentSpec,
    AgentTls,
    Child,
    Children,
    lower_peers,
    python_module,
    spawn_agent,
    stop_all,
    wait_tcp,
    write_config,
)
from sim_harness.vehicles import (
    DEFAULT_ORIGIN,
    Autopilot,
    autopilot_events,
    flying,
    home_of,
    layer_altitude_m,
    spawn_fake,
    spawn_sitl,
)

log = logging.getLogger(__name__)
Progress = Callable[[str], None]
STABLE_S = 1.5
SIM_RESEND_S = 1.0  # the fleet must hold one covering plan this long before recovery ends early
BASE_OFFSET_M = 40.0  # MAVLink copters' homes: this far south of the southernmost sensor
HARD_MARGIN_S = 120.0  # the watchdog's limit: the scenario's own phases plus this for the rest


def takeoff_alt_m(sc: Scenario) -> float:
    """How high the agents take their copters off (m above home; 0: they start flying)."""
    return agent_config(sc).mavlink.takeoff_alt_m


def agent_config(sc: Scenario) -> AgentConfig:
    """The config of every agent of a run: the fast preset with the scenario's timing."""
    # fuel never runs out in a scenario: leaving is a scheduled fault
    cfg = FAST.with_values(lease_ms=sc.lease_ms, time_scale=sc.time_scale,
                           speed_mps=sc.speed_mps, fuel_s=1e9)
    if sc.sitl:
        # SITL starts on the ground: the agent arms and takes off itself, once the EKF has
        # a GPS fix (tens of seconds after the start)
        return cfg.with_values(mavlink=cfg.mavlink.with_values(
            takeoff_alt_m=10.0, connect_timeout_s=sc.converge_timeout_s))
    return cfg


class Tail:
    """Reads the complete lines appended to a JSON-lines file since the last call."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset, self.rest = path, 0, b""

    def read(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        with self.path.open("rb") as f:
            f.seek(self.offset)
            chunk = f.read()
        self.offset += len(chunk)
        lines = (self.rest + chunk).split(b"\n")
        self.rest = lines.pop()
        return records(lines)


@dataclass
class Agent:
    """One agent process and what the harness knows about it (its truth: live, stopped)."""

    proc: AgentProc
    live: bool = True
    stopped: bool = False

    @property
    def uav(self) -> str:
        return self.proc.uav

    @property
    def index(self) -> int:
        return self.proc.index

    @property
    def endpoint(self) -> str:
        return self.proc.endpoint

    @property
    def child(self) -> Child:
        return self.proc.child


@dataclass
class RunResult:
    """What a run produced: its directory, the checks and the verdict."""

    out: Path
    checks: list[Check]
    valid: bool | None
    summary: dict[str, Any] = field(default_factory=dict)
    measures: list[Check] = field(default_factory=list)


class Run:
    """The processes and the truth of one scenario run."""

    def __init__(self, sc: Scenario, out: Path, progress: Progress | None = None,
                 view: str | None = None, tls: bool = True) -> None:
        self.sc, self.out = sc, out
        # secure by default: a throwaway fleet CA and certificates in the run folder, and every
        # session (agents, field, ground station, observers, view) mutual TLS, on loopback or
        # in the namespaces; tls=False (uav-sim --insecure): plain tcp/, every process --insecure
        self.pki = out / "pki" if tls else None
        # the flags of every process that opens a fleet session
        self.cred = ["--pki", str(self.pki)] if self.pki is not None else ["--insecure"]
        self.view_http = view  # HOST:PORT of a live map (uav-ctl view), or None
        self.progress = progress or (lambda line: None)
        self.fleet = f"{sc.name}-{int(time.time() * 1000) % 10**9}"
        self.rng = random.Random(sc.seed)  # explicit seed: new sensors, loss seeds
        self.kids_timeout_s = sc.converge_timeout_s + sc.duration_s() + HARD_MARGIN_S
        self.kids = Children(out / "logs", timeout_s=self.kids_timeout_s)
        self.agent_config = out / "agent.toml"
        self.truth = JsonLines(out / "truth.jsonl")
        self.agents: dict[str, Agent] = {}
        self.observers: dict[str, Child] = {}  # one per UAV (netns) or one for all ("*")
        self.view = FleetView()
        self.tails: list[Tail] = []
        self.field_tail = Tail(out / "field.jsonl")
        self.visited: set[str] = set()
        self.sim: dict[str, dict[str, Any]] = {}  # per-UAV SimControl state (full messages)
        self.next_index = sc.uavs
        # any format uav-plan reads; a file in degrees is projected (origin kept for figures)
        self.sensors, self.origin = load_field(sc.field_path(), sc.sensors)
        self.sensor_file = out / "sensors.csv"
        self.last_change = time.time()
        self.phase = "setup"
        self.t_start = time.time()
        self.last_line, self.last_print = "", 0.0
        self.conv_since: float | None = None  # the fleet has been converged since then
        use_netns = bool(sc.sitl) or sc.netns == "on" or (sc.netns == "auto" and is_root())
        if sc.netns == "on" and not is_root():
            raise PermissionError("Expected root for netns = \"on\"")
        if sc.sitl and not is_root():
            # SITL binds its ports on every interface: one namespace per instance
            raise PermissionError("Expected root for sitl (a network namespace per SITL)")
        self.autopilots: dict[str, Autopilot] = {}
        self.ap_tails: dict[str, Tail] = {}  # each autopilot's log, for `copters_flying`
        self.ap_pos: dict[str, dict[str, Any]] = {}  # the latest `pos` line of each
        # the autopilots' place on Earth: the field's own origin, or LLNL for one in metres
        self.geo_origin = self.origin if self.origin is not None else DEFAULT_ORIGIN
        # Last: nothing after this may fail before run_scenario's finally owns the namespaces.
        scheme = "tcp" if self.pki is None else "tls"
        self.net: LoopbackNet | NetnsNet = (
            NetnsNet(scheme=scheme) if use_netns else LoopbackNet(scheme))
        self.faults = FaultInjector(self)

    # --- processes ---------------------------------------------------------------------
    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        write_config(agent_config(self.sc), self.agent_config)
        if self.pki is not None:
            from agent.pki import ROLES, make_fleet
            from sim_harness.hostile import HOSTILE_ID

            joins = [f.target for f in self.sc.faults if f.kind == "join"]
            # the hostile peer's stolen certificate, when the scenario has one
            hostile = [HOSTILE_ID] if any(f.kind == "hostile" for f in self.sc.faults) else []
            # each join takes the next index: its address is in the SAN list too
            make_fleet(self.pki, [*self.sc.uav_ids(), *joins, *hostile, *ROLES], days=2,
                       san=self.net.san(self.sc.uavs + len(joins)))
        with self.sensor_file.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["id", "x", "y"])
            w.writerows(self.sensors)
        fns = self.net.field_ns
        f = self.kids.spawn("field", python_module(
            "sim_harness.field", "--fleet", self.fleet, "--sensors", str(self.sensor_file),
            "--listen", self.net.field_endpoint, "--interval", str(self.sc.reading_interval_s),
            "--history", str(self.out / "field.jsonl"), *self.cred), netns=fns)
        f.wait_ready(30)
        g = self.kids.spawn("ground", python_module(
            "sim_harness.ground", "--fleet", self.fleet, "--connect", self.net.field_endpoint,
            "--store", str(self.out / "ground-store.log"),
            "--history", str(self.out / "ground.jsonl"), *self.cred), netns=fns)
        g.wait_ready(30)
        self.phase_mark("converge")
        self.truth.write("run", uavs=self.sc.uav_ids(), sensors=[s[0] for s in self.sensors],
                         scenario=self.sc.name, netns=self.net.netns, vehicle=self.sc.vehicle,
                         sitl=bool(self.sc.sitl), min_separation_m=self.sc.min_separation_m)
        self.view.apply({"t": time.time(), "kind": "run", "uavs": self.sc.uav_ids(),
                         "sensors": [s[0] for s in self.sensors]})
        for i, uav in enumerate(self.sc.uav_ids()):
            self.spawn_agent(uav, i)
        if not self.net.netns:
            obs = self.kids.spawn("observer", python_module(
                "sim_harness.observer", "--fleet", self.fleet,
                "--history", str(self.out / "observer.jsonl"), *self.cred))
            obs.wait_ready(30)
            self.observers["*"] = obs
            self.tails.append(Tail(self.out / "observer.jsonl"))
        for a in self.agents.values():
            self.watch(a)
        if self.view_http is not None:
            self.start_view(self.view_http)

    def start_view(self, http: str) -> None:
        """`uav-ctl view` on the run's fleet: a client of three agents (first, middle, last,
        so one fault does not cut it off), like the observer outside the namespaces."""
        if self.net.netns:
            self.progress("--view: not with network namespaces (the map's clients would "
                          "live outside them)")
            return
        agents = sorted(self.agents.values(), key=lambda a: a.index)
        picks = [agents[i].endpoint for i in sorted({0, len(agents) // 2, len(agents) - 1})]
        for ep in picks:  # its client sessions need listening agents (they do not retry)
            wait_tcp(ep, 20.0)
        connect = [arg for ep in picks for arg in ("--connect", ep)]
        self.kids.spawn("view", python_module(
            "agent.ctl", "view", "--fleet", self.fleet, *connect, "--http", http,
            "--wait", str(self.sc.converge_timeout_s),
            *self.cred), pipe=False)
        where = "its address" if http.endswith(":0") else f"http://{http}/"
        self.progress(f"live map (uav-ctl view): {where} in logs/view.log")

    def start_point(self, index: int) -> tuple[float, float]:
        """UAVs take off near the field's centre, spread a little so they are distinct."""
        xs = [s[1] for s in self.sensors]
        ys = [s[2] for s in self.sensors]
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        if self.sc.vehicle == "mavlink":
            # copters take off from a base off the field's south edge, 10 m apart: a copter
            # landing there (RTL, failsafe) descends through the lower layers, so not where
            # paths run
            return (cx + 10.0 * index, min(ys) - BASE_OFFSET_M)
        return (cx + 10.0 * index, cy)

    def spawn_autopilot(self, uav: str, index: int) -> Autopilot:
        """The UAV's autopilot in the agent's namespace: the fake one airborne at the UAV's
        layer over its start point, or SITL on the ground there."""
        home = home_of(self.start_point(index), self.geo_origin)
        ns = self.net.ns_of(index)
        timeout_s = self.kids_timeout_s
        if self.sc.sitl:
            ap = spawn_sitl(self.kids, Path(self.sc.sitl), uav, index, home,
                            self.out / "sitl" / uav, timeout_s, ns)
        else:
            alt = layer_altitude_m(uav, sorted({*self.agents, uav}),
                                   agent_config(self.sc).mavlink)
            ap = spawn_fake(self.kids, uav, home, alt, self.sc.speed_mps,
                            self.out / "autopilots" / f"{uav}.jsonl", timeout_s, ns)
        self.autopilots[uav] = ap
        self.ap_tails[uav] = Tail(ap.log)
        return ap

    def spawn_agent(self, uav: str, index: int) -> Agent:
        endpoint = self.net.add_uav(index)
        extra: tuple[str, ...] = ()
        ap = None
        if self.sc.vehicle == "mavlink":
            (self.out / "autopilots").mkdir(parents=True, exist_ok=True)
            ap = self.spawn_autopilot(uav, index)
            lat, lon = self.geo_origin
            # the agents read sensors.csv in metres: the frame's origin is given; the GCS
            # failsafe is set to watch the agent, so a killed agent's copter returns home
            extra = ("--vehicle", "mavlink", "--mavlink", ap.url,
                     f"--mavlink-origin={lat:.9f},{lon:.9f}", "--mavlink-set-failsafe")
        spec = AgentSpec(uav, index, self.fleet, self.sensor_file, self.agent_config, endpoint,
                         connect=lower_peers((a.proc for a in self.agents.values()), index),
                         history=self.out / "agents" / f"{uav}.jsonl",
                         start=None if ap is not None else self.start_point(index),
                         field_connect=self.net.field_endpoint, sim_control=True, extra=extra,
                         tls=None if self.pki is None else AgentTls(
                             self.pki / "ca.pem", self.pki / f"{uav}.pem",
                             self.pki / f"{uav}.key", "", pki=self.pki),
                         insecure=self.pki is None)
        a = Agent(spawn_agent(self.kids, spec, netns=self.net.ns_of(index)))
        self.agents[uav] = a
        if ap is not None and ap.sitl is not None:
            ap.control.wait_ready(self.sc.converge_timeout_s)  # SITL runs once the agent dialled
        self.sim[uav] = {"loss": 0.0, "delay_ms": 0, "seed": self.rng.randrange(2**31),
                         "blocked": []}
        return a

    def watch(self, a: Agent) -> None:
        if self.net.netns:
            obs = self.kids.spawn(f"observer-{a.uav}", python_module(
                "sim_harness.observer", "--fleet", self.fleet,
                "--history", str(self.out / f"observer-{a.uav}.jsonl"),
                "--watch", f"{a.uav}={a.endpoint}", *self.cred), netns=self.net.ns_of(a.index))
            self.observers[a.uav] = obs
            self.tails.append(Tail(self.out / f"observer-{a.uav}.jsonl"))
        else:
            self.observers["*"].send({"cmd": "watch", "uav": a.uav, "endpoint": a.endpoint})

    def observer_of(self, uav: str) -> Child | None:
        return self.observers.get(uav) or self.observers.get("*")

    # --- truth and progress ------------------------------------------------------------
    def note(self, kind: str, **fields: Any) -> None:
        """Record a truth event and apply it to the live view."""
        t = time.time()
        self.truth.write(kind, t=t, **fields)
        self.view.apply({"t": t, "kind": kind, **fields})
        self.last_change = t

    def phase_mark(self, name: str) -> None:
        self.phase = name
        self.truth.write("phase", name=name)

    def poll(self) -> None:
        for tail in self.tails:
            for e in tail.read():
                if e.get("kind") in ("status", "plan"):
                    self.view.apply(e)

    def copters_flying(self) -> bool:
        """Every live agent's copter is armed and up at its takeoff height (SITL's start on
        the ground; the fake autopilots start flying)."""
        alt = 0.9 * takeoff_alt_m(self.sc)  # the agent's own airborne rule (agent/mavlink.py)
        if alt <= 0.0:
            return True
        for uav, tail in sorted(self.ap_tails.items()):
            pos = [r for r in tail.read() if r.get("event") == "pos"]
            if pos:
                self.ap_pos[uav] = pos[-1]
        return all(flying([self.ap_pos.get(uav, {})], alt)
                   for uav, a in sorted(self.agents.items()) if a.live)

    def all_visited(self) -> bool:
        """Every sensor alive now was visited at least once (revisits can be measured)."""
        self.visited.update(e["sensor"] for e in self.field_tail.read() if e.get("kind") == "visit")
        return self.view.sensors <= self.visited

    def converged_now(self) -> bool:
        self.poll()
        conv = self.view.converged() is not None
        if not conv:
            self.conv_since = None
        elif self.conv_since is None:
            self.conv_since = time.time()
        return conv

    def line(self) -> str:
        live = sorted(self.view.uavs)
        keys = [self.view.latest.get(u) for u in live]
        epochs = sorted({k[0] for k in keys if k is not None})
        agreed = self.view.converged()
        agree = "agreed" if agreed else ("one plan" if self.view.agreed() else "differ")
        return (f"[{self.phase:9}] agents alive {len(live):2}  sensors {len(self.view.sensors):3}  "
                f"plan epoch {epochs[-1] if epochs else '-':>3}  {agree}")

    def wait(self, until: float, stop_when_converged: bool = False) -> bool:
        """Poll until wall time `until` (or convergence, and every copter flying); print
        progress when it changes."""
        while True:
            now = time.time()
            conv = self.converged_now()
            if stop_when_converged and conv and not self.copters_flying():
                conv = False  # faults are timed from a fleet that agrees and flies
            line = self.line()
            if line != self.last_line or now - self.last_print >= 5.0:
                self.progress(f"{now - self.t_start:6.1f} s {line}")
                self.last_line, self.last_print = line, now
            if now - self.faults.last_sim >= SIM_RESEND_S:
                self.faults.resend_sim()
            if stop_when_converged and conv:
                return True
            if now >= until:
                return conv
            self.reap_dead()
            time.sleep(0.05)

    def reap_dead(self) -> None:
        # An agent that exits on its own (a graceful leave) is recorded once as down.
        for a in self.agents.values():
            if a.live and not a.child.alive():
                a.live = False
                self.note("uav_down", uav=a.uav, how=f"exited {a.child.popen.returncode}")

    # --- the whole run -----------------------------------------------------------------
    def execute(self) -> None:
        self.start()
        t_conv = time.time() + self.sc.converge_timeout_s
        if not self.wait(t_conv, stop_when_converged=True):
            flies = "" if self.copters_flying() else " (or not every copter flying)"
            self.progress(f"not converged after {self.sc.converge_timeout_s:.0f} s{flies}")
        self.phase_mark("faults")
        t0 = time.time()
        undo: list[tuple[float, Callable[[], None]]] = []
        for f in self.sc.faults:
            self.wait_undo(t0 + f.t_s, undo)
            self.faults.apply(f, undo)
            self.progress(f"{time.time() - self.t_start:6.1f} s fault {f.kind} {f.target} "
                          f"{dict(f.args) or ''}")
        self.wait_undo(time.time(), undo)
        self.phase_mark("recovery")
        end = time.time() + self.sc.recovery_s
        while time.time() < end:
            self.wait_undo(min(end, time.time() + 0.2), undo)
            since = self.conv_since
            stable = since is not None and time.time() - max(since, self.last_change) > STABLE_S
            if stable and not undo and self.all_visited():
                break
        for _, fn in undo:
            fn()
        self.progress(f"{time.time() - self.t_start:6.1f} s {self.line()}")
        self.phase_mark("final")

    def wait_undo(self, until: float, undo: list[tuple[float, Callable[[], None]]]) -> None:
        while True:
            due = min((t for t, _ in undo if t <= until), default=None)
            step_until = min(until, due) if due is not None else until
            self.wait(step_until)
            for item in [u for u in undo if u[0] <= time.time()]:
                undo.remove(item)
                item[1]()
            if time.time() >= until:
                return

    def stop(self) -> None:
        """Stop every process in order: observers, agents, the rest, ground and field last."""
        # Each group is stopped at once, the next only after it: an observer closes its
        # sessions fast while its UAVs live, and agents forward readings until they exit.
        for a in self.agents.values():
            a.child.signal(signal.SIGCONT)  # a paused agent must answer the final state query
        view = [self.kids.all["view"]] if "view" in self.kids.all else []
        stop_all([self.observers[name] for name in sorted(self.observers)] + view, 8.0)
        stop_all([a.child for a in sorted(self.agents.values(), key=lambda a: a.index)], 5.0)
        last = [self.kids.all[name] for name in ("ground", "field") if name in self.kids.all]
        stop_all([c for c in self.kids.all.values() if c not in last], 5.0)  # the hostile peer
        stop_all(last, 8.0)
        self.kids.close()

    def finish(self) -> list[dict[str, Any]]:
        """Stop every process, merge and return the history."""
        self.stop()
        self.truth.close()
        parts = ["truth.jsonl", "field.jsonl", "ground.jsonl",
                 *sorted(p.name for p in self.out.glob("observer*.jsonl"))]
        history = [e for p in parts for e in read_jsonl(self.out / p)]
        for uav, ap in sorted(self.autopilots.items()):  # positions, targets, modes
            history += autopilot_events(uav, read_jsonl(ap.log), self.geo_origin, self.sensors)
        history.sort(key=lambda e: float(e["t"]))
        with (self.out / "history.jsonl").open("w") as f:
            for e in history:
                f.write(json.dumps(e, sort_keys=True) + "\n")
        return history

    def close(self) -> None:
        """Stop what still runs (a failed run) and delete the namespaces."""
        self.stop()
        self.net.close()


def summarise(sc: Scenario, history: list[dict[str, Any]], checks: list[Check]) -> dict[str, Any]:
    """The run's headline numbers for results.json and the terminal."""
    by = {c.name: c for c in checks}
    conv = by["convergence"].detail
    lost = by["nothing_lost"].detail
    copters: dict[str, Any] = {}
    if "separation" in by:
        kills = next((m for m in measure_all(history) if m.name == "kill_to_new_target"), None)
        copters = {"min_separation_m": by["separation"].detail.get("min_m"),
                   "kill9_to_new_target": kills.detail.get("kills") if kills else None}
    return {**copters,
        "scenario": sc.name, "valid": verdict(checks),
        "checks": {c.name: c.valid for c in checks},
        "convergence_p50_s": conv.get("p50_s"), "convergence_max_s": conv.get("max_s"),
        "initial_convergence_s": conv.get("initial_s"),
        "readings": {k: lost.get(k) for k in ("produced", "delivered", "held", "lost")},
        "messages_per_change": by["messages_per_change"].detail.get("mean"),
        "churn_total": by["churn"].detail.get("total"),
        "refinement_churn": by["churn"].detail.get("refinement_churn"),
        # what the agents say they dropped (malformed, oversized, spoofed: the hostile peer)
        "bad_messages_reported": sum(
            max((int(e.get("bad_messages", 0)) for e in history
                 if e["kind"] == "status" and e["uav"] == u), default=0)
            for u in sorted({e["uav"] for e in history if e["kind"] == "status"})),
        "events": len(history),
    }


def run_scenario(sc: Scenario, out: Path, progress: Progress | None = None,
                 draw: bool = True, view: str | None = None, tls: bool = True) -> RunResult:
    """Run `sc` with its results in `out`: history.jsonl, results.json, logs/, figures;
    with `view` (HOST:PORT) the live map of its fleet served there while it runs. Every
    session is mutual TLS with a throwaway CA in `out`/pki unless tls=False (--insecure)."""
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"Expected an empty or new results directory, got {out}")
    out.mkdir(parents=True, exist_ok=True)
    run = Run(sc, out, progress, view, tls)
    try:
        run.execute()
        history = run.finish()
    finally:
        run.close()
    checks = check_all(history)
    summary = summarise(sc, history, checks)
    measures = measure_all(history)
    figures: list[str] = []
    if draw:
        from sim_harness.figures import draw_run
        figures = draw_run(history, run.sensors, out, run.origin)
    # origin: the (lat, lon) of the metres in sensors.csv and in the plans, for a field in
    # degrees (uav-plan export --origin), else null
    results = {"scenario": {"name": sc.name, "uavs": sc.uavs, "sensors": len(run.sensors),
                            "vehicle": sc.vehicle, "sitl": sc.sitl or None,
                            "netns": run.net.netns, "tls": tls, "field": str(sc.field_path()),
                            "origin": list(run.origin) if run.origin is not None else None,
                            "faults": [f.to_map() for f in sc.faults]},
               "summary": summary, "checks": [c.to_map() for c in checks],
               "measures": [m.to_map() for m in measures], "figures": figures}
    (out / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    return RunResult(out, checks, verdict(checks), summary, measures)


def print_progress(line: str) -> None:
    """Live progress on the terminal (stderr keeps stdout for the summary)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
