"""Pure decisions of the MAVLink vehicle (issue #26): retry schedules, whether the vehicle is
flying, whether it is healthy enough to stay in the fleet. No clock, no link: every input is
an argument, so each rule has unit tests (tests/agent/test_flight_rules.py)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

# MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4
# Without EXTENDED_SYS_STATE: armed and this high above home (m) counts as flying: over the
# barometer's drift of a copter standing on the ground (~1 m), under any flight altitude.
AIRBORNE_ALT_M = 2.0


def backoff_s(attempt: int, base_s: float, cap_s: float) -> float:
    """The wait after the `attempt`-th try (1-based): base, 2 base, 4 base, ... at most cap."""
    if attempt < 1:
        return 0.0
    return min(cap_s, base_s * 2.0 ** min(attempt - 1, 60))


def schedule_s(attempts: int, base_s: float, cap_s: float) -> float:
    """How long `attempts` tries take with `backoff_s` between them (the last one's wait too)."""
    return sum(backoff_s(n, base_s, cap_s) for n in range(1, attempts + 1))


def airborne(armed: bool, rel_alt_m: float, landed_state: int | None) -> bool:
    """Flying: armed, and the autopilot's land detector says in the air (EXTENDED_SYS_STATE),
    or without one, AIRBORNE_ALT_M above home."""
    if not armed:
        return False
    if landed_state in (IN_AIR, TAKEOFF, LANDING):
        return True
    if landed_state == ON_GROUND:
        return False
    return math.isfinite(rel_alt_m) and rel_alt_m >= AIRBORNE_ALT_M


def since(previous: Mapping[str, float], conditions: Mapping[str, bool], now: float
          ) -> dict[str, float]:
    """When each condition that holds now started holding (kept from `previous`, else now);
    the conditions that do not hold are dropped."""
    return {name: previous.get(name, now) for name, holds in conditions.items() if holds}


def unhealthy(started: Mapping[str, float], now: float, limits: Mapping[str, float]
              ) -> str | None:
    """The first condition (in `limits` order) that has held for at least its limit, or None."""
    for name, limit in limits.items():
        t = started.get(name)
        if t is not None and now - t >= limit:
            return name
    return None


def rank(uavs: Sequence[str], me: str) -> int | None:
    """This UAV's rank in a plan: the index of its path in the plan's order (sorted by UAV
    id), alike in every agent that holds the plan; None when the plan has no path for it."""
    return uavs.index(me) if me in uavs else None


def layer_alt_m(rank: int, base_m: float, step_m: float, max_m: float) -> tuple[int, float]:
    """The layer of the UAV of `rank` and its altitude (m above home): base + step x layer,
    the layers being those from base up to max; ranks past the highest wrap round (with more
    UAVs than layers two UAVs share one, the lowest ranks apart)."""
    if rank < 0:
        raise ValueError(f"Expected rank >= 0, got {rank}")
    if step_m <= 0.0:
        return 0, base_m
    layers = math.floor((max_m - base_m) / step_m + 1e-9) + 1
    layer = rank % max(1, layers)
    return layer, base_m + step_m * layer
