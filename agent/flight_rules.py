"""Pure decisions of the MAVLink vehicle (issue #26): retry schedules, whether the vehicle is
flying, whether it is healthy enough to stay in the fleet. No clock, no link: every input is
an argument, so each rule has unit tests (tests/agent/test_flight_rules.py)."""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Mapping, Sequence

from shared_state.checks import MAX_TIME_MS
from shared_state.model import UavRecord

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


def preferred(uav: str, count: int) -> int:
    """The layer a UAV asks for: the number its id ends in modulo `count` (uav-7: 7), or for
    an id without one a hash of the id modulo `count` (the same in every process)."""
    m = ID_NUMBER.search(uav)
    if m is not None:
        return int(m.group(1)) % count
    return int.from_bytes(hashlib.blake2b(uav.encode(), digest_size=8).digest(), "big") % count


def layers(uavs: Sequence[str], rows: Mapping[str, UavRecord], count: int
           ) -> dict[str, int]:
    """Each planned UAV's layer (0 .. count - 1) in a plan with these UAVs, given the view's
    UAV rows; alike in every agent that holds the plan and the rows.

    A row of a UAV the plan leaves out (dead, leaving, not yet planned; not "gone") is an
    obstacle: its copter may still hover or fly home at its layer, so that layer is taken by
    no one while the row is in the view (issue #26). Planned UAVs and obstacles take layers
    in the order they started (their rows' incarnation, then id), so the layers of those
    already flying never change when another dies (it stays where it was, an obstacle) or
    joins (it comes last): each takes its `preferred` layer if free, else the next free one
    above it (cyclically). When the planned UAVs and obstacles outnumber the
    layers, the obstacles silent longest (oldest `time_ms`) give theirs up first; beyond
    `count` planned UAVs, the ones left over share by rank (index in the plan) modulo `count`.
    """
    if count < 1:
        raise ValueError(f"Expected count >= 1, got {count}")
    planned = set(uavs)
    obstacles = sorted((r for u, r in rows.items() if u not in planned and r.status != "gone"),
                       key=lambda r: (-r.time_ms, r.id))[:max(0, count - len(planned))]

    def started(u: str) -> tuple[int, str]:  # a planned UAV without a row yet comes last
        r = rows.get(u)
        return (r.incarnation if r is not None else MAX_TIME_MS + 1, u)

    taken: set[int] = set()
    out: dict[str, int] = {}
    rank = {u: i for i, u in enumerate(uavs)}
    for u in sorted(planned | {r.id for r in obstacles}, key=started):
        first = preferred(u, count)
        want = next((n % count for n in range(first, first + count) if n % count not in taken),
                    None)
        if want is None:  # more planned UAVs than layers: the rest share
            if u in planned:
                out[u] = rank[u] % count
            continue
        taken.add(want)
        if u in planned:
            out[u] = want
    return out


def layer(uavs: Sequence[str], me: str, count: int,
          rows: Mapping[str, UavRecord] | None = None) -> int | None:
    """This UAV's layer (see `layers`); None when the plan has no path for it."""
    return layers(uavs, rows if rows is not None else {}, count).get(me)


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
