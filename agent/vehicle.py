"""The vehicle behind a small protocol (a MAVLink autopilot can replace it), and a simulation."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

Point = tuple[float, float]


class Vehicle(Protocol):
    """What the agent asks of a vehicle: where it is, how much fuel is left, where to go."""

    @property
    def position(self) -> Point:
        """Where the vehicle is (m, local frame)."""

    @property
    def fuel(self) -> float:
        """Fuel left as a fraction of a full tank, in [0, 1]."""

    @property
    def unhealthy(self) -> str | None:
        """Why the vehicle can no longer serve the fleet (landed, disarmed, ...), or None."""

    def goto(self, target: Point | None) -> None:
        """Fly to `target`; None: hold position."""

    def set_layer(self, layer: int) -> float | None:
        """Fly at altitude layer `layer` (agent/flight_rules.py `layer`, from the adopted
        plan) from the next goto on; its altitude (m above home), or None without one."""

    def step(self, dt_s: float) -> bool:
        """Advance `dt_s` wall seconds; True when the target was reached in this step."""


@dataclass
class SimVehicle:
    """Point-mass kinematics at constant speed; mission time runs `time_scale` x wall time."""

    speed_mps: float = 20.0
    time_scale: float = 1.0
    fuel_s: float = 3600.0  # seconds of flight on a full tank (mission time)
    start: Point = (0.0, 0.0)
    burn_idle: float = 0.2  # hovering costs a fifth of cruising
    _pos: Point = field(init=False)
    _fuel_left_s: float = field(init=False)
    _target: Point | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_mps) and self.speed_mps > 0):
            raise ValueError(f"Expected speed_mps > 0, got {self.speed_mps}")
        if not (math.isfinite(self.time_scale) and self.time_scale > 0):
            raise ValueError(f"Expected time_scale > 0, got {self.time_scale}")
        if not (math.isfinite(self.fuel_s) and self.fuel_s > 0):
            raise ValueError(f"Expected fuel_s > 0, got {self.fuel_s}")
        self._pos = (float(self.start[0]), float(self.start[1]))
        self._fuel_left_s = self.fuel_s

    @property
    def position(self) -> Point:
        return self._pos

    @property
    def fuel(self) -> float:
        return max(0.0, self._fuel_left_s / self.fuel_s)

    @property
    def target(self) -> Point | None:
        return self._target

    @property
    def unhealthy(self) -> str | None:
        return None  # the simulation only runs out of fuel

    def goto(self, target: Point | None) -> None:
        self._target = target

    def set_layer(self, layer: int) -> float | None:
        return None  # the simulation is 2-D: no altitude to separate UAVs by

    def step(self, dt_s: float) -> bool:
        """Advance `dt_s` wall seconds; True when the target is reached during this step."""
        mission_dt = dt_s * self.time_scale
        if self._target is None:
            self._fuel_left_s -= mission_dt * self.burn_idle
            return False
        dx, dy = self._target[0] - self._pos[0], self._target[1] - self._pos[1]
        dist = math.hypot(dx, dy)
        reach = self.speed_mps * mission_dt
        if dist <= reach:
            used = dist / self.speed_mps  # > 0: checked in __post_init__
            self._fuel_left_s -= used + (mission_dt - used) * self.burn_idle
            self._pos = self._target
            return True
        self._fuel_left_s -= mission_dt
        self._pos = (self._pos[0] + dx / dist * reach, self._pos[1] + dy / dist * reach)
        return False
