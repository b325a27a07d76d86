"""What the pure node hears (events, past tense) and what it asks the runtime to do (effects)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from shared_state.model import FleetState
from shared_state.plan import PlanRecord

PlanKey = tuple[int, str]

# ---- events --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Started:
    """The session is open and the agent's declarations are in place."""


@dataclass(frozen=True, slots=True)
class UavAlive:
    """A liveliness token of `uav` appeared (history at start, a join, a heal)."""

    uav: str


@dataclass(frozen=True, slots=True)
class UavLost:
    """The liveliness token of `uav` vanished (crash, lease expiry, graceful leave)."""

    uav: str


@dataclass(frozen=True, slots=True)
class StatusReceived:
    """A peer's heartbeat: its state, the plan it adopted and the digest of its view."""

    uav: str
    state: str
    plan: PlanKey | None
    state_digest: str


@dataclass(frozen=True, slots=True)
class PlanReceived:
    """A valid plan arrived (a put on plan/<uav> or a reply of the plan queryable)."""

    plan: PlanRecord
    source: str


@dataclass(frozen=True, slots=True)
class StateReceived:
    """Replicated state arrived: a gossip delta or a state-queryable reply (with the digest
    of the sender's full view, to tell whether a delta brought us level)."""

    state: FleetState
    source: str
    digest: str | None = None


@dataclass(frozen=True, slots=True)
class TimerFired:
    """A timer set with SetTimer reached its time."""

    name: str


@dataclass(frozen=True, slots=True)
class SensorReached:
    """The vehicle arrived at `sensor` on its path."""

    sensor: str


@dataclass(frozen=True, slots=True)
class FieldReplied:
    """The sensor's radio answered a FieldQuery with buffered readings (maybe none)."""

    sensor: str
    readings: tuple[Any, ...]


@dataclass(frozen=True, slots=True)
class FieldSilent:
    """A FieldQuery to `sensor` ended with no reply."""

    sensor: str


@dataclass(frozen=True, slots=True)
class DataAcked:
    """The ground station acknowledged the readings of `sensor` up to sequence `upto`."""

    sensor: str
    upto: int


@dataclass(frozen=True, slots=True)
class BeaconReceived:
    """A sensor beaconed its position on its field key."""

    sensor: str
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class OpsReceived:
    """Operator input: sensors to add (id, x, y), sensors to remove, UAVs to send home."""

    add: tuple[tuple[str, float, float], ...] = ()
    remove: tuple[str, ...] = ()
    home: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class FuelLow:
    """The vehicle reached its fuel reserve: leave the fleet."""


@dataclass(frozen=True, slots=True)
class QueryReceived:
    """A peer queried our `kind` queryable ("plan" or "state"); answer with Reply."""

    kind: str
    handle: object
    body: Any = None  # the decoded query payload (a VersionVector for "state")


Event = (Started | UavAlive | UavLost | StatusReceived | PlanReceived | StateReceived
         | TimerFired | SensorReached | FieldReplied | FieldSilent | DataAcked | BeaconReceived
         | OpsReceived | FuelLow | QueryReceived)

# ---- effects -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PublishStatus:
    """Put our status now (the runtime adds the vehicle's position and fuel)."""


@dataclass(frozen=True, slots=True)
class PublishPlan:
    """Put `plan` on plan/<me> with BLOCK congestion (plans are small and rare)."""

    plan: PlanRecord


@dataclass(frozen=True, slots=True)
class PublishGossip:
    """Put a replicated-state delta on gossip/<me>."""

    delta: FleetState


@dataclass(frozen=True, slots=True)
class Query:
    """Query a peer or the field: kind "plan" | "state" (target a UAV), "field" | "data"
    (target a sensor); the replies come back as events."""

    kind: str
    target: str
    body: Any = None


@dataclass(frozen=True, slots=True)
class Reply:
    """Answer a query received as QueryReceived (`body` None: finish it without an answer)."""

    handle: object
    kind: str
    body: Any


@dataclass(frozen=True, slots=True)
class Adopt:
    """A new plan is adopted: fly our path in it (nearest point first), record it."""

    plan: PlanRecord
    previous: PlanKey | None


@dataclass(frozen=True, slots=True)
class SetTimer:
    """Fire TimerFired(name) at `at_s` (replacing an earlier timer of that name)."""

    name: str
    at_s: float


@dataclass(frozen=True, slots=True)
class Log:
    """One line for people (stderr)."""

    message: str


@dataclass(frozen=True, slots=True)
class Record:
    """One history line for machines (JSON lines): `kind` plus fields."""

    kind: str
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Leave:
    """Leave the fleet gracefully: undeclare the token and stop."""

    reason: str


Effect = (PublishStatus | PublishPlan | PublishGossip | Query | Reply | Adopt | SetTimer | Log
          | Record | Leave)
