"""The wire messages across the fleet's edge (operator, sensor field, ground station, harness), one frozen validated dataclass per kind (see docs/PROTOCOL.md 4.7-4.9)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from shared_state.canonical import brief
from shared_state.checks import (
    MAX_TIME_MS,
    check_choice,
    check_coord,
    check_float,
    check_id,
    check_int,
    check_len,
    check_sorted_ids,
)
from shared_state.messages import KIB, MIB, Message
from shared_state.model import MAX_SENSORS

MAX_READINGS = 10_000  # readings in one field reply or data message
MAX_BLOCKED = 1024  # peers blocked by one SimControl
MAX_DELAY_MS = 600_000
OPS_ACTIONS = ("add_sensors", "remove_sensors", "go_home")


@dataclass(frozen=True, slots=True)
class Reading:
    """One sensor reading: its per-sensor sequence number, time (ms) and value. Row: [seq, time_ms, value]."""

    seq: int
    time_ms: int
    value: float

    def __post_init__(self) -> None:
        check_int(self.seq, "seq", 0, MAX_TIME_MS)
        check_int(self.time_ms, "time_ms", 0, MAX_TIME_MS)
        object.__setattr__(self, "value", check_float(self.value, "value", -1e300, 1e300))

    def to_row(self) -> list[Any]:
        """The reading as its wire row [seq, time_ms, value]."""
        return [self.seq, self.time_ms, self.value]

    @classmethod
    def from_row(cls, row: Any) -> Reading:
        """Validate a wire row and return the reading (ValueError on anything wrong)."""
        r = check_len(row, "reading", 3)
        if len(r) != 3:
            raise ValueError(f"Expected a reading [seq, time_ms, value], got {brief(r)}")
        return cls(r[0], r[1], r[2])


def _readings(v: Any) -> tuple[Reading, ...]:
    out = tuple(r if isinstance(r, Reading) else Reading.from_row(r)
                for r in check_len(v, "readings", MAX_READINGS))
    if any(a.seq >= b.seq for a, b in itertools.pairwise(out)):
        raise ValueError("Expected readings in strictly increasing seq order")
    return out


@dataclass(frozen=True, slots=True)
class SensorSpec:
    """A sensor to add: id and position (m). Row: [id, x, y]."""

    id: str
    x: float
    y: float

    def __post_init__(self) -> None:
        check_id(self.id, "sensor id")
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))

    def to_row(self) -> list[Any]:
        """The sensor as its wire row [id, x, y]."""
        return [self.id, self.x, self.y]

    @classmethod
    def from_row(cls, row: Any) -> SensorSpec:
        """Validate a wire row and return the spec (ValueError on anything wrong)."""
        r = check_len(row, "sensor", 3)
        if len(r) != 3:
            raise ValueError(f"Expected a sensor [id, x, y], got {brief(r)}")
        return cls(r[0], r[1], r[2])


@dataclass(frozen=True, slots=True)
class OpsCommand(Message):
    """An operator command (`ops/**`). Fields: op (a unique id), action, sensors, ids, uav,
    time_ms (the operator's clock when sent: receivers refuse stale or future commands).

    "add_sensors" uses `sensors` only, "remove_sensors" `ids` only, "go_home" `uav` only;
    the unused fields are empty / None. Ids are unique and sorted. Version 2 (version 1
    had no time_ms, so a replayed command could never be told from a fresh one).
    """

    KIND: ClassVar[str] = "ops"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 4 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("op", "action", "sensors", "ids", "uav", "time_ms")

    op: str
    action: str
    sensors: tuple[SensorSpec, ...] = ()
    ids: tuple[str, ...] = ()
    uav: str | None = None
    time_ms: int = 0

    def __post_init__(self) -> None:
        check_id(self.op, "op")
        check_choice(self.action, "action", OPS_ACTIONS)
        specs = tuple(s if isinstance(s, SensorSpec) else SensorSpec.from_row(s)
                      for s in check_len(self.sensors, "sensors", MAX_SENSORS))
        if any(a.id >= b.id for a, b in itertools.pairwise(specs)):
            raise ValueError("Expected sensors sorted by id without duplicates")
        object.__setattr__(self, "sensors", specs)
        object.__setattr__(self, "ids", check_sorted_ids(self.ids, "ids", MAX_SENSORS))
        if self.uav is not None:
            check_id(self.uav, "uav")
        used = {"add_sensors": bool(specs), "remove_sensors": bool(self.ids),
                "go_home": self.uav is not None}
        if not used[self.action] or sum(used.values()) != 1:
            raise ValueError(f"Expected only the field of action {self.action!r} set, got {used}")
        check_int(self.time_ms, "time_ms", 0, MAX_TIME_MS)

    def to_map(self) -> dict[str, Any]:
        return {"op": self.op, "action": self.action,
                "sensors": [s.to_row() for s in self.sensors], "ids": list(self.ids),
                "uav": self.uav, "time_ms": self.time_ms}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> OpsCommand:
        return cls(m["op"], m["action"], m["sensors"], m["ids"], m["uav"], m["time_ms"])


@dataclass(frozen=True, slots=True)
class FieldQuery(Message):
    """A UAV's uplink request on `field/<sensor>`: uav, ack_upto (last acknowledged seq, or -1)."""

    KIND: ClassVar[str] = "field_query"
    MAX_BYTES: ClassVar[int] = 1 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = ("uav", "ack_upto")

    uav: str
    ack_upto: int = -1

    def __post_init__(self) -> None:
        check_id(self.uav, "uav")
        check_int(self.ack_upto, "ack_upto", -1, MAX_TIME_MS)

    def to_map(self) -> dict[str, Any]:
        return {"uav": self.uav, "ack_upto": self.ack_upto}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> FieldQuery:
        return cls(m["uav"], m["ack_upto"])


@dataclass(frozen=True, slots=True)
class FieldReply(Message):
    """A sensor's answer on `field/<sensor>`: sensor, x, y, its unacknowledged readings."""

    KIND: ClassVar[str] = "field_reply"
    MAX_BYTES: ClassVar[int] = 1 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sensor", "x", "y", "readings")

    sensor: str
    x: float
    y: float
    readings: tuple[Reading, ...] = ()

    def __post_init__(self) -> None:
        check_id(self.sensor, "sensor")
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))
        object.__setattr__(self, "readings", _readings(self.readings))

    def to_map(self) -> dict[str, Any]:
        return {"sensor": self.sensor, "x": self.x, "y": self.y,
                "readings": [r.to_row() for r in self.readings]}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> FieldReply:
        return cls(m["sensor"], m["x"], m["y"], m["readings"])


