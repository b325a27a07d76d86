"""The runtime loop over the in-memory transport: decoding, effects, flying, history, stop."""

from __future__ import annotations

import io
import json
import threading

from agent import events as ev
from agent.config import FAST
from agent.node import Node, initial_state
from agent.planning import PaperPlanner
from agent.runtime import Runtime
from agent.transport import MemoryNetwork, SampleIn
from agent.vehicle import SimVehicle
from shared_state import wire
from shared_state.links import OpsCommand
from shared_state.messages import PlanMsg, Status, view_digest
from shared_state.plan import PlanRecord
from tests.conftest import now_ms, wait_until

SQUARE = {"a": (0.0, 0.0), "b": (200.0, 0.0), "c": (200.0, 200.0), "d": (0.0, 200.0)}


def start(net: MemoryNetwork, uav: str, service: bool = False) -> tuple[Runtime, threading.Thread,
                                                                        io.StringIO]:
    hist = io.StringIO()
    node = Node(uav, FAST, initial_state(SQUARE), incarnation=1, service=service)
    rt = Runtime(node, "mem", FAST, SimVehicle(FAST.speed_mps, FAST.time_scale, FAST.fuel_s),
                 PaperPlanner(), hist)
    transport = net.connect(uav, rt.enqueue)
    t = threading.Thread(target=rt.run, args=(transport,), daemon=True)
    t.start()
    return rt, t, hist


def stop(rt: Runtime, t: threading.Thread) -> None:
    rt.stop.set()
    rt.enqueue(None)
    t.join(5)
    assert not t.is_alive()


def test_two_runtimes_agree_and_fly_their_paths() -> None:
    net = MemoryNetwork()
    seen: list[bytes] = []
    spy = net.connect("spy", lambda item: seen.append(getattr(item, "payload", b"")))
    spy.subscribe("uavfleet/mem/status/*")
    (r0, t0, h0), (r1, t1, _h1) = start(net, "uav-0"), start(net, "uav-1")
    try:
        wait_until(lambda: r0.node.plan_key() is not None
                   and r0.node.plan_key() == r1.node.plan_key(), 10.0, "one plan")
        # a path of two or more sensors is flown in a loop: the follower moves on
        busy = [r for r in (r0, r1) if len(r.node.servicing.follower.sensors) >= 2]
        assert busy
        start_index = busy[0].node.servicing.follower.index
        wait_until(lambda: busy[0].node.servicing.follower.index != start_index, 10.0,
                   "the UAV moves on")
        statuses = [wire.decode(p, Status) for p in seen if p]
        assert {s.uav for s in statuses} == {"uav-0", "uav-1"}
    finally:
        stop(r0, t0)
        stop(r1, t1)
    kinds = [json.loads(line)["kind"] for line in h0.getvalue().splitlines()]
    assert kinds[0] == "start" and "adopt" in kinds


def test_bad_and_spoofed_payloads_are_counted_and_dropped() -> None:
    net = MemoryNetwork()
    rt, t, _ = start(net, "uav-0")
    evil = net.connect("evil", lambda item: None)
    try:
        wait_until(lambda: rt.node.plan_key() is not None, 10.0, "a plan")
        key = rt.node.plan_key()
        assert rt.node.adopted is not None
        evil.put("uavfleet/mem/plan/uav-7", b"\x00garbage")
        evil.put("uavfleet/mem/status/uav-7", b"")
        # a valid plan claiming another proposer than its key: spoofing
        newer = rt.node.adopted.with_epoch(99, rt.node.adopted.digest)
        evil.put("uavfleet/mem/plan/uav-7", wire.encode(PlanMsg("uav-0", newer)))
        wait_until(lambda: rt.counters.bad >= 3, 5.0, "three bad payloads counted")
        assert rt.node.plan_key() == key
    finally:
        stop(rt, t)


def _status(uav: str, digest: str) -> bytes:
    return wire.encode(Status(uav, 1, 1, 1, 0.0, 0.0, 1.0, "active", None, digest, 0, 1,
                              view_digest((uav,))))


