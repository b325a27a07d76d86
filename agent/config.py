"""The agent's parameters: one frozen, validated record with presets, loadable from TOML."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TypeVar

# FS_GCS_ENABLE values that act on a lost heartbeat in GUIDED (ArduCopter; 2, "continue in
# AUTO", is deprecated, 0 is off)
FAILSAFE_ACTIONS = {1: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land", 5: "Land",
                    6: "DO_LAND_START or RTL", 7: "Brake or Land"}


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """The autopilot link of `--vehicle mavlink` (agent/mavlink.py; `[mavlink]` in the TOML)."""

    # Altitude above home (m) of the lowest layer: clear of trees and masts. Each UAV flies
    # its own layer (deconfliction, issue #26): alt_m + alt_step_m x its layer, the number
    # its id ends in (or its rank in the plan) modulo the layers up to alt_max_m.
    alt_m: float = 30.0
    # 5 m between layers: twice a copter's vertical hold error in wind plus the barometers'
    # drift between two vehicles (~1-2 m each); 0 puts every UAV at alt_m (no layers).
    alt_step_m: float = 5.0
    # No layer above this (m above home): the usual 120 m (400 ft) ceiling for small UAS.
    alt_max_m: float = 120.0
    # > 0: arm and take off to this height (m) when the first path starts; 0: the operator
    # has the vehicle airborne (in GUIDED) before the agent flies it, the safe default.
    takeoff_alt_m: float = 0.0
    # A target counts as reached within this horizontal distance (m): GPS noise (~1-2 m) plus
    # ArduPilot's own waypoint radius (WPNAV_RADIUS 2 m), so a hovering copter is "there".
    accept_m: float = 3.0
    # No autopilot HEARTBEAT (1 Hz) for this long -> link lost (logged, counted, position
    # stale): three missed heartbeats, ArduPilot's own rule for a silent component.
    link_timeout_s: float = 3.0
    # Start-up wait for the autopilot's HEARTBEAT and first position fix; then exit 2.
    connect_timeout_s: float = 30.0
    # Rate (Hz) asked for GLOBAL_POSITION_INT and the battery: 10 Hz moves a 15 m/s vehicle
    # 1.5 m between fixes, under the acceptance radius, at ~0.5 kB/s of telemetry.
    stream_hz: float = 10.0
    # Leave the fleet (exception 1) at this battery fraction: a quarter is left to fly home
    # and land, above ArduPilot's typical critical-battery failsafe.
    battery_reserve: float = 0.25
    # After a leave: "RTL" (fly home and land, ArduPilot's RTL mode) or "hold" (hover).
    leave_mode: str = "RTL"
    # MAVLink system id of the autopilot to fly; 0: the first autopilot heard.
    sysid: int = 0
    # A target counts as reached only this near its altitude too (m): a copter landed (or
    # still climbing) under a sensor has not visited it.
    accept_alt_m: float = 2.0
    # Health is membership: once flown, a vehicle landed, disarmed or without a position fix
    # for this long (s) leaves the fleet (exception 1); flown by a pilot (not GUIDED) for
    # override_limit_s: a pilot's brief correction does not cost the fleet a UAV.
    unhealthy_after_s: float = 5.0
    override_limit_s: float = 30.0
    # At the agent's end the RTL or hold is re-sent until the autopilot confirms it (mode in
    # its HEARTBEAT, COMMAND_ACK, target echo), at most this long (s), before the link closes.
    confirm_s: float = 3.0
    # A dead agent must not leave its copter hovering (issue #26): at start the agent reads
    # ArduPilot's GCS failsafe (FS_GCS_ENABLE, FS_GCS_TIMEOUT and the GCS sysid it watches,
    # MAV_GCS_SYSID or SYSID_MYGCS) and warns if it would not fire when this companion's
    # heartbeat stops; with set_failsafe (opt-in: it changes the autopilot's parameters) it
    # sets them, FS_GCS_ENABLE to failsafe_action (1: RTL; 3 SmartRTL or RTL, 4 SmartRTL or
    # Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land), each confirmed by PARAM_VALUE.
    set_failsafe: bool = False
    failsafe_action: int = 1
    # The wait for the PARAM_VALUE answers at start (s): ArduPilot answers in milliseconds,
    # a name it does not have (SYSID_MYGCS on 4.7, MAV_GCS_SYSID before) never.
    param_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if self.leave_mode not in ("RTL", "hold"):
            raise ValueError(f"Expected leave_mode 'RTL' or 'hold', got {self.leave_mode!r}")
        if not isinstance(self.set_failsafe, bool):
            raise ValueError(f"Expected set_failsafe true or false, got {self.set_failsafe!r}")
        if self.failsafe_action not in FAILSAFE_ACTIONS:
            raise ValueError(f"Expected failsafe_action one of {sorted(FAILSAFE_ACTIONS)}, "
                             f"got {self.failsafe_action!r}")
        _check_numbers(self, {"sysid": (0, 255), "failsafe_action": (1, 7)}, positive=(
            "alt_m", "alt_max_m", "accept_m", "link_timeout_s", "connect_timeout_s", "stream_hz", "confirm_s",
            "accept_alt_m", "unhealthy_after_s", "override_limit_s", "param_timeout_s"),
            non_negative=("takeoff_alt_m", "alt_step_m"), skip=("leave_mode", "set_failsafe"))
        if self.alt_max_m < self.alt_m:
            raise ValueError(f"Expected alt_max_m >= alt_m, got {self.alt_max_m} < {self.alt_m}")
        if not 0.0 <= self.battery_reserve < 1.0:
            raise ValueError(f"Expected battery_reserve in [0, 1), got {self.battery_reserve}")

    def with_values(self, **values: Any) -> MavlinkConfig:
        """A copy with some fields replaced (validated again)."""
        return _with_values(self, values)


def _check_numbers(cfg: Any, ints: dict[str, tuple[int, int]], positive: tuple[str, ...],
                   non_negative: tuple[str, ...], skip: tuple[str, ...] = ("mavlink",)) -> None:
    """Every field a finite number; `ints` integers in range; the named ones > 0 or >= 0."""
    for name, (lo, hi) in ints.items():
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"Expected {name} an integer in [{lo}, {hi}], got {v!r}")
    for f in fields(cfg):
        if f.name in ints or f.name in skip:
            continue
        v = getattr(cfg, f.name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"Expected {f.name} a finite number, got {v!r}")
    for name in positive:
        if getattr(cfg, name) <= 0:
            raise ValueError(f"Expected {name} > 0, got {getattr(cfg, name)}")
    for name in non_negative:
        if getattr(cfg, name) < 0:
            raise ValueError(f"Expected {name} >= 0, got {getattr(cfg, name)}")


C = TypeVar("C", "AgentConfig", MavlinkConfig)


def _with_values(cfg: C, values: dict[str, Any]) -> C:
    known = {f.name for f in fields(cfg)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"Expected known config keys, got {', '.join(unknown)}")
    return replace(cfg, **values)


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """Timing and behaviour of one agent; every fleet member should run the same values."""

    # 1000 ms: a silent UAV is dropped after 0.77-1.0 s while stalls under 0.6 s never cause a
    # false DELETE (docs/zenoh-notes.md 2); 500 ms would false-trip on a 0.4 s GC or VM pause.
    lease_ms: int = 1000
    # 4 keep-alives per lease, zenoh's default: detection lands in [0.75, 1.0] x lease.
    keep_alive: int = 4
    # ~2 Hz status: heartbeat and anti-entropy trigger at a negligible cost.
    status_interval_s: float = 0.5
    # The whole fleet's periodic statuses per second: a UAV sends one every
    # max(status_interval_s, live UAVs / status_fleet_hz) s (status_period_s), so each UAV
    # receives about this many a second however large the fleet (every UAV at 2 Hz up to 16
    # UAVs), and status_timeout_s stretches by the same factor. Failure detection does not
    # depend on it (the liveliness lease does). 0: status_interval_s whatever the size.
    status_fleet_hz: float = 32.0
    # A UAV whose token is still present but whose status stopped this long ago is dropped:
    # the second signal, well past any lease so it never races the liveliness DELETE, and
    # 10 heartbeats so that 30 % in-agent loss (--sim-control) drops one in ~10^5 windows.
    status_timeout_s: float = 5.0
    # Wait this long after the view changes before replanning, so simultaneous changes
    # (kill -9 DELETEs reach 16 agents within ~15 ms of each other) are planned once; small
    # against the 150 ms convergence target.
    settle_s: float = 0.015
    # Extra delay per rank (position of this UAV in the sorted live ids) before it replans:
    # the lowest-ranked live UAV plans first and the others cancel when its plan arrives.
    # On 2 cores a plan took up to 90 ms to reach 15 peers, so 40 ms let rank 1 replan in
    # vain; the fallback only matters when rank 0 is stalled, which costs a lease anyway.
    rank_delay_s: float = 0.1
    # Before the first epoch-0 plan the membership view must stay unchanged this long: a
    # freshly opened session sees a partial view (docs/zenoh-notes.md 7).
    initial_settle_s: float = 1.0
    # Minimum time between two anti-entropy state queries to the same peer: bounds traffic
    # when digests differ for a while (a query is in flight, a merge is propagating).
    anti_entropy_interval_s: float = 0.5
    # Timeout of a zenoh query (plans, state, field, data): loopback answers in ~1 ms.
    query_timeout_s: float = 1.0
    # Cruise speed of the simulated vehicle (m/s) and the time-scale factor of the mission.
    speed_mps: float = 20.0
    time_scale: float = 1.0
    # Full fuel (seconds of flight) and the reserve at which the UAV leaves to refuel.
    fuel_s: float = 3600.0
    fuel_reserve_s: float = 60.0
    # Vehicle update period in (wall) seconds: 4 Hz keeps an idle agent's wake-ups low.
    step_s: float = 0.25
    # Sensors silent on this many consecutive visits are reported lost (two: one lost reply is no loss).
    silent_visits: int = 2
    # Radius (m) within which a sensor counts as visited.
    visit_radius_m: float = 1.0
    # Sizes bounding what a peer can make us keep.
    max_payload_bytes: int = 1 << 20
    # Planner exponent a of C = sum D_k^a (the paper's default 4).
    exponent: float = 4.0
    # ---- refinement: the full search after a change, as agreed epochs ----
    # The UAV last in the sorted live ids refines the plan held once the view has been quiet
    # this long (planner.refine at the default effort, on the worker thread: 1.5-3 s for 124
    # sensors), publishing it as the next epoch if it cuts C by refine_min_gain, moving at
    # most refine_moved_share of the sensors between UAVs; at most refine_max_epochs times
    # per change. On field124 two such epochs bring a fast first plan (1.19-1.31 x the
    # default plan) to 1.000 (benchmarks/RESULTS.md, Refinement).
    refine_quiet_s: float = 1.0
    refine_min_gain: float = 0.005
    refine_moved_share: float = 0.5
    refine_max_epochs: int = 3
    # ---- what a peer that lies can make us do (docs/SECURITY.md) ----
    # A plan whose parent we do not hold (a joiner, a healed partition) is adopted when its
    # cost is at most this multiple of our own plan's: two honest adaptations of different
    # parents measured within it; an all-on-one-UAV plan costs K**(a-1) times a balanced one.
    plan_cost_bound: float = 1.5
    # A plan that does not match our view (a DELETE or a sensor we have not seen yet) waits
    # this long for the view to catch up; the slowest membership signal is status_timeout_s.
    candidate_ttl_s: float = 5.0
    # Plans we take from one proposer: a burst, then a rate (a flood is dropped, counted).
    plan_burst: int = 20
    plan_rate_hz: float = 5.0
    # A proposer whose plan provably is not what it claims is ignored this long.
    penalty_s: float = 30.0
    # The planner counts this many sensors one UAV reports new (or moved) and this many it
    # reports lost, the first in stamp order; later ones are left out of the plan. An honest
    # UAV reports a few in a mission (a beacon, two silent visits); a lying member could
    # otherwise fill or empty the field in one message. Operators' commands are not capped.
    sensor_additions_cap: int = 64
    sensor_removals_cap: int = 16
    # A UAV may report a new sensor (a beacon it heard) only within the field it started from
    # grown by this share of the field's diagonal, and at least by area_margin_min_m: a
    # beacon claimed 1e8 m away would send a UAV off for good (an operator may add anywhere).
    area_margin: float = 0.5
    area_margin_min_m: float = 1000.0
    # An operator command more than this far from our clock is refused (no replays).
    ops_max_age_s: float = 60.0
    # Statuses go out at most this often, however many plans are adopted meanwhile.
    status_min_gap_s: float = 0.05
    # --vehicle mavlink: the autopilot link's own section ([mavlink] in the TOML)
    mavlink: MavlinkConfig = field(default_factory=lambda: MavlinkConfig())

    def __post_init__(self) -> None:
        ints = {"lease_ms": (100, 60_000), "keep_alive": (1, 100), "silent_visits": (1, 100),
                "max_payload_bytes": (1024, 1 << 28), "plan_burst": (1, 10_000),
                "sensor_additions_cap": (0, 1_000_000), "sensor_removals_cap": (0, 1_000_000),
                "refine_max_epochs": (0, 100)}
        if not isinstance(self.mavlink, MavlinkConfig):
            raise ValueError(f"Expected mavlink a MavlinkConfig, got {type(self.mavlink).__name__}")
        _check_numbers(self, ints, positive=(
            "status_interval_s", "status_timeout_s", "query_timeout_s", "speed_mps", "time_scale",
            "step_s", "visit_radius_m", "anti_entropy_interval_s", "candidate_ttl_s",
            "plan_rate_hz", "ops_max_age_s", "refine_quiet_s"),
            non_negative=("settle_s", "rank_delay_s", "initial_settle_s", "fuel_reserve_s",
                          "penalty_s", "status_min_gap_s", "status_fleet_hz", "area_margin",
                          "area_margin_min_m", "refine_min_gain", "refine_moved_share"))
        if self.plan_cost_bound < 1.0:
            raise ValueError(f"Expected plan_cost_bound >= 1, got {self.plan_cost_bound}")
        if self.fuel_s <= self.fuel_reserve_s:
            raise ValueError(f"Expected fuel_s > fuel_reserve_s, got {self.fuel_s} <= {self.fuel_reserve_s}")
        if not 1.0 <= self.exponent <= 64.0:
            raise ValueError(f"Expected exponent in [1, 64], got {self.exponent}")

    @property
    def lease_s(self) -> float:
        return self.lease_ms / 1000.0

    def status_period_s(self, live: int) -> float:
        """Seconds between this UAV's periodic statuses in a fleet of `live` UAVs."""
        if self.status_fleet_hz <= 0:
            return self.status_interval_s
        return max(self.status_interval_s, live / self.status_fleet_hz)

    def status_timeout_for(self, live: int) -> float:
        """status_timeout_s stretched as the status period is (the same number of beats)."""
        return self.status_timeout_s * self.status_period_s(live) / self.status_interval_s

    def with_values(self, **values: Any) -> AgentConfig:
        """A copy with some fields replaced (validated again)."""
        return _with_values(self, values)


