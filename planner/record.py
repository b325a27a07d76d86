"""Conversion between the planner's Plan and the shared plan contract record."""

from __future__ import annotations

import math

from planner.model import Path, Plan, plan_cost
from shared_state.plan import PathRecord, PlanRecord


def to_record(
    plan: Plan, epoch: int = 0, parent: str | None = None,
    origin: tuple[float, float] | None = None,
) -> PlanRecord:
    """The plan as a contract record (DESIGN.md 3); `cost` is the plan's objective value."""
    return PlanRecord(
        epoch=epoch, exponent=plan.exponent,
        paths=tuple(PathRecord(p.uav, p.sensors, p.length) for p in plan.paths),
        cost=plan.cost, depot=plan.depot, origin=origin, parent=parent,
    )


def from_record(record: PlanRecord) -> Plan:
    """The planner's view of a contract record.

    The record has no min-max flag: a plan whose cost is its longest path (and not the sum of
    length**exponent) is taken as a min-max plan.
    """
    paths = tuple(Path(p.uav, tuple(p.sensors), p.length) for p in record.paths)
    lengths = [p.length for p in paths]
    longest = plan_cost(lengths, record.exponent, minmax=True)
    powered = plan_cost(lengths, record.exponent, minmax=False)
    minmax = (
        len(lengths) > 0 and math.isclose(record.cost, longest, rel_tol=1e-12, abs_tol=1e-9)
        and not math.isclose(record.cost, powered, rel_tol=1e-12, abs_tol=1e-9)
    )
    return Plan(paths=paths, exponent=record.exponent, depot=record.depot, cost=record.cost,
                minmax=minmax)