def test_heartbeats_wait_for_the_next_wake_up_other_items_wake_the_loop() -> None:
    node = Node("uav-0", FAST, initial_state(SQUARE), incarnation=1)
    rt = Runtime(node, "mem", FAST, SimVehicle(), PaperPlanner())
    rt.enqueue(SampleIn("uavfleet/mem/status/uav-9", _status("uav-9", node.state_digest())))
    assert len(rt.heartbeats) == 1 and rt.inbox.empty()  # queued, nobody woken
    rt.enqueue(SampleIn("uavfleet/mem/plan/uav-9", b"x"))
    rt.enqueue(SampleIn("uavfleet/mem/statusx/uav-9", b"x"))  # not a heartbeat key
    assert len(rt.heartbeats) == 1 and rt.inbox.qsize() == 2


def test_a_queued_heartbeat_is_handled_and_the_heap_trimmed_after_a_plan() -> None:
    net = MemoryNetwork()
    trims: list[float] = []
    hist = io.StringIO()
    node = Node("uav-0", FAST, initial_state(SQUARE), incarnation=1)
    rt = Runtime(node, "mem", FAST, SimVehicle(FAST.speed_mps, FAST.time_scale, FAST.fuel_s),
                 PaperPlanner(), hist)
    rt.trim = lambda: trims.append(rt.clock())
    t = threading.Thread(target=rt.run, args=(net.connect("uav-0", rt.enqueue),), daemon=True)
    t.start()
    peer = net.connect("uav-9", lambda item: None)
    try:
        wait_until(lambda: rt.node.plan_key() is not None, 10.0, "a plan")
        adopted_at = rt.clock()
        peer.put("uavfleet/mem/status/uav-9", _status("uav-9", rt.node.state_digest()))
        # handled at the loop's next wake-up (a step, 0.25 s at most), without a wake of its own
        wait_until(lambda: "uav-9" in rt.node.members.evidence, 5.0, "the heartbeat handled")
        wait_until(lambda: bool(trims), 5.0, "malloc_trim after adopting")
        assert trims[-1] >= adopted_at - 0.5
    finally:
        stop(rt, t)


def test_a_blocked_loop_keeps_its_heartbeat_and_an_item_that_raises_is_dropped() -> None:
    net = MemoryNetwork()
    seen: list[Status] = []
    spy = net.connect("spy", lambda item: seen.append(wire.decode(item.payload, Status))
                      if isinstance(item, SampleIn) else None)
    spy.subscribe("uavfleet/mem/status/*")
    rt, t, _ = start(net, "uav-0")
    release = threading.Event()
    real = rt.node.handle

    def handle(event: ev.Event, now: float, check: bool = True) -> list[ev.Effect]:
        if isinstance(event, ev.OpsReceived) and event.remove == ("stall",):
            release.wait(30.0)  # a planner run that takes long: the loop is stuck here
        if isinstance(event, ev.OpsReceived) and event.remove == ("boom",):
            raise RuntimeError("a bug on some input")
        return real(event, now, check)

    rt.node.handle = handle  # type: ignore[method-assign,assignment]
    try:
        wait_until(lambda: rt.node.plan_key() is not None, 10.0, "a plan")
        evil = net.connect("evil", lambda item: None)
        evil.put("uavfleet/mem/ops/x", wire.encode(OpsCommand("o1", "remove_sensors", ids=("boom",),
                                                               time_ms=now_ms())))
        wait_until(lambda: rt.counters.errors >= 1, 5.0, "the failing event counted")
        n = len(seen)
        evil.put("uavfleet/mem/ops/x", wire.encode(OpsCommand("o2", "remove_sensors", ids=("stall",),
                                                               time_ms=now_ms())))
        # the loop is blocked, so only the watchdog can send: three more beats, seq increasing
        wait_until(lambda: rt.heartbeat.watchdog_beats >= 3 and len(seen) >= n + 3, 10.0,
                   "statuses from the watchdog while the loop is blocked")
        seqs = [s.seq for s in seen]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        release.set()
        wait_until(lambda: "stall" in rt.node.state.sensors, 5.0, "the blocked event finished")
    finally:
        release.set()
        stop(rt, t)


