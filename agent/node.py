"""The pure protocol of one UAV: `Node.handle(event, now_s) -> effects`, no clock, no network.

The node composes three concerns: membership (agent/membership.py), servicing the path's
sensors (agent/servicing.py), and here the replicated view and the plans: detection of the
paper's exceptions, the settle and rank delays, planner jobs run off the loop, adoption by
the plan order (DESIGN.md 4), and the anti-entropy queries.
"""

from __future__ import annotations

from dataclasses import replace
from types import MappingProxyType
from typing import Any, assert_never

from agent import events as ev
from agent.admission import INIT, OPS, Area, Caps, admit, planned
from agent.budget import Budgets
from agent.config import AgentConfig
from agent.membership import Membership
from agent.servicing import Servicing
from agent.verify import Limits, cost, judge, mismatch, moved
from shared_state.exceptions import Exceptions, exceptions
from shared_state.merge import apply, apply_all, merge, ops_records
from shared_state.model import (
    FleetState,
    Hlc,
    SensorRecord,
    UavRecord,
    observe,
    tick,
)
from shared_state.plan import MAX_EPOCH, PlanRecord, epoch_admissible
from shared_state.sync import delta_since, latest_stamp, state_digest, version_vector

EMPTY_ROWS: Any = FleetState().uavs
REPLAN, STATUS, STATUS_SOON, REFINE = "replan", "status", "status_soon", "refine"
PEER_EPOCH_LEAD = 1024  # the most a peer's epoch may lead ours for our replan to go above it
PLAN_PULLS = 3  # plan queries an anti-entropy interval for a plan key already asked for
GREET = "greet"  # a status for peers whose token just appeared
OWN_ROW = "own_row"  # our signed row for peers of a life we had not heard (witnesses)
MAX_CANDIDATES = 16  # plans held while our view catches up (the highest are kept)
MAX_OPS_SEEN = 4096  # operator op ids remembered (a replay of one of them is refused)
Effects = list[ev.Effect]


def initial_state(sensors: dict[str, tuple[float, float]]) -> FleetState:
    """The view every agent starts from: the sensors file, stamped alike in every process so
    that agents given the same file hold byte-identical states."""
    stamp = Hlc(0, 0, "init")
    return FleetState.of([SensorRecord(k, x, y, True, stamp, "init")
                          for k, (x, y) in sorted(sensors.items())])


