"""What of a received delta may enter our replicated view (docs/SECURITY.md), pure.

Writers own their records: a UAV's row is taken only from that UAV itself, never relayed
(a relayed row at a huge incarnation would beat its owner's for good). Sensor rows are
last-writer-wins, so any member may add a sensor (it heard a beacon), but a UAV reports a
sensor lost from its own path (it visits no other: a loss elsewhere, from a partition's
other plan, has a small budget of its own), one writer may change only so many of our rows
(a burst, then a slow refill), and the view never grows past its cap.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from agent.budget import Budgets
from shared_state.merge import sensor_max
from shared_state.model import MAX_SENSORS, FleetState, SensorRecord
from shared_state.sync import drop_future

OPS = "ops"  # the reporter of rows written on an operator's command (merge.ops_records)


@dataclass(frozen=True, slots=True)
class Admitted:
    """The part of a delta to merge, and what was left out, by reason."""

    delta: FleetState
    foreign_uavs: int = 0  # UAV rows not written by the sender
    over_budget: int = 0  # sensor rows of writers that spent their budget
    not_owner: int = 0  # removals of sensors on another UAV's path, over their own budget
    far: int = 0  # sensors a UAV reports outside the fleet's area
    over_cap: int = 0  # new sensors beyond the view's cap
    future: int = 0  # rows stamped far ahead of our clock

    @property
    def refused(self) -> int:
        return (self.foreign_uavs + self.over_budget + self.not_owner + self.far + self.over_cap
                + self.future)


@dataclass(frozen=True, slots=True)
class Area:
    """Where a UAV may report a sensor: the field's bounding box and a margin around it.

    A UAV hears a beacon only near it, so one claimed far away (1e8 m out) is a lie that
    would send a UAV away for good; an operator's command may place sensors anywhere.
    """

    x0: float
    y0: float
    x1: float
    y1: float

    @classmethod
    def around(cls, points: Iterable[tuple[float, float]], share: float,
               at_least_m: float) -> Area | None:
        """The box of `points` grown by `share` of its diagonal (at least `at_least_m`)."""
        pts = list(points)
        if not pts:
            return None
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        m = max(at_least_m, share * math.hypot(max(xs) - min(xs), max(ys) - min(ys)))
        return cls(min(xs) - m, min(ys) - m, max(xs) + m, max(ys) + m)

    def holds(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


def _changes(held: SensorRecord | None, row: SensorRecord) -> bool:
    """Whether merging `row` changes what the planner sees of this sensor."""
    if held is None:
        return True
    if sensor_max(held, row) is held:
        return False
    return (held.present, held.x, held.y) != (row.present, row.x, row.y)


def admit(state: FleetState, delta: FleetState, sender: str, now_ms: int,
          writers: Budgets, now_s: float, owners: Mapping[str, str] | None = None,
          area: Area | None = None, foreign: Budgets | None = None) -> Admitted:
    """The rows of `delta` (from `sender`) that may be merged into `state`.

    `owners`: sensor -> the UAV whose path it is on in our adopted plan. A removal written
    by a UAV (not on an operator's behalf) of a sensor on another UAV's path spends the
    writer's `foreign` budget too; a sensor it reports present must lie inside `area`.
    """
    owners = owners or {}
    uavs = {u: r for u, r in delta.uavs.items() if u == sender}
    timely = drop_future(FleetState(delta.sensors, {}), now_ms)
    future = len(delta.sensors) - len(timely.sensors)
    room = MAX_SENSORS - len(state.sensors)
    sensors: dict[str, SensorRecord] = {}
    over_budget = over_cap = not_owner = far = 0
    for k, row in timely.sensors.items():
        held = state.sensors.get(k)
        if _changes(held, row):
            if held is None and room <= 0:
                over_cap += 1
                continue
            if (not row.present and row.reporter != OPS and k in owners
                    and owners[k] != row.stamp.node
                    and (foreign is None or not foreign.take(row.stamp.node, now_s))):
                not_owner += 1
                continue
            if row.present and row.reporter != OPS and area is not None \
                    and not area.holds(row.x, row.y):
                far += 1
                continue
            if not writers.take(row.stamp.node, now_s):
                over_budget += 1
                continue
            room -= held is None
        sensors[k] = row
    return Admitted(FleetState(sensors, uavs), len(delta.uavs) - len(uavs), over_budget,
                    not_owner, far, over_cap, future)
