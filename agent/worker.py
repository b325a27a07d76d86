"""The planner's worker threads: jobs off the agent's loop, answers back into its queue."""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable

from agent.events import Job, PlanComputed
from agent.planning import Planner, compute

log = logging.getLogger(__name__)

# A refinement is background work: at this niceness (Linux: per thread) any other agent on
# the same host, and this agent's own fast jobs, run before it. 16 agents on 2 cores: a kill
# -9 during a refinement took 250 ms to one covering plan at nice 0 (the target is 150 ms).
REFINE_NICE = 10


class _Lane:
    """One thread and a one-job slot: a newer job replaces a queued one."""

    def __init__(self, name: str, run: Callable[[Job, threading.Event], None],
                 nice: int = 0) -> None:
        self.cv = threading.Condition()
        self.next: Job | None = None
        self.running: Job | None = None
        self.stop_running = threading.Event()
        self.closed = False
        self._run, self._nice = run, nice
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def put(self, job: Job) -> None:
        with self.cv:
            self.next = job
            self.cv.notify()

    def cancel(self, ticket: int | None = None) -> None:
        """Drop the queued job and stop the running one (only `ticket`, if given)."""
        with self.cv:
            if self.next is not None and ticket in (None, self.next.ticket):
                self.next = None
            if self.running is not None and ticket in (None, self.running.ticket):
                self.stop_running.set()

    def close(self) -> None:
        with self.cv:
            self.closed = True
            self.cv.notify()

    def _loop(self) -> None:
        if self._nice:
            try:  # the calling thread only (Linux); elsewhere the refinement runs at nice 0
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._nice)
            except (AttributeError, OSError) as err:
                log.debug("cannot renice %s: %s", self.thread.name, err)
        while True:
            with self.cv:
                while self.next is None and not self.closed:
                    self.cv.wait()
                if self.closed:
                    return
                job, self.next = self.next, None
                assert job is not None
                self.running = job
                self.stop_running.clear()
            self._run(job, self.stop_running)
            with self.cv:
                self.running = None


class PlanWorker:
    """Runs planner jobs off the loop: first plans and adaptations on one thread, the
    refinement (seconds of search) on a second one at a lower priority.

    The loop keeps decoding, adopting peers' plans, heartbeating and detecting failures
    while a plan is computed. A refinement gives way: a newer job of either kind stops it
    between two rounds, and the node stops it when its inputs change (`stop_refinement`).
    Other jobs take milliseconds and run to their end; the node discards an answer whose
    inputs are no longer current.
    """

    def __init__(self, planner: Planner, answer: Callable[[PlanComputed], None]) -> None:
        self.planner, self.answer = planner, answer
        self._plans = _Lane("planner", self._compute)
        self._refines = _Lane("refiner", self._compute, nice=REFINE_NICE)

    def _compute(self, job: Job, stop: threading.Event) -> None:
        self.answer(compute(self.planner, job, stop.is_set))

    def start(self) -> None:
        self._plans.thread.start()
        self._refines.thread.start()

    def submit(self, job: Job) -> None:
        """Queue `job`, replacing a queued job of its kind; any job stops a refinement."""
        self._refines.cancel()  # a change wins over a refinement in progress
        (self._plans if job.refine is None else self._refines).put(job)

    def stop_refinement(self, ticket: int) -> None:
        """Stop the refinement `ticket` if it is running (between two rounds) or queued."""
        self._refines.cancel(ticket)

    def stop(self) -> None:
        """Stop after the jobs running now (the threads are daemons: exit never waits)."""
        self._plans.close()
        self._refines.close()