class Node:
    """One agent's protocol state machine (DESIGN.md 4-5); every decision is made here."""

    def __init__(self, me: str, cfg: AgentConfig, state: FleetState, incarnation: int,
                 position: ev.Point = (0.0, 0.0), service: bool = True,
                 witnesses: bool = True) -> None:
        self.me, self.cfg = me, cfg
        # whether peers keep our signed rows as witnesses (off without signatures, where a
        # greeting's re-put of our row would only cost every peer a merge: _greet)
        self.witnesses = witnesses
        self.clock = Hlc(0, 0, me)
        self.incarnation = incarnation
        own = UavRecord(me, "active", position[0], position[1], 1.0, incarnation, 0)
        self.state = apply(state, own)
        self.members = Membership(me, cfg.status_timeout_s)
        self.servicing = Servicing(cfg.silent_visits, cfg.fuel_reserve_s / cfg.fuel_s, service,
                                   position)
        self._digest: str | None = None
        self._version = 0  # bumped on every state change (cache key of `pending`)
        self._pending: tuple[Any, Exceptions] | None = None
        self.adopted: PlanRecord | None = None
        self.leaving = False
        self.started_at: float | None = None
        self.view: tuple[str, ...] = (me,)
        self.changed_at = 0.0  # when the view, the sensors or the adopted plan last changed
        self.replan_at: float | None = None
        self.retry_at = 0.0  # after a failed replan, not again before this (no busy loop)
        self.job: ev.Job | None = None  # the planner job in flight on the worker, if any
        self._job_key: Any = None  # what the job was made from (see _inputs_key)
        self.own_job: ev.Job | None = None  # the job `own` answered
        self._tickets = 0
        self.last_query: dict[tuple[str, str], float] = {}
        self._pulls: tuple[float, ev.PlanKey | None, int] = (-1e9, None, 0)  # see _pull
        self.counters: dict[str, int] = {"replans": 0, "adopted": 0}
        # ---- checking others' plans (agent/verify.py) ----
        self.limits = Limits(cfg.plan_cost_bound, cfg.refine_min_gain, cfg.refine_moved_share)
        # refinement (agent/planning.py refine): epochs since the last change, whether the
        # search found nothing better for the plan held, and when it runs next
        self.refined = 0
        self.refine_done = False
        self.refine_at: float | None = None
        self.candidates: dict[str, tuple[PlanRecord, str, float]] = {}  # digest -> plan
        self.own: PlanRecord | None = None  # our planner's answer for _own_key's inputs
        self._own_key: Any = None
        self.publish_own = False  # the replan timer fired: our own answer is to go out
        self.outbid = -1  # the highest epoch of a plan we refused since our last adoption
        self.penalty: dict[str, float] = {}  # proposer -> its plans are ignored until then
        self.peer_epochs: dict[str, int] = {}  # the epoch each peer's last status reported
        self.plan_budget = Budgets(cfg.plan_rate_hz, cfg.plan_burst)
        self.caps = Caps(cfg.sensor_additions_cap, cfg.sensor_removals_cap)
        self.initial = {k: (r.x, r.y) for k, r in state.sensors.items()
                        if r.stamp.node == INIT and r.present}
        self._planned: tuple[int, dict[str, tuple[float, float]]] | None = None
        self.ops_seen: dict[str, None] = {}  # insertion-ordered: the oldest is forgotten first
        # where our UAVs may report new sensors: the field we started from, and a margin
        self.area = Area.around(((r.x, r.y) for r in state.sensors.values() if r.present),
                                cfg.area_margin, cfg.area_margin_min_m)
        self.last_status_at = float("-inf")
        self.greeted_at = float("-inf")  # the last status sent for newly appeared peers
        self.row_put_at = float("-inf")  # the last re-put of our own row (_new_life)
        self._resolved_key: Any = None  # the inputs the held plans were last decided on

    # ---- derived view ------------------------------------------------------------------

    def state_digest(self) -> str:
        """The digest of our sensor registry (cached until it changes).

        UAV rows are each written and sent by their owner only (agent/admission.py), so two
        agents may hold different UAV rows for a while: the digest that drives anti-entropy
        covers the sensors, which every agent must agree on to plan alike.
        """
        if self._digest is None:
            self._digest = state_digest(FleetState.trusted(self.state.sensors, EMPTY_ROWS))
        return self._digest

    def plan_key(self) -> ev.PlanKey | None:
        """(epoch, digest) of the adopted plan, None before the first."""
        return self.adopted.key if self.adopted is not None else None

    def live_uavs(self, now_s: float) -> tuple[str, ...]:
        """Live UAVs as this node sees them now (agent/membership.py)."""
        return self.members.live(self.state.uavs, self.leaving, now_s)

    def sensors(self) -> dict[str, tuple[float, float]]:
        """The sensors a plan must cover: the present ones, each writer's changes up to its
        caps (agent/admission.py), alike in every agent that holds this view."""
        if self._planned is None or self._planned[0] != self._version:
            view, over = planned(self.state, self.initial, self.caps)
            self.counters["writers_over_caps"] = len(over)
            self._planned = (self._version, view)
        return self._planned[1]

    def pending(self) -> Exceptions:
        """How the adopted plan differs from the view (empty: nothing to do)."""
        # cached: most events (heartbeats) change neither the state, the view nor the plan
        key = (self._version, self.view, self.plan_key())
        if self._pending is None or self._pending[0] != key:
            self._pending = (key, exceptions(self.adopted, self.sensors(), self.view))
        return self._pending[1]

    def status_view(self) -> ev.StatusView:
        """What our next heartbeat says (the runtime adds position, fuel and counters)."""
        return ev.StatusView(self.servicing.state(self.leaving), self.plan_key(),
                             self.state_digest(), self.view)

    # ---- the one entry point -----------------------------------------------------------

    def handle(self, event: ev.Event, now_s: float, check: bool = True) -> Effects:
        """Apply one event at local time `now_s`; return what the runtime must do.

        `check` False leaves out the check of the view against the plan (replan, refine,
        resolve held plans), for a runtime that applies a batch of events and then calls
        `check` once: the check is level-triggered, so the effects are the same, and a
        flood of small changes costs one pass over the view instead of one per item."""
        out = self._on(event, now_s)
        return out + self._check(now_s) if check else out

    def check(self, now_s: float) -> Effects:
        """The check `handle(..., check=False)` left out."""
        return self._check(now_s)

    def _on(self, e: ev.Event, now: float) -> Effects:
        match e:
            case ev.Started():
                return self._started(now)
            case ev.UavAlive(uav):
                if self.members.token_appeared(uav, now):
                    return [ev.Record("uav_alive", {"peer": uav}), ev.Log(f"{uav} alive"),
                            *self._greet(now)]
                return []
            case ev.UavLost(uav):
                if self.members.token_vanished(uav):
                    return [ev.Record("uav_lost", {"peer": uav}), ev.Log(f"{uav} lost")]
                return []
            case ev.StatusReceived():
                return self._status(e, now)
            case ev.PlanReceived(plan, source):
                return self._plan_received(plan, source, now)
            case ev.StateReceived():
                return self._state_received(e, now)
            case ev.TimerFired(name):
                return self._timer(name, now)
            case ev.PlanComputed():
                return self._computed(e, now)
            case ev.VehicleStepped(position, fuel, arrived, unhealthy):
                out, low = self.servicing.stepped(position, fuel, arrived)
                if unhealthy is not None:  # health is membership (issue #26)
                    return self._leave(now, f"vehicle {unhealthy}")
                return out + (self._leave(now, "low fuel") if low else [])
            case ev.FieldReplied(sensor, readings):
                return self.servicing.replied(sensor, readings)
            case ev.FieldSilent(sensor):
                rec = self.state.sensors.get(sensor)
                # we report lost only a sensor of our own path (peers take no other from us)
                ours = self.adopted is not None and self.adopted.assignment().get(sensor) == self.me
                if self.servicing.silent_visit(sensor) and ours and rec is not None \
                        and rec.present:
                    return self._write_sensor(replace(rec, present=False), now, "sensor_lost")
                return []
            case ev.DataAcked(sensor, upto):
                self.servicing.acked(sensor, upto)
                return []
            case ev.BeaconReceived(sensor, x, y):
                rec = self.state.sensors.get(sensor)
                if rec is not None and rec.present:
                    return []
                if self.area is not None and not self.area.holds(x, y):
                    return self._count("beacons_far")
                new = SensorRecord(sensor, x, y, True, self.clock, self.me)
                return self._write_sensor(new, now, "sensor_new")
            case ev.OpsReceived():
                return self._ops(e, now)
            case ev.Withdraw(reason):
                return self._leave(now, reason)
            case ev.PlanQueried(handle):
                return [ev.ReplyPlan(handle, self.adopted)]
            case ev.StateQueried(handle, vv):
                # our sensor rows (all, or those newer than the asker's vector) and our own
                # UAV row: nobody takes a UAV's row from anyone but that UAV
                mine = FleetState.trusted(self.state.sensors,
                                          MappingProxyType({self.me: self.state.uavs[self.me]}))
                delta = mine if vv is None else delta_since(mine, vv)
                return [ev.ReplyState(handle, delta,
                                      len(delta.sensors) == len(self.state.sensors),
                                      self.state_digest())]
            case _:
                assert_never(e)

    # ---- membership and replication ----------------------------------------------------

    def _started(self, now: float) -> Effects:
        self.started_at = self.changed_at = self.last_status_at = now
        return [
            ev.QueryPlans("*"),
            ev.QueryState("*", None),  # a joiner asks for the full state at once
            ev.PublishGossip(FleetState({}, {self.me: self.state.uavs[self.me]})),
            ev.PublishStatus(),
            ev.SetTimer(STATUS, now + self.cfg.status_interval_s),
            ev.Record("start", {"incarnation": self.incarnation}),
        ]

    def _status(self, e: ev.StatusReceived, now: float) -> Effects:
        new_life = e.uav != self.me and e.incarnation > self.members.lives.get(e.uav, 0)
        if e.uav == self.me or not self.members.heard(e.uav, e.incarnation,
                                                      e.state == "leaving", now):
            return []
        if e.plan is not None:
            self.peer_epochs[e.uav] = e.plan[0]
        out: Effects = self._new_life(now) if new_life and self.witnesses else []
        mine = self.plan_key()
        if e.plan is not None and (mine is None or e.plan > mine) and self._pull(e.plan, now):
            pull = self._query(ev.QueryPlans(e.uav), now)
            if pull:
                self._pulled(e.plan, now)
            out += pull
        if e.state_digest != self.state_digest():
            # a delta by version vector; _state_received asks for the full state if that
            # delta did not bring us level (docs/PROTOCOL.md 7)
            out += self._query(ev.QueryState(e.uav, version_vector(self.state)), now)
        return out

    def _state_received(self, e: ev.StateReceived, now: float) -> Effects:
        now_ms = max(0, int(now * 1000))
        # rows stamped far in the future would beat every honest write (PROTOCOL.md 5), a
        # UAV row is taken from its owner only, a UAV's sensor only in the field's area
        got = admit(self.state, e.state, e.source, now_ms, self.area)
        if got.refused:
            self.counters["rows_refused"] = self.counters.get("rows_refused", 0) + got.refused
        delta = got.delta
        merged = merge(self.state, delta)
        if merged != self.state:
            for u, rec in delta.uavs.items():
                # a newly learnt departure counts from now: only later evidence (a new token
                # or heartbeat, a new incarnation) brings that UAV back
                if rec.status != "active" and merged.uavs[u] == rec \
                        and self.state.uavs.get(u) != rec:
                    self.members.departed(u, now)
            self._set_state(merged)
        latest = latest_stamp(delta)
        if latest is not None and latest > self.clock:
            self.clock = observe(self.clock, latest, now_ms)
        if e.digest is not None and e.digest != self.state_digest():
            return self._query(ev.QueryState(e.source, None), now, "state_full")
        return []

    def _timer(self, name: str, now: float) -> Effects:
        if name == STATUS:
            if self.leaving:
                return []
            self.last_status_at = now
            return [ev.PublishStatus(),
                    ev.SetTimer(STATUS, now + self.cfg.status_period_s(len(self.view)))]
        if name == STATUS_SOON:
            self.last_status_at = now
            return [ev.PublishStatus()]
        if name == GREET:
            self.last_status_at = self.greeted_at = now
            return [ev.PublishStatus()]
        if name == OWN_ROW and self.witnesses:
            self.row_put_at = now
            return [self._own_row()]
        if name == REPLAN and self.replan_at is not None and now >= self.replan_at - 1e-6:
            self.replan_at = None
            return self._replan(now)
        if name == REFINE and self.refine_at is not None and now >= self.refine_at - 1e-6:
            self.refine_at = None
            return self._refine(now)
        return []

    def _ops(self, e: ev.OpsReceived, now: float) -> Effects:
        age_s = abs(now - e.time_ms / 1000.0)
        if e.op in self.ops_seen or age_s > self.cfg.ops_max_age_s:
            n = self.counters["ops_refused"] = self.counters.get("ops_refused", 0) + 1
            why = "repeated" if e.op in self.ops_seen else f"{age_s:.0f} s from our clock"
            return [ev.Record("ops_refused", {"op": e.op, "why": why})] if n <= 100 else []
        self.ops_seen[e.op] = None
        while len(self.ops_seen) > MAX_OPS_SEEN:
            del self.ops_seen[next(iter(self.ops_seen))]
        out: Effects = []
        if e.add or e.remove:
            # every agent writes the same rows for one command: writer "ops", its own time
            stamp = Hlc(e.time_ms, 0, OPS)
            recs = ops_records(self.state, e.add, e.remove, stamp)
            if stamp > self.clock:
                self.clock = observe(self.clock, stamp, max(0, int(now * 1000)))
            self._set_state(apply_all(self.state, recs))
            out += [ev.PublishGossip(FleetState({r.id: r for r in recs}, {})),
                    ev.Record("ops", {"add": [a[0] for a in e.add], "remove": list(e.remove)}),
                    ev.Log(f"ops: add {len(e.add)}, remove {len(e.remove)}")]
            out += [ev.Record("ops_add", {"sensor": a[0]}) for a in e.add]
        if self.me in e.home:
            out += self._leave(now, "sent home")
        return out

    def _set_state(self, state: FleetState) -> None:
        self.state = state
        self._digest = None
        self._version += 1

    def _write_sensor(self, rec: SensorRecord, now: float, kind: str) -> Effects:
        """A local write: stamp it with a fresh clock, join it, gossip it."""
        self.clock = tick(self.clock, max(0, int(now * 1000)))
        rec = replace(rec, stamp=self.clock)
        self._set_state(apply(self.state, rec))
        return [ev.PublishGossip(FleetState({rec.id: rec}, {})),
                ev.Record(kind, {"sensor": rec.id, "present": rec.present}),
                ev.Log(f"{kind} {rec.id}")]

    def _leave(self, now: float, reason: str) -> Effects:
        if self.leaving:
            return []
        self.leaving = True
        own = self.state.uavs[self.me]
        rec = replace(own, status="leaving", seq=own.seq + 1, time_ms=max(0, int(now * 1000)))
        self._set_state(apply(self.state, rec))
        self.last_status_at = now
        return [ev.PublishGossip(FleetState({}, {self.me: rec})),
                *self.servicing.follow((), ()), ev.PublishStatus(),
                ev.Record("leave", {"reason": reason}), ev.Log(f"leaving: {reason}"),
                ev.Leave(reason)]

    def _pull(self, key: ev.PlanKey, now: float) -> bool:
        """Whether a peer's status announcing plan `key` (newer than ours) is worth a query:
        a key above every one we asked for in this anti-entropy interval always is; else at
        most PLAN_PULLS queries an interval. Without it a lagging agent fetched the same plan
        from every peer that announced it (62,079 plan queries for 157 plans, 100 agents,
        benchmarks/RESULTS.md Sites); with it a liar announcing huge keys takes one query of
        an interval, not the honest peers' turns."""
        _, top, count = self._pull_window(now)
        return top is None or key > top or count < PLAN_PULLS

    def _pulled(self, key: ev.PlanKey, now: float) -> None:
        window, top, count = self._pull_window(now)
        self._pulls = (window, key if top is None or key > top else top, count + 1)

    def _pull_window(self, now: float) -> tuple[float, ev.PlanKey | None, int]:
        """This interval's (start, highest key asked for, queries sent); a fresh one once
        the last is anti_entropy_interval_s old."""
        if now - self._pulls[0] >= self.cfg.anti_entropy_interval_s:
            return (now, None, 0)
        return self._pulls

    def _query(self, q: ev.QueryPlans | ev.QueryState, now: float,
               kind: str | None = None) -> Effects:
        # at most one query of a kind to a peer per interval: digests can differ for a while
        tag = (kind or type(q).__name__, q.target)
        last = self.last_query.get(tag)
        if last is not None and now - last < self.cfg.anti_entropy_interval_s:
            return []
        self.last_query[tag] = now
        return [q]

    # ---- plans -------------------------------------------------------------------------

    def _plan_received(self, plan: PlanRecord, source: str, now: float) -> Effects:
        mine = self.plan_key()
        if mine is not None and plan.key <= mine:
            return []
        if plan.digest in self.candidates:
            return []
        if self.penalty.get(source, float("-inf")) > now:
            return self._count("plans_ignored")
        if not self.plan_budget.take(source, now):
            return self._count("plans_flood")
        if not epoch_admissible(self.adopted, plan, self._anchor()):
            # an epoch far above ours would use up the epoch space (PROTOCOL.md 6)
            return self._refused(plan, source, "epoch jump", now)
        self.candidates[plan.digest] = (plan, source, now)
        if len(self.candidates) > MAX_CANDIDATES:
            lowest = min(self.candidates, key=lambda d: self.candidates[d][0].key)
            del self.candidates[lowest]
        return self._resolve(now)

    def _anchor(self) -> int:
        """Without a plan of our own, the lowest epoch our live peers report adopting."""
        epochs = [self.peer_epochs[u] for u in self.view if u in self.peer_epochs]
        return min(epochs, default=0)

    def _count(self, name: str) -> Effects:
        self.counters[name] = self.counters.get(name, 0) + 1
        return []

    def _refused(self, plan: PlanRecord, source: str, why: str, now: float,
                 blame: bool = False, ratio: float | None = None) -> Effects:
        n = self.counters["refused"] = self.counters.get("refused", 0) + 1
        if blame:  # provably not what it claims: no honest peer holds it
            self.penalty[source] = now + self.cfg.penalty_s
        elif why == "cost bound":  # an honest peer may hold it: ours must go out above it
            self.outbid = max(self.outbid, plan.epoch)
        if n > 10 and n % 100:  # a record for the first few, then one per hundred
            return []
        fields: dict[str, Any] = {"from": source, "epoch": plan.epoch, "digest": plan.digest,
                                  "why": why, "refused": n, "ignored_s": self.cfg.penalty_s
                                  if blame else 0.0}
        if ratio is not None:
            fields["cost_ratio"] = round(ratio, 6)
        return [ev.Record("plan_refused", fields), ev.Log(f"refused a plan of {source}: {why}")]

    def _reference(self) -> PlanRecord | None:
        """The plan we would hold for our view now: the adopted one when nothing changed,
        else our planner's answer for these inputs (None: not computed yet)."""
        if self.adopted is not None and not self.pending():
            return self.adopted
        if self.own is not None and self._current(self._own_key, self.own_job):
            return self.own
        return None

    def _resolve(self, now: float) -> Effects:
        """Decide on the plans held: adopt the highest one we could have computed ourselves,
        refuse the ones that we provably could not, let the others wait for our view."""
        out: Effects = []
        for digest in sorted(self.candidates, key=lambda d: self.candidates[d][0].key,
                             reverse=True):
            plan, source, at = self.candidates[digest]
            mine = self.plan_key()
            if (mine is not None and plan.key <= mine) or now - at > self.cfg.candidate_ttl_s:
                del self.candidates[digest]
                continue
            if mismatch(plan, self.sensors(), self.view, self.cfg.exponent) is not None:
                continue  # maybe an honest peer a moment ahead of us: wait for our view
            reference = self._reference()
            if reference is None:
                return out + self._compute(now)  # then decide, once our own answer is in
            del self.candidates[digest]
            verdict = judge(plan, reference, self.adopted, self.limits)
            if verdict.adopt:
                return out + self._adopt(plan, now, f"from {source} ({verdict.rule})",
                                         refinement=verdict.rule == "refinement")
            out += self._refused(plan, source, verdict.rule, now, verdict.blame, verdict.ratio)
        return out

    def _adopt(self, plan: PlanRecord, now: float, why: str,
               refinement: bool = False) -> Effects:
        previous = self.plan_key()
        self.adopted = plan
        self.changed_at = now
        self.counters["adopted"] += 1
        self.outbid, self.publish_own = -1, False
        self.refined = self.refined + 1 if refinement else 0
        self.refine_done = False
        for d in [d for d, c in self.candidates.items() if c[0].key <= plan.key]:
            del self.candidates[d]
        self.members.planned(plan.uavs(), now)
        mine = next((p.sensors for p in plan.paths if p.uav == self.me), ())
        known = [s for s in mine if s in self.state.sensors]
        coords = [(self.state.sensors[s].x, self.state.sensors[s].y) for s in known]
        fly = [] if self.leaving else self.servicing.follow(known, coords)
        return [ev.Adopt(plan, previous), *fly, *self._status_soon(now),
                ev.Record("adopt", {"epoch": plan.epoch, "digest": plan.digest,
                                    "previous": list(previous) if previous else None,
                                    "covers": sum(len(p.sensors) for p in plan.paths),
                                    "uavs": list(plan.uavs()), "why": why}),
                ev.Log(f"adopted epoch {plan.epoch} {plan.digest[:8]} {why}")]

    def _rank(self) -> int:
        return self.view.index(self.me) if self.me in self.view else len(self.view)

    def _check(self, now: float) -> Effects:
        """Re-derive the view; arm, move or cancel the replan timer."""
        view = self.live_uavs(now)
        if view != self.view:
            self.view = view
            self.changed_at = now
            self.members.status_timeout_s = self.cfg.status_timeout_for(len(view))
        out: Effects = []
        job = self.job
        if job is not None and job.refine is not None and not self._current(self._job_key, job):
            # a change (or a peer's plan) makes the refinement moot: stop its search now
            # rather than hold a core for seconds while the fleet handles the change
            self.job = None
            out.append(ev.StopRefinement(job.ticket))
        if self.started_at is None or self.leaving:
            return out
        if self.candidates and self._resolved_key != self._inputs_key():
            self._resolved_key = self._inputs_key()  # the view moved: a held plan may fit now
            out += self._resolve(now)
        if not self._needs_plan():
            self.replan_at = None
            return out + self._arm_refine()
        self.refine_at = None
        if self._waiting():
            return out  # its answer is on the way
        wait = self.cfg.initial_settle_s if self.adopted is None else self.cfg.settle_s
        start = max(self.changed_at, self.started_at) if self.adopted is None else self.changed_at
        at = max(start + wait + self._rank() * self.cfg.rank_delay_s, self.retry_at)
        if self.replan_at is not None and abs(self.replan_at - at) < 1e-9:
            return out
        self.replan_at = at
        return [*out, ev.SetTimer(REPLAN, at)]

    def _waiting(self) -> bool:
        """Whether a replan (not a refinement) for the current inputs is on the worker."""
        return self.job is not None and self.job.refine is None \
            and self._job_key == self._inputs_key()

    def _arm_refine(self) -> Effects:
        """Refine the plan held once the view has been quiet: the UAV last in the sorted
        live ids does (the first plans after a change), at most refine_max_epochs times."""
        if (self.adopted is None or self.refine_done or self.job is not None
                or self.refined >= self.cfg.refine_max_epochs or not self.view
                or self.view[-1] != self.me):
            self.refine_at = None
            return []
        at = self.changed_at + self.cfg.refine_quiet_s
        if self.refine_at is not None and abs(self.refine_at - at) < 1e-9:
            return []
        self.refine_at = at
        return [ev.SetTimer(REFINE, at)]

    def _refine(self, now: float) -> Effects:
        if self._needs_plan() or self.adopted is None or self.job is not None:
            return []
        self._tickets += 1
        sensors = self.sensors()
        self.job = ev.Job(self._tickets, self.adopted, sensors, self.view,
                          refine=self.limits.max_moved(len(sensors)))
        self._job_key = self._inputs_key()
        return [ev.Compute(self.job)]

    def _refined(self, job: ev.Job, plan: PlanRecord, now: float) -> Effects:
        """Our refinement is in: publish it as the next epoch if it is worth one."""
        held = self.adopted
        if held is None or not self._current(self._job_key, job):
            return [ev.Record("plan_stale", {"epoch": plan.epoch, "refine": True})]
        ratio = cost(plan) / cost(held) if cost(held) > 0 else 1.0
        if plan is held or ratio > 1.0 - self.limits.min_gain:
            self.refine_done = True
            return [ev.Record("refine_none", {"epoch": held.epoch,
                                              "cost_ratio": round(ratio, 6)})]
        moved_n = moved(held, plan)
        self.counters["refinements"] = self.counters.get("refinements", 0) + 1
        note = ev.Record("refine", {"epoch": plan.epoch, "digest": plan.digest,
                                    "moved": moved_n, "cost_ratio": round(ratio, 6)})
        return [note, *self._adopt(plan, now, "own refinement", refinement=True),
                ev.PublishPlan(plan)]

    def _inputs_key(self) -> tuple[int, tuple[str, ...], ev.PlanKey | None]:
        # cheap: any state change moves it (a UAV row too); _current then compares exactly
        return (self._version, self.view, self.plan_key())

    def _current(self, key: Any, job: ev.Job | None) -> bool:
        """Whether `job` (made when the inputs key was `key`) was made from what we hold now."""
        if job is None:
            return False
        if key == self._inputs_key():
            return True
        parent = job.parent.key if job.parent is not None else None
        return parent == self.plan_key() and job.uavs == self.view \
            and job.sensors == self.sensors()

    def _compute(self, now: float) -> Effects:
        """Ask the worker for our own plan of the current inputs (once per inputs; it
        supersedes a refinement, which only ever improves what we hold)."""
        if self._waiting():
            return []  # the same job is already on the worker
        if self.adopted is not None and self.adopted.epoch + 1 >= MAX_EPOCH:
            self.retry_at = now + 1.0
            return [ev.Record("plan_error", {"error": "epoch space used up"})]
        self._tickets += 1
        self.job = ev.Job(self._tickets, self.adopted, self.sensors(), self.view)
        self._job_key = self._inputs_key()
        return [ev.Compute(self.job)]

    def _needs_plan(self) -> bool:
        """Our view differs from the adopted plan, or we refused a plan above ours that an
        honest peer may hold (then ours must go out above it, or the fleet stays split)."""
        held = self.adopted.epoch if self.adopted is not None else -1
        return bool(self.pending()) or self.outbid >= held

    def _replan(self, now: float) -> Effects:
        if not self._needs_plan() or not self.view:
            return []
        self.publish_own = True
        if self._reference() is not None:
            return self._publish_own(now)
        return self._compute(now)

    def _computed(self, e: ev.PlanComputed, now: float) -> Effects:
        job = self.job
        if job is None or e.ticket != job.ticket:
            return []  # superseded: a newer job was sent after it
        self.job = None
        if e.plan is not None and job.refine is not None:
            return self._refined(job, e.plan, now)
        if e.plan is None:  # a planner bug on some input must not take the UAV down
            self.counters["plan_errors"] = self.counters.get("plan_errors", 0) + 1
            self.retry_at = now + 1.0
            return [ev.Log(f"cannot plan: {e.error}"), ev.Record("plan_error", {"error": e.error})]
        if not self._current(self._job_key, job) or self.leaving:
            return [ev.Record("plan_stale", {"epoch": e.plan.epoch})]  # _check plans again
        self.own, self._own_key, self.own_job = e.plan, self._job_key, job
        out = self._resolve(now)  # a peer's plan may have waited for ours
        if self.publish_own and self._needs_plan():
            out += self._publish_own(now)
        return out

    def _publish_own(self, now: float) -> Effects:
        """Adopt our own plan and publish it, above any plan we refused meanwhile."""
        plan = self._reference()
        if plan is None:
            return []
        if plan is self.adopted:  # nothing changed here: the same paths, one epoch on
            plan = plan.with_epoch(plan.epoch + 1, plan.digest)
        above = self._peers_epoch(plan.epoch)
        if above >= plan.epoch:
            # a live peer holds a later epoch (the other side of a healed partition): ours
            # must be above it or that side refuses it and waits out its own rank delay
            plan = plan.with_epoch(above + 1, plan.parent)
        if self.outbid >= plan.epoch:
            # an honest peer may hold the refused plan: ours must win the plan order
            if self.outbid + 1 >= MAX_EPOCH:
                return [ev.Record("plan_error", {"error": "epoch space used up"})]
            plan = plan.with_epoch(self.outbid + 1, plan.parent)
        self.counters["replans"] += 1
        note = ev.Record("replan", {"epoch": plan.epoch, "digest": plan.digest,
                                    "exceptions": _exc_map(self.pending())})
        return [note, *self._adopt(plan, now, "own replan"), ev.PublishPlan(plan)]

    def _peers_epoch(self, ours: int) -> int:
        """The highest epoch a live peer's status reports holding, of those at most
        PEER_EPOCH_LEAD above `ours` (a liar reporting a huge one moves no one's epochs
        far: a plan more than MAX_EPOCH_STEP above what receivers hold is refused)."""
        return max((e for u in self.view if u != self.me and (e := self.peer_epochs.get(u))
                    is not None and e <= ours + PEER_EPOCH_LEAD), default=-1)

    def _status_soon(self, now: float) -> Effects:
        """A status now, or at most status_min_gap_s after the last one (a flood of plans
        adopted one after another costs one status per gap, not one each)."""
        if now >= self.last_status_at + self.cfg.status_min_gap_s - 1e-9:
            self.last_status_at = now
            return [ev.PublishStatus()]
        return [ev.SetTimer(STATUS_SOON, self.last_status_at + self.cfg.status_min_gap_s)]


    def _greet(self, now: float) -> Effects:
        """A status soon after a peer's token appears, so a joiner or a healed side counts us
        live without waiting out our period (seconds in a large fleet); at most one per
        status_interval_s however many tokens come (a heal brings hundreds) and however
        often a member flaps its own. Its own timer: it never postpones an adoption's."""
        due = max(now, self.last_status_at + self.cfg.status_min_gap_s,
                  self.greeted_at + self.cfg.status_interval_s)
        if due <= now + 1e-9:
            self.last_status_at = self.greeted_at = now
            return [ev.PublishStatus()]
        return [ev.SetTimer(GREET, due)]

    def _new_life(self, now: float) -> Effects:
        """Our own row, signed by us, for a peer whose life (incarnation) we hear for the
        first time: a joiner, or a restarted UAV, that never received it. Every peer keeps
        it as the witness it passes on in its state replies once we are dead (the joiner
        learns our row and keeps our layer free: agent/flight_rules.py `layers`). At most
        one per status_interval_s. A healed side's peers are lives we heard before the
        split, and they hold our row: a heal of 16 UAVs no longer re-puts 16 rows (each a
        signature check and a merge at 15 receivers). Without signatures there are no
        witnesses, and the row stays home (a heal of 48 UAVs made 1,700 such puts:
        benchmarks/RESULTS.md Sites)."""
        due = self.row_put_at + self.cfg.status_interval_s
        if now >= due - 1e-9:
            self.row_put_at = now
            return [self._own_row()]
        return [ev.SetTimer(OWN_ROW, due)]  # the same time again for each life until then

    def _own_row(self) -> ev.PublishGossip:
        return ev.PublishGossip(FleetState({}, {self.me: self.state.uavs[self.me]}))


def _exc_map(exc: Exceptions, cap: int = 50) -> dict[str, Any]:
    """The exceptions for the history: ids (the first `cap` of each) and counts."""
    out: dict[str, Any] = {}
    for name in ("uavs_left", "uavs_entered", "sensors_left", "sensors_entered"):
        ids = getattr(exc, name)
        out[name] = list(ids[:cap])
        out["n_" + name] = len(ids)
    return out
