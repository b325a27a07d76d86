"""An independent checker of the plan contract (DESIGN.md 3): every rule, recomputed from coordinates.

It shares no arithmetic with the planner (lengths by `math.dist`, powers by `**`), so a plan the
planner states wrongly fails here. Pure: maps and coordinates in, a list of violations out.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeGuard

from shared_state.canonical import plan_digest
from shared_state.plan import HEX_RE, ID_RE, PLAN_FORMAT

Point = tuple[float, float]
FIELDS = frozenset({"format", "epoch", "exponent", "depot", "origin", "digest", "parent", "paths",
                    "cost"})
REL_TOL = 1e-6  # stated lengths and cost against recomputed ones, relative to max(1, value)


def closed_length(points: Sequence[Point], depot: Point | None = None) -> float:
    """A closed path's length: back from the last point to the first, or depot -> points -> depot."""
    if not points:
        return 0.0
    seq = [depot, *points, depot] if depot is not None else [*points, points[0]]
    return math.fsum(math.dist(a, b) for a, b in itertools.pairwise(seq))


def _number(v: Any) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _point(v: Any) -> Point | None:
    """[x, y] of finite numbers as a tuple, else None."""
    if isinstance(v, Sequence) and not isinstance(v, str | bytes) and len(v) == 2 and all(
        _number(c) for c in v
    ):
        return (float(v[0]), float(v[1]))
    return None


def _close(stated: float, actual: float, rel_tol: float) -> bool:
    return abs(stated - actual) <= rel_tol * max(1.0, abs(actual))


def _header(plan: Mapping[str, Any]) -> list[str]:
    """Violations in the fields other than paths and cost."""
    bad: list[str] = []
    missing = sorted(FIELDS - set(plan))
    if missing:
        bad.append(f"missing fields {missing}")
    unknown = sorted(str(k) for k in set(plan) - FIELDS)
    if unknown:
        bad.append(f"unknown fields {unknown}")
    if plan.get("format") != PLAN_FORMAT:
        bad.append(f"format is {plan.get('format')!r}, expected {PLAN_FORMAT!r}")
    epoch = plan.get("epoch")
    if not (isinstance(epoch, int) and not isinstance(epoch, bool) and 0 <= epoch < 2**62):
        bad.append(f"epoch is {epoch!r}, expected an integer in [0, 2**62)")
    exponent = plan.get("exponent")
    if not (_number(exponent) and 1.0 <= exponent <= 64.0):
        bad.append(f"exponent is {exponent!r}, expected a number in [1, 64]")
    if plan.get("depot") is not None and _point(plan.get("depot")) is None:
        bad.append(f"depot is {plan.get('depot')!r}, expected null or [x, y]")
    origin = plan.get("origin")
    if origin is not None:
        o = _point(origin)
        if o is None or not (-90.0 <= o[0] <= 90.0 and -180.0 <= o[1] <= 180.0):
            bad.append(f"origin is {origin!r}, expected null or [lat, lon] in degrees")
    for name in ("digest", "parent"):
        v = plan.get(name)
        if (v is not None or name == "digest") and not (isinstance(v, str) and HEX_RE.match(v)):
            bad.append(f"{name} is {v!r}, expected {'null or ' if name == 'parent' else ''}a hex digest")
    return bad


