"""What the pure node hears (events, past tense) and what it asks the runtime to do (effects)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from shared_state.links import Reading
from shared_state.model import FleetState
from shared_state.plan import PlanRecord
from shared_state.sync import VersionVector

PlanKey = tuple[int, str]
Point = tuple[float, float]

# ---- planner work, done off the loop ----------------------------------------------------


@dataclass(frozen=True, slots=True)
class Job:
    """Planner work for the runtime's worker thread; its answer comes back as PlanComputed.

    `parent` None: a first plan of `sensors` for `uavs` (epoch 0); else `parent` adapted to
    them (epoch + 1, parent = its digest), or, with `refine` set, improved by the full
    search moving at most `refine` sensors between UAVs. `ticket` tells answers apart.
    """

    ticket: int
    parent: PlanRecord | None
    sensors: Mapping[str, Point]
    uavs: tuple[str, ...]
    refine: int | None = None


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
class Withdraw:
    """This UAV must leave the fleet (its certificate was revoked): leave gracefully."""

    reason: str


@dataclass(frozen=True, slots=True)
class StatusReceived:
    """A peer's heartbeat: its life (incarnation), state, adopted plan and view digest."""

    uav: str
    incarnation: int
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
    # a state reply's witnesses (uav, proof): checked by the runtime, never by the node
    witnesses: tuple[tuple[str, bytes], ...] = ()


@dataclass(frozen=True, slots=True)
class TimerFired:
    """A timer set with SetTimer reached its time."""

    name: str


@dataclass(frozen=True, slots=True)
class PlanComputed:
    """The worker finished `ticket`: its plan, or the error the planner raised."""

    ticket: int
    plan: PlanRecord | None
    error: str | None = None


@dataclass(frozen=True, slots=True)
class VehicleStepped:
    """One vehicle step: where it is, its fuel fraction, whether it reached its target, and
    why it can no longer serve the fleet (None: it can)."""

    position: Point
    fuel: float
    arrived: bool = False
    unhealthy: str | None = None


@dataclass(frozen=True, slots=True)
class FieldReplied:
    """The sensor's radio answered a field query with buffered readings (maybe none)."""

    sensor: str
    readings: tuple[Reading, ...]


@dataclass(frozen=True, slots=True)
class FieldSilent:
    """A field query to `sensor` ended with no reply."""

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
    """Operator command `op` sent at `time_ms`: sensors to add (id, x, y), sensors to remove,
    UAVs to send home."""

    op: str
    time_ms: int
    add: tuple[tuple[str, float, float], ...] = ()
    remove: tuple[str, ...] = ()
    home: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class PlanQueried:
    """A peer queried our plan queryable; answer with ReplyPlan(handle, ...)."""

    handle: object


@dataclass(frozen=True, slots=True)
class StateQueried:
    """A peer queried our state queryable with its version vector (None: the full state)."""

    handle: object
    vv: VersionVector | None = None


Event = (Started | UavAlive | UavLost | StatusReceived | PlanReceived | StateReceived
         | TimerFired | PlanComputed | VehicleStepped | FieldReplied | FieldSilent | DataAcked
         | BeaconReceived | OpsReceived | PlanQueried | StateQueried | Withdraw)

# ---- effects -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StatusView:
    """What our heartbeat says beyond position and fuel (the runtime adds those)."""

    state: str  # "active" (flying a path), "holding" (no path), "leaving"
    plan: PlanKey | None
    state_digest: str
    live: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class PublishStatus:
    """Put our status now (the node's `status_view()` once this event's effects are out)."""


@dataclass(frozen=True, slots=True)
class PublishPlan:
    """Put `plan` on plan/<me> with BLOCK congestion (plans are small and rare)."""

    plan: PlanRecord


@dataclass(frozen=True, slots=True)
class PublishGossip:
    """Put a replicated-state delta on gossip/<me>."""

    delta: FleetState


@dataclass(frozen=True, slots=True)
class QueryPlans:
    """Query the adopted plan of `target` ("*": every UAV); replies come as PlanReceived."""

    target: str


@dataclass(frozen=True, slots=True)
class QueryState:
    """Query `target`'s state since `vv` (None: all of it); replies come as StateReceived."""

    target: str
    vv: VersionVector | None = None


@dataclass(frozen=True, slots=True)
class QueryField:
    """Uplink from `sensor`, telling it the ground station's ack; FieldReplied or FieldSilent."""

    sensor: str
    ack_upto: int = -1


@dataclass(frozen=True, slots=True)
class ForwardData:
    """Forward readings of `sensor` to the ground station; its answer comes as DataAcked."""

    sensor: str
    readings: tuple[Reading, ...]


@dataclass(frozen=True, slots=True)
class ReplyPlan:
    """Answer a PlanQueried with our adopted plan (None: finish it without an answer)."""

    handle: object
    plan: PlanRecord | None


@dataclass(frozen=True, slots=True)
class ReplyState:
    """Answer a StateQueried: `state` (all of ours when `full`), and our full view's digest."""

    handle: object
    state: FleetState
    full: bool
    digest: str


@dataclass(frozen=True, slots=True)
class Compute:
    """Run `job` on the planner's worker thread (a newer Compute supersedes a queued one)."""

    job: Job


@dataclass(frozen=True, slots=True)
class StopRefinement:
    """Stop the refinement running on the worker (its inputs are gone; its answer is dropped)."""

    ticket: int


@dataclass(frozen=True, slots=True)
class Adopt:
    """A new plan is adopted (for the history and the runtime's housekeeping)."""

    plan: PlanRecord
    previous: PlanKey | None


@dataclass(frozen=True, slots=True)
class Goto:
    """Fly the vehicle to `target`; None: hold position."""

    target: Point | None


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


Effect = (PublishStatus | PublishPlan | PublishGossip | QueryPlans | QueryState | QueryField
          | ForwardData | ReplyPlan | ReplyState | Compute | StopRefinement | Adopt | Goto | SetTimer | Log
          | Record | Leave)