DEFAULT = AgentConfig()
# For tests and the harness: a faster mission and a shorter first-plan wait; the lease stays
# at 1000 ms because a shorter one false-trips under the load of 16 agents on 2 cores.
FAST = AgentConfig(initial_settle_s=0.6, speed_mps=50.0, time_scale=10.0, status_interval_s=0.5)
PRESETS = {"default": DEFAULT, "fast": FAST}


def load_toml(path: Path, base: AgentConfig = DEFAULT) -> tuple[AgentConfig, dict[str, Any]]:
    """Read a TOML file: `[agent]` keys update `base`, `[mavlink]` its autopilot section; the
    other top-level keys and tables are returned (flags, `[tls]`)."""
    with path.open("rb") as fh:
        doc = tomllib.load(fh)
    section = doc.pop("agent", {})
    mavlink = doc.pop("mavlink", {})
    for name, table in (("agent", section), ("mavlink", mavlink)):
        if not isinstance(table, dict):
            raise ValueError(f"Expected an [{name}] table in {path}, got {type(table).__name__}")
    preset = section.pop("preset", None)
    insecure_of(section, path)  # `insecure = true`: the agent's choice, not an AgentConfig field
    section.pop("insecure", None)
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"Expected preset one of {sorted(PRESETS)}, got {preset!r}")
        base = PRESETS[preset]
    if "mavlink" in section:
        raise ValueError("Expected the autopilot's keys in a [mavlink] table, not in [agent]")
    cfg = base.with_values(**section)
    return cfg.with_values(mavlink=cfg.mavlink.with_values(**mavlink)), doc


def insecure_of(section: dict[str, Any], path: Path) -> bool:
    """`[agent] insecure = true` (a TOML bool; ValueError otherwise): run without TLS, as
    `uav-agent --insecure` does (agent/insecure.py)."""
    v = section.get("insecure", False)
    if not isinstance(v, bool):
        raise ValueError(f"Expected [agent] insecure true or false in {path}, got {v!r}")
    return v


def toml_insecure(path: Path) -> bool:
    """Whether the agent TOML at `path` says `[agent] insecure = true` (ValueError: not a
    bool)."""
    with path.open("rb") as fh:
        section = tomllib.load(fh).get("agent", {})
    return isinstance(section, dict) and insecure_of(section, path)


def to_toml(cfg: AgentConfig) -> str:
    """`cfg` as TOML that load_toml reads back to an equal record (every field written)."""
    def table(name: str, record: Any) -> list[str]:
        out = [f"[{name}]"]
        for f in fields(record):
            v = getattr(record, f.name)
            if isinstance(v, MavlinkConfig):
                continue
            out.append(f"{f.name} = {_toml_value(v)}")
        return out

    return "\n".join([*table("agent", cfg), "", *table("mavlink", cfg.mavlink)]) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form; inf and nan never pass validation
    return str(v)