@dataclass(frozen=True, slots=True)
class Beacon(Message):
    """A new sensor announcing itself (a put on `field/<sensor>`): sensor, x, y."""

    KIND: ClassVar[str] = "beacon"
    MAX_BYTES: ClassVar[int] = 1 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sensor", "x", "y")

    sensor: str
    x: float
    y: float

    def __post_init__(self) -> None:
        check_id(self.sensor, "sensor")
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))

    def to_map(self) -> dict[str, Any]:
        return {"sensor": self.sensor, "x": self.x, "y": self.y}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> Beacon:
        return cls(m["sensor"], m["x"], m["y"])


@dataclass(frozen=True, slots=True)
class DataMsg(Message):
    """Readings a UAV forwards to the ground station (query payload on `data/<sensor>`)."""

    KIND: ClassVar[str] = "data"
    MAX_BYTES: ClassVar[int] = 1 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sensor", "uav", "readings")

    sensor: str
    uav: str
    readings: tuple[Reading, ...] = ()

    def __post_init__(self) -> None:
        check_id(self.sensor, "sensor")
        check_id(self.uav, "uav")
        object.__setattr__(self, "readings", _readings(self.readings))

    def to_map(self) -> dict[str, Any]:
        return {"sensor": self.sensor, "uav": self.uav,
                "readings": [r.to_row() for r in self.readings]}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> DataMsg:
        return cls(m["sensor"], m["uav"], m["readings"])


@dataclass(frozen=True, slots=True)
class DataAck(Message):
    """The ground station's reply on `data/<sensor>`: every reading with seq <= upto is stored."""

    KIND: ClassVar[str] = "data_ack"
    MAX_BYTES: ClassVar[int] = 1 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sensor", "upto")

    sensor: str
    upto: int

    def __post_init__(self) -> None:
        check_id(self.sensor, "sensor")
        check_int(self.upto, "upto", -1, MAX_TIME_MS)

    def to_map(self) -> dict[str, Any]:
        return {"sensor": self.sensor, "upto": self.upto}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> DataAck:
        return cls(m["sensor"], m["upto"])


@dataclass(frozen=True, slots=True)
class SimControl(Message):
    """Fault injection for agents run with --sim-control (`sim/<uav>`).

    Fields: loss probability in [0, 1] for incoming messages, delay_ms added to each,
    seed of the agent's loss RNG, blocked peer ids (messages from them are dropped).
    """

    KIND: ClassVar[str] = "sim"
    MAX_BYTES: ClassVar[int] = 64 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = ("loss", "delay_ms", "seed", "blocked")

    loss: float = 0.0
    delay_ms: int = 0
    seed: int = 0
    blocked: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "loss", check_float(self.loss, "loss", 0.0, 1.0))
        check_int(self.delay_ms, "delay_ms", 0, MAX_DELAY_MS + 1)
        check_int(self.seed, "seed", 0, 2**63)
        object.__setattr__(self, "blocked", check_sorted_ids(self.blocked, "blocked", MAX_BLOCKED))

    def to_map(self) -> dict[str, Any]:
        return {"loss": self.loss, "delay_ms": self.delay_ms, "seed": self.seed,
                "blocked": list(self.blocked)}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> SimControl:
        return cls(m["loss"], m["delay_ms"], m["seed"], m["blocked"])
