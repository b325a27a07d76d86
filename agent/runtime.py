"""The agent's shell: the clock, the inbox, timers, the transport, the vehicle and the planner's
worker thread around the pure node. Every protocol decision is the node's."""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import queue
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, assert_never

from agent import events as ev
from agent.bookkeeping import Counters, Timers
from agent.budget import Bucket, Budgets
from agent.config import AgentConfig
from agent.flight_rules import layer, layer_count
from agent.heartbeat import Heartbeat, refreshed
from agent.inbound import Decoder
from agent.node import Node
from agent.planning import Planner
from agent.sd_notify import Notifier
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
from agent.vehicle import Point, Vehicle
from agent.worker import PlanWorker
from shared_state import wire
from shared_state.keys import CRL_ID, Keys
from shared_state.links import DataMsg, FieldQuery, SimControl
from shared_state.messages import (
    EMPTY_VIEW,
    Gossip,
    Message,
    PlanMsg,
    StateQuery,
    StateReply,
    Status,
    view_digest,
)
from shared_state.model import FleetState
from shared_state.plan import PlanRecord

if TYPE_CHECKING:
    from agent.signed import SignedTransport

log = logging.getLogger(__name__)
TRIM, TRIM_AFTER_S = "_trim", 1.0  # a runtime timer (not the node's): malloc_trim after adopting
EXIT_AFTER_LEAVE_S = 0.2  # the leaving status and gossip get this long on the wire
LOG_EVERY = 1000  # after the first few, one log line per this many dropped items (no log flood)
# The inbox holds at most this many items (about 10 s of a 32-UAV fleet's traffic): beyond
# it, samples and queries are dropped on arrival (counted); tokens and our own queries'
# replies always go in. Heartbeats wait in a ring of their own (a newer one supersedes).
MAX_INBOX = 20_000
MAX_WITNESSES_HELD = 1024  # UAVs whose last signed row we can pass on (least recent dropped)
MAX_HEARTBEATS = 4096
# Samples and queries taken from one key id per second (a burst, then the rate), and from all
# ids of a kind together: a flood is dropped before it is decoded. An honest UAV sends ~2
# statuses, a few gossips and rarely a plan per second.
GATES: dict[str, tuple[float, float, float, float]] = {  # kind: per id (rate, burst), all
    "status": (10.0, 20.0, 400.0, 800.0),
    "gossip": (20.0, 50.0, 400.0, 800.0),
    "plan": (10.0, 20.0, 100.0, 200.0),
    "ops": (20.0, 50.0, 50.0, 100.0),
    "field": (5.0, 10.0, 200.0, 400.0),
    "crl": (2.0, 5.0, 10.0, 20.0),  # a CRL is relayed once per taker and per joiner
}
CRL_POLL = "_crl_poll"  # a runtime timer: DIR/crl.pem of --pki DIR read again when changed
CRL_POLL_S = 1.0
CRL_RELAY_MIN_S = 1.0  # our CRL goes out to a new peer at most this often
QUERY_GATE = (200.0, 400.0)  # queries of our plan and state queryables (one key: ours)