def test_an_effect_that_raises_does_not_cost_the_ones_after_it() -> None:
    class BrokenHistory(io.StringIO):
        def write(self, s: str) -> int:
            raise OSError(28, "No space left on device")

    net = MemoryNetwork()
    node = Node("uav-0", FAST, initial_state(SQUARE), incarnation=1)
    rt = Runtime(node, "mem", FAST, SimVehicle(FAST.speed_mps, FAST.time_scale, FAST.fuel_s),
                 PaperPlanner(), BrokenHistory())
    t = threading.Thread(target=rt.run, args=(net.connect("uav-0", rt.enqueue),), daemon=True)
    t.start()
    try:
        # every Record effect fails; the plan, its status and the timers still happen
        wait_until(lambda: rt.node.plan_key() is not None
                   and rt.node.servicing.follower.current() is not None, 10.0, "a plan adopted and flown despite the failing history")
        assert rt.counters.errors >= 1
    finally:
        stop(rt, t)


def test_a_refinement_on_the_worker_gives_way_to_a_newer_job() -> None:
    from agent.events import Job, PlanComputed
    from agent.planning import STOPPED
    from agent.worker import PlanWorker

    started = threading.Event()

    class SlowRefiner(PaperPlanner):
        def refine(self, previous: PlanRecord, sensors: object, uavs: object,
                   max_moved: int, stop: object = None) -> PlanRecord:
            started.set()
            assert callable(stop)
            while not stop():  # a long search, asked between its rounds
                threading.Event().wait(0.001)
            from planner.perturb import Stopped

            raise Stopped

    answers: list[PlanComputed] = []
    worker = PlanWorker(SlowRefiner(), answers.append)
    worker.start()
    try:
        base = PaperPlanner().first(SQUARE, ["uav-0"])
        worker.submit(Job(1, base, SQUARE, ("uav-0",), refine=2))
        wait_until(started.is_set, 5.0, "the refinement running")
        worker.submit(Job(2, base, SQUARE, ("uav-0", "uav-1")))  # a change: uav-1 entered
        wait_until(lambda: len(answers) == 2, 5.0, "both answers")
        first, second = sorted(answers, key=lambda a: a.ticket)  # two threads: any order
        assert first.ticket == 1 and first.error == STOPPED
        assert second.ticket == 2 and second.plan is not None
        # the node stops a refinement whose inputs are gone (agent.events.StopRefinement)
        started.clear()
        worker.submit(Job(3, base, SQUARE, ("uav-0",), refine=2))
        wait_until(started.is_set, 5.0, "the second refinement running")
        worker.stop_refinement(3)
        wait_until(lambda: len(answers) == 3, 5.0, "the stopped refinement's answer")
        assert answers[2].ticket == 3 and answers[2].error == STOPPED
        # the refinement runs below everything else on the host, the fast jobs do not
        import os

        from agent.worker import REFINE_NICE

        tids = {t.name: t.native_id or 0 for t in threading.enumerate()
                if t.name in ("planner", "refiner")}
        assert os.getpriority(os.PRIO_PROCESS, tids["refiner"]) == REFINE_NICE
        assert os.getpriority(os.PRIO_PROCESS, tids["planner"]) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        worker.stop()


def test_a_full_state_reply_passes_on_the_rows_of_uavs_no_longer_live_within_bounds() -> None:
    from shared_state.messages import StateReply
    from shared_state.model import FleetState, UavRecord

    node = Node("uav-0", FAST, initial_state(SQUARE), incarnation=1)
    rt = Runtime(node, "mem", FAST, SimVehicle(FAST.speed_mps, FAST.time_scale, FAST.fuel_s),
                 PaperPlanner(), io.StringIO())
    for u in ("uav-1", "uav-2"):  # rows heard from their owners; no token: not live
        node.handle(ev.StateReceived(FleetState({}, {u: UavRecord(u, "active", 0.0, 0.0, 1.0,
                                                                  5, 1)}), u), 1.0)
    rt._keep_witness("uav-1", b"p1")
    rt._keep_witness("uav-2", b"x" * (StateReply.MAX_PROOF_BYTES + 1))  # never passed on
    rt._keep_witness("uav-0", b"mine")  # our own row is in the reply itself
    rt._keep_witness("uav-9", b"p9")  # a UAV we hold no row of
    assert rt._witnesses_for(2.0) == (("uav-1", b"p1"),)
    StateReply("uav-0", FleetState(), True, node.state_digest(), rt._witnesses_for(2.0))
