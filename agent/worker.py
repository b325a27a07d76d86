"""The planner's worker thread: jobs off the agent's loop, answers back into its queue."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from agent.events import Job, PlanComputed
from agent.planning import Planner, compute

log = logging.getLogger(__name__)


class PlanWorker:
    """Runs one planner job at a time on its own thread; a newer job replaces a queued one.

    The loop keeps decoding, adopting peers' plans, heartbeating and detecting failures
    while a plan is computed. A refinement (seconds of search) gives way: a newer job stops
    it between two rounds. Other jobs take milliseconds and run to their end; the node
    discards an answer whose inputs are no longer current.
    """

    def __init__(self, planner: Planner, answer: Callable[[PlanComputed], None]) -> None:
        self.planner, self.answer = planner, answer
        self._cv = threading.Condition()
        self._next: Job | None = None
        self._stop = False
        self.superseded = 0  # queued jobs replaced before they started
        self._running: Job | None = None
        self._stop_running = threading.Event()
        self._thread = threading.Thread(target=self._run, name="planner", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def submit(self, job: Job) -> None:
        """Queue `job`, replacing a queued job that has not started."""
        with self._cv:
            if self._next is not None:
                self.superseded += 1
            self._next = job
            if self._running is not None and self._running.refine is not None:
                self._stop_running.set()  # a change wins over a refinement in progress
            self._cv.notify()

    def stop(self) -> None:
        """Stop after the job running now (the thread is a daemon: exit never waits on it)."""
        with self._cv:
            self._stop = True
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._next is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job, self._next = self._next, None
                self._running = job
                self._stop_running.clear()
            assert job is not None
            answer = compute(self.planner, job, self._stop_running.is_set)
            with self._cv:
                self._running = None
            self.answer(answer)
