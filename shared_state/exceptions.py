"""The paper's exceptions: how a plan differs from the current view (UAVs and sensors gone or new)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from shared_state.canonical import brief
from shared_state.plan import PlanRecord


@dataclass(frozen=True, slots=True)
class Exceptions:
    """What changed between a plan and the view, as sorted id tuples; falsy when nothing did.

    Field order follows the paper's exceptions 1-4 (the planner applies them in this order).
    """

    uavs_left: tuple[str, ...] = ()
    uavs_entered: tuple[str, ...] = ()
    sensors_left: tuple[str, ...] = ()
    sensors_entered: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("uavs_left", "uavs_entered", "sensors_left", "sensors_entered"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or list(v) != sorted(set(v)):
                raise ValueError(f"Expected {name} a sorted tuple of unique ids, got {brief(v)}")

    def __bool__(self) -> bool:
        return bool(self.uavs_left or self.uavs_entered or self.sensors_left
                    or self.sensors_entered)

    def count(self) -> int:
        """The number of individual changes (UAVs plus sensors)."""
        return (len(self.uavs_left) + len(self.uavs_entered) + len(self.sensors_left)
                + len(self.sensors_entered))


def exceptions(
    plan: PlanRecord | None,
    sensors: Mapping[str, tuple[float, float]] | Iterable[str],
    live_uavs: Iterable[str],
) -> Exceptions:
    """Compare `plan` with the view: live UAVs (from liveliness) and present sensors.

    With no plan yet, every live UAV and every sensor has "entered". The agent replans
    exactly when the result is non-empty.
    """
    have_sensors = set(sensors)
    live = set(live_uavs)
    if plan is None:
        return Exceptions((), tuple(sorted(live)), (), tuple(sorted(have_sensors)))
    planned_uavs = set(plan.uavs())
    planned_sensors = {s for p in plan.paths for s in p.sensors}
    return Exceptions(
        uavs_left=tuple(sorted(planned_uavs - live)),
        uavs_entered=tuple(sorted(live - planned_uavs)),
        sensors_left=tuple(sorted(planned_sensors - have_sensors)),
        sensors_entered=tuple(sorted(have_sensors - planned_sensors)),
    )
