"""What of a received delta enters our view, and what of the view the planner sees (pure).

Writers own their records: a UAV's row is taken only from that UAV itself, never relayed
(a relayed row at a huge incarnation would beat its owner's for good). Sensor rows are
last-writer-wins, and any member may add a sensor (it heard a beacon) or report one lost,
so a member that lies could fill or empty the field. Two rules bound it, and both are pure
functions of rows and of the replicated view, so every agent that holds the same view plans
for the same sensors (a filter that depended on when or from whom a row came would keep
honest replicas apart for good):

- a sensor a UAV reports present must lie in the field the agents started from, grown by a
  margin (a UAV hears a beacon only near it; one claimed 1e8 m out would send a UAV away);
- the planner counts, per writer, only its first `additions` new or moved sensors and its
  first `removals` lost ones, in stamp order; a writer's later changes are left out of the
  plan (an honest UAV reports a few in a mission, a lie would be many at once).

An operator's command is applied by every agent that receives it, as identical rows
(writer `ops`, stamped with the command's time), and is not capped.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from shared_state.model import MAX_SENSORS, FleetState, SensorRecord
from shared_state.sync import drop_future

OPS, INIT = "ops", "init"  # the writers of operator commands and of the initial field
Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class Admitted:
    """The part of a delta to merge, and what was left out, by reason."""

    delta: FleetState
    foreign_uavs: int = 0  # UAV rows not written by the sender
    far: int = 0  # sensors a UAV reports outside the fleet's area
    over_cap: int = 0  # new sensors beyond the view's cap
    future: int = 0  # rows stamped far ahead of our clock

    @property
    def refused(self) -> int:
        return self.foreign_uavs + self.far + self.over_cap + self.future


@dataclass(frozen=True, slots=True)
class Area:
    """Where a UAV may report a sensor: the field's bounding box and a margin around it."""

    x0: float
    y0: float
    x1: float
    y1: float

    @classmethod
    def around(cls, points: Iterable[Point], share: float, at_least_m: float) -> Area | None:
        """The box of `points` grown by `share` of its diagonal (at least `at_least_m`)."""
        pts = list(points)
        if not pts:
            return None
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        m = max(at_least_m, share * math.hypot(max(xs) - min(xs), max(ys) - min(ys)))
        return cls(min(xs) - m, min(ys) - m, max(xs) + m, max(ys) + m)

    def holds(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


def admit(state: FleetState, delta: FleetState, sender: str, now_ms: int,
          area: Area | None = None) -> Admitted:
    """The rows of `delta` (from `sender`) that may be merged into `state`."""
    uavs = {u: r for u, r in delta.uavs.items() if u == sender}
    timely = drop_future(FleetState(delta.sensors, {}), now_ms)
    future = len(delta.sensors) - len(timely.sensors)
    room = MAX_SENSORS - len(state.sensors)
    sensors: dict[str, SensorRecord] = {}
    far = over_cap = 0
    for k, row in timely.sensors.items():
        held = state.sensors.get(k)
        if row.present and row.stamp.node != OPS and area is not None \
                and not area.holds(row.x, row.y):
            far += 1
            continue
        if held is None:
            if room <= 0:
                over_cap += 1
                continue
            room -= 1
        sensors[k] = row
    return Admitted(FleetState(sensors, uavs), len(delta.uavs) - len(uavs), far, over_cap,
                    future)


@dataclass(frozen=True, slots=True)
class Caps:
    """How many changes of one writer (a UAV) the planner counts."""

    additions: int = 64  # sensors it reports new, or moved
    removals: int = 16  # sensors it reports lost

    def __post_init__(self) -> None:
        if self.additions < 0 or self.removals < 0:
            raise ValueError(f"Expected caps >= 0, got {self.additions}, {self.removals}")


def planned(state: FleetState, initial: Mapping[str, Point], caps: Caps
            ) -> tuple[dict[str, Point], dict[str, int]]:
    """The sensors the planner covers, and per writer how many of its changes it left out.

    A row of a writer over its cap counts as if unwritten: a new sensor stays out, a sensor
    of the initial field stays in, where the field file has it.
    """
    changes: dict[str, list[tuple[tuple[int, int], str, bool]]] = {}
    for k, r in state.sensors.items():
        w = r.stamp.node
        if w in (OPS, INIT):
            continue
        if r.present and initial.get(k) == (r.x, r.y):
            continue  # back where the field file has it: no change to count
        changes.setdefault(w, []).append(((r.stamp.wall_ms, r.stamp.counter), k, r.present))
    ignored: set[str] = set()
    over: dict[str, int] = {}
    for w, rows in sorted(changes.items()):
        rows.sort()
        added = [k for _, k, present in rows if present][caps.additions:]
        removed = [k for _, k, present in rows if not present][caps.removals:]
        if added or removed:
            over[w] = len(added) + len(removed)
            ignored.update(added, removed)
    out: dict[str, Point] = {}
    for k, r in state.sensors.items():
        if k not in ignored:
            if r.present:
                out[k] = (r.x, r.y)
        elif k in initial:  # a sensor of the field file stays where the file has it
            out[k] = initial[k]
    return out, over
