"""The wire messages of DESIGN.md 4, one frozen validated dataclass per kind (see docs/PROTOCOL.md)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from shared_state.checks import (
    MAX_TIME_MS,
    check_bool,
    check_choice,
    check_coord,
    check_float,
    check_hex,
    check_id,
    check_int,
    check_len,
    check_sorted_ids,
)
from shared_state.model import MAX_SENSORS, MAX_UAVS, FleetState, SensorRecord, UavRecord
from shared_state.plan import PLAN_FORMAT, PlanRecord, plan_from_map
from shared_state.sync import VersionVector

KIB = 1024
MIB = 1024 * KIB
MAX_LIVE = 1024  # ids in a status's live list
MAX_READINGS = 10_000  # readings in one field reply or data message
MAX_BLOCKED = 1024  # peers blocked by one SimControl
MAX_DELAY_MS = 600_000
STATUS_STATES = ("active", "leaving", "holding", "gone")
OPS_ACTIONS = ("add_sensors", "remove_sensors", "go_home")


def _exact_keys(m: Any, keys: tuple[str, ...], name: str) -> Mapping[str, Any]:
    if not isinstance(m, Mapping):
        raise ValueError(f"Expected {name} a map, got {type(m).__name__}")
    if set(m) != set(keys):
        missing = sorted(set(keys) - set(m), key=str)
        extra = sorted(set(m) - set(keys), key=str)
        raise ValueError(f"Expected {name} fields {sorted(keys)}, missing {missing}, extra {extra}")
    return m


class Message:
    """Base of every wire message: `KIND` is its "k", `MAX_BYTES` its payload cap."""

    __slots__ = ()
    KIND: ClassVar[str]
    MAX_BYTES: ClassVar[int]
    FIELDS: ClassVar[tuple[str, ...]]

    def to_map(self) -> dict[str, Any]:
        """The message's fields as a plain map (the codec adds "v" and "k")."""
        raise NotImplementedError

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> Message:
        """Validate a map holding exactly FIELDS and build the message (ValueError otherwise)."""
        raise NotImplementedError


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
            raise ValueError(f"Expected a reading [seq, time_ms, value], got {r!r}")
        return cls(r[0], r[1], r[2])


def _readings(v: Any) -> tuple[Reading, ...]:
    out = tuple(r if isinstance(r, Reading) else Reading.from_row(r)
                for r in check_len(v, "readings", MAX_READINGS))
    if any(a.seq >= b.seq for a, b in itertools.pairwise(out)):
        raise ValueError("Expected readings in strictly increasing seq order")
    return out


def _state_from_map(m: Any) -> FleetState:
    m = _exact_keys(m, ("sensors", "uavs"), "state")
    sensors = [SensorRecord.from_row(r) for r in check_len(m["sensors"], "sensors", MAX_SENSORS)]
    uavs = [UavRecord.from_row(r) for r in check_len(m["uavs"], "uavs", MAX_UAVS)]
    # Canonical form only: ids strictly increasing (so one view has one encoding).
    for name, recs in (("sensors", sensors), ("uavs", uavs)):
        ids = [r.id for r in recs]
        if any(a >= b for a, b in itertools.pairwise(ids)):
            raise ValueError(f"Expected {name} sorted by id without duplicates")
    return FleetState.of(sensors, uavs)


def _check_state(v: Any, name: str) -> None:
    if not isinstance(v, FleetState):
        raise ValueError(f"Expected {name} a FleetState, got {type(v).__name__}")


