"""The plan contract of DESIGN.md 3 as a frozen record, its digest and the plan order of DESIGN.md 4."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from shared_state.canonical import DIGEST_SIZE, brief, plan_digest

PLAN_FORMAT = "uav-plan/1"
ID_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")  # UAV and sensor ids; also a zenoh key chunk
HEX_RE = re.compile(rf"^[0-9a-f]{{{2 * DIGEST_SIZE}}}$")
MAX_EPOCH = 2**62  # epochs are ints in [0, MAX_EPOCH)
# The largest epoch jump a receiver accepts over the plan it holds. Honest epochs rise by one
# per replan, so only a partition side with a million more exceptions than its peers
# outruns them by this much; a member that lies must have 2**22 plans adopted, one after
# another, before the fleet is within EPOCH_HEADROOM of the end of the epoch space.
MAX_EPOCH_STEP = 2**20
EPOCH_HEADROOM = 2**40  # a first plan (nothing held to compare with) leaves this much room


class PlanError(ValueError):
    """A plan map that breaks the contract (wrong field, type, id or value)."""


@dataclass(frozen=True, slots=True)
class PathRecord:
    """One UAV's closed path: its sensors in flying order (the last links back to the first)."""

    uav: str
    sensors: tuple[str, ...]
    length: float


@dataclass(frozen=True, slots=True)
class PlanRecord:
    """A versioned plan. Identified and ordered by (epoch, digest); `digest` covers all else."""

    epoch: int
    exponent: float
    paths: tuple[PathRecord, ...]
    cost: float
    depot: tuple[float, float] | None = None
    origin: tuple[float, float] | None = None  # (lat, lon) of the local ENU frame, if any
    parent: str | None = None
    digest: str = field(default="")

    def __post_init__(self) -> None:
        if isinstance(self.epoch, bool) or not isinstance(self.epoch, int) \
                or not 0 <= self.epoch < MAX_EPOCH:
            raise PlanError(f"Expected epoch an integer in [0, 2**62), got {brief(self.epoch)}")
        if not self.digest:
            object.__setattr__(self, "digest", plan_digest(self.to_map()))

    @property
    def key(self) -> tuple[int, str]:
        """The plan order: the higher (epoch, digest) wins."""
        return (self.epoch, self.digest)

    def uavs(self) -> tuple[str, ...]:
        """The UAV ids in path order (sorted in any plan that plan_from_map accepted)."""
        return tuple(p.uav for p in self.paths)

    def assignment(self) -> dict[str, str]:
        """Sensor id -> UAV id."""
        return {s: p.uav for p in self.paths for s in p.sensors}

    def to_map(self) -> dict[str, Any]:
        """The plan contract as a plain map (JSON and msgpack carry exactly this)."""
        return {
            "format": PLAN_FORMAT,
            "epoch": self.epoch,
            "exponent": self.exponent,
            "depot": list(self.depot) if self.depot is not None else None,
            "origin": list(self.origin) if self.origin is not None else None,
            "digest": self.digest,
            "parent": self.parent,
            "paths": [
                {"uav": p.uav, "sensors": list(p.sensors), "length": p.length} for p in self.paths
            ],
            "cost": self.cost,
        }

    def with_epoch(self, epoch: int, parent: str | None) -> PlanRecord:
        """The same paths under a new epoch and parent (a fresh digest)."""
        return replace(self, epoch=epoch, parent=parent, digest="")


def epoch_admissible(held: PlanRecord | None, incoming: PlanRecord, anchor: int = 0) -> bool:
    """Whether a receiver holding `held` may adopt a plan at `incoming`'s epoch.

    At most MAX_EPOCH_STEP above the held plan or, holding none, above `anchor` (the lowest
    epoch its peers report): one message cannot use up the epoch space (a plan at 2**62 - 1
    would leave no epoch for the next replan), nor carry a joiner away from the fleet's
    epochs. It says nothing of the plan's contents.
    """
    base = held.epoch if held is not None else anchor
    return incoming.epoch <= base + MAX_EPOCH_STEP and incoming.epoch < MAX_EPOCH - EPOCH_HEADROOM


