"""The pure protocol of one UAV: `Node.handle(event, now_s) -> effects`, no clock, no network."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from agent.config import AgentConfig
from agent.events import (
    Adopt,
    BeaconReceived,
    DataAcked,
    Effect,
    Event,
    FieldReplied,
    FieldSilent,
    FuelLow,
    Leave,
    Log,
    OpsReceived,
    PlanKey,
    PlanReceived,
    PublishGossip,
    PublishPlan,
    PublishStatus,
    Query,
    QueryReceived,
    Record,
    Reply,
    SensorReached,
    SetTimer,
    Started,
    StateReceived,
    StatusReceived,
    TimerFired,
    UavAlive,
    UavLost,
)
from agent.planning import Planner
from shared_state.exceptions import Exceptions, exceptions
from shared_state.links import MAX_READINGS
from shared_state.merge import apply, apply_all, merge, ops_records
from shared_state.model import (
    FleetState,
    Hlc,
    SensorRecord,
    UavRecord,
    observe,
    present_sensors,
    tick,
)
from shared_state.plan import MAX_EPOCH, PlanRecord, epoch_admissible
from shared_state.sync import (
    VersionVector,
    delta_since,
    drop_future,
    latest_stamp,
    state_digest,
    version_vector,
)

REPLAN, STATUS = "replan", "status"


def initial_state(sensors: dict[str, tuple[float, float]]) -> FleetState:
    """The view every agent starts from: the sensors file, stamped alike in every process so
    that agents given the same file hold byte-identical states."""
    stamp = Hlc(0, 0, "init")
    return FleetState.of([SensorRecord(k, x, y, True, stamp, "init")
                          for k, (x, y) in sorted(sensors.items())])


class Node:
    """One agent's protocol state machine (DESIGN.md 4-5); every decision is made here."""

    def __init__(self, me: str, cfg: AgentConfig, planner: Planner, state: FleetState,
                 incarnation: int, position: tuple[float, float] = (0.0, 0.0)) -> None:
        self.me, self.cfg, self.planner = me, cfg, planner
        self.clock = Hlc(0, 0, me)
        self.incarnation = incarnation
        own = UavRecord(me, "active", position[0], position[1], 1.0, incarnation, 0)
        self.state = apply(state, own)
        self._digest: str | None = None
        self._version = 0  # bumped on every state change (cache key of `pending`)
        self._pending: tuple[Any, Exceptions] | None = None
        self.tokens: set[str] = set()  # peers whose liveliness token is present
        self.evidence: dict[str, float] = {}  # peer -> last token PUT or status (local time)
        self.suppressed: dict[str, float] = {}  # peer -> re-enters only on evidence after this
        self.left_at: dict[str, float] = {}  # peer -> when its status said "leaving"
        # peers an adopted plan added while we hold no token of theirs yet: someone saw them
        # alive after our previous plan, so they stay in our view for a grace period instead
        # of being planned out again (a rejoining UAV reaches peers one link at a time)
        self.vouched: dict[str, float] = {}
        self.adopted: PlanRecord | None = None
        self.leaving = False
        self.started_at: float | None = None
        self.view: tuple[str, ...] = (me,)
        self.changed_at = 0.0  # when the view, the sensors or the adopted plan last changed
        self.replan_at: float | None = None
        self.retry_at = 0.0  # after a failed replan, not again before this (no busy loop)
        self.last_query: dict[tuple[str, str], float] = {}
        self.silent: dict[str, int] = {}  # sensor -> consecutive visits without an answer
        self.acks: dict[str, int] = {}  # sensor -> ground-station ack to carry to the sensor
        self.held: dict[str, dict[int, Any]] = {}  # sensor -> seq -> reading not yet acked
        self.counters: dict[str, int] = {"replans": 0, "adopted": 0}

    # ---- derived view ------------------------------------------------------------------

    def state_digest(self) -> str:
        """The digest of our replicated view (cached until the view changes)."""
        if self._digest is None:
            self._digest = state_digest(self.state)
        return self._digest

    def plan_key(self) -> PlanKey | None:
        """(epoch, digest) of the adopted plan, None before the first."""
        return self.adopted.key if self.adopted is not None else None

    def live_uavs(self, now_s: float) -> tuple[str, ...]:
        """Live UAVs: us, plus peers with a token, not left, not suppressed, not silent."""
        live = set() if self.leaving else {self.me}
        for u in sorted(self.tokens):
            seen = self.evidence.get(u, float("-inf"))
            if u in self.suppressed and seen <= self.suppressed[u]:
                continue  # dropped by an adopted plan: needs evidence newer than that plan
            rec = self.state.uavs.get(u)
            if rec is not None and rec.status != "active" and seen <= self.left_at.get(u, 0.0):
                continue
            if now_s - seen > self.cfg.status_timeout_s:
                continue  # the second signal: a token without heartbeats for a long time
            live.add(u)
        for u, since in sorted(self.vouched.items()):
            if u not in self.tokens and now_s - since < self.cfg.status_timeout_s:
                live.add(u)
        return tuple(sorted(live))

    def sensors(self) -> dict[str, tuple[float, float]]:
        """The present sensors of the replicated view (what a plan must cover)."""
        return present_sensors(self.state)

    def pending(self) -> Exceptions:
        """How the adopted plan differs from the view (empty: nothing to do)."""
        # cached: most events (heartbeats) change neither the state, the view nor the plan
        key = (self._version, self.view, self.plan_key())
        if self._pending is None or self._pending[0] != key:
            self._pending = (key, exceptions(self.adopted, self.sensors(), self.view))
        return self._pending[1]

    # ---- the one entry point -----------------------------------------------------------

    def handle(self, event: Event, now_s: float) -> list[Effect]:
        """Apply one event at local time `now_s`; return what the runtime must do."""
        handler: Callable[[Any, float], list[Effect]] = getattr(
            self, "_on_" + type(event).__name__)
        out = handler(event, now_s)
        return out + self._check(now_s)

    def _on_Started(self, ev: Started, now: float) -> list[Effect]:
        self.started_at = self.changed_at = now
        return [
            Query("plan", "*"),
            Query("state", "*", None),  # a joiner asks for the full state at once
            PublishGossip(FleetState({}, {self.me: self.state.uavs[self.me]})),
            PublishStatus(),
            SetTimer(STATUS, now + self.cfg.status_interval_s),
            Record("start", {"incarnation": self.incarnation}),
        ]

    def _on_UavAlive(self, ev: UavAlive, now: float) -> list[Effect]:
        if ev.uav == self.me:
            return []
        fresh = ev.uav not in self.tokens
        self.tokens.add(ev.uav)
        self.evidence[ev.uav] = now
        self.vouched.pop(ev.uav, None)
        return [Record("uav_alive", {"peer": ev.uav}), Log(f"{ev.uav} alive")] if fresh else []

    def _on_UavLost(self, ev: UavLost, now: float) -> list[Effect]:
        self.vouched.pop(ev.uav, None)
        if ev.uav not in self.tokens:
            return []
        self.tokens.discard(ev.uav)
        return [Record("uav_lost", {"peer": ev.uav}), Log(f"{ev.uav} lost")]

    def _on_StatusReceived(self, ev: StatusReceived, now: float) -> list[Effect]:
        if ev.uav == self.me:
            return []
        out: list[Effect] = []
        if ev.state == "leaving":
            self.left_at[ev.uav] = now
            self.suppressed[ev.uav] = now
        else:
            self.evidence[ev.uav] = now
        mine = self.plan_key()
        if ev.plan is not None and (mine is None or ev.plan > mine):
            out += self._query("plan", ev.uav, None, now)
        if ev.state_digest != self.state_digest():
            # a delta by version vector; StateReceived asks for the full state if that
            # delta did not bring us level (docs/PROTOCOL.md 7)
            out += self._query("state", ev.uav, version_vector(self.state), now)
        return out

    def _on_PlanReceived(self, ev: PlanReceived, now: float) -> list[Effect]:
        mine = self.plan_key()
        if mine is not None and ev.plan.key <= mine:
            return []
        if not epoch_admissible(self.adopted, ev.plan):
            # an epoch far above ours would use up the epoch space (PROTOCOL.md 6)
            n = self.counters["refused"] = self.counters.get("refused", 0) + 1
            if n <= 10 or n % 1000 == 0:
                return [Record("plan_refused", {"from": ev.source, "epoch": ev.plan.epoch,
                                                "why": "epoch jump", "refused": n})]
            return []
        return self._adopt(ev.plan, now, f"from {ev.source}")

    def _on_StateReceived(self, ev: StateReceived, now: float) -> list[Effect]:
        now_ms = max(0, int(now * 1000))
        # rows stamped far in the future would beat every honest write (PROTOCOL.md 5)
        delta = drop_future(ev.state, now_ms)
        merged = merge(self.state, delta)
        if merged != self.state:
            for u, rec in delta.uavs.items():
                # a newly learnt departure counts from now: only later evidence (a new token
                # or heartbeat, a new incarnation) brings that UAV back
                if u != self.me and rec.status != "active" and merged.uavs[u] == rec \
                        and self.state.uavs.get(u) != rec:
                    self.left_at[u] = max(self.left_at.get(u, 0.0), now)
            self._set_state(merged)
        latest = latest_stamp(delta)
        if latest is not None and latest > self.clock:
            self.clock = observe(self.clock, latest, now_ms)
        if ev.digest is not None and ev.digest != self.state_digest():
            return self._query("state_full", ev.source, None, now)
        return []

    def _on_TimerFired(self, ev: TimerFired, now: float) -> list[Effect]:
        if ev.name == STATUS:
            if self.leaving:
                return []
            return [PublishStatus(), SetTimer(STATUS, now + self.cfg.status_interval_s)]
        if ev.name == REPLAN and self.replan_at is not None and now >= self.replan_at - 1e-6:
            self.replan_at = None
            return self._replan(now)
        return []

    def _on_QueryReceived(self, ev: QueryReceived, now: float) -> list[Effect]:
        if ev.kind == "plan":
            return [Reply(ev.handle, "plan", self.adopted)]
        if ev.kind == "state":
            vv = ev.body if isinstance(ev.body, VersionVector) else VersionVector()
            return [Reply(ev.handle, "state", delta_since(self.state, vv))]
        return [Reply(ev.handle, ev.kind, None)]

    # ---- servicing sensors (DESIGN.md 5) -----------------------------------------------

    def _on_SensorReached(self, ev: SensorReached, now: float) -> list[Effect]:
        return [Query("field", ev.sensor, self.acks.get(ev.sensor, -1))]

    def _on_FieldReplied(self, ev: FieldReplied, now: float) -> list[Effect]:
        self.silent.pop(ev.sensor, None)
        held = self.held.setdefault(ev.sensor, {})
        upto = self.acks.get(ev.sensor, -1)
        for r in ev.readings:
            seq = getattr(r, "seq", None)
            if isinstance(seq, int) and seq > upto:
                held[seq] = r
        if not held:
            return []
        # store and forward: everything not yet acknowledged, oldest first, in batches the wire
        # accepts (after a long ground-station outage the rest follows on later visits)
        oldest = sorted(held)[:MAX_READINGS]
        return [Query("data", ev.sensor, tuple(held[s] for s in oldest))]

    def _on_FieldSilent(self, ev: FieldSilent, now: float) -> list[Effect]:
        n = self.silent.get(ev.sensor, 0) + 1
        self.silent[ev.sensor] = n
        rec = self.state.sensors.get(ev.sensor)
        if n < self.cfg.silent_visits or rec is None or not rec.present:
            return []
        self.silent.pop(ev.sensor, None)
        return self._write_sensor(replace(rec, present=False), now, "sensor_lost")

    def _on_DataAcked(self, ev: DataAcked, now: float) -> list[Effect]:
        self.acks[ev.sensor] = max(self.acks.get(ev.sensor, -1), ev.upto)
        held = self.held.get(ev.sensor, {})
        for s in [s for s in held if s <= ev.upto]:
            del held[s]
        return []

    def _on_BeaconReceived(self, ev: BeaconReceived, now: float) -> list[Effect]:
        rec = self.state.sensors.get(ev.sensor)
        if rec is not None and rec.present:
            return []
        new = SensorRecord(ev.sensor, ev.x, ev.y, True, self.clock, self.me)
        return self._write_sensor(new, now, "sensor_new")

    def _on_OpsReceived(self, ev: OpsReceived, now: float) -> list[Effect]:
        out: list[Effect] = []
        if ev.add or ev.remove:
            self.clock = tick(self.clock, max(0, int(now * 1000)))
            recs = ops_records(self.state, ev.add, ev.remove, self.clock)
            self._set_state(apply_all(self.state, recs))
            out += [PublishGossip(FleetState({r.id: r for r in recs}, {})),
                    Record("ops", {"add": [a[0] for a in ev.add], "remove": list(ev.remove)}),
                    Log(f"ops: add {len(ev.add)}, remove {len(ev.remove)}")]
            out += [Record("ops_add", {"sensor": a[0]}) for a in ev.add]
        if self.me in ev.home:
            out += self._leave(now, "sent home")
        return out

    def _on_FuelLow(self, ev: FuelLow, now: float) -> list[Effect]:
        return self._leave(now, "low fuel")

    # ---- helpers -----------------------------------------------------------------------

    def _set_state(self, state: FleetState) -> None:
        self.state = state
        self._digest = None
        self._version += 1

    def _write_sensor(self, rec: SensorRecord, now: float, kind: str) -> list[Effect]:
        """A local write: stamp it with a fresh clock, join it, gossip it."""
        self.clock = tick(self.clock, max(0, int(now * 1000)))
        rec = replace(rec, stamp=self.clock)
        self._set_state(apply(self.state, rec))
        return [PublishGossip(FleetState({rec.id: rec}, {})),
                Record(kind, {"sensor": rec.id, "present": rec.present}),
                Log(f"{kind} {rec.id}")]

    def _leave(self, now: float, reason: str) -> list[Effect]:
        if self.leaving:
            return []
        self.leaving = True
        own = self.state.uavs[self.me]
        rec = replace(own, status="leaving", seq=own.seq + 1, time_ms=max(0, int(now * 1000)))
        self._set_state(apply(self.state, rec))
        return [PublishGossip(FleetState({}, {self.me: rec})), PublishStatus(),
                Record("leave", {"reason": reason}), Log(f"leaving: {reason}"), Leave(reason)]

    def _query(self, kind: str, target: str, body: Any, now: float) -> list[Effect]:
        # at most one query of a kind to a peer per interval: digests can differ for a while
        last = self.last_query.get((kind, target))
        if last is not None and now - last < self.cfg.anti_entropy_interval_s:
            return []
        self.last_query[(kind, target)] = now
        return [Query(kind, target, body)]

    def _adopt(self, plan: PlanRecord, now: float, why: str) -> list[Effect]:
        held = self.adopted
        previous = self.plan_key()
        self.adopted = plan
        self.changed_at = now
        self.counters["adopted"] += 1
        planned = set(plan.uavs())
        for u in sorted(self.tokens):
            if u not in planned:
                self.suppressed[u] = now  # DESIGN.md 4: no flapping back to the older view
        # a starting agent has seen nobody lost yet: its first plan vouches for every member
        before = set(held.uavs()) if held is not None else set()
        for u in sorted(planned - before - self.tokens - {self.me}):
            self.vouched[u] = now
        for u in sorted(set(self.vouched) - planned):
            del self.vouched[u]
        return [Adopt(plan, previous), PublishStatus(),
                Record("adopt", {"epoch": plan.epoch, "digest": plan.digest,
                                 "uavs": list(plan.uavs()), "why": why}),
                Log(f"adopted epoch {plan.epoch} {plan.digest[:8]} {why}")]

    def _rank(self) -> int:
        return self.view.index(self.me) if self.me in self.view else len(self.view)

    def _check(self, now: float) -> list[Effect]:
        """Re-derive the view; arm, move or cancel the replan timer."""
        view = self.live_uavs(now)
        if view != self.view:
            self.view = view
            self.changed_at = now
        if self.started_at is None or self.leaving:
            return []
        exc = self.pending()
        if not exc:
            self.replan_at = None
            return []
        wait = self.cfg.initial_settle_s if self.adopted is None else self.cfg.settle_s
        start = max(self.changed_at, self.started_at) if self.adopted is None else self.changed_at
        at = max(start + wait + self._rank() * self.cfg.rank_delay_s, self.retry_at)
        if self.replan_at is not None and abs(self.replan_at - at) < 1e-9:
            return []
        self.replan_at = at
        return [SetTimer(REPLAN, at)]

    def _replan(self, now: float) -> list[Effect]:
        exc = self.pending()
        if not exc or not self.view:
            return []
        sensors, uavs = self.sensors(), list(self.view)
        if self.adopted is not None and self.adopted.epoch + 1 >= MAX_EPOCH:
            self.retry_at = now + 1.0
            return [Record("plan_error", {"error": "epoch space used up"})]
        try:
            if self.adopted is None:
                new = self.planner.first(sensors, uavs)
            else:
                new = self.planner.adapt(self.adopted, sensors, uavs)
        except Exception as e:  # a planner bug on some input must not take the UAV down
            self.counters["plan_errors"] = self.counters.get("plan_errors", 0) + 1
            self.retry_at = now + 1.0
            return [Log(f"cannot plan: {type(e).__name__}: {e}"),
                    Record("plan_error", {"error": f"{type(e).__name__}: {e}"})]
        self.counters["replans"] += 1
        note = Record("replan", {"epoch": new.epoch, "digest": new.digest,
                                 "exceptions": _exc_map(exc)})
        return [note, *self._adopt(new, now, "own replan"), PublishPlan(new)]


def _exc_map(exc: Exceptions, cap: int = 50) -> dict[str, Any]:
    """The exceptions for the history: ids (the first `cap` of each) and counts."""
    out: dict[str, Any] = {}
    for name in ("uavs_left", "uavs_entered", "sensors_left", "sensors_entered"):
        ids = getattr(exc, name)
        out[name] = list(ids[:cap])
        out["n_" + name] = len(ids)
    return out
