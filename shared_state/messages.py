"""The `Message` base and the fleet's own wire messages (UAV to UAV), one frozen validated dataclass per kind (see docs/PROTOCOL.md 4.1-4.6)."""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from shared_state.canonical import brief, digest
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
)
from shared_state.model import MAX_SENSORS, MAX_UAVS, FleetState, SensorRecord, UavRecord
from shared_state.plan import MAX_EPOCH, PLAN_FORMAT, PlanRecord, plan_from_map
from shared_state.sync import VersionVector

KIB = 1024
MIB = 1024 * KIB
STATUS_STATES = ("active", "leaving", "holding", "gone")


def view_digest(uavs: Iterable[str]) -> str:
    """The digest of a set of UAV ids (the canonical encoding of the sorted unique ids)."""
    return digest(sorted(set(uavs)))


EMPTY_VIEW = view_digest(())


def _exact_keys(m: Any, keys: tuple[str, ...], name: str) -> Mapping[str, Any]:
    if not isinstance(m, Mapping):
        raise ValueError(f"Expected {name} a map, got {type(m).__name__}")
    if set(m) != set(keys):
        missing = sorted(set(keys) - set(m), key=str)
        extra = sorted(set(m) - set(keys), key=str)
        raise ValueError(f"Expected {name} fields {sorted(keys)}, missing {missing}, extra {brief(extra)}")
    return m


class Message:
    """Base of every wire message: `KIND` is its "k", `VERSION` its "v", `MAX_BYTES` its cap."""

    __slots__ = ()
    KIND: ClassVar[str]
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int]
    FIELDS: ClassVar[tuple[str, ...]]
    OPTIONAL: ClassVar[tuple[str, ...]] = ()  # fields a sender may omit (then at their default)

    def to_map(self) -> dict[str, Any]:
        """The message's fields as a plain map (the codec adds "v" and "k")."""
        raise NotImplementedError

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> Message:
        """Validate a map holding exactly FIELDS and build the message (ValueError otherwise)."""
        raise NotImplementedError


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
    bad_messages (dropped so far), live_n and view: how many UAVs the sender believes alive
    and `view_digest` of their ids. Version 2: version 1 carried the ids themselves, so a
    status grew with the fleet (O(N^2) bytes fleet-wide per heartbeat round) and its 4 KiB
    cap ended fleets at 156 UAVs; two UAVs agree on who is live iff their views are equal.
    """

    KIND: ClassVar[str] = "status"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 4 * KIB
    FIELDS: ClassVar[tuple[str, ...]] = (
        "uav", "incarnation", "seq", "time_ms", "x", "y", "fuel", "state", "plan",
        "state_digest", "bad_messages", "live_n", "view")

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
    live_n: int = 0
    view: str = EMPTY_VIEW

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
                raise ValueError(f"Expected plan null or [epoch, digest], got {brief(p)}")
            object.__setattr__(self, "plan", (check_int(p[0], "plan epoch", 0, MAX_EPOCH),
                                              check_hex(p[1], "plan digest")))
        check_hex(self.state_digest, "state_digest")
        check_int(self.bad_messages, "bad_messages", 0, MAX_TIME_MS)
        check_int(self.live_n, "live_n", 0, MAX_UAVS + 1)
        check_hex(self.view, "view")

    def to_map(self) -> dict[str, Any]:
        return {
            "uav": self.uav, "incarnation": self.incarnation, "seq": self.seq,
            "time_ms": self.time_ms, "x": self.x, "y": self.y, "fuel": self.fuel,
            "state": self.state, "plan": list(self.plan) if self.plan is not None else None,
            "state_digest": self.state_digest, "bad_messages": self.bad_messages,
            "live_n": self.live_n, "view": self.view,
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
            raise ValueError(f"Expected plan format {PLAN_FORMAT!r}, got {brief(pm['format'])}")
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
    """The reply of a `state/<uav>` query: sender, state (full or a delta), full, digest, and
    optionally witnesses.

    `digest` is the state digest of the sender's FULL view, so the asker can tell whether
    the delta brought it level (see the anti-entropy rule in docs/PROTOCOL.md). `witnesses`
    are (uav, proof) pairs: the last gossip of a UAV no longer live, signed by that UAV and
    passed on by the sender, so a joiner learns the rows of UAVs it never heard (their
    layers stay obstacles, agent/flight_rules.py); omitted on the wire when empty.
    """

    KIND: ClassVar[str] = "state"
    MAX_BYTES: ClassVar[int] = 8 * MIB
    FIELDS: ClassVar[tuple[str, ...]] = ("sender", "state", "full", "digest")
    OPTIONAL: ClassVar[tuple[str, ...]] = ("witnesses",)
    MAX_WITNESSES: ClassVar[int] = 64
    MAX_PROOF_BYTES: ClassVar[int] = 16 * KIB

    sender: str
    state: FleetState
    full: bool
    digest: str
    witnesses: tuple[tuple[str, bytes], ...] = ()

    def __post_init__(self) -> None:
        check_id(self.sender, "sender")
        _check_state(self.state, "state")
        check_bool(self.full, "full")
        check_hex(self.digest, "digest")
        w = check_len(self.witnesses, "witnesses", self.MAX_WITNESSES)
        for pair in w:
            if len(check_len(pair, "witness", 2)) != 2:
                raise ValueError("Expected a witness [uav, proof]")
            uav, proof = pair
            check_id(uav, "witness uav")
            if not isinstance(proof, bytes) or not 1 <= len(proof) <= self.MAX_PROOF_BYTES:
                raise ValueError(f"Expected a witness proof of 1..{self.MAX_PROOF_BYTES} bytes")
        object.__setattr__(self, "witnesses", tuple((u, p) for u, p in w))

    def to_map(self) -> dict[str, Any]:
        m = {"sender": self.sender, "state": self.state.to_map(), "full": self.full,
             "digest": self.digest}
        if self.witnesses:
            m["witnesses"] = [[u, p] for u, p in self.witnesses]
        return m

    @classmethod
    def from_map(cls, m: Mapping[str, Any]) -> StateReply:
        if "witnesses" in m and not m["witnesses"]:
            raise ValueError("Expected witnesses omitted when empty (one encoding per reply)")
        return cls(m["sender"], _state_from_map(m["state"]), m["full"], m["digest"],
                   m.get("witnesses", ()))
