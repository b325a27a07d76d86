"""The planner behind a small seam: first plans and adaptations as plan records, and jobs."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Protocol

from agent.events import Job, PlanComputed
from shared_state.plan import PlanRecord

Sensors = Mapping[str, tuple[float, float]]


class Planner(Protocol):
    """Deterministic planning: same inputs, byte-identical records in every agent."""

    def first(self, sensors: Sensors, uavs: Sequence[str]) -> PlanRecord:
        """The epoch-0 plan of a fleet that has none."""

    def adapt(self, previous: PlanRecord, sensors: Sensors, uavs: Sequence[str]) -> PlanRecord:
        """`previous` adapted to the view, as epoch + 1 with parent = its digest."""

    def refine(self, previous: PlanRecord, sensors: Sensors, uavs: Sequence[str],
               max_moved: int, stop: Callable[[], bool] | None = None) -> PlanRecord:
        """`previous` improved by the full search (moving at most `max_moved` sensors), as
        epoch + 1 with parent = its digest; `previous` itself when nothing better is found.
        Raises Stopped when `stop` says so between rounds."""


class PaperPlanner:
    """The paper's planner (`planner` package): plan() for epoch 0, adapt() for epoch + 1,
    both at the fast effort (an answer within milliseconds), and refine() at the default one.

    `origin` is the (lat, lon) of the sensors' local frame (a lat/lon field), carried in
    every plan so that outside tools can place it on a map.
    """

    def __init__(self, exponent: float = 4.0, fast: bool = True,
                 origin: tuple[float, float] | None = None) -> None:
        from dataclasses import replace

        from planner import PlannerParams
        from planner.params import FAST

        self.params = replace(FAST if fast else PlannerParams(), exponent=exponent)
        self.full = PlannerParams(exponent=exponent)
        self.origin = origin

    def first(self, sensors: Sensors, uavs: Sequence[str]) -> PlanRecord:
        """plan(view) as the epoch-0 record."""
        from planner import plan, to_record

        return to_record(plan(dict(sensors), list(uavs), self.params), 0, None, self.origin)

    def adapt(self, previous: PlanRecord, sensors: Sensors, uavs: Sequence[str]) -> PlanRecord:
        """adapt(previous, view) as the record of the next epoch, child of `previous`."""
        from planner import adapt, from_record, to_record

        result = adapt(from_record(previous), dict(sensors), list(uavs), self.params)
        return to_record(result.plan, previous.epoch + 1, previous.digest, previous.origin)

    def refine(self, previous: PlanRecord, sensors: Sensors, uavs: Sequence[str],
               max_moved: int, stop: Callable[[], bool] | None = None) -> PlanRecord:
        """refine(previous, view) at the default effort, as the record of the next epoch."""
        from planner import from_record, to_record
        from planner.refine import refine

        result = refine(from_record(previous), dict(sensors), list(uavs), self.full, max_moved,
                        stop)
        if not result.applied:
            return previous
        return to_record(result.plan, previous.epoch + 1, previous.digest, previous.origin)


STOPPED = "stopped"  # the error of a refinement that gave way to a change


def compute(planner: Planner, job: Job, stop: Callable[[], bool] | None = None) -> PlanComputed:
    """Run `job` (a first plan, its parent adapted or refined); a planner error becomes the
    answer, and so does a refinement told to `stop`."""
    from planner.perturb import Stopped

    try:
        if job.parent is None:
            plan = planner.first(job.sensors, job.uavs)
        elif job.refine is not None:
            plan = planner.refine(job.parent, job.sensors, job.uavs, job.refine, stop)
        else:
            plan = planner.adapt(job.parent, job.sensors, job.uavs)
    except Stopped:
        return PlanComputed(job.ticket, None, STOPPED)
    except Exception as e:  # a planner bug on some input must not take the UAV down
        return PlanComputed(job.ticket, None, f"{type(e).__name__}: {e}")
    return PlanComputed(job.ticket, plan)
