"""Fault injection of a run: signals, operator commands, field commands, filters, namespaces."""

from __future__ import annotations

import random
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from sim_harness.net import NetnsNet
from sim_harness.scenario import HOSTILE_MODES, Fault
from sim_harness.spawn import Child, python_module

if TYPE_CHECKING:
    from sim_harness.run import Run
    from sim_harness.vehicles import Autopilot

Undo = list[tuple[float, Callable[[], None]]]


class FaultInjector:
    """Applies a run's fault records to its processes and writes the truth they change."""

    def __init__(self, run: Run) -> None:
        self.run = run
        self.sim_used = False  # once a filter was set, its full state is repeated every second
        self.last_sim = 0.0
        self.hostile: Child | None = None
        self.groups: list[list[str]] | None = None

    def targets(self, f: Fault) -> list[str]:
        if f.target in ("", "*"):
            return sorted(u for u, a in self.run.agents.items() if a.live)
        return [f.target]

    def resend_sim(self) -> None:
        # A SimControl put to a paused or reconnecting UAV is lost with its link: repeat each
        # live UAV's full filter state (idempotent), resets to defaults included.
        self.last_sim = time.time()
        if self.sim_used:
            for uav in sorted(u for u, a in self.run.agents.items() if a.live):
                self.send_sim(uav)

    def send_sim(self, uav: str) -> None:
        obs = self.run.observer_of(uav)
        self.sim_used = True
        if obs is not None:
            obs.send({"cmd": "sim", "uav": uav, "msg": self.run.sim[uav]})

    def apply(self, f: Fault, undo: Undo) -> None:
        """Inject one fault; schedule its undo (loss, delay, hostile) in `undo`."""
        self.run.truth.write("fault", fault=f.to_map())
        now = time.time()
        if f.kind in ("kill9", "sigstop", "sigcont", "leave"):
            a = self.run.agents.get(f.target)
            if a is None:
                return
            if f.kind == "kill9" and a.child.alive():
                a.child.signal(signal.SIGKILL)
                if a.live:
                    a.live = False
                    self.run.note("uav_down", uav=a.uav, how="kill9")
            elif f.kind == "sigstop" and a.live:
                a.child.signal(signal.SIGSTOP)
                a.live, a.stopped = False, True
                self.run.note("uav_down", uav=a.uav, how="sigstop")
            elif f.kind == "sigcont" and a.stopped:
                a.child.signal(signal.SIGCONT)
                a.live, a.stopped = True, False
                self.run.note("uav_up", uav=a.uav, how="sigcont")
            elif f.kind == "leave" and a.live:
                obs = self.run.observer_of(a.uav)
                if obs is not None:
                    obs.send({"cmd": "ops", "uav": a.uav, "msg": {
                        "op": f"home-{a.uav}-{int(now * 1000)}", "action": "go_home",
                        "time_ms": int(now * 1000),
                        "uav": a.uav}})
                a.live = False
                self.run.note("uav_down", uav=a.uav, how="leave")
        elif f.kind in ("pilot_mode", "battery"):
            self.autopilot_fault(f, undo, now)
        elif f.kind == "join":
            index = self.run.next_index
            self.run.next_index += 1
            a = self.run.spawn_agent(f.target, index)
            self.run.note("uav_up", uav=a.uav, how="join")
            self.run.watch(a)
            if self.groups is not None:
                self.groups[0].append(a.uav)
                self.apply_groups()
        elif f.kind == "sensors_die":
            alive = sorted(self.run.view.sensors)
            ids = list(f.args.get("sensors", []))
            if not ids:
                rng = random.Random(int(f.args.get("seed", self.run.rng.randrange(2**31))))
                ids = rng.sample(alive, min(int(f.args.get("count", 1)), max(0, len(alive) - 1)))
            ids = [s for s in ids if s in self.run.view.sensors]
            self.run.kids.all["field"].send({"cmd": "die", "sensors": ids})
            for s in sorted(ids):
                self.run.note("sensor_down", sensor=s)
        elif f.kind == "sensors_add":
            xs = [s[1] for s in self.run.sensors]
            ys = [s[2] for s in self.run.sensors]
            prefix = str(f.args.get("prefix", "n"))
            new = [(f"{prefix}{i:03d}", round(self.run.rng.uniform(min(xs), max(xs)), 1),
                    round(self.run.rng.uniform(min(ys), max(ys)), 1))
                   for i in range(int(f.args.get("count", 1)))]
            self.run.kids.all["field"].send({"cmd": "add", "sensors": new})
            self.run.sensors += new
            for sid, x, y in new:
                self.run.note("sensor_up", sensor=sid, x=x, y=y)
        elif f.kind in ("loss", "delay"):
            field_name, value = (("loss", float(f.args.get("rate", 0.1))) if f.kind == "loss"
                                 else ("delay_ms", int(f.args.get("ms", 50))))
            targets = [u for u in self.targets(f) if u in self.run.sim]
            for uav in targets:
                self.run.sim[uav][field_name] = value
                self.send_sim(uav)

            def reset(field_name: str = field_name, uavs: list[str] = targets) -> None:
                for uav in uavs:
                    self.run.sim[uav][field_name] = 0.0 if field_name == "loss" else 0
                    self.send_sim(uav)
            undo.append((now + float(f.args.get("duration_s", 2.0)), reset))
        elif f.kind == "hostile":
            self.start_hostile(f, undo, now)
        elif f.kind == "partition":
            groups = [list(g) for g in f.args.get("groups", [])]
            if len(groups) < 2:
                return
            self.groups = groups
            self.apply_groups()
            self.run.note("partition", groups=groups)
        elif f.kind == "heal" and self.groups is not None:
            self.groups = None
            self.apply_groups()
            self.run.note("heal")

    def autopilot_fault(self, f: Fault, undo: Undo, now: float) -> None:
        """A pilot's mode switch (back to GUIDED after `duration_s`, if > 0), or the battery
        set to `pct` (and drained at `drain_pct_s`): its agent leaves the fleet at its reserve."""
        ap = self.run.autopilots.get(f.target)
        a = self.run.agents.get(f.target)
        if ap is None or a is None or not a.child.alive():
            return
        if f.kind == "pilot_mode":
            ap.pilot_mode(str(f.args.get("mode", "LOITER")))
            self.run.note("pilot", uav=f.target, mode=str(f.args.get("mode", "LOITER")))
            duration = float(f.args.get("duration_s", 3.0))
            if duration > 0:
                def back(ap: Autopilot = ap) -> None:
                    ap.pilot_mode("GUIDED")
                    self.run.note("pilot", uav=ap.uav, mode="GUIDED")
                undo.append((now + duration, back))
            return
        pct = f.args.get("pct")
        drain = f.args.get("drain_pct_s")
        ap.battery(None if pct is None else float(pct), None if drain is None else float(drain))
        from sim_harness.run import agent_config  # run imports this module

        reserve = 100.0 * agent_config(self.run.sc).mavlink.battery_reserve
        if pct is not None and float(pct) <= reserve and a.live:
            # under the reserve: the agent leaves (exception 1) at its next step and RTLs
            a.live = False
            self.run.note("uav_down", uav=a.uav, how="battery")

    def apply_groups(self) -> None:
        """Split (or join) the mesh: bridges under netns, SimControl blocked lists otherwise."""
        groups = self.groups
        if self.run.net.netns:
            assert isinstance(self.run.net, NetnsNet)
            self.run.net.heal()
            if groups is not None:
                side = [self.run.agents[u].index for g in groups[1:] for u in g if u in self.run.agents]
                self.run.net.partition(side)
            return
        side_of = {u: i for i, g in enumerate(groups or []) for u in g}
        for uav in sorted(self.run.agents):
            blocked = [] if groups is None else sorted(
                u for u in self.run.agents if u != uav and side_of.get(u, 0) != side_of.get(uav, 0))
            if self.run.sim[uav]["blocked"] != blocked:
                self.run.sim[uav]["blocked"] = blocked
                self.send_sim(uav)

    def start_hostile(self, f: Fault, undo: Undo, now: float) -> None:
        if self.hostile is not None and self.hostile.alive():
            return
        modes = [m for m in f.args.get("modes", list(HOSTILE_MODES)) if m in HOSTILE_MODES]
        live = sorted((a for a in self.run.agents.values() if a.live), key=lambda a: a.index)
        argv = python_module(
            "sim_harness.hostile", "--fleet", self.run.fleet, "--modes", ",".join(modes),
            "--duration", str(float(f.args.get("duration_s", 2.0))),
            "--seed", str(self.run.rng.randrange(2**31)),
            "--victims", ",".join(a.uav for a in live),
            *[x for a in live for x in ("--connect", a.endpoint)],
            # over TLS an outsider gets no link: the hostile peer is a member whose
            # certificate was stolen (CN hostile-0, from the run's CA; sim_harness/hostile.py)
            *(["--pki", str(self.run.pki)] if self.run.pki is not None else []))
        ns = self.run.net.ns_of(live[0].index) if self.run.net.netns and live else None
        self.hostile = self.run.kids.spawn("hostile", argv, pipe=False, netns=ns)
        hostile = self.hostile

        def stop_hostile() -> None:
            hostile.stop()
        undo.append((now + float(f.args.get("duration_s", 2.0)) + 5.0, stop_hostile))
