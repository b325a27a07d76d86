"""The outside observer: one zenoh CLIENT session per watched UAV, and what the fleet reports.

Each probe dials one UAV's own endpoint and subscribes only to that UAV's keys (status, plan
puts, gossip puts, its liveliness token); it asks that UAV's plan queryable for contents it
lacks and, at the end, its state queryable. A client links to exactly one peer and routes for
no one, so the observer never bridges a partition. Callbacks only enqueue (with their arrival
time); one loop decodes each sample into a report, the event map that the harness's history
and checkers read. Tests and benchmarks keep the reports in memory (`Observer(fleet, watch)`
drains them on a worker thread); `uav-sim` runs it as a process (`python -m
sim_harness.observer`) that also writes them to a JSON-lines history and takes commands on
stdin. Both judge convergence with `sim_harness.checkers.FleetView`, the one definition.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from agent.identity import Opener, Sealer
from agent.zenoh_transport import (
    SessionSpec,
    TlsSpec,
    ZError,
    close_within,
    open_session,
    payload_bytes,
)
from shared_state.keys import UAV_KINDS, Keys
from shared_state.links import OpsCommand, SimControl
from shared_state.messages import Gossip, Message, PlanMsg, StateReply, Status
from shared_state.plan import PlanRecord
from shared_state.wire import DecodeError, decode, encode
from sim_harness.checkers import FleetView, PlanKey, convergence_times
from sim_harness.proc import JsonLines, command_queue, ready
from sim_harness.spawn import wait_tcp

QUERY_TIMEOUT_S = 1.0
ASK_AGAIN_S = 1.0  # a plan query whose reply was lost is repeated after this long
WATCH_TIMEOUT_S = 20.0  # an agent that does not listen by then is reported, not watched
REPORTS = ("status", "plan")  # the reports that say which plan a UAV holds
PUT_KINDS = ("status", "plan", "gossip")  # the keys a probe subscribes to besides alive
M = TypeVar("M", bound=Message)


def plan_paths(plan: PlanRecord) -> dict[str, list[str]]:
    """uav -> sensors of a plan."""
    return {p.uav: list(p.sensors) for p in plan.paths}


@dataclass(slots=True)
class Probe:
    """One UAV watched through one client session."""

    uav: str
    session: Any
    entities: list[Any] = field(default_factory=list)


class Observer:
    """Watches UAVs from outside; callbacks only enqueue (with their arrival time), `handle` decodes.

    `clock` stamps arrivals (monotonic in a test, wall time in the harness's process, whose
    history merges with other processes'); `history` also writes every report there; with
    `worker` a thread drains the inbox, else the owner calls `drain`.
    """

    def __init__(self, fleet: str, watch: Mapping[str, str] | None = None, *,
                 tls: TlsSpec | None = None, clock: Callable[[], float] = time.monotonic,
                 history: JsonLines | None = None, worker: bool = True) -> None:
        self.keys = Keys(fleet)
        self.prefix = self.keys.prefix
        self.tls, self.clock, self.history = tls, clock, history
        # under TLS every UAV's payload is a signed envelope (agent.identity): checked here
        # like an agent checks it; our own operator commands go out signed
        self.opener = Opener.of(self.keys, tls.ca if tls is not None else None)
        self.sealer = Sealer.of(self.keys, tls.cert if tls is not None else None,
                                tls.key if tls is not None else None)
        self.refused = 0  # envelopes that failed the check (forged, replayed, revoked)
        self.inbox: queue.Queue[tuple[float, str, str, Any]] = queue.Queue()
        self.jobs: queue.Queue[tuple[str, str] | None] = queue.Queue()
        self.lock = threading.Lock()  # guards everything below: the loop writes, callers read
        self.probes: dict[str, Probe] = {}
        self.reports: list[dict[str, Any]] = []  # every report, in the order handled
        self.statuses: dict[str, tuple[float, Status]] = {}
        self.records: dict[str, PlanRecord] = {}  # digest -> the plan (the digest is checked)
        self.paths: dict[str, dict[str, tuple[str, ...]]] = {}  # digest -> uav -> sensors
        self.asked: dict[tuple[str, str], float] = {}  # (uav, digest) -> when we last asked
        self.bad = 0
        self._stop = threading.Event()
        threading.Thread(target=self._queries, daemon=True, name="observer-queries").start()
        if worker:
            threading.Thread(target=self._work, daemon=True, name="observer").start()
        for uav, endpoint in sorted((watch or {}).items()):
            self.watch(uav, endpoint)

    # --- sessions ----------------------------------------------------------------------
    def watch(self, uav: str, endpoint: str, timeout_s: float = WATCH_TIMEOUT_S) -> bool:
        """Dial `uav` at `endpoint` with a client session and subscribe to its own keys."""
        if uav in self.probes:
            return True
        if not wait_tcp(endpoint, timeout_s):  # a client cannot open before its peer listens
            self._report(self.clock(), "observer_error",
                         {"uav": uav, "error": f"no listener at {endpoint}"})
            return False
        s = open_session(SessionSpec(connect=(endpoint,), mode="client", gossip=False,
                                     tls=self.tls))
        p = Probe(uav, s)
        for part in PUT_KINDS:
            p.entities.append(s.declare_subscriber(
                self.keys.of(part, uav),
                lambda smp, part=part: self.inbox.put((self.clock(), part, uav, smp))))
        p.entities.append(s.liveliness().declare_subscriber(
            self.keys.of("alive", uav),
            lambda smp: self.inbox.put((self.clock(), "alive", uav, smp)), history=True))
        with self.lock:
            self.probes[uav] = p
        self.jobs.put(("plan", uav))
        return True

    def _probes(self, uav: str = "*") -> list[Probe]:
        with self.lock:
            return [p for u, p in sorted(self.probes.items()) if uav in ("*", u)]

    def _via(self, uav: str | None) -> Probe | None:
        """The probe of `uav` if watched, else the first one linked to its UAV."""
        probes = self._probes()
        mine = [p for p in probes if p.uav == uav]
        if mine:
            return mine[0]
        linked = [p for p in probes if list(p.session.info.peers_zid())]
        return next(iter(linked + probes), None)

    def _queries(self) -> None:
        # Queries block until replies or timeout: a paused UAV must not stall the loop.
        while (job := self.jobs.get()) is not None:
            part, uav = job
            for p in self._probes(uav):
                try:
                    replies = list(p.session.get(self.keys.of(part, uav), timeout=QUERY_TIMEOUT_S))
                except ZError:
                    continue
                for r in replies:
                    if r.ok is None:
                        continue
                    if part == "cert":
                        self.opener.learn(uav, payload_bytes(r.ok.payload))
                    else:
                        self.inbox.put((self.clock(), f"{part}_reply", uav, r.ok))

    def _work(self) -> None:
        while not self._stop.is_set():
            self.drain(0.05)

    # --- what the fleet reports --------------------------------------------------------
    def drain(self, timeout_s: float = 0.0) -> None:
        """Handle every sample queued so far (waiting up to `timeout_s` for the first)."""
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return
        self.handle(*item)
        with contextlib.suppress(queue.Empty):
            while True:
                self.handle(*self.inbox.get_nowait())

    def handle(self, t: float, part: str, uav: str, smp: Any) -> None:
        """Decode one sample received at `t` on `uav`'s `part` key into its report."""
        if part == "alive":
            state = "put" if str(smp.kind).endswith("PUT") else "delete"
            self._report(t, "alive", {"uav": uav, "state": state})
            return
        self.decode(t, part, uav, payload_bytes(smp.payload))

    def decode(self, t: float, part: str, uav: str, data: bytes) -> None:
        """Decode one payload of `uav`'s `part` key (or a `<part>_reply`) into its report."""
        body = self.opener.open(self.keys.of(part.removesuffix("_reply"), uav), data,
                                reply=part.endswith("_reply"))
        if body is None:
            if uav in self.opener.wanted:
                self.opener.wanted.discard(uav)
                self.jobs.put(("cert", uav))  # its certificate, from its cert/ queryable
            with self.lock:
                self.refused += 1
            self._report(t, "observer_refused", {"uav": uav, "part": part})
            return
        data = body
        try:
            if part == "status":
                self._status(t, uav, decode(data, Status))
            elif part in ("plan", "plan_reply"):
                self._plan(t, uav, decode(data, PlanMsg), "put" if part == "plan" else "query")
            elif part == "gossip":
                g = decode(data, Gossip)
                self._report(t, "gossip", {"uav": uav, "sender": g.sender, "bytes": len(data)})
            elif part == "state_reply":
                self._state(t, uav, decode(data, StateReply))
        except DecodeError as e:
            with self.lock:
                self.bad += 1
            self._report(t, "observer_bad", {"uav": uav, "part": part, "error": str(e)[:200]})

    def _status(self, t: float, uav: str, st: Status) -> None:
        if st.uav != uav:
            raise DecodeError(f"status of {st.uav} on {uav}'s key")
        epoch, digest = st.plan if st.plan is not None else (None, None)
        with self.lock:
            self.statuses[uav] = (t, st)
            ask = (digest is not None and digest not in self.records
                   and t - self.asked.get((uav, digest), -math.inf) > ASK_AGAIN_S)
            if ask and digest is not None:
                self.asked[(uav, digest)] = t
        self._report(t, "status", {
            "uav": uav, "epoch": epoch, "digest": digest, "state": st.state, "live_n": st.live_n, "view": st.view,
            "bad_messages": st.bad_messages, "x": st.x, "y": st.y, "fuel": st.fuel,
            "state_digest": st.state_digest})
        if ask:  # the contents of a plan named by a status, from the UAV that holds it
            self.jobs.put(("plan", uav))

    def _plan(self, t: float, uav: str, pm: PlanMsg, source: str) -> None:
        if pm.proposer != uav:  # agents drop it too: a plan travels on its sender's key
            raise DecodeError(f"plan of {pm.proposer} on {uav}'s key")
        plan = pm.plan
        with self.lock:
            new = self._remember(plan)
        # the full record once per digest (for figures); paths always (for the checkers)
        self._report(t, "plan", {
            "uav": uav, "proposer": pm.proposer, "epoch": plan.epoch, "digest": plan.digest,
            "parent": plan.parent, "paths": plan_paths(plan), "cost": plan.cost,
            "source": source, **({"record": plan.to_map()} if new else {})})

    def _state(self, t: float, uav: str, sr: StateReply) -> None:
        self._report(t, "state", {
            "uav": uav, "digest": sr.digest, "full": sr.full,
            "sensors": sorted(r.id for r in sr.state.sensors.values() if r.present)})

    def _remember(self, plan: PlanRecord) -> bool:
        # under self.lock; True if the plan was new
        if plan.digest in self.records:
            return False
        self.records[plan.digest] = plan
        self.paths[plan.digest] = {p.uav: tuple(p.sensors) for p in plan.paths}
        return True

    def _report(self, t: float, kind: str, fields: dict[str, Any]) -> None:
        with self.lock:
            self.reports.append({"t": t, "kind": kind, **fields})
        if self.history is not None:
            self.history.write(kind, t=t, **fields)  # the arrival time, not the time handled

    # --- reading the reports -----------------------------------------------------------
    def events(self, kinds: Collection[str], since: float = -math.inf,
               until: float = math.inf) -> list[dict[str, Any]]:
        """The reports of `kinds` that arrived in [since, until]."""
        with self.lock:
            return [e for e in self.reports if e["kind"] in kinds and since <= e["t"] <= until]

    def status(self, uav: str) -> Status | None:
        """The latest status of `uav`."""
        with self.lock:
            got = self.statuses.get(uav)
        return got[1] if got else None

    def status_since(self, uav: str, t: float) -> Status | None:
        """The latest status of `uav` if it arrived at or after `t`."""
        with self.lock:
            got = self.statuses.get(uav)
        return got[1] if got and got[0] >= t else None

    def status_times(self, uav: str, since: float = -math.inf) -> list[float]:
        """When each status of `uav` arrived, from `since` on."""
        return [e["t"] for e in self.events(("status",), since) if e["uav"] == uav]

    def puts_between(self, t0: float, t1: float) -> dict[str, int]:
        """Puts seen on the watched UAVs' keys in [t0, t1], by kind (status, plan, gossip)."""
        out: dict[str, int] = {}
        for e in self.events((*PUT_KINDS, "observer_bad"), t0, t1):
            kind = e["part"] if e["kind"] == "observer_bad" else e["kind"]
            if kind in PUT_KINDS and e.get("source", "put") == "put":
                out[kind] = out.get(kind, 0) + 1
        return out

    def view(self, uavs: Collection[str], sensors: Collection[str] = (),
             since: float = -math.inf) -> FleetView:
        """The harness's FleetView of `uavs` and `sensors` over the reports since `since`."""
        with self.lock:
            reports = [e for e in self.reports if e["kind"] in REPORTS and e["t"] >= since]
            view = FleetView(uavs=set(uavs), sensors=set(sensors), plans=dict(self.paths))
        for e in reports:
            view.apply(e)
        return view

    def agreed(self, uavs: Collection[str], since: float = -math.inf) -> PlanKey | None:
        """The plan key every one of `uavs` reported last since `since`, if they agree."""
        return self.view(uavs, (), since).agreed()

    def converged(self, uavs: Collection[str], sensors: Collection[str],
                  since: float = -math.inf) -> PlanRecord | None:
        """The plan if `uavs` converged since `since`: FleetView.converged, the one definition."""
        key = self.view(uavs, sensors, since).converged()
        if key is None:
            return None
        with self.lock:
            return self.records.get(key[1])

    def convergence_s(self, t0: float, uavs: Collection[str],
                      sensors: Collection[str]) -> float | None:
        """Seconds from a change at `t0` (to `uavs` and `sensors`) until the fleet converged,
        replayed by checkers.convergence_times as the harness measures it (None: not yet)."""
        change = {"t": t0, "kind": "run", "uavs": sorted(uavs), "sensors": sorted(sensors)}
        with self.lock:
            reports = [e for e in self.reports if e["kind"] in REPORTS and e["t"] >= t0]
            start = FleetView(plans=dict(self.paths))
        return convergence_times([change, *reports], start)[0][1]

    # --- asking and telling ------------------------------------------------------------
    def query(self, part: str, uav: str = "*", payload: bytes | None = None,
              timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        """Ask `part/<uav>` of every watched UAV (or one) at once: (uav, payload) of each reply."""
        pending = [(p.uav, p.session.get(self.keys.of(part, p.uav), payload=payload,
                                         timeout=timeout_s)) for p in self._probes(uav)]
        return [(u, payload_bytes(r.ok.payload)) for u, replies in pending for r in replies
                if r.ok is not None]

    def _answers(self, part: str, kind: type[M], uav: str) -> list[tuple[str, M]]:
        """The replies of `query(part, uav)` decoded as `kind` (the others counted as bad)."""
        out = []
        for u, data in self.query(part, uav):
            body = self.opener.open(self.keys.of(part, u), data, reply=True)
            try:
                if body is None:
                    raise DecodeError(f"a {part} reply of {u} that failed its signature check")
                out.append((u, decode(body, kind)))
            except DecodeError:
                with self.lock:
                    self.bad += 1
        return out

    def plans(self, uav: str = "*") -> dict[str, PlanRecord]:
        """The adopted plan of each watched UAV (or one), from its plan queryable."""
        out = {u: m.plan for u, m in self._answers("plan", PlanMsg, uav) if m.proposer == u}
        with self.lock:
            for plan in out.values():
                self._remember(plan)
        return out

    def states(self, uav: str = "*") -> dict[str, StateReply]:
        """The full replicated state of each watched UAV (or one), from its state queryable."""
        return {u: m for u, m in self._answers("state", StateReply, uav) if m.sender == u}

    def final_state(self, timeout_s: float = 0.5) -> None:
        """Ask every watched UAV for its full state once and report it (for the record)."""
        for u, data in self.query("state", timeout_s=timeout_s):
            self.decode(self.clock(), "state_reply", u, data)

    def put_key(self, key: str, payload: bytes, via: str | None = None) -> None:
        """Put on `key` through the session of UAV `via` if watched, else through one linked
        session (its UAV forwards the put to the others) or, under TLS, through every one: a
        UAV's ACL lets it forward nothing it may not send itself, so each must hear it directly."""
        if via not in self.probes and self.tls is not None:
            probes = self._probes()
        else:
            one = self._via(via)
            probes = [] if one is None else [one]
        for p in probes:
            p.session.put(key, payload)

    def put_raw(self, key: str, payload: bytes) -> None:
        """Put `payload` on `uavfleet/<fleet>/<key>` (through that UAV's session if it names one)."""
        kind, ident = self.keys.split(self.prefix + key)
        self.put_key(self.prefix + key, payload, ident if kind in UAV_KINDS else None)

    def ops(self, cmd: OpsCommand, via: str | None = None) -> None:
        """Operator input on `ops/<op>` (an agent ignores ops on keys with its own id)."""
        key = self.keys.of("ops", cmd.op)
        self.put_key(key, self.sealer.seal(key, encode(cmd)), via)

    def sim(self, uav: str, ctl: SimControl) -> None:
        """In-agent fault filters of `uav` (agents run with --sim-control)."""
        self.put_key(self.keys.of("sim", uav), encode(ctl), uav)

    def close(self) -> None:
        """Stop the loops, undeclare everything and close every session (bounded)."""
        self._stop.set()
        self.jobs.put(None)
        probes = self._probes()
        for p in probes:
            for e in p.entities:
                with contextlib.suppress(ZError):
                    e.undeclare()
        close_within([p.session for p in probes], 3.0)

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the observer until stdin closes or a stop command or SIGTERM arrives."""
    ap = argparse.ArgumentParser(prog="uav-sim-observer", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--history", type=Path, required=True)
    ap.add_argument("--watch", action="append", default=[], metavar="UAV=ENDPOINT")
    ap.add_argument("--pki", type=Path, metavar="DIR",
                    help="mutual TLS with DIR/operator.pem (it relays the harness's commands)")
    ap.add_argument("--insecure", action="store_true", help="without TLS (plain tcp/)")
    a = ap.parse_args(argv)
    tls: TlsSpec | None = None
    from agent.insecure import TOOL_RISK, decide, warning

    try:
        decide(a.pki is not None, a.insecure, TOOL_RISK)  # secure unless told otherwise
    except ValueError as e:
        sys.stderr.write(f"uav-sim-observer: error: {e}\n")
        return 2
    if a.pki is not None:
        from agent.credentials import pki_options

        try:
            o = pki_options(a.pki, "operator", None)
        except ValueError as e:
            sys.stderr.write(f"uav-sim-observer: error: {e}\n")
            return 2
        tls = TlsSpec(o.ca, o.cert, o.key, a.fleet, o.peers)
    logging.basicConfig(level=logging.INFO, format="observer %(levelname)s %(message)s")
    if a.insecure:
        logging.getLogger(__name__).warning("%s", warning(TOOL_RISK))
    hist = JsonLines(a.history)
    cmds = command_queue()
    # wall time: the history merges with the harness's, the field's and the ground's
    obs = Observer(a.fleet, clock=time.time, history=hist, worker=False, tls=tls)
    # UAVs to watch once they listen: tried every turn of the loop, so that commands (a stop
    # above all) and samples never wait for an agent that is still starting
    pending = {uav: (endpoint, time.monotonic() + WATCH_TIMEOUT_S)
               for uav, _, endpoint in (w.partition("=") for w in a.watch)}
    ready()
    try:
        while True:
            for uav, (endpoint, give_up) in sorted(pending.items()):
                if wait_tcp(endpoint, 0.0) or time.monotonic() > give_up:
                    del pending[uav]
                    obs.watch(uav, endpoint, timeout_s=0.0)  # reports a listener that never came
            obs.drain()
            try:
                cmd = cmds.get(timeout=0.02)
            except queue.Empty:
                continue
            if cmd["cmd"] == "stop":
                break
            if cmd["cmd"] == "watch":
                pending[cmd["uav"]] = (cmd["endpoint"], time.monotonic() + WATCH_TIMEOUT_S)
            elif cmd["cmd"] == "sim":
                obs.sim(cmd["uav"], SimControl(**cmd["msg"]))
            elif cmd["cmd"] == "ops":
                # operator input travels on the operator's own key, never on a UAV's
                key = obs.keys.of("ops", "harness")
                obs.put_key(key, obs.sealer.seal(key, encode(OpsCommand(**cmd["msg"]))),
                            cmd["uav"])
        obs.drain()
        obs.final_state()
        obs.drain()
    finally:
        hist.write("observer_final", bad=obs.bad, watched=sorted(obs.probes))
        obs.close()
        hist.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