def newer(a: PlanRecord | None, b: PlanRecord | None) -> PlanRecord | None:
    """The winner of two plans under the plan order (None loses to any plan)."""
    if a is None:
        return b
    if b is None:
        return a
    return a if a.key >= b.key else b


def _float(m: Mapping[str, Any], name: str) -> float:
    v = m.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise PlanError(f"Expected a finite number for {brief(name)}, got {brief(v)}")
    return float(v)


def _point(v: Any, name: str) -> tuple[float, float] | None:
    if v is None:
        return None
    if not isinstance(v, Sequence) or isinstance(v, str) or len(v) != 2:
        raise PlanError(f"Expected null or [x, y] for {brief(name)}, got {brief(v)}")
    xs = {"0": v[0], "1": v[1]}
    return (_float(xs, "0"), _float(xs, "1"))


def plan_from_map(m: Any, *, max_paths: int = 10_000, max_sensors: int = 1_000_000) -> PlanRecord:
    """Validate a plan map and return the record; raise PlanError naming the first problem."""
    if not isinstance(m, Mapping):
        raise PlanError(f"Expected a plan map, got {type(m).__name__}")
    if m.get("format") != PLAN_FORMAT:
        raise PlanError(f"Expected format {PLAN_FORMAT!r}, got {brief(m.get('format'))}")
    epoch = m.get("epoch")
    if isinstance(epoch, bool) or not isinstance(epoch, int) or not 0 <= epoch < MAX_EPOCH:
        raise PlanError(f"Expected epoch an integer in [0, 2**62), got {brief(epoch)}")
    exponent = _float(m, "exponent")
    if not 1.0 <= exponent <= 64.0:
        raise PlanError(f"Expected exponent in [1, 64], got {exponent}")
    cost = _float(m, "cost")
    if cost < 0:
        raise PlanError(f"Expected a plan cost >= 0, got {cost}")
    parent = m.get("parent")
    if parent is not None and (not isinstance(parent, str) or not HEX_RE.match(parent)):
        raise PlanError(f"Expected parent null or a hex digest, got {brief(parent)}")
    raw_paths = m.get("paths")
    if not isinstance(raw_paths, Sequence) or isinstance(raw_paths, str | bytes):
        raise PlanError(f"Expected a list of paths, got {type(raw_paths).__name__}")
    if len(raw_paths) > max_paths:
        raise PlanError(f"Expected at most {max_paths} paths, got {len(raw_paths)}")
    paths, seen, total = [], set(), 0
    for p in raw_paths:
        if not isinstance(p, Mapping):
            raise PlanError("Expected each path to be a map")
        uav, sensors = p.get("uav"), p.get("sensors")
        if not isinstance(uav, str) or not ID_RE.match(uav):
            raise PlanError(f"Expected a UAV id matching {ID_RE.pattern}, got {brief(uav)}")
        if not isinstance(sensors, Sequence) or isinstance(sensors, str | bytes):
            raise PlanError(f"Expected a list of sensors on path {uav}")
        total += len(sensors)
        if total > max_sensors:
            raise PlanError(f"Expected at most {max_sensors} sensors in a plan")
        for s in sensors:
            if not isinstance(s, str) or not ID_RE.match(s):
                raise PlanError(f"Expected a sensor id matching {ID_RE.pattern}, got {brief(s)}")
            if s in seen:
                raise PlanError(f"Expected each sensor on one path, {brief(s)} is on two")
            seen.add(s)
        length = _float(p, "length")
        if length < 0:
            raise PlanError(f"Expected path lengths >= 0, got {length} on path {uav}")
        paths.append(PathRecord(uav, tuple(sensors), length))
    uavs = [p.uav for p in paths]
    if uavs != sorted(uavs) or len(set(uavs)) != len(uavs):
        raise PlanError("Expected paths sorted by uav, one per uav")
    record = PlanRecord(
        epoch=epoch, exponent=exponent, paths=tuple(paths), cost=cost,
        depot=_point(m.get("depot"), "depot"), origin=_point(m.get("origin"), "origin"),
        parent=parent,
    )
    claimed = m.get("digest")
    if claimed is not None and claimed != record.digest:
        raise PlanError(f"Expected digest {record.digest}, got {brief(claimed)}")
    return record
