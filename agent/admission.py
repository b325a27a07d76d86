"""What of a received delta may enter our replicated view (docs/SECURITY.md), pure.

Writers own their records: a UAV's row is taken only from that UAV itself, never relayed
(a relayed row at a huge incarnation would beat its owner's for good). Sensor rows are
last-writer-wins, so any member may add a sensor (it heard a beacon), but a UAV reports a
sensor lost only if the sensor is on its own path (it visits no other), one writer may change
only so many of our rows (a burst, then a slow refill), and the view never grows past its cap.
"""

from __future__ import annotations

from collections.abc import Mapping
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
    not_owner: int = 0  # removals of sensors on another UAV's path
    over_cap: int = 0  # new sensors beyond the view's cap
    future: int = 0  # rows stamped far ahead of our clock

    @property
    def refused(self) -> int:
        return self.foreign_uavs + self.over_budget + self.not_owner + self.over_cap + self.future


def _changes(held: SensorRecord | None, row: SensorRecord) -> bool:
    """Whether merging `row` changes what the planner sees of this sensor."""
    if held is None:
        return True
    if sensor_max(held, row) is held:
        return False
    return (held.present, held.x, held.y) != (row.present, row.x, row.y)


def admit(state: FleetState, delta: FleetState, sender: str, now_ms: int,
          writers: Budgets, now_s: float, owners: Mapping[str, str] | None = None) -> Admitted:
    """The rows of `delta` (from `sender`) that may be merged into `state`.

    `owners`: sensor -> the UAV whose path it is on in our adopted plan. A removal written
    by a UAV (not on an operator's behalf) is taken only for a sensor of its own path.
    """
    owners = owners or {}
    uavs = {u: r for u, r in delta.uavs.items() if u == sender}
    timely = drop_future(FleetState(delta.sensors, {}), now_ms)
    future = len(delta.sensors) - len(timely.sensors)
    room = MAX_SENSORS - len(state.sensors)
    sensors: dict[str, SensorRecord] = {}
    over_budget = over_cap = not_owner = 0
    for k, row in timely.sensors.items():
        held = state.sensors.get(k)
        if _changes(held, row):
            if held is None and room <= 0:
                over_cap += 1
                continue
            if (not row.present and row.reporter != OPS and k in owners
                    and owners[k] != row.stamp.node):
                not_owner += 1
                continue
            if not writers.take(row.stamp.node, now_s):
                over_budget += 1
                continue
            room -= held is None
        sensors[k] = row
    return Admitted(FleetState(sensors, uavs), len(delta.uavs) - len(uavs), over_budget,
                    not_owner, over_cap, future)