@dataclass(frozen=True, slots=True)
class Status(Message):
    """A UAV's heartbeat (`status/<uav>`, ~2 Hz); also the anti-entropy trigger.

    Fields: uav, incarnation, seq (per incarnation, increasing), time_ms (sender clock),
    x, y (m), fuel in [0, 1], state, plan = (epoch, digest) adopted or None, state_digest,
    bad_messages (dropped so far), live (the UAV ids the sender believes alive, sorted).
    """

    KIND: ClassVar[str] = "status"
    MAX_BYTES: ClassVar[int] = 4 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = (
        "uav", "incarnation", "seq", "time_ms", "x", "y", "fuel", "state", "plan",
        "state_digest", "bad_messages", "live")

    uav: str
    incarnation: int
    seq: int
    time_ms: int
    x: float
    y: float
    fuel: float
    state: str
    plan: tuple[int, str] | None
    state_digest: str
    bad_messages: int = 0
    live: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_id(self.uav, "uav")
        check_int(self.incarnation, "incarnation", 0, MAX_TIME_MS)
        check_int(self.seq, "seq", 0, MAX_TIME_MS)
        check_int(self.time_ms, "time_ms", 0, MAX_TIME_MS)
        object.__setattr__(self, "x", check_coord(self.x, "x"))
        object.__setattr__(self, "y", check_coord(self.y, "y"))
        object.__setattr__(self, "fuel", check_float(self.fuel, "fuel", 0.0, 1.0))
        check_choice(self.state, "state", STATUS_STATES)
        if self.plan is not None:
            p = check_len(self.plan, "plan", 2)
            if len(p) != 2:
                raise ValueError(f"Expected plan null or [epoch, digest], got {p!r}")
            object.__setattr__(self, "plan", (check_int(p[0], "plan epoch", 0, 2**62),
                                              check_hex(p[1], "plan digest")))
        check_hex(self.state_digest, "state_digest")
        check_int(self.bad_messages, "bad_messages", 0, MAX_TIME_MS)
        object.__setattr__(self, "live", check_sorted_ids(self.live, "live", MAX_LIVE))

    def to_map(self) -> dict[str, Any]:
        return {
            "uav": self.uav, "incarnation": self.incarnation, "seq": self.seq,
            "time_ms": self.time_ms, "x": self.x, "y": self.y, "fuel": self.fuel,
            "state": self.state, "plan": list(self.plan) if self.plan is not None else None,
            "state_digest": self.state_digest, "bad_messages": self.bad_messages,
            "live": list(self.live),
        }

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> Status:
        return cls(**{f: m[f] for f in cls.FIELDS})


@dataclass(frozen=True, slots=True)
class Gossip(Message):
    """A replicated-state delta pushed by `sender` (`gossip/<uav>`). Fields: sender, state."""

    KIND: ClassVar[str] = "gossip"
    MAX_BYTES: ClassVar[int] = 2 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sender", "state")

    sender: str
    state: FleetState

    def __post_init__(self) -> None:
        check_id(self.sender, "sender")
        _check_state(self.state, "state")

    def to_map(self) -> dict[str, Any]:
        return {"sender": self.sender, "state": self.state.to_map()}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> Gossip:
        return cls(m["sender"], _state_from_map(m["state"]))


PLAN_KEYS = ("format", "epoch", "exponent", "depot", "origin", "digest", "parent", "paths", "cost")
PATH_KEYS = ("uav", "sensors", "length")


@dataclass(frozen=True, slots=True)
class PlanMsg(Message):
    """A plan proposed or adopted by `proposer` (`plan/<uav>` put and queryable reply).

    Fields: proposer, plan (the plan contract map of DESIGN.md 3; its digest is re-checked).
    """

    KIND: ClassVar[str] = "plan"
    MAX_BYTES: ClassVar[int] = 8 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("proposer", "plan")

    proposer: str
    plan: PlanRecord

    def __post_init__(self) -> None:
        check_id(self.proposer, "proposer")
        if not isinstance(self.plan, PlanRecord):
            raise ValueError(f"Expected plan a PlanRecord, got {type(self.plan).__name__}")

    def to_map(self) -> dict[str, Any]:
        return {"proposer": self.proposer, "plan": self.plan.to_map()}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> PlanMsg:
        pm = _exact_keys(m["plan"], PLAN_KEYS, "plan")
        if pm["format"] != PLAN_FORMAT:
            raise ValueError(f"Expected plan format {PLAN_FORMAT!r}, got {pm['format']!r}")
        check_hex(pm["digest"], "plan digest")  # the wire always carries it: it is re-checked
        for p in check_len(pm["paths"], "paths", MAX_UAVS):
            _exact_keys(p, PATH_KEYS, "path")
        plan = plan_from_map(pm, max_paths=MAX_UAVS, max_sensors=MAX_SENSORS)
        # Bounds plan_from_map leaves open (coordinates within the wire's range).
        if plan.depot is not None:
            check_coord(plan.depot[0], "depot x")
            check_coord(plan.depot[1], "depot y")
        if plan.origin is not None:
            check_float(plan.origin[0], "origin lat", -90.0, 90.0)
            check_float(plan.origin[1], "origin lon", -180.0, 180.0)
        return cls(m["proposer"], plan)