class Runtime:
    """Owns the node, the transport, the vehicle, the timers, the history; runs until stopped."""

    def __init__(self, node: Node, fleet: str, cfg: AgentConfig, vehicle: Vehicle,
                 planner: Planner, history: IO[str] | None = None, sim_control: bool = False,
                 clock: Callable[[], float] = time.time) -> None:
        self.node, self.cfg, self.vehicle = node, cfg, vehicle
        self.me = node.me
        self.keys = Keys(fleet)
        self.history = history
        self.sim_control = sim_control
        self.clock = clock
        self.inbox: queue.SimpleQueue[Inbound | ev.PlanComputed | None] = queue.SimpleQueue()
        # heartbeats wait here without waking the loop: they are handled at its next wake-up
        # (a timer, a vehicle step, any other item; at most step_s later). ~30 statuses/s in a
        # 16-fleet each cost a futex wake, a GIL hand-off and a loop pass otherwise
        self.heartbeats: deque[Inbound] = deque(maxlen=MAX_HEARTBEATS)
        self._status_prefix = self.keys.of("status", "")
        self._plan_prefix = self.keys.of("plan", "")  # _priority runs on every inbound item
        # keys of our own puts (zenoh hands them back to our subscribers): never checked
        self._own_keys = frozenset(self.keys.of(k, self.me) for k in ("status", "gossip", "plan"))
        self.timers = Timers()
        self.counters = Counters()
        self._view_of: tuple[str, ...] = ()
        self._view = EMPTY_VIEW
        self.decoder = Decoder(self.counters, cfg.max_payload_bytes)
        t0 = clock()
        self.gates = {kind: (Budgets(rate, burst), Bucket(all_rate, all_burst, all_burst, t0))
                      for kind, (rate, burst, all_rate, all_burst) in GATES.items()}
        self.query_gate = Bucket(QUERY_GATE[0], QUERY_GATE[1], QUERY_GATE[1], t0)
        self._gate_lock = threading.Lock()
        self.worker = PlanWorker(planner, self.inbox.put)
        self.queries: dict[int, tuple[str, str, bool]] = {}  # tag -> (kind, target, answered)
        self.tags = itertools.count(1)
        self.stop = threading.Event()
        self.left = False
        self._layer_alt_m: float | None = None  # the vehicle's layer, once a plan set it
        self._layer_plan: PlanRecord | None = None  # the plan and view rows it was set from
        self._layer_rows: object = None
        self._goto: tuple[Point | None] | None = None  # the last target the node gave
        self._witnesses: OrderedDict[str, bytes] = OrderedDict()  # uav -> its signed gossip
        self.heartbeat = Heartbeat(lambda st: self._put("status", st), cfg.status_interval_s,
                                   self._refreshed, on_beat=self._beaten)
        self.filter: FilteredTransport | None = None
        self._filtered: Callable[[Inbound], None] | None = None
        self.transport: Transport | None = None
        self._delayed_fns: list[tuple[float, Callable[[], None]]] = []
        self._exit_at: float | None = None
        # returns freed heap to the OS (set by the CLI to glibc's malloc_trim): run once a
        # while after a plan is adopted, when the planner's temporaries are garbage
        self.trim: Callable[[], object] | None = None
        # systemd's notify socket (set by the CLI when $NOTIFY_SOCKET names one): READY=1
        # once joined, WATCHDOG=1 from the loop's own heartbeats, STOPPING=1 from the CLI
        self.notifier: Notifier | None = None
        self._watchdog_checked = 0.0  # the heartbeat period WatchdogSec was last checked for
        # under TLS (set by the CLI): the signing transport, and the CRL file of --pki DIR
        self.signed: SignedTransport | None = None
        self.crl_file: Path | None = None
        self._crl_mtime: float | None = None
        self._crl_sent_at = -1e9
        self._batching = False  # inside a batch of inbound items: the node checks after it

    # ---- wiring ------------------------------------------------------------------------

    def enqueue(self, item: Inbound | None) -> None:
        """The only thing zenoh callbacks do (docs/zenoh-notes.md 5): hand the item to our loop."""
        if isinstance(item, SampleIn | QueryIn):
            with self._gate_lock:  # callbacks run on several zenoh threads at once
                admitted = self.inbox.qsize() < MAX_INBOX and self._admitted(item, total=True)
                if not admitted:
                    self.counters.dropped += 1  # a flood, dropped before any work
            if not admitted:
                return
        if self.signed is not None and item is not None:
            if isinstance(item, SampleIn) and item.key in self._own_keys:
                return  # our own put, delivered back to us: the loop drops it anyway
            # the signature check, after the kind's total gate (a flood costs at most that
            # many checks a second) and before the per-id gate (so a forger on another
            # UAV's key cannot spend that UAV's budget)
            checked = self.signed.check(item)
            if checked is None:
                return
            item = checked
        if isinstance(item, SampleIn):
            with self._gate_lock:
                admitted = self._admitted(item, total=False)
                if not admitted:
                    self.counters.dropped += 1
            if not admitted:
                return
        if isinstance(item, SampleIn) and item.key.startswith(self._status_prefix):
            self.heartbeats.append(item)  # deque.append is atomic: no lock, no wake-up
        else:
            self.inbox.put(item)

    def attach(self, transport: Transport) -> None:
        """Declare everything on `transport` (called from the loop's thread)."""
        if self.sim_control:
            # the filter runs on this loop's thread, on items the callbacks queued
            self.filter = FilteredTransport(transport, self._peer_of, self._delay)
            self._filtered = self.filter.wrap(self._receive)
            transport = self.filter
        self.transport = transport
        k = self.keys
        transport.subscribe_tokens(k.any("alive"))
        for kind in ("status", "gossip", "plan", "ops", "field"):
            transport.subscribe(k.any(kind))
        if self.sim_control:
            transport.subscribe(k.of("sim", self.me))
        if self.signed is not None:
            transport.subscribe(k.any("crl"))
            transport.declare_queryable(k.of("cert", self.me))  # for tools that missed it
            if self.crl_file is not None:
                self._poll_crl()
        transport.declare_queryable(k.of("plan", self.me))
        transport.declare_queryable(k.of("state", self.me))
        transport.declare_token(k.of("alive", self.me))

    def _peer_of(self, key: str) -> str | None:
        kind, ident = self.keys.split(key)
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
        """Run until stopped (signal, leave) on the thread that owns `transport`."""
        self.attach(transport)
        self.worker.start()
        if self.notifier is not None:  # the session is open, the token declared: we serve
            self.notifier.ready(f"{self.me} joined fleet {self.keys.fleet}")
        self.dispatch(ev.Started())
        self.heartbeat.start()
        try:
            self._loop()
        finally:
            self.heartbeat.stop()
            self.worker.stop()

    def _loop(self) -> None:
        step = self.cfg.step_s
        last_step = self.clock()
        while not self.stop.is_set():
            now = self.clock()
            next_step = last_step + step
            wake = min(next_step, self.timers.next_at() or next_step)
            if self._delayed_fns:
                wake = min(wake, min(t for t, _ in self._delayed_fns))
            batch: list[Inbound | ev.PlanComputed] = []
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
                # the node checks its view against its plan once per batch, not per item
                self._batching = True
                try:
                    for it in batch:
                        if isinstance(it, ev.PlanComputed):
                            self.dispatch(it)
                        else:
                            self.receive(it)
                finally:
                    self._batching = False
                self._check()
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
                elif name == CRL_POLL:
                    self._poll_crl()
                else:
                    self.dispatch(ev.TimerFired(name))
            if self._exit_at is not None and now >= self._exit_at:
                return
            # a timer wake-up within half a step of the next step takes the step with it, so
            # the 2 Hz status timer and the 4 Hz steps share wake-ups (the step uses the true
            # elapsed time, so the kinematics do not change)
            if now >= next_step or (fired and now >= next_step - step / 2):
                if self._layer_plan is not None and self.node.state.uavs is not self._layer_rows:
                    self._relayer()
                arrived = self.vehicle.step(now - last_step)
                last_step = now
                self.dispatch(ev.VehicleStepped(self.vehicle.position,
                                                min(1.0, max(0.0, self.vehicle.fuel)), arrived,
                                                self.vehicle.unhealthy))

    def _beaten(self) -> None:
        # the loop sent its own status (its heartbeat timer fired and it ran the effect):
        # alive. A loop stuck in a handler stops this while the heartbeat watchdog keeps the
        # fleet's statuses going, and systemd restarts the agent after WatchdogSec
        n = self.notifier
        if n is None:
            return
        n.watchdog()
        period = self.heartbeat.interval_s
        if n.watchdog_s is not None and period != self._watchdog_checked:
            self._watchdog_checked = period  # once per heartbeat period, not per beat
            need = 2 * (period + self.cfg.step_s)
            if n.watchdog_s < need:
                log.warning("WatchdogSec=%g s is under two heartbeats (%.2f s at a %.2f s "
                            "period): systemd may stop a healthy agent", n.watchdog_s, need,
                            period)

    def _priority(self, item: Inbound | ev.PlanComputed) -> int:
        if isinstance(item, TokenIn | ev.PlanComputed):
            return 0
        if isinstance(item, SampleIn) and item.key.startswith(self._plan_prefix):
            return 0
        return 1

    def dispatch(self, event: ev.Event) -> None:
        """Run one event through the node and carry out its effects, each on its own.

        Whatever the node or one effect raises is logged and counted, and the remaining
        effects still run: a failed status or history line must not cost a plan or a timer.
        """
        now = self.clock()
        try:
            effects = self.node.handle(event, now, check=not self._batching)
        except Exception:  # one bad event must not kill the UAV: log it, count it, go on
            self._failed("handling " + type(event).__name__)
            return
        self._execute_all(effects, now, type(event).__name__)

    def _execute_all(self, effects: list[ev.Effect], now: float, of: str) -> None:
        for effect in effects:
            try:
                self.execute(effect, now)
            except Exception:
                self._failed(f"executing {type(effect).__name__} of {of}")

    def _check(self) -> None:
        """The node's check once after a batch (Node.handle(check=False))."""
        now = self.clock()
        try:
            effects = self.node.check(now)
        except Exception:
            self._failed("checking after a batch")
            return
        self._execute_all(effects, now, "a batch")

    def _failed(self, what: str) -> None:
        self.counters.errors += 1
        if self.counters.errors <= 10 or self.counters.errors % LOG_EVERY == 0:
            log.exception("error %s (%d so far)", what, self.counters.errors)
        with contextlib.suppress(OSError, ValueError):  # the history itself failed (disk full)
            self.record("error", {"what": what})

    # ---- inbound: the decoder makes events of payloads, counts and drops what fails -------

    def receive(self, item: Inbound) -> None:
        """Handle one queued item (through the fault filter under --sim-control).

        Whatever one item raises on its way to an event is counted as a bad message and
        dropped: no payload can end the loop (the decoder raises only DecodeError, and this
        is the second line of defence).
        """
        self.counters.received += 1
        try:
            if self._filtered is not None:
                self._filtered(item)
            else:
                self._receive(item)
        except Exception:
            self.counters.bad += 1
            if self.counters.bad <= 10 or self.counters.bad % LOG_EVERY == 0:
                log.exception("dropped an inbound %s (%d bad so far)", type(item).__name__,
                              self.counters.bad)

    def _admitted(self, item: SampleIn | QueryIn, total: bool) -> bool:
        """Whether the rate gate of this item's kind (`total`: all ids of it together; else
        its key id's) has room for one more (on the zenoh thread that delivers it, under
        the gate's lock). Queries pass one gate of their own, with the total."""
        now = self.clock()
        if isinstance(item, QueryIn):
            return self.query_gate.take(now) if total else True
        kind, ident = self.keys.split(item.key)
        gate = self.gates.get(kind)
        if gate is None:
            return True
        per_id, everyone = gate
        return everyone.take(now) if total else per_id.take(ident, now)

    def _receive(self, item: Inbound) -> None:
        if isinstance(item, ReplyIn):
            self._reply(item)
            return
        kind, ident = self.keys.split(item.key)
        if isinstance(item, TokenIn):
            if kind == "alive" and ident:
                self.dispatch(ev.UavAlive(ident) if item.alive else ev.UavLost(ident))
                if item.alive and ident != self.me:
                    self._relay_crl()  # a joiner or a healed side may not hold our CRL
            return
        if kind == "crl":
            if isinstance(item, SampleIn):
                self.take_crl(item.payload, "fleet")
            return
        if isinstance(item, QueryIn):
            if kind == "cert" and self.signed is not None:
                self._answer(item.handle, item.key, self.signed.signer.identity.der)
                return
            event = self.decoder.query_event(kind, item.handle, item.payload)
            if event is None:
                self._answer(item.handle, item.key, None)
            else:
                self.dispatch(event)
            return
        if ident == self.me and kind != "sim":
            return
        if kind != "sim":
            event = self.decoder.sample_event(kind, ident, item.payload)
            if event is not None:
                if isinstance(event, ev.StateReceived) and isinstance(item, SampleIn) \
                        and item.proof is not None and ident in event.state.uavs:
                    self._keep_witness(ident, item.proof)  # its own row, signed by it
                self.dispatch(event)
        elif self.filter is not None:  # fault injection configures this runtime, not the node
            sc = self.decoder.decode(item.payload, SimControl)
            if sc is not None:
                self.filter.set_filter(FaultFilter(sc.seed, sc.loss, sc.delay_ms / 1000.0,
                                                   frozenset(sc.blocked)))
                self.record("sim_control", {"loss": sc.loss, "delay_ms": sc.delay_ms,
                                            "blocked": list(sc.blocked)})

    # ---- revocation (agent.identity) ---------------------------------------------------

    def take_crl(self, data: bytes, source: str) -> bool:
        """Apply a CRL (from the fleet or our --pki folder) if it is the CA's and newer: its
        newly revoked members are lost to the node at once, our own revocation is a leave;
        then relay it. Whether it was taken."""
        if self.signed is None:
            return False
        try:
            gone = self.signed.verifier.apply_crl(data)
        except (ValueError, TypeError) as e:  # IdentityError: not the CA's, expired, junk
            self.counters.bad += 1
            log.warning("refused a CRL from %s: %s", source, e)
            return False
        if gone is None:
            return False
        number = self.signed.verifier.crl_number
        log.warning("CRL %d from %s: revoked %s", number, source, ", ".join(gone) or "none we know")
        self.record("crl", {"number": number, "source": source, "revoked": gone})
        for uav in self.signed.revoke_ids(gone):
            if uav == self.me:
                self.dispatch(ev.Withdraw("certificate revoked"))
            else:
                self.dispatch(ev.UavLost(uav))
        self._crl_sent_at = -1e9
        self._relay_crl()
        return True

    def _relay_crl(self) -> None:
        s = self.signed
        now = self.clock()
        if s is None or s.verifier.crl_der is None or now - self._crl_sent_at < CRL_RELAY_MIN_S:
            return
        self._crl_sent_at = now
        assert self.transport is not None
        self.counters.count_sent("crl")
        self.transport.put(self.keys.of("crl", CRL_ID), s.verifier.crl_der)

    def _poll_crl(self) -> None:
        self.timers.set(CRL_POLL, self.clock() + CRL_POLL_S)
        path = self.crl_file
        if path is None:
            return
        try:
            mtime = path.stat().st_mtime
            if mtime == self._crl_mtime:
                return
            data = path.read_bytes()
        except OSError:
            return  # no CRL yet (or being replaced): the next poll looks again
        self._crl_mtime = mtime
        self.take_crl(data, str(path))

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
        event = self.decoder.reply_event(kind, target, self.keys.split(r.key)[1], r.payload)
        if isinstance(event, ev.StateReceived) and event.witnesses:
            self._take_witnesses(event.witnesses, event.source)
            event = replace(event, witnesses=())
        if event is not None:
            self.dispatch(event)

    # ---- witnesses: the rows of UAVs no longer live, for those who never heard them ----

    def _keep_witness(self, uav: str, proof: bytes) -> None:
        if len(proof) > StateReply.MAX_PROOF_BYTES:
            return  # a row gossiped with a field's worth of sensor rows: not passed on
        self._witnesses[uav] = proof
        self._witnesses.move_to_end(uav)
        while len(self._witnesses) > MAX_WITNESSES_HELD:
            self._witnesses.popitem(last=False)

    def _witnesses_for(self, now: float) -> tuple[tuple[str, bytes], ...]:
        """What a full state reply passes on: the signed last rows of the UAVs we hold a row
        of that are not live (dead, left: a joiner cannot hear them from themselves, and
        their layers are obstacles, agent/flight_rules.py `layers`), newest first."""
        live = set(self.node.live_uavs(now))
        rows = self.node.state.uavs
        out = [(u, w) for u, w in reversed(self._witnesses.items())
               if u != self.me and u not in live and u in rows]
        return tuple(out[:StateReply.MAX_WITNESSES])

    def _take_witnesses(self, pairs: tuple[tuple[str, bytes], ...], source: str) -> None:
        """Merge the rows a state reply's witnesses prove (each signed by its own UAV), for
        UAVs we hold no row of; without signatures (--insecure) there are none to trust."""
        if self.signed is None:
            return
        for uav, proof in pairs:
            if uav == self.me or uav in self.node.state.uavs:
                continue
            body = self.signed.open_witness(uav, proof)
            g = None if body is None else self.decoder.decode(body, Gossip)
            if g is None or g.sender != uav or uav not in g.state.uavs:
                self.counters.bad += 1
                continue
            self._keep_witness(uav, proof)
            self.record("witness", {"peer": uav, "from": source,
                                    "status": g.state.uavs[uav].status})
            self.dispatch(ev.StateReceived(FleetState({}, {uav: g.state.uavs[uav]}), uav))

    # ---- effects -----------------------------------------------------------------------

    def _put(self, kind: str, msg: Message, block: bool = False) -> None:
        assert self.transport is not None
        self.counters.count_sent(kind)
        self.transport.put(self.keys.of(kind, self.me), wire.encode(msg), block=block,
                           urgent=kind == "status")

    def _answer(self, handle: object, key: str, payload: bytes | None) -> None:
        assert self.transport is not None
        self.transport.reply(handle, key, payload)

    def status(self, now: float, seq: int) -> Status:
        """Our heartbeat as a wire message: the node's view plus the vehicle and counters."""
        x, y = self.vehicle.position
        v = self.node.status_view()
        return Status(self.me, self.node.incarnation, seq, max(0, int(now * 1000)), x, y,
                      min(1.0, max(0.0, self.vehicle.fuel)), v.state, v.plan, v.state_digest,
                      self.counters.bad, len(v.live), self._view_digest(v.live))

    def _view_digest(self, live: tuple[str, ...]) -> str:
        if live != self._view_of:  # once per change of the view, not per heartbeat
            self._view_of, self._view = live, view_digest(live)
            # the watchdog stands in for beats at the node's period for this fleet size
            self.heartbeat.interval_s = self.cfg.status_period_s(len(live))
        return self._view

    def _refreshed(self, last: Status, seq: int) -> Status:
        # the watchdog's status: the loop's last one with a fresh clock, position and fuel
        x, y = self.vehicle.position
        return refreshed(last, seq, max(0, int(self.clock() * 1000)), x, y, self.vehicle.fuel,
                         self.counters.bad)

    def execute(self, e: ev.Effect, now: float) -> None:
        """Carry out one effect of the node."""
        assert self.transport is not None
        match e:
            case ev.PublishStatus():
                self.heartbeat.beat(lambda seq: self.status(now, seq))
            case ev.PublishPlan(plan):
                self._put("plan", PlanMsg(self.me, plan), block=True)
            case ev.PublishGossip(delta):
                self._put("gossip", Gossip(self.me, delta))
            case ev.QueryPlans(target):
                self._query("plan", target, None)
            case ev.QueryState(target, vv):
                self._query("state", target, wire.encode(StateQuery(self.me, vv)))
            case ev.QueryField(sensor, ack_upto):
                self._query("field", sensor, wire.encode(FieldQuery(self.me, ack_upto)))
            case ev.ForwardData(sensor, readings):
                try:
                    payload = wire.encode(DataMsg(sensor, self.me, readings))
                except ValueError as err:  # over a wire cap: nothing is sent, the data stays held
                    log.warning("not forwarding %s: %s", sensor, err)
                    self.counters.unsent += 1
                    return
                self._query("data", sensor, payload)
            case ev.ReplyPlan(handle, plan):
                body = wire.encode(PlanMsg(self.me, plan)) if plan is not None else None
                self._reply_with(handle, "plan", body)
            case ev.ReplyState(handle, state, full, digest):
                self._reply_with(handle, "state", wire.encode(StateReply(
                    self.me, state, full, digest, self._witnesses_for(now) if full else ())))
            case ev.Compute(job):
                self.worker.submit(job)
            case ev.StopRefinement(ticket):
                self.worker.stop_refinement(ticket)
            case ev.Adopt(plan):
                if self.trim is not None:
                    self.timers.set(TRIM, now + TRIM_AFTER_S)
                self._layer(plan)
            case ev.Goto(target):
                self._goto = (target,)
                self.vehicle.goto(target)
            case ev.SetTimer(name, at_s):
                self.timers.set(name, at_s)
            case ev.Log(message):
                log.info("%s", message)
            case ev.Record(kind, fields):
                self.record(kind, fields)
            case ev.Leave():
                self.left = True
                self.transport.undeclare_token()
                self._exit_at = now + EXIT_AFTER_LEAVE_S
            case _:
                assert_never(e)

    def _relayer(self) -> None:
        # the view's rows changed under the plan we hold (a joiner learns of a dead UAV's row
        # after its first plan): a layer that changed is flown at once, vertically first
        assert self._layer_plan is not None
        if self._layer(self._layer_plan) and self._goto is not None:
            self.vehicle.goto(self._goto[0])

    def _layer(self, plan: PlanRecord) -> bool:
        # deconfliction by altitude layers (issue #26): our layer follows from the plan's
        # UAV ids and the view's UAV rows (those left out are obstacles), alike in every
        # agent holding both; the node's Goto follows this effect
        m = self.cfg.mavlink
        self._layer_rows = rows = self.node.state.uavs
        n = layer(plan.uavs(), self.me, layer_count(m.alt_m, m.alt_step_m, m.alt_max_m), rows)
        if n is None:
            return False
        alt = self.vehicle.set_layer(n)
        if alt is None:  # a vehicle without altitudes (the 2-D simulation)
            return False
        self._layer_plan = plan
        if alt == self._layer_alt_m:
            return False
        self._layer_alt_m = alt
        self.record("layer", {"epoch": plan.epoch, "layer": n, "alt_m": alt})
        return True

    def _reply_with(self, handle: object, kind: str, payload: bytes | None) -> None:
        if payload is not None:
            self.counters.count_sent("reply_" + kind)
        self._answer(handle, self.keys.of(kind, self.me), payload)

    def _query(self, kind: str, target: str, payload: bytes | None) -> None:
        assert self.transport is not None
        tag = next(self.tags)
        self.queries[tag] = (kind, target, False)
        self.counters.count_sent("query_" + kind)
        self.transport.query(self.keys.of(kind, target), payload, tag, self.cfg.query_timeout_s)

    def record(self, kind: str, fields: dict[str, Any]) -> None:
        """One history line (JSON) for the harness."""
        if self.history is None:
            return
        line = {**fields, "t": round(self.clock(), 6), "uav": self.me, "kind": kind}
        self.history.write(json.dumps(line, sort_keys=True) + "\n")
        self.history.flush()
