"""Whether a received plan is one this UAV could have computed itself (docs/SECURITY.md).

The plan order lets any UAV plan; it must not let any UAV dictate. Determinism makes a plan
checkable: a receiver recomputes it from its parent and its own view and compares, or, when
it does not hold the parent (a joiner, a healed partition), bounds its cost against its own
plan. Pure: coordinates and plans in, a verdict out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from shared_state.plan import PlanRecord

Point = tuple[float, float]
REL_TOL, ABS_TOL_M = 1e-6, 1e-3  # lengths summed in another order differ by float noise only


def path_length(ids: Sequence[str], coords: Mapping[str, Point]) -> float:
    """The length of the closed path through `ids` (back from the last to the first)."""
    n = len(ids)
    total = 0.0
    for i in range(n):
        (ax, ay), (bx, by) = coords[ids[i]], coords[ids[(i + 1) % n]]
        total += math.hypot(bx - ax, by - ay)
    return total


def mismatch(plan: PlanRecord, sensors: Mapping[str, Point], uavs: Sequence[str],
             exponent: float) -> str | None:
    """Why `plan` is not a plan of exactly this view (None: it is one).

    Its UAVs must be the live ones, its sensors the present ones, each once, its lengths and
    cost those of our own coordinates, with our exponent and no depot. A plan that fails
    here may still come from an honest peer whose view differs for a moment (a DELETE not
    yet seen, a sensor not yet gossiped): it waits, it is not refused.
    """
    if tuple(plan.uavs()) != tuple(uavs):
        return "other UAVs"
    if plan.depot is not None or plan.exponent != exponent:
        return "other objective"
    count = 0
    for p in plan.paths:
        count += len(p.sensors)
        if any(s not in sensors for s in p.sensors):
            return "unknown sensors"
        if not math.isclose(p.length, path_length(p.sensors, sensors), rel_tol=REL_TOL,
                            abs_tol=ABS_TOL_M):
            return "other lengths"
    if count != len(sensors):
        return "other sensors"
    if not math.isclose(plan.cost, cost(plan), rel_tol=REL_TOL, abs_tol=1e-9):
        return "other cost"
    return None


def cost(plan: PlanRecord) -> float:
    """C = sum of length**exponent over the paths (the paper's objective)."""
    return math.fsum(p.length ** plan.exponent for p in plan.paths)


def moved(a: PlanRecord, b: PlanRecord) -> int:
    """Sensors on a path in both plans whose UAV differs (the churn from `a` to `b`)."""
    before = a.assignment()
    return sum(1 for s, u in b.assignment().items() if s in before and before[s] != u)


@dataclass(frozen=True, slots=True)
class Limits:
    """How far a plan this UAV did not compute itself may be from its own."""

    cost_bound: float = 1.5  # a plan whose parent we do not hold: C <= bound x C(our own)
    min_gain: float = 0.005  # a refinement (same view, same parent) must cut C by this share
    moved_share: float = 0.5  # ... moving at most this share of the sensors between UAVs
    moved_min: int = 8  # ... or this many, on small fields

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cost_bound) and self.cost_bound >= 1.0):
            raise ValueError(f"Expected cost_bound >= 1, got {self.cost_bound}")
        if not 0.0 <= self.min_gain < 1.0:
            raise ValueError(f"Expected min_gain in [0, 1), got {self.min_gain}")
        if not (0.0 <= self.moved_share <= 1.0 and self.moved_min >= 0):
            raise ValueError(f"Expected moved_share in [0, 1] and moved_min >= 0, got "
                             f"{self.moved_share}, {self.moved_min}")

    def max_moved(self, sensors: int) -> int:
        """The most sensors one refinement of a plan of `sensors` may move between UAVs."""
        return max(self.moved_min, math.ceil(self.moved_share * sensors))


@dataclass(frozen=True, slots=True)
class Verdict:
    """Adopt or refuse, by which rule, and whether the proposer should be ignored a while."""

    adopt: bool
    rule: str
    blame: bool = False  # the plan is provably not what its proposer says it is
    ratio: float | None = None  # C(plan) / C(reference), where a cost was compared


def judge(plan: PlanRecord, reference: PlanRecord, held: PlanRecord | None,
          limits: Limits) -> Verdict:
    """The verdict on `plan`, already known to match our view (mismatch() is None).

    `reference` is what we compute from what we hold and our view: `held` itself when the
    view has not changed, else held adapted to it (or a first plan when we hold none).
    """
    if plan.paths == reference.paths:
        return Verdict(True, "recomputed")
    ratio = cost(plan) / cost(reference) if cost(reference) > 0 else math.inf
    child = plan.parent == (held.digest if held is not None else None)
    if child and held is not None and reference is held:
        # the view is what the parent was made for: only a refinement can differ from it
        ok = (ratio <= 1.0 - limits.min_gain
              and moved(held, plan) <= limits.max_moved(len(held.assignment())))
        return Verdict(ok, "refinement", blame=not ok, ratio=ratio)
    if child:  # the same parent and the same view must give the same plan
        return Verdict(False, "not the recomputed plan", blame=True, ratio=ratio)
    return Verdict(ratio <= limits.cost_bound, "cost bound", ratio=ratio)
