"""The planner's solution types: closed paths per UAV and the plan that holds them."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

Point = tuple[float, float]


def path_length(points: Sequence[Point], depot: Point | None = None) -> float:
    """The closed length of a path through `points` in order (via `depot` first and last if given)."""
    if not points:
        return 0.0
    seq = [depot, *points, depot] if depot is not None else [*points, points[0]]
    return sum(math.dist(a, b) for a, b in itertools.pairwise(seq))


def plan_cost(lengths: Sequence[float], exponent: float, minmax: bool) -> float:
    """The objective: sum of length**exponent, or the longest length under min-max."""
    if minmax:
        return max(lengths, default=0.0)
    return math.fsum(length**exponent for length in lengths)


@dataclass(frozen=True, slots=True)
class Path:
    """One UAV's closed path: its sensors in flying order; the last links back to the first."""

    uav: str
    sensors: tuple[str, ...]
    length: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.length) and self.length >= 0.0):
            raise ValueError(f"Expected a finite length >= 0, got {self.length}")


@dataclass(frozen=True, slots=True)
class Plan:
    """K closed paths, one per UAV, sorted by UAV id; every sensor on exactly one."""

    paths: tuple[Path, ...]
    exponent: float = 4.0
    depot: Point | None = None
    cost: float = 0.0
    minmax: bool = False

    def __post_init__(self) -> None:
        uavs = [p.uav for p in self.paths]
        if uavs != sorted(uavs) or len(set(uavs)) != len(uavs):
            raise ValueError(f"Expected paths sorted by uav, one per uav, got {uavs}")
        seen: set[str] = set()
        for p in self.paths:
            for s in p.sensors:
                if s in seen:
                    raise ValueError(f"Expected each sensor on one path, {s!r} is on two")
                seen.add(s)

    @property
    def uavs(self) -> tuple[str, ...]:
        """The UAV ids, sorted."""
        return tuple(p.uav for p in self.paths)

    @property
    def lengths(self) -> tuple[float, ...]:
        """Path lengths in UAV order."""
        return tuple(p.length for p in self.paths)

    def assignment(self) -> dict[str, str]:
        """Sensor id -> UAV id."""
        return {s: p.uav for p in self.paths for s in p.sensors}

    def sensor_ids(self) -> tuple[str, ...]:
        """Every sensor on the plan, sorted."""
        return tuple(sorted(s for p in self.paths for s in p.sensors))


@dataclass(frozen=True, slots=True)
class AdaptResult:
    """An adapted plan, how many sensors changed UAV, which ones, and which exceptions applied."""

    plan: Plan
    churn: int
    moved: tuple[str, ...]
    applied: tuple[str, ...]  # names in the fixed order: uav_left, sensors_left, ...


def make_plan(
    routes: Mapping[str, Sequence[str]],
    sensors: Mapping[str, Point],
    exponent: float,
    depot: Point | None,
    minmax: bool,
) -> Plan:
    """Build a Plan from UAV -> ordered sensor ids, with lengths recomputed by math.dist."""
    paths = tuple(
        Path(uav, tuple(routes[uav]), path_length([sensors[s] for s in routes[uav]], depot))
        for uav in sorted(routes)
    )
    cost = plan_cost([p.length for p in paths], exponent, minmax)
    return Plan(paths=paths, exponent=exponent, depot=depot, cost=cost, minmax=minmax)