@dataclass(frozen=True, slots=True)
class StateQuery(Message):
    """The optional payload of a `state/<uav>` query: sender and its version vector (None = full)."""

    KIND: ClassVar[str] = "state_query"
    MAX_BYTES: ClassVar[int] = 4 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sender", "vv")

    sender: str
    vv: VersionVector | None = None

    def __post_init__(self) -> None:
        check_id(self.sender, "sender")
        if self.vv is not None and not isinstance(self.vv, VersionVector):
            raise ValueError(f"Expected vv None or a VersionVector, got {type(self.vv).__name__}")

    def to_map(self) -> dict[str, Any]:
        return {"sender": self.sender, "vv": self.vv.to_map() if self.vv is not None else None}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> StateQuery:
        vv = m["vv"]
        if vv is None:
            return cls(m["sender"], None)
        vm = _exact_keys(vv, ("writers", "uavs"), "vv")
        return cls(m["sender"], VersionVector(vm["writers"], vm["uavs"]))


@dataclass(frozen=True, slots=True)
class StateReply(Message):
    """The reply of a `state/<uav>` query: sender, state (full or a delta), full, digest.

    `digest` is the state digest of the sender's FULL view, so the asker can tell whether
    the delta brought it level (see the anti-entropy rule in docs/PROTOCOL.md).
    """

    KIND: ClassVar[str] = "state"
    MAX_BYTES: ClassVar[int] = 8 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sender", "state", "full", "digest")

    sender: str
    state: FleetState
    full: bool
    digest: str

    def __post_init__(self) -> None:
        check_id(self.sender, "sender")
        _check_state(self.state, "state")
        check_bool(self.full, "full")
        check_hex(self.digest, "digest")

    def to_map(self) -> dict[str, Any]:
        return {"sender": self.sender, "state": self.state.to_map(), "full": self.full,
                "digest": self.digest}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> StateReply:
        return cls(m["sender"], _state_from_map(m["state"]), m["full"], m["digest"])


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
            raise ValueError(f"Expected a sensor [id, x, y], got {r!r}")
        return cls(r[0], r[1], r[2])


@dataclass(frozen=True, slots=True)
class OpsCommand(Message):
    """An operator command (`ops/**`). Fields: op (a unique id), action, sensors, ids, uav.

    "add_sensors" uses `sensors` only, "remove_sensors" `ids` only, "go_home" `uav` only;
    the unused fields are empty / None. Ids are unique and sorted.
    """

    KIND: ClassVar[str] = "ops"
    MAX_BYTES: ClassVar[int] = 4 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("op", "action", "sensors", "ids", "uav")

    op: str
    action: str
    sensors: tuple[SensorSpec, ...] = ()
    ids: tuple[str, ...] = ()
    uav: str | None = None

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

    def to_map(self) -> dict[str, Any]:
        return {"op": self.op, "action": self.action,
                "sensors": [s.to_row() for s in self.sensors], "ids": list(self.ids),
                "uav": self.uav}

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> OpsCommand:
        return cls(m["op"], m["action"], m["sensors"], m["ids"], m["uav"])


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


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Status, Gossip, PlanMsg, StateQuery, StateReply, OpsCommand, FieldQuery, FieldReply,
    Beacon, DataMsg, DataAck, SimControl)
KINDS: dict[str, type[Message]] = {t.KIND: t for t in MESSAGE_TYPES}
