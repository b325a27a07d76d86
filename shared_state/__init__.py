"""The fleet's replicated view, the plan order and the msgpack wire codec (pure)."""

from shared_state.canonical import canonical_bytes, digest, plan_digest
from shared_state.exceptions import Exceptions, exceptions
from shared_state.merge import apply, apply_all, merge, merge_all, ops_records
from shared_state.messages import (
    Beacon,
    DataAck,
    DataMsg,
    FieldQuery,
    FieldReply,
    Gossip,
    Message,
    OpsCommand,
    PlanMsg,
    Reading,
    SensorSpec,
    SimControl,
    StateQuery,
    StateReply,
    Status,
)
from shared_state.model import (
    FleetState,
    Hlc,
    SensorRecord,
    UavRecord,
    active_uavs,
    observe,
    present_sensors,
    tick,
)
from shared_state.plan import (
    ID_RE,
    PLAN_FORMAT,
    PathRecord,
    PlanError,
    PlanRecord,
    newer,
    plan_from_map,
)
from shared_state.sync import VersionVector, delta_since, state_digest, version_vector
from shared_state.wire import DecodeError, decode, decode_any, encode

__all__ = [
    "ID_RE", "PLAN_FORMAT", "Beacon", "DataAck", "DataMsg", "DecodeError", "Exceptions",
    "FieldQuery", "FieldReply", "FleetState", "Gossip", "Hlc", "Message", "OpsCommand",
    "PathRecord", "PlanError", "PlanMsg", "PlanRecord", "Reading", "SensorRecord", "SensorSpec",
    "SimControl", "StateQuery", "StateReply", "Status", "UavRecord", "VersionVector",
    "active_uavs", "apply", "apply_all", "canonical_bytes", "decode", "decode_any",
    "delta_since", "digest", "encode", "exceptions", "merge", "merge_all", "newer", "observe",
    "ops_records", "plan_digest", "plan_from_map", "present_sensors", "state_digest", "tick",
    "version_vector",
]
