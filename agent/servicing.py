"""Flying the path and servicing its sensors (DESIGN.md 5), pure: no clock, no radio.

The vehicle reports each step (position, fuel, arrival); this module decides where to fly
next, when to uplink from a sensor, what to forward to the ground station, when a silent
sensor is lost, and when the tank reaches its reserve. A sensor keeps every reading until
the ground station's acknowledgement comes back to it, so a UAV lost mid-path loses nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from agent.events import Effect, ForwardData, Goto, Point, QueryField
from shared_state.links import MAX_READINGS, Reading


@dataclass
class PathFollower:
    """Flies a closed path of sensors in a loop, from a start chosen by `follow`."""

    sensors: tuple[str, ...] = ()
    points: tuple[Point, ...] = ()
    index: int = -1
    step: int = 1  # +1: in the path's order; -1: the same closed path the other way round

    def follow(self, sensors: Sequence[str], points: Sequence[Point], at: Point,
               served: Mapping[str, int] | None = None, visits: int = 0) -> str | None:
        """Switch to a new path; return the sensor to fly to first, or None (no path).

        `served` maps a sensor to the number of the visit that last serviced it, `visits`
        is the number of visits so far. After a replan the flight goes on where it was
        (issue #26 item 8: the nearest sensor may be the one just serviced, a U-turn):
        - the sensor serviced last is on the new path: fly to its neighbour on the path,
          the one serviced longer ago (never counts as longest), then the nearer, then the
          next in path order; the loop goes on in that direction;
        - else the nearest sensor not serviced within the last lap (the path's length in
          visits), or when every one was, the one serviced longest ago; the loop goes on
          towards its neighbour serviced longer ago.
        Deterministic: ties go to the lower index and the path's order.
        """
        self.sensors, self.points = tuple(sensors), tuple(points)
        n = len(self.points)
        if n == 0:
            self.index, self.step = -1, 1
            return None
        seen = served or {}
        d = [math.hypot(p[0] - at[0], p[1] - at[1]) for p in self.points]  # no underflow of squares

        def age(i: int) -> float:  # visits since sensor i was serviced (never: infinite)
            v = seen.get(self.sensors[i])
            return math.inf if v is None else float(visits - v)

        last = next((i for i in range(n) if age(i) == 0.0), None) if visits > 0 else None
        if last is None or n == 1:
            fresh = [i for i in range(n) if age(i) >= n]
            if fresh:
                self.index = min(fresh, key=lambda i: (d[i], i))
            else:
                self.index = min(range(n), key=lambda i: (-age(i), d[i], i))
            ahead, back = (self.index + 1) % n, (self.index - 1) % n
            self.step = -1 if age(back) > age(ahead) else 1
            return self.sensors[self.index]
        ahead, back = (last + 1) % n, (last - 1) % n
        if (-age(back), d[back]) < (-age(ahead), d[ahead]):
            self.index, self.step = back, -1
        else:
            self.index, self.step = ahead, 1
        return self.sensors[self.index]

    def current(self) -> tuple[str, Point] | None:
        """The sensor being flown to, and where it is."""
        if self.index < 0:
            return None
        return self.sensors[self.index], self.points[self.index]

    def advance(self) -> tuple[str, Point] | None:
        """The next sensor on the closed path (wrapping around), in the flown direction."""
        if self.index < 0:
            return None
        self.index = (self.index + self.step) % len(self.points)
        return self.sensors[self.index], self.points[self.index]


@dataclass
class Servicing:
    """One UAV's flight along its path and its store-and-forward of sensor readings."""

    silent_visits: int  # a sensor silent on this many consecutive visits is lost
    reserve: float  # fuel fraction at which the UAV leaves the fleet (exception 1)
    service: bool = True  # uplink at each sensor (off when no sensor field runs)
    position: Point = (0.0, 0.0)
    fuel: float = 1.0
    follower: PathFollower = field(default_factory=PathFollower)
    silent: dict[str, int] = field(default_factory=dict)  # consecutive silent visits
    acks: dict[str, int] = field(default_factory=dict)  # ground ack to carry to the sensor
    held: dict[str, dict[int, Reading]] = field(default_factory=dict)  # not yet acked
    fuel_low: bool = False
    visits: int = 0  # arrivals so far
    served: dict[str, int] = field(default_factory=dict)  # sensor -> the visit that serviced it

    def follow(self, sensors: Sequence[str], points: Sequence[Point]) -> list[Effect]:
        """Fly this closed path, going on from the sensor serviced last (see
        PathFollower.follow); an empty path: hold."""
        first = self.follower.follow(sensors, points, self.position, self.served, self.visits)
        cur = self.follower.current()
        return [Goto(cur[1] if cur is not None and first is not None else None)]

    def stepped(self, position: Point, fuel: float, arrived: bool) -> tuple[list[Effect], bool]:
        """A vehicle step: the uplink and next target on arrival, and whether the tank has
        just reached its reserve (True once)."""
        self.position, self.fuel = position, fuel
        out: list[Effect] = []
        cur = self.follower.current()
        if arrived and cur is not None:
            self.visits += 1
            self.served[cur[0]] = self.visits
            if self.service:
                out.append(QueryField(cur[0], self.acks.get(cur[0], -1)))
            nxt = self.follower.advance()
            out.append(Goto(nxt[1] if nxt is not None else None))
        low = not self.fuel_low and fuel <= self.reserve
        self.fuel_low = self.fuel_low or low
        return out, low

    def replied(self, sensor: str, readings: Sequence[Reading]) -> list[Effect]:
        """The sensor answered: hold what is not yet acknowledged and forward it, oldest first,
        in batches the wire accepts (after a long ground outage the rest follows later)."""
        self.silent.pop(sensor, None)
        held = self.held.setdefault(sensor, {})
        upto = self.acks.get(sensor, -1)
        for r in readings:
            if r.seq > upto:
                held[r.seq] = r
        if not held:
            return []
        oldest = sorted(held)[:MAX_READINGS]
        return [ForwardData(sensor, tuple(held[s] for s in oldest))]

    def silent_visit(self, sensor: str) -> bool:
        """The sensor did not answer; True when this makes it lost (the count restarts)."""
        n = self.silent.get(sensor, 0) + 1
        if n < self.silent_visits:
            self.silent[sensor] = n
            return False
        self.silent.pop(sensor, None)
        return True

    def acked(self, sensor: str, upto: int) -> None:
        """The ground station stored every reading of `sensor` up to `upto`: drop them."""
        self.acks[sensor] = max(self.acks.get(sensor, -1), upto)
        held = self.held.get(sensor, {})
        for s in [s for s in held if s <= upto]:
            del held[s]

    def state(self, leaving: bool) -> str:
        """The state our status shows: leaving, active (on a path) or holding."""
        if leaving:
            return "leaving"
        return "active" if self.follower.current() is not None else "holding"
