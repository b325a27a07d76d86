"""Scenarios as data: fleet, field, timing and a schedule of fault records, parsed from TOML."""

from __future__ import annotations

import random
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from shared_state.plan import ID_RE

FAULT_KINDS = (
    "kill9", "sigstop", "sigcont", "leave", "join", "sensors_die", "sensors_add",
    "loss", "delay", "hostile", "partition", "heal", "pilot_mode", "battery",
)
# Faults aimed at one UAV process; the others take a list, a group split or nothing.
UAV_FAULTS = ("kill9", "sigstop", "sigcont", "leave", "pilot_mode", "battery")
# Faults done to a UAV's autopilot (its pilot, its battery): MAVLink vehicles only.
AUTOPILOT_FAULTS = ("pilot_mode", "battery")
VEHICLES = ("sim", "mavlink")
# what a pilot's switch may select (ArduCopter's names; GUIDED is the agent's own)
PILOT_MODES = ("LOITER", "ALT_HOLD", "POSHOLD", "BRAKE", "STABILIZE", "RTL", "LAND")
HOSTILE_MODES = ("malformed", "oversized", "replay", "spoof")
DATA_DIR = Path(__file__).resolve().parent / "data"


class ScenarioError(ValueError):
    """A scenario file or record that breaks the scenario schema."""


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault record: at `t_s` after the fleet first converged, do `kind` to `target`."""

    t_s: float
    kind: str
    target: str = ""
    args: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.0 <= self.t_s < 3600.0:
            raise ScenarioError(f"Expected fault t_s in [0, 3600), got {self.t_s}")
        if self.kind not in FAULT_KINDS:
            raise ScenarioError(f"Expected fault kind in {FAULT_KINDS}, got {self.kind!r}")
        if self.kind in (*UAV_FAULTS, "join") and not ID_RE.match(self.target):
            raise ScenarioError(f"Expected a UAV id as target of {self.kind}, got {self.target!r}")
        if self.kind == "pilot_mode" and self.args.get("mode", "LOITER") not in PILOT_MODES:
            raise ScenarioError(f"Expected pilot_mode mode in {PILOT_MODES}, got "
                                f"{self.args.get('mode')!r}")
        for key, lo, hi in (("pct", 0.0, 100.0), ("drain_pct_s", 0.0, 100.0),
                            ("duration_s", 0.0, 3600.0)):
            v = self.args.get(key, lo)
            if self.kind in AUTOPILOT_FAULTS and (
                    isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi):
                raise ScenarioError(f"Expected {self.kind} {key} in [{lo:g}, {hi:g}], got {v!r}")

    def to_map(self) -> dict[str, Any]:
        """The record as a plain map (history and results carry exactly this)."""
        return {"t_s": self.t_s, "kind": self.kind, "target": self.target, "args": dict(self.args)}


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole run: `uavs` agents over `sensors` of `field`, then `faults`, then recovery."""

    name: str
    uavs: int
    field: str = "field124"
    sensors: int = 0  # 0 = every sensor of the field; else the first n by id (small fleets)
    time_scale: float = 100.0  # simulated s per wall s: a 20 km path is flown in 8 s
    speed_mps: float = 25.0
    reading_interval_s: float = 0.5  # wall seconds between readings of one sensor
    converge_timeout_s: float = 30.0
    recovery_s: float = 15.0  # after the last fault, the fleet has this long to agree again
    lease_ms: int = 1000
    seed: int = 0
    netns: str = "auto"  # auto: namespaces when root; on: require root; off: in-agent filters
    # sim: simulated kinematics; mavlink: every agent flies an autopilot over MAVLink (the fake
    # one of sim_harness.autopilot, or ArduCopter SITL with `sitl`), in real time: time_scale
    # does not apply and speed_mps is the fake autopilot's speed
    vehicle: str = "sim"
    sitl: str = ""  # a path to an arducopter SITL binary: one instance per UAV (netns, root)
    # the separation check's limit: two airborne copters never closer than this (3-D, m);
    # the layers are 5 m apart, so a pass means no one left its layer near another copter
    min_separation_m: float = 3.0
    faults: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        if not 1 <= self.uavs <= 64:
            raise ScenarioError(f"Expected uavs in [1, 64], got {self.uavs}")
        if self.sensors < 0:
            raise ScenarioError(f"Expected sensors >= 0, got {self.sensors}")
        for name in ("time_scale", "speed_mps", "reading_interval_s", "converge_timeout_s"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"Expected {name} > 0, got {getattr(self, name)}")
        if self.recovery_s < 0:
            raise ScenarioError(f"Expected recovery_s >= 0, got {self.recovery_s}")
        if not 200 <= self.lease_ms <= 60_000:
            raise ScenarioError(f"Expected lease_ms in [200, 60000], got {self.lease_ms}")
        if self.netns not in ("auto", "on", "off"):
            raise ScenarioError(f"Expected netns auto, on or off, got {self.netns!r}")
        if list(self.faults) != sorted(self.faults, key=lambda f: f.t_s):
            raise ScenarioError("Expected faults sorted by t_s")
        if self.vehicle not in VEHICLES:
            raise ScenarioError(f"Expected vehicle in {VEHICLES}, got {self.vehicle!r}")
        if not isinstance(self.sitl, str):
            raise ScenarioError(f"Expected sitl a path string, got {self.sitl!r}")
        if self.sitl and self.vehicle != "mavlink":
            raise ScenarioError("Expected vehicle = \"mavlink\" with sitl")
        if not 0.0 <= self.min_separation_m < 1000.0:
            raise ScenarioError(f"Expected min_separation_m in [0, 1000), got {self.min_separation_m}")
        wrong = sorted({f.kind for f in self.faults if f.kind in AUTOPILOT_FAULTS}
                       if self.vehicle != "mavlink" else set())
        if wrong:
            raise ScenarioError(f"Expected vehicle = \"mavlink\" for faults {wrong}")

    def uav_ids(self) -> list[str]:
        """The initial fleet: uav-0 .. uav-(n-1)."""
        return [f"uav-{i}" for i in range(self.uavs)]

    def field_path(self) -> Path:
        """The sensors CSV: a name of a file under sim_harness/data or a path."""
        p = Path(self.field)
        return p if p.suffix else DATA_DIR / f"{self.field}.csv"

    def duration_s(self) -> float:
        """Wall time of the fault phase plus recovery (the initial convergence comes before)."""
        return (self.faults[-1].t_s if self.faults else 0.0) + self.recovery_s


