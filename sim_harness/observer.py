"""The outside observer: NOT an agent, it sees the fleet only through the public key expressions.

For each UAV it opens one zenoh CLIENT session to that UAV's own endpoint and watches only that
UAV's keys (status, plan puts, gossip puts, its liveliness token), fetches plan contents from the
UAV's plan queryable and, at the end, its state queryable. A client links to exactly one peer and
routes for no one, so the observer can never bridge a partition. Events go to a JSON-lines
history; commands on stdin add watches and forward SimControl and ops messages.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import queue
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.zenoh_transport import SessionSpec, ZError, close_within, open_session, payload_bytes
from shared_state.keys import Keys
from shared_state.links import OpsCommand, SimControl
from shared_state.messages import Gossip, PlanMsg, StateReply, Status
from shared_state.wire import DecodeError, decode, encode
from sim_harness.proc import JsonLines, command_queue, ready

log = logging.getLogger(__name__)
QUERY_TIMEOUT_S = 1.0


def wait_tcp(endpoint: str, timeout_s: float) -> bool:
    """Poll until `tcp/host:port` accepts a connection (the agent is listening)."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection((host, int(port)), timeout=0.2):
            return True
        time.sleep(0.05)
    return False


def plan_paths(msg: PlanMsg) -> dict[str, list[str]]:
    """uav -> sensors of a plan message."""
    return {p.uav: list(p.sensors) for p in msg.plan.paths}


@dataclass(slots=True)
class Probe:
    """One UAV watched through one client session."""

    uav: str
    session: Any
    entities: list[Any] = field(default_factory=list)