def _paths(
    raw: Any, sensors: Mapping[str, Point], depot: Point | None, rel_tol: float
) -> tuple[list[str], list[str], list[float]]:
    """Violations in `paths`, the UAV ids in order and the recomputed lengths (of well-formed paths)."""
    if not isinstance(raw, Sequence) or isinstance(raw, str | bytes):
        return [f"paths is {type(raw).__name__}, expected a list"], [], []
    bad: list[str] = []
    uavs: list[str] = []
    lengths: list[float] = []
    where: dict[str, str] = {}
    for i, p in enumerate(raw):
        if not isinstance(p, Mapping) or set(p) != {"uav", "sensors", "length"}:
            bad.append(f"path {i} is not a map of uav, sensors and length")
            continue
        uav, seq, length = p["uav"], p["sensors"], p["length"]
        if not (isinstance(uav, str) and ID_RE.match(uav)):
            bad.append(f"path {i}: uav {uav!r} is not an id matching {ID_RE.pattern}")
            continue
        uavs.append(uav)
        if not isinstance(seq, Sequence) or isinstance(seq, str | bytes):
            bad.append(f"path of {uav}: sensors is not a list")
            continue
        known = True
        for s in seq:
            if not isinstance(s, str) or s not in sensors:
                bad.append(f"path of {uav}: unknown sensor {s!r}")
                known = False
            elif s in where:
                bad.append(f"sensor {s!r} is on the paths of {where[s]} and {uav}")
            else:
                where[s] = uav
        if not known:
            continue
        actual = closed_length([sensors[s] for s in seq], depot)
        lengths.append(actual)
        if not _number(length):
            bad.append(f"path of {uav}: length {length!r} is not a finite number")
        elif not _close(length, actual, rel_tol):
            bad.append(f"path of {uav}: length {length!r}, but its sensors give {actual!r}")
    if uavs != sorted(uavs):
        bad.append("paths are not sorted by uav")
    dup = sorted({u for u in uavs if uavs.count(u) > 1})
    if dup:
        bad.append(f"UAVs with more than one path: {dup}")
    off = sorted(set(sensors) - set(where))
    if off:
        bad.append(f"{len(off)} sensors on no path, e.g. {off[:3]}")
    return bad, uavs, lengths


def _cost(cost: Any, lengths: Sequence[float], exponent: float, rel_tol: float) -> list[str]:
    """The cost must be sum(length**exponent) or, for a min-max plan, the longest length."""
    if not (_number(cost) and cost >= 0):
        return [f"cost is {cost!r}, expected a finite number >= 0"]
    longest = max(lengths, default=0.0)
    try:
        powered = math.fsum(length**exponent for length in lengths)
    except OverflowError:
        powered = math.inf
    if _close(cost, powered, rel_tol) or _close(cost, longest, rel_tol):
        return []
    return [f"cost {cost!r} is neither sum(length**{exponent:g}) = {powered!r} "
            f"nor the longest path {longest!r}"]


def check_plan(
    plan: Any, sensors: Mapping[str, Point], uavs: Sequence[str] | int | None = None,
    rel_tol: float = REL_TOL,
) -> list[str]:
    """Every way `plan` (a plan map, as JSON or msgpack carry it) breaks the contract; [] if none.

    `sensors` are the coordinates the plan was made for (metres; the local frame if the plan has
    an origin). `uavs`, if given, are the UAV ids that must each have a path (or their number).
    Checked: the fields and their types, paths sorted by uav with one path per UAV, every sensor
    on exactly one path, each stated length against the one recomputed from the coordinates
    (through the depot if there is one), the cost as sum(length**exponent) or the longest length
    (min-max), and the digest over the canonical encoding.
    """
    if not isinstance(plan, Mapping):
        return [f"the plan is {type(plan).__name__}, expected a map"]
    bad = _header(plan)
    depot = _point(plan.get("depot"))
    path_bad, ids, lengths = _paths(plan.get("paths"), sensors, depot, rel_tol)
    bad += path_bad
    if isinstance(plan.get("paths"), Sequence) and not plan.get("paths"):
        bad.append("no paths, expected at least one")
    if isinstance(uavs, int):
        if len(ids) != uavs:
            bad.append(f"{len(ids)} paths, expected {uavs}")
    elif uavs is not None and sorted(set(ids)) != sorted(set(uavs)):
        lacking, extra = sorted(set(uavs) - set(ids)), sorted(set(ids) - set(uavs))
        bad.append(f"paths do not match the UAVs: without a path {lacking}, not a UAV {extra}")
    exponent = plan.get("exponent")
    if not path_bad and _number(exponent):
        bad += _cost(plan.get("cost"), lengths, exponent, rel_tol)
    if isinstance(plan.get("digest"), str):
        try:
            actual = plan_digest(plan)
        except ValueError as e:
            bad.append(f"no canonical encoding, so no digest: {e}")
        else:
            if actual != plan["digest"]:
                bad.append(f"digest is {plan['digest']!r}, but the plan's canonical bytes give {actual!r}")
    return bad
