"""A deterministic many-node simulation of the pure Node on a virtual clock (no zenoh)."""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

from agent import events as ev
from agent.config import FAST, AgentConfig
from agent.node import Node, initial_state
from agent.planning import PaperPlanner, Planner, compute
from shared_state.sync import delta_since

LATENCY_S = 0.001
DELETE_S = 0.004  # a kill -9 reaches the others as a liveliness DELETE in 3-4 ms
COMPUTE_S = 0.005  # a planner job's answer comes back this long after it was sent
NO_REFINE = FAST.with_values(refine_max_epochs=0)  # the full search is tested on its own


@dataclass
class Cluster:
    """Nodes joined by a perfect network; `down` peers are gone, `cut` pairs cannot talk."""

    sensors: dict[str, tuple[float, float]]
    cfg: AgentConfig = NO_REFINE
    planner: Planner = field(default_factory=PaperPlanner)
    now: float = 1000.0
    nodes: dict[str, Node] = field(default_factory=dict)
    queue: list[tuple[float, int, str, ev.Event]] = field(default_factory=list)
    seq: itertools.count[int] = field(default_factory=itertools.count)
    messages: int = 0
    cut: set[frozenset[str]] = field(default_factory=set)
    effects: dict[str, list[ev.Effect]] = field(default_factory=dict)

    def talk(self, a: str, b: str) -> bool:
        return a != b and frozenset((a, b)) not in self.cut

    def at(self, t: float, target: str, event: ev.Event) -> None:
        heapq.heappush(self.queue, (t, next(self.seq), target, event))

    def add(self, uav: str) -> Node:
        """A node starts: its token reaches the others, theirs reach it (history)."""
        n = Node(uav, self.cfg, initial_state(self.sensors), incarnation=int(self.now * 1000))
        self.nodes[uav] = n
        self.effects[uav] = []
        self.at(self.now, uav, ev.Started())
        for other in sorted(self.nodes):
            if self.talk(uav, other):
                self.at(self.now + LATENCY_S, other, ev.UavAlive(uav))
                self.at(self.now + LATENCY_S, uav, ev.UavAlive(other))
        return n

    def kill(self, uav: str) -> None:
        del self.nodes[uav]
        for other in sorted(self.nodes):
            if self.talk(uav, other):
                self.at(self.now + DELETE_S, other, ev.UavLost(uav))

    def partition(self, side: set[str]) -> None:
        """Cut `side` off the rest: each side sees the other's tokens vanish after a lease."""
        rest = set(self.nodes) - side
        for a in sorted(side):
            for b in sorted(rest):
                if self.talk(a, b):
                    self.cut.add(frozenset((a, b)))
                    self.at(self.now + 0.8, a, ev.UavLost(b))
                    self.at(self.now + 0.8, b, ev.UavLost(a))

    def heal(self) -> None:
        """Restore every link: tokens reappear on both sides (a lease expiry still on its
        way is void: zenoh re-declares the tokens of a link after it, never before)."""
        pairs = sorted(tuple(sorted(p)) for p in self.cut)
        healed = {frozenset(p) for p in pairs}
        self.queue = [q for q in self.queue if not (
            isinstance(q[3], ev.UavLost) and frozenset((q[2], q[3].uav)) in healed)]
        heapq.heapify(self.queue)
        self.cut.clear()
        for a, b in pairs:
            if a in self.nodes and b in self.nodes:
                self.at(self.now + LATENCY_S, a, ev.UavAlive(b))
                self.at(self.now + LATENCY_S, b, ev.UavAlive(a))

    def run(self, duration_s: float) -> None:
        end = self.now + duration_s
        while self.queue and self.queue[0][0] <= end:
            t, _, target, event = heapq.heappop(self.queue)
            self.now = max(self.now, t)
            node = self.nodes.get(target)
            if node is None:
                continue
            out = node.handle(event, self.now)
            self.effects[target].extend(out)
            for e in out:
                self._effect(target, node, e)
        self.now = end

    def _broadcast(self, src: str, event: ev.Event) -> None:
        self.messages += 1
        for other in sorted(self.nodes):
            if self.talk(src, other):
                self.at(self.now + LATENCY_S, other, event)

    def _effect(self, src: str, node: Node, e: ev.Effect) -> None:
        if isinstance(e, ev.PublishStatus):
            v = node.status_view()
            self._broadcast(src, ev.StatusReceived(src, node.incarnation, v.state, v.plan,
                                                   v.state_digest))
        elif isinstance(e, ev.PublishPlan):
            self._broadcast(src, ev.PlanReceived(e.plan, src))
        elif isinstance(e, ev.PublishGossip):
            self._broadcast(src, ev.StateReceived(e.delta, src))
        elif isinstance(e, ev.SetTimer):
            self.at(e.at_s, src, ev.TimerFired(e.name))
        elif isinstance(e, ev.Compute):
            self.at(self.now + COMPUTE_S, src, compute(self.planner, e.job))
        elif isinstance(e, ev.QueryPlans | ev.QueryState):
            self.messages += 1
            targets = sorted(self.nodes) if e.target == "*" else [e.target]
            for t in targets:
                peer = self.nodes.get(t)
                if peer is None or not self.talk(src, t):
                    continue
                if isinstance(e, ev.QueryPlans) and peer.adopted is not None:
                    self.at(self.now + 2 * LATENCY_S, src, ev.PlanReceived(peer.adopted, t))
                elif isinstance(e, ev.QueryState):
                    delta = peer.state if e.vv is None else delta_since(peer.state, e.vv)
                    self.at(self.now + 2 * LATENCY_S, src,
                            ev.StateReceived(delta, t, peer.state_digest()))
        elif isinstance(e, ev.Leave):
            self.kill(src)

    def ops(self, target: str, **what: object) -> None:
        """An operator command to `target` now (a fresh op id, our clock as its time)."""
        op = f"op-{next(self.seq)}"
        self.at(self.now, target, ev.OpsReceived(op, int(self.now * 1000), **what))  # type: ignore[arg-type]

    def plan_keys(self) -> set[tuple[int, str] | None]:
        return {n.plan_key() for n in self.nodes.values()}