class Observer:
    """Watches UAVs; callbacks only enqueue (with their arrival time), one loop does the rest."""

    def __init__(self, fleet: str, hist: JsonLines) -> None:
        self.fleet = fleet
        self.hist = hist
        self.inbox: queue.Queue[tuple[float, str, str, Any]] = queue.Queue()
        self.jobs: queue.Queue[tuple[str, str] | None] = queue.Queue()
        self.probes: dict[str, Probe] = {}
        self.known: set[str] = set()  # plan digests whose contents are in the history
        self.asked: dict[tuple[str, str], float] = {}  # (uav, digest) -> when we last asked
        self.bad = 0
        self._worker = threading.Thread(target=self._queries, daemon=True)
        self._worker.start()

    def key(self, part: str, uav: str) -> str:
        return Keys(self.fleet).of(part, uav)

    def watch(self, uav: str, endpoint: str) -> bool:
        """Open a client session to `uav`'s endpoint and subscribe to its own keys."""
        if uav in self.probes:
            return True
        if not wait_tcp(endpoint, 20.0):
            self.hist.write("observer_error", uav=uav, error=f"no listener at {endpoint}")
            return False
        s = open_session(SessionSpec(connect=(endpoint,), mode="client", gossip=False))
        p = Probe(uav, s)
        for part in ("status", "plan", "gossip"):
            p.entities.append(s.declare_subscriber(
                self.key(part, uav),
                lambda smp, part=part: self.inbox.put((time.time(), part, uav, smp))))
        p.entities.append(s.liveliness().declare_subscriber(
            self.key("alive", uav), lambda smp: self.inbox.put((time.time(), "alive", uav, smp)),
            history=True))
        self.probes[uav] = p
        self.jobs.put(("plan", uav))
        return True

    def _queries(self) -> None:
        # Queries block until replies or timeout: a paused UAV must not stall the event loop.
        while True:
            job = self.jobs.get()
            if job is None:
                return
            part, uav = job
            p = self.probes.get(uav)
            if p is None:
                continue
            try:
                replies = list(p.session.get(self.key(part, uav), timeout=QUERY_TIMEOUT_S))
            except ZError:
                continue
            for r in replies:
                if r.ok is not None:
                    self.inbox.put((time.time(), f"{part}_reply", uav, r.ok))

    def handle(self, t: float, part: str, uav: str, smp: Any) -> None:
        """Decode one received sample and write its event."""
        if part == "alive":
            state = "put" if str(smp.kind).endswith("PUT") else "delete"
            self.hist.write("alive", t=t, uav=uav, state=state)
            return
        data = payload_bytes(smp.payload)
        try:
            if part == "status":
                st = decode(data, Status)
                if st.uav != uav:
                    raise DecodeError(f"status of {st.uav} on {uav}'s key")
                if st.plan is None:
                    return
                epoch, digest = st.plan
                self._write_at(t, "status", uav=uav, epoch=epoch, digest=digest, state=st.state,
                               live=list(st.live), bad_messages=st.bad_messages, x=st.x, y=st.y,
                               fuel=st.fuel, state_digest=st.state_digest)
                # Ask the UAV's plan queryable for contents we lack, again if a reply was lost.
                if digest not in self.known and t - self.asked.get((uav, digest), 0.0) > 1.0:
                    self.asked[(uav, digest)] = t
                    self.jobs.put(("plan", uav))
            elif part in ("plan", "plan_reply"):
                pm = decode(data, PlanMsg)
                # The full record once per digest (for figures); paths always (for checkers).
                extra = {} if pm.plan.digest in self.known else {"record": pm.plan.to_map()}
                self.known.add(pm.plan.digest)
                self._write_at(t, "plan", uav=uav, proposer=pm.proposer, epoch=pm.plan.epoch,
                               digest=pm.plan.digest, parent=pm.plan.parent,
                               paths=plan_paths(pm), cost=pm.plan.cost,
                               source="put" if part == "plan" else "query", **extra)
            elif part == "gossip":
                g = decode(data, Gossip)
                self._write_at(t, "gossip", uav=uav, sender=g.sender, bytes=len(data))
            elif part == "state_reply":
                sr = decode(data, StateReply)
                self._write_at(t, "state", uav=uav, digest=sr.digest, full=sr.full,
                               sensors=sorted(r.id for r in sr.state.sensors.values() if r.present))
        except DecodeError as e:
            self.bad += 1
            self._write_at(t, "observer_bad", uav=uav, part=part, error=str(e)[:200])

    def drain(self) -> None:
        """Handle every sample queued so far."""
        with contextlib.suppress(queue.Empty):
            while True:
                self.handle(*self.inbox.get_nowait())

    def _write_at(self, t: float, kind: str, **fields: Any) -> None:
        # The arrival time, not the time the loop got to it.
        self.hist.write(kind, t=t, **fields)

    def put(self, uav: str, part: str, payload: bytes) -> None:
        """Put `payload` on `part/<uav>` through the session of `uav` (or any when gone)."""
        p = self.probes.get(uav) or next(iter(self.probes.values()), None)
        if p is not None:
            # Operator input travels on the operator's own key, never on a UAV's.
            p.session.put(self.key(part, uav) if part == "sim" else
                          Keys(self.fleet).of("ops", "harness"), payload)

    def final_state(self) -> None:
        """Ask every watched UAV for its full state once (for the record)."""
        for uav in sorted(self.probes):
            self.jobs.put(("state", uav))

    def close(self) -> None:
        self.jobs.put(None)
        for p in self.probes.values():
            for e in p.entities:
                with contextlib.suppress(ZError):
                    e.undeclare()
        close_within([p.session for p in self.probes.values()], 3.0)


def main(argv: list[str] | None = None) -> int:
    """Run the observer until stdin closes or a stop command or SIGTERM arrives."""
    ap = argparse.ArgumentParser(prog="uav-sim-observer", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--history", type=Path, required=True)
    ap.add_argument("--watch", action="append", default=[], metavar="UAV=ENDPOINT")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="observer %(levelname)s %(message)s")
    hist = JsonLines(a.history)
    cmds = command_queue()
    obs = Observer(a.fleet, hist)
    for w in a.watch:
        uav, ep = w.split("=", 1)
        obs.watch(uav, ep)
    ready(watching=sorted(obs.probes))
    stop_at: float | None = None
    try:
        while stop_at is None or time.time() < stop_at:
            obs.drain()
            try:
                cmd = cmds.get(timeout=0.02)
            except queue.Empty:
                continue
            if cmd["cmd"] == "stop" and stop_at is None:
                obs.final_state()
                stop_at = time.time() + 0.5  # let the final state replies arrive
            elif cmd["cmd"] == "watch":
                obs.watch(cmd["uav"], cmd["endpoint"])
            elif cmd["cmd"] == "sim":
                msg = SimControl(**cmd["msg"])
                obs.put(cmd["uav"], "sim", encode(msg))
            elif cmd["cmd"] == "ops":
                obs.put(cmd["uav"], "ops", encode(OpsCommand(**cmd["msg"])))
        obs.drain()
    finally:
        hist.write("observer_final", bad=obs.bad, watched=sorted(obs.probes))
        obs.close()
        hist.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
