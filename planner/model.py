"""The planner's solution types: closed paths per UAV and the plan that holds them."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

Point = tuple[float, float]

# Every number a decision depends on is built from IEEE-754 basic operations (+ - * / sqrt), one
# Python operation at a time, so it has the same bits on every platform and Python version: no
# libm (pow, hypot) and no C code a compiler may contract into fused multiply-adds (CPython's own
# math.hypot and math.dist). Only a fractional exponent falls back to the C library's pow.


def hyp(dx: float, dy: float) -> float:
    """sqrt(dx*dx + dy*dy) in basic IEEE operations: the same bits everywhere."""
    return math.sqrt(dx * dx + dy * dy)


def _integer_power(k: int) -> Callable[[float], float]:
    """x**k by repeated squaring in a fixed order of multiplications (k >= 1)."""
    if k == 1:
        return lambda x: x
    if k == 2:
        return lambda x: x * x
    if k == 3:
        return lambda x: x * x * x
    if k == 4:
        def fourth(x: float) -> float:
            y = x * x
            return y * y
        return fourth
    bits = [int(b) for b in bin(k)[3:]]  # after the leading 1: square, then times x if set

    def power(x: float) -> float:
        y = x
        for b in bits:
            y = y * y
            if b:
                y = y * x
        return y
    return power


def power_fn(exponent: float) -> Callable[[float], float]:
    """x -> x**exponent: exact-order multiplications for whole exponents, libm pow otherwise."""
    if float(exponent).is_integer() and 1 <= exponent <= 64:
        return _integer_power(int(exponent))
    return lambda x: x**exponent


def path_length(points: Sequence[Point], depot: Point | None = None) -> float:
    """The closed length of a path through `points` in order (via `depot` first and last if given)."""
    if not points:
        return 0.0
    seq = [depot, *points, depot] if depot is not None else [*points, points[0]]
    # fsum: correctly rounded, so the stated length is the same for every rotation and
    # direction of the cycle and on every Python (3.12's sum() compensates, 3.11's does not).
    return math.fsum(hyp(a[0] - b[0], a[1] - b[1]) for a, b in itertools.pairwise(seq))


def plan_cost(lengths: Sequence[float], exponent: float, minmax: bool) -> float:
    """The objective: sum of length**exponent, or the longest length under min-max."""
    if minmax:
        return max(lengths, default=0.0)
    pw = power_fn(exponent)
    return math.fsum(pw(length) for length in lengths)


def objective_key(lengths: Sequence[float], exponent: float, minmax: bool) -> tuple[float, float]:
    """The objective as a sortable key, lower is better: (sum D^a, 0), or (longest, total)."""
    if minmax:
        return (max(lengths, default=0.0), math.fsum(lengths))
    return (plan_cost(lengths, exponent, minmax=False), 0.0)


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
    """Build a Plan from UAV -> ordered sensor ids, with lengths recomputed from the coordinates."""
    paths = tuple(
        Path(uav, tuple(routes[uav]), path_length([sensors[s] for s in routes[uav]], depot))
        for uav in sorted(routes)
    )
    cost = plan_cost([p.length for p in paths], exponent, minmax)
    return Plan(paths=paths, exponent=exponent, depot=depot, cost=cost, minmax=minmax)