def _fault(m: Any) -> Fault:
    if not isinstance(m, Mapping):
        raise ScenarioError(f"Expected a fault table, got {type(m).__name__}")
    unknown = sorted(set(m) - {"t_s", "kind", "target", "args"})
    if unknown:
        raise ScenarioError(f"Expected fault keys t_s, kind, target, args, got {unknown}")
    t_s = m.get("t_s")
    if isinstance(t_s, bool) or not isinstance(t_s, int | float):
        raise ScenarioError(f"Expected a number for fault t_s, got {t_s!r}")
    args = m.get("args", {})
    if not isinstance(args, Mapping):
        raise ScenarioError(f"Expected a table for fault args, got {args!r}")
    return Fault(float(t_s), str(m.get("kind")), str(m.get("target", "")), dict(args))


def scenario_from_map(m: Mapping[str, Any]) -> Scenario:
    """Validate a parsed TOML document and return the scenario."""
    fields = set(Scenario.__dataclass_fields__) - {"faults"}
    unknown = sorted(set(m) - fields - {"fault"})
    if unknown:
        raise ScenarioError(f"Expected scenario keys among {sorted(fields)}, got {unknown}")
    raw = m.get("fault", [])
    if not isinstance(raw, Sequence):
        raise ScenarioError("Expected [[fault]] tables")
    faults = tuple(sorted((_fault(f) for f in raw), key=lambda f: f.t_s))
    kwargs = {k: m[k] for k in fields if k in m}
    if "name" not in kwargs or "uavs" not in kwargs:
        raise ScenarioError("Expected a scenario with name and uavs")
    try:
        return Scenario(faults=faults, **kwargs)
    except TypeError as e:
        raise ScenarioError(f"Expected scenario values of the right type: {e}") from e


def load_scenario(path: Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"Expected valid TOML in {path}: {e}") from e
    return scenario_from_map(doc)


def random_scenario(seed: int, n_faults: int, uavs: int = 5, sensors: int = 40) -> Scenario:
    """A seeded random fault schedule that keeps at least two UAVs alive and heals at the end."""
    if n_faults < 0:
        raise ValueError(f"Expected n_faults >= 0, got {n_faults}")
    rng = random.Random(seed)  # explicit, seeded: the same seed gives the same schedule
    live = [f"uav-{i}" for i in range(uavs)]
    stopped: list[str] = []
    next_uav, next_sensor, t = uavs, 0, 0.0
    faults: list[Fault] = []
    kinds = ["kill9", "sigstop", "leave", "join", "sensors_die", "sensors_add", "loss",
             "delay", "hostile", "partition"]
    partitioned = False
    for _ in range(n_faults):
        t += round(rng.uniform(2.0, 4.0), 2)
        kind = rng.choice(kinds)
        if kind in ("kill9", "sigstop", "leave") and len(live) <= 2:
            kind = "join"
        if kind == "join":
            uav = f"uav-{next_uav}"
            next_uav += 1
            live.append(uav)
            faults.append(Fault(t, "join", uav))
        elif kind in ("kill9", "sigstop", "leave"):
            victim = rng.choice(sorted(live))
            live.remove(victim)
            faults.append(Fault(t, kind, victim))
            if kind == "sigstop":
                stopped.append(victim)
        elif kind == "sensors_die":
            faults.append(Fault(t, kind, args={"count": rng.randint(1, 3), "seed": rng.randrange(2**31)}))
        elif kind == "sensors_add":
            n = rng.randint(1, 3)
            faults.append(Fault(t, kind, args={"count": n, "prefix": f"n{next_sensor}-"}))
            next_sensor += n
        elif kind in ("loss", "delay"):
            args: dict[str, Any] = {"rate": 0.1} if kind == "loss" else {"ms": 50}
            faults.append(Fault(t, kind, "*", {**args, "duration_s": 2.0}))
        elif kind == "hostile":
            faults.append(Fault(t, kind, args={"modes": list(HOSTILE_MODES), "duration_s": 2.0}))
        elif kind == "partition" and not partitioned and len(live) >= 2:
            side = sorted(live)
            rng.shuffle(side)
            half = len(side) // 2
            faults.append(Fault(t, kind, args={"groups": [sorted(side[:half]), sorted(side[half:])]}))
            partitioned = True
    t += 2.0
    if partitioned:
        faults.append(Fault(t, "heal"))
    for uav in sorted(stopped):
        t += 0.5
        faults.append(Fault(t, "sigcont", uav))
    return Scenario(
        name=f"random-{seed}-{n_faults}", uavs=uavs, sensors=sensors, seed=seed,
        # a dead sensor is reported after two silent visits: give a thinned fleet time for two
        recovery_s=30.0, faults=tuple(faults),
    )


def with_netns(s: Scenario, netns: str) -> Scenario:
    """The same scenario with another partition mechanism."""
    return replace(s, netns=netns)
