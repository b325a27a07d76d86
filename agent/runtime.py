"""The agent's loop: one worker thread decodes inbound items, runs the node, executes effects."""

from __future__ import annotations

import itertools
import json
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import IO, Any

from agent import events as ev
from agent.bookkeeping import Counters, Timers
from agent.config import AgentConfig
from agent.inbound import Decoder
from agent.node import Node
from agent.transport import (
    FaultFilter,
    FilteredTransport,
    Inbound,
    QueryIn,
    ReplyIn,
    SampleIn,
    TokenIn,
    Transport,
)
from agent.vehicle import PathFollower, Vehicle
from shared_state import wire
from shared_state.links import DataMsg, FieldQuery, SimControl
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply, Status
from shared_state.model import FleetState
from shared_state.sync import VersionVector

log = logging.getLogger(__name__)
TRIM, TRIM_AFTER_S = "_trim", 1.0  # a runtime timer (not the node's): malloc_trim after adopting


class Runtime:
    """Owns the node, the transport, the vehicle, the timers, the history; runs until stopped."""

    def __init__(self, node: Node, fleet: str, cfg: AgentConfig, vehicle: Vehicle,
                 history: IO[str] | None = None, sim_control: bool = False,
                 clock: Callable[[], float] = time.time, service: bool = True) -> None:
        self.node, self.fleet, self.cfg, self.vehicle = node, fleet, cfg, vehicle
        self.me = node.me
        self.prefix = f"uavfleet/{fleet}/"
        self.history = history
        self.sim_control = sim_control
        self.service = service  # query the field at each sensor (off when no field runs)
        self.clock = clock
        self.inbox: queue.SimpleQueue[Inbound | None] = queue.SimpleQueue()
        # heartbeats wait here without waking the loop: they are handled at its next wake-up
        # (a timer, a vehicle step, any other item; at most step_s later). ~30 statuses/s in a
        # 16-fleet each cost a futex wake, a GIL hand-off and a loop pass otherwise
        self.heartbeats: deque[Inbound] = deque()
        self._status_prefix = self.prefix + "status/"
        self._plan_prefix = self.prefix + "plan/"  # _priority runs on every inbound item
        self.timers = Timers()
        self.counters = Counters()
        self.decoder = Decoder(self.counters, cfg.max_payload_bytes)
        self.follower = PathFollower()
        self.queries: dict[int, tuple[str, str, bool]] = {}  # tag -> (kind, target, answered)
        self.tags = itertools.count(1)
        self.stop = threading.Event()
        self.left = False
        self.status_seq = 0
        self.fuel_low_sent = False
        self.filter: FilteredTransport | None = None
        self._filtered: Callable[[Inbound], None] | None = None
        self.transport: Transport | None = None
        self._delayed_fns: list[tuple[float, Callable[[], None]]] = []
        self._exit_at: float | None = None
        # returns freed heap to the OS (set by the CLI to glibc's malloc_trim): run once a
        # while after a plan is adopted, when the planner's temporaries are garbage
        self.trim: Callable[[], object] | None = None

    # ---- wiring ------------------------------------------------------------------------

    def enqueue(self, item: Inbound | None) -> None:
        """The only thing zenoh callbacks do (docs/zenoh-notes.md 5): hand the item to our loop."""
        if isinstance(item, SampleIn) and item.key.startswith(self._status_prefix):
            self.heartbeats.append(item)  # deque.append is atomic: no lock, no wake-up
        else:
            self.inbox.put(item)

    def attach(self, transport: Transport) -> None:
        """Declare everything on `transport` (called from the worker thread)."""
        if self.sim_control:
            # the filter runs on this worker thread, on items the callbacks queued
            self.filter = FilteredTransport(transport, self._peer_of, self._delay)
            self._filtered = self.filter.wrap(self._receive)
            transport = self.filter
        self.transport = transport
        p = self.prefix
        transport.subscribe_tokens(p + "alive/*")
        for k in ("status/*", "gossip/*", "plan/*", "ops/**", "field/*"):
            transport.subscribe(p + k)
        if self.sim_control:
            transport.subscribe(p + "sim/" + self.me)
        transport.declare_queryable(p + "plan/" + self.me)
        transport.declare_queryable(p + "state/" + self.me)
        transport.declare_token(p + "alive/" + self.me)

    def _split(self, key: str) -> tuple[str, str]:
        # "<prefix><kind>/<id>" -> (kind, id); a key outside the fleet's prefix gives ("", "")
        rest = key[len(self.prefix):] if key.startswith(self.prefix) else ""
        kind, _, ident = rest.partition("/")
        return kind, ident

    def _peer_of(self, key: str) -> str | None:
        kind, ident = self._split(key)
        if kind in ("alive", "status", "gossip", "plan", "state") and ident != self.me:
            return ident
        if kind in ("ops", "field"):
            return kind  # blocking "ops" or "field" cuts this agent off the operator or radio
        return None

    def _delay(self, delay_s: float, fn: Callable[[], None]) -> None:
        # delayed items go through our own heap, not a thread: the loop releases them
        self._delayed_fns.append((self.clock() + delay_s, fn))

    # ---- the loop ----------------------------------------------------------------------

    def run(self, transport: Transport) -> None:
        """Run until stopped (signal, leave) on the worker thread that owns `transport`."""
        self.attach(transport)
        self.dispatch(ev.Started())
        step = self.cfg.step_s
        last_step = self.clock()
        while not self.stop.is_set():
            now = self.clock()
            next_step = last_step + step
            wake = min(next_step, self.timers.next_at() or next_step)
            if self._delayed_fns:
                wake = min(wake, min(t for t, _ in self._delayed_fns))
            batch: list[Inbound] = []
            try:
                item = self.inbox.get(timeout=max(0.0, wake - now))
            except queue.Empty:
                pass
            else:
                if item is None:
                    break  # the stop sentinel
                batch.append(item)
                # drain what is already queued before looking at timers (cheap batching)
                while True:
                    try:
                        more = self.inbox.get_nowait()
                    except queue.Empty:
                        break
                    if more is None:
                        self.stop.set()
                        break
                    batch.append(more)
            while self.heartbeats:
                batch.append(self.heartbeats.popleft())
            if batch:
                # plans and membership first: after a replan every adopter's status floods
                # the queues of agents that have not yet seen the plan itself
                batch.sort(key=self._priority)
                for it in batch:
                    self.receive(it)
            now = self.clock()
            if self._delayed_fns:
                ready = [f for t, f in self._delayed_fns if t <= now]
                self._delayed_fns = [(t, f) for t, f in self._delayed_fns if t > now]
                for f in ready:
                    f()
            fired = self.timers.pop_due(now)
            for name in fired:
                if name == TRIM:
                    if self.trim is not None:
                        self.trim()
                else:
                    self.dispatch(ev.TimerFired(name))
            # a timer wake-up within half a step of the next step takes the step with it, so
            # the 2 Hz status timer and the 4 Hz steps share wake-ups (the step uses the true
            # elapsed time, so the kinematics do not change)
            if now >= next_step or (fired and now >= next_step - step / 2):
                self.fly(now - last_step)
                last_step = now

    def _priority(self, item: Inbound) -> int:
        if isinstance(item, TokenIn):
            return 0
        if isinstance(item, SampleIn) and item.key.startswith(self._plan_prefix):
            return 0
        return 1

    def dispatch(self, event: ev.Event) -> None:
        """Run one event through the node and carry out its effects."""
        now = self.clock()
        try:
            effects = self.node.handle(event, now)
            for effect in effects:
                self.execute(effect, now)
        except Exception:  # one bad event must not kill the UAV: log it, count it, go on
            self.counters.errors += 1
            log.exception("error handling %s", type(event).__name__)
            self.record("error", {"event": type(event).__name__})

    # ---- inbound: the decoder makes events of payloads, counts and drops what fails -------

    def receive(self, item: Inbound) -> None:
        """Handle one queued item (through the fault filter under --sim-control)."""
        self.counters.received += 1
        if self._filtered is not None:
            self._filtered(item)
        else:
            self._receive(item)

    def _receive(self, item: Inbound) -> None:
        if isinstance(item, ReplyIn):
            self._reply(item)
            return
        kind, ident = self._split(item.key)
        if isinstance(item, TokenIn):
            if kind == "alive" and ident:
                self.dispatch(ev.UavAlive(ident) if item.alive else ev.UavLost(ident))
            return
        if isinstance(item, QueryIn):
            self._query_in(kind, item)
            return
        if not isinstance(item, SampleIn) or (ident == self.me and kind != "sim"):
            return
        if kind != "sim":
            event = self.decoder.sample_event(kind, ident, item.payload)
            if event is not None:
                self.dispatch(event)
        elif self.filter is not None:  # fault injection configures this runtime, not the node
            sc = self.decoder.decode(item.payload, SimControl)
            if sc is not None:
                self.filter.set_filter(FaultFilter(sc.seed, sc.loss, sc.delay_ms / 1000.0,
                                                   frozenset(sc.blocked)))
                self.record("sim_control", {"loss": sc.loss, "delay_ms": sc.delay_ms,
                                            "blocked": list(sc.blocked)})

    def _query_in(self, kind: str, q: QueryIn) -> None:
        if kind == "plan":
            self.dispatch(ev.QueryReceived("plan", q.handle))
        elif kind == "state":
            vv: VersionVector | None = None
            if q.payload:
                sq = self.decoder.decode(q.payload, StateQuery)
                vv = sq.vv if sq is not None else None
            self.dispatch(ev.QueryReceived("state", q.handle, vv))
        else:
            self._answer(q.handle, q.key, None)

    def _reply(self, r: ReplyIn) -> None:
        entry = self.queries.get(r.tag)
        if entry is None:
            return
        kind, target, answered = entry
        if r.done:
            del self.queries[r.tag]
            if kind == "field" and not answered:
                self.dispatch(ev.FieldSilent(target))
            return
        self.queries[r.tag] = (kind, target, True)
        event = self.decoder.reply_event(kind, target, r.payload)
        if event is not None:
            self.dispatch(event)

    # ---- effects -----------------------------------------------------------------------

    def _put(self, kind: str, msg: Message, block: bool = False) -> None:
        assert self.transport is not None
        self.counters.count_sent(kind)
        self.transport.put(self.prefix + kind + "/" + self.me, wire.encode(msg), block=block)

    def _answer(self, handle: object, key: str, payload: bytes | None) -> None:
        assert self.transport is not None
        self.transport.reply(handle, key, payload)

    def status(self, now: float) -> Status:
        """Our heartbeat as a wire message."""
        self.status_seq += 1
        x, y = self.vehicle.position
        n = self.node
        state = "leaving" if n.leaving else ("active" if self.follower.current() else "holding")
        return Status(self.me, n.incarnation, self.status_seq, max(0, int(now * 1000)), x, y,
                      min(1.0, max(0.0, self.vehicle.fuel)), state, n.plan_key(),
                      n.state_digest(), self.counters.bad, n.view)

    def execute(self, e: ev.Effect, now: float) -> None:
        """Carry out one effect of the node."""
        assert self.transport is not None
        if isinstance(e, ev.PublishStatus):
            self._put("status", self.status(now))
        elif isinstance(e, ev.PublishPlan):
            self._put("plan", PlanMsg(self.me, e.plan), block=True)
        elif isinstance(e, ev.PublishGossip):
            self._put("gossip", Gossip(self.me, e.delta))
        elif isinstance(e, ev.Query):
            self._send_query(e)
        elif isinstance(e, ev.Reply):
            key = self.prefix + e.kind + "/" + self.me
            payload: bytes | None = None
            if e.kind == "plan" and e.body is not None:
                payload = wire.encode(PlanMsg(self.me, e.body))
            elif e.kind == "state" and isinstance(e.body, FleetState):
                full = len(e.body) == len(self.node.state)
                payload = wire.encode(StateReply(self.me, e.body, full, self.node.state_digest()))
            if payload is not None:
                self.counters.count_sent("reply_" + e.kind)
            self._answer(e.handle, key, payload)
        elif isinstance(e, ev.Adopt):
            self.follow(e.plan)
            if self.trim is not None:
                self.timers.set(TRIM, now + TRIM_AFTER_S)
            self.record("adopt", {"epoch": e.plan.epoch, "digest": e.plan.digest,
                                  "previous": list(e.previous) if e.previous else None,
                                  "covers": sum(len(p.sensors) for p in e.plan.paths),
                                  "uavs": list(e.plan.uavs())})
        elif isinstance(e, ev.SetTimer):
            self.timers.set(e.name, e.at_s)
        elif isinstance(e, ev.Log):
            log.info("%s", e.message)
        elif isinstance(e, ev.Record):
            if e.kind != "adopt":  # the Adopt effect writes the richer line
                self.record(e.kind, e.fields)
        elif isinstance(e, ev.Leave):
            self.left = True
            self.transport.undeclare_token()
            self.vehicle.goto(None)
            self.follower.follow((), (), self.vehicle.position)
            # give the leaving status and gossip a moment on the wire, then stop
            self.timers.set("exit", now + 0.2)
            self._exit_at = now + 0.2

    def _send_query(self, q: ev.Query) -> None:
        assert self.transport is not None
        tag = next(self.tags)
        payload: bytes | None = None
        kind = "state" if q.kind == "state_full" else q.kind
        try:
            if kind == "state":
                vv = q.body if isinstance(q.body, VersionVector) else None
                payload = wire.encode(StateQuery(self.me, vv))
            elif q.kind == "field":
                payload = wire.encode(FieldQuery(self.me, int(q.body)))
            elif q.kind == "data":
                payload = wire.encode(DataMsg(q.target, self.me, tuple(q.body)))
        except ValueError as err:  # over a wire cap: nothing is sent, the data stays held
            log.warning("%s: not sending %s query to %s: %s", self.me, q.kind, q.target, err)
            self.counters.unsent += 1
            return
        self.queries[tag] = (kind, q.target, False)
        self.counters.count_sent("query_" + q.kind)
        self.transport.query(self.prefix + kind + "/" + q.target, payload, tag,
                             self.cfg.query_timeout_s)

    def follow(self, plan: Any) -> None:
        """Fly our path in `plan`: nearest sensor first; no path (or an empty one): hold."""
        mine = next((p for p in plan.paths if p.uav == self.me), None)
        sensors = self.node.state.sensors
        ids = [s for s in (mine.sensors if mine else ()) if s in sensors]
        first = self.follower.follow(ids, [(sensors[s].x, sensors[s].y) for s in ids],
                                     self.vehicle.position)
        cur = self.follower.current()
        self.vehicle.goto(cur[1] if cur and first else None)

    def fly(self, dt_s: float) -> None:
        """One vehicle step: arrivals become SensorReached, an empty tank FuelLow."""
        if self._exit_at is not None and self.clock() >= self._exit_at:
            self.stop.set()
            return
        if self.vehicle.step(dt_s):
            cur = self.follower.current()
            if cur is not None:
                if self.service:
                    self.dispatch(ev.SensorReached(cur[0]))
                nxt = self.follower.advance()
                self.vehicle.goto(nxt[1] if nxt else None)
        reserve = self.cfg.fuel_reserve_s / self.cfg.fuel_s
        if not self.fuel_low_sent and self.vehicle.fuel <= reserve:
            self.fuel_low_sent = True
            self.dispatch(ev.FuelLow())

    def record(self, kind: str, fields: dict[str, Any]) -> None:
        """One history line (JSON) for the harness."""
        if self.history is None:
            return
        line = {**fields, "t": round(self.clock(), 6), "uav": self.me, "kind": kind}
        self.history.write(json.dumps(line, sort_keys=True) + "\n")
        self.history.flush()
