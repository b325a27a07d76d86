"""Pure decisions of the MAVLink vehicle (issue #26): retry schedules, whether the vehicle is
flying, whether it is healthy enough to stay in the fleet. No clock, no link: every input is
an argument, so each rule has unit tests (tests/agent/test_flight_rules.py)."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

# MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4
# Without EXTENDED_SYS_STATE: armed and this high above home (m) counts as flying: over the
# barometer's drift of a copter standing on the ground (~1 m), under any flight altitude.
AIRBORNE_ALT_M = 2.0
ID_NUMBER = re.compile(r"(\d{1,9})$")  # the number a UAV id ends in (uav-7), for its layer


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


def layer_count(base_m: float, step_m: float, max_m: float) -> int:
    """How many layers fit from base up to max, step apart (one without a step)."""
    if step_m <= 0.0 or max_m < base_m:
        return 1
    return math.floor((max_m - base_m) / step_m + 1e-9) + 1


def layer(uavs: Sequence[str], me: str, count: int) -> int | None:
    """This UAV's layer (0 .. count - 1) in a plan with these UAVs, alike in every agent that
    holds the plan; None when the plan has no path for it.

    The number its id ends in (uav-7: 7) modulo `count`, when those of all the plan's UAVs
    are distinct: a UAV then keeps its layer while others leave or join, so the layer of a
    dead UAV's copter, still hovering, is taken by no one. Else (an id without a number, two
    alike modulo `count`) its rank modulo `count`, which moves when a lower id leaves.
    """
    if count < 1:
        raise ValueError(f"Expected count >= 1, got {count}")
    r = rank(uavs, me)
    if r is None:
        return None
    numbers = [ID_NUMBER.search(u) for u in uavs]
    slots = [int(m.group(1)) % count for m in numbers if m is not None]
    if len(slots) == len(uavs) and len(set(slots)) == len(slots):
        return slots[r]
    return r % count


def layer_alt_m(layer: int, base_m: float, step_m: float) -> float:
    """The altitude (m above home) of a layer: base + step x layer."""
    if layer < 0:
        raise ValueError(f"Expected layer >= 0, got {layer}")
    return base_m + max(0.0, step_m) * layer


# ArduCopter's GCS failsafe (ArduCopter/events.cpp failsafe_gcs_check): FS_GCS_ENABLE != 0
# acts once no HEARTBEAT came for FS_GCS_TIMEOUT s from the system id named by MAV_GCS_SYSID
# (4.7 and later) or SYSID_MYGCS (before), once one had come. Our heartbeat carries the
# vehicle's own system id, so it watches this companion only when that parameter names it.
FS_ENABLE, FS_TIMEOUT = "FS_GCS_ENABLE", "FS_GCS_TIMEOUT"
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")


def gcs_sysid(params: Mapping[str, float]) -> tuple[str, float] | None:
    """The GCS sysid parameter the autopilot has (its name and value), or None."""
    return next(((n, params[n]) for n in GCS_SYSID_NAMES if n in params), None)


def failsafe_problems(params: Mapping[str, float], sysid: int, min_timeout_s: float = 2.0
                      ) -> list[str]:
    """Why the autopilot would not act (or would act falsely) when this companion's
    heartbeat (system id `sysid`) stops, from the parameters read (a name missing: not
    answered); empty: it would. A timeout under `min_timeout_s` (two of our 1 Hz heartbeats)
    fires between two heartbeats of a live agent."""
    out: list[str] = []
    enable = params.get(FS_ENABLE)
    if enable is None:
        out.append(f"{FS_ENABLE} unknown (not answered)")
    elif round(enable) == 0:
        out.append(f"{FS_ENABLE}=0 (off)")
    timeout = params.get(FS_TIMEOUT)
    if timeout is not None and timeout < min_timeout_s:
        out.append(f"{FS_TIMEOUT}={timeout:g} s: under {min_timeout_s:g} s it fires between "
                   "two heartbeats of a live agent")
    watched = gcs_sysid(params)
    if watched is None:
        out.append(f"{' / '.join(GCS_SYSID_NAMES)} unknown (not answered)")
    elif round(watched[1]) != sysid:
        out.append(f"{watched[0]}={round(watched[1])}: the failsafe watches that system's "
                   f"heartbeat, not this companion's (sysid {sysid})")
    return out


def failsafe_settings(params: Mapping[str, float], sysid: int, action: int
                      ) -> dict[str, float]:
    """The PARAM_SETs that make the autopilot act on this companion's silence: FS_GCS_ENABLE
    to `action` if it is off (an action chosen already is kept), the GCS sysid parameter it
    has to `sysid`. Only parameters the autopilot answered for are set."""
    out: dict[str, float] = {}
    enable = params.get(FS_ENABLE)
    if enable is not None and round(enable) == 0:
        out[FS_ENABLE] = float(action)
    watched = gcs_sysid(params)
    if watched is not None and round(watched[1]) != sysid:
        out[watched[0]] = float(sysid)
    return out
