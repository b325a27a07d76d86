"""Hypothesis strategies for the shared_state vocabulary: small id pools so records collide."""

from __future__ import annotations

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from shared_state.links import (
    Beacon,
    DataAck,
    DataMsg,
    FieldQuery,
    FieldReply,
    OpsCommand,
    Reading,
    SensorSpec,
    SimControl,
)
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply, Status
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord
from shared_state.sync import version_vector

# Two shared cores under load: no per-example deadline, no "data generation too slow" failure.
RELAXED = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])

SENSOR_IDS = [f"s{i}" for i in range(6)]
UAV_IDS = [f"uav-{i}" for i in range(4)]
HEX = "0123456789abcdef"

any_id = st.from_regex(r"\A[A-Za-z0-9_.:-]{1,12}\Z")
sensor_ids = st.sampled_from(SENSOR_IDS)
uav_ids = st.sampled_from(UAV_IDS)
coords = st.floats(-1e8, 1e8, allow_nan=False, allow_infinity=False)
small_coords = st.sampled_from([0.0, 1.0, -2.5, 100.0])  # collisions make ties likely
digests = st.text(HEX, min_size=32, max_size=32)

hlcs = st.builds(Hlc, st.integers(0, 5), st.integers(0, 3), uav_ids)
sensor_records = st.builds(
    SensorRecord, sensor_ids, small_coords | coords, small_coords, st.booleans(), hlcs,
    uav_ids | st.just("ops"))
uav_records = st.builds(
    UavRecord, uav_ids, st.sampled_from(["active", "leaving", "gone"]), small_coords,
    small_coords, st.sampled_from([0.0, 0.5, 1.0]), st.integers(0, 2), st.integers(0, 3),
    st.integers(0, 10))
records = sensor_records | uav_records


@st.composite
def states(draw: st.DrawFn) -> FleetState:
    """A view with sensor and UAV records drawn from small pools (merged, so ids are unique)."""
    from shared_state.merge import apply_all

    return apply_all(FleetState(), draw(st.lists(records, max_size=12)))


@st.composite
def plans(draw: st.DrawFn) -> PlanRecord:
    """A valid plan: distinct sensors spread over sorted UAV paths."""
    uavs = sorted(draw(st.sets(uav_ids, min_size=1)))
    sensors = draw(st.permutations(SENSOR_IDS))[: draw(st.integers(0, len(SENSOR_IDS)))]
    cuts = sorted(draw(st.lists(st.integers(0, len(sensors)), min_size=len(uavs) - 1,
                                max_size=len(uavs) - 1)))
    bounds = [0, *cuts, len(sensors)]
    paths = tuple(PathRecord(u, tuple(sensors[bounds[i]:bounds[i + 1]]),
                             draw(st.floats(0, 1e6)))
                  for i, u in enumerate(uavs))
    return PlanRecord(
        epoch=draw(st.integers(0, 3)), exponent=draw(st.sampled_from([1.0, 4.0, 6.0])),
        paths=paths, cost=draw(st.floats(0, 1e30)),
        depot=draw(st.none() | st.tuples(coords, coords)),
        origin=draw(st.none() | st.tuples(st.floats(-90, 90), st.floats(-180, 180))),
        parent=draw(st.none() | digests))


readings = st.lists(st.tuples(st.integers(0, 2**40), st.integers(0, 2**40),
                              st.floats(-1e300, 1e300)), max_size=5).map(
    lambda rs: tuple(Reading(seq, t, v) for seq, (_, t, v) in
                     enumerate(sorted(rs))))
sorted_ids = st.sets(any_id, max_size=5).map(lambda s: tuple(sorted(s)))


@st.composite
def ops_commands(draw: st.DrawFn) -> OpsCommand:
    """A well-formed operator command of any action."""
    action = draw(st.sampled_from(["add_sensors", "remove_sensors", "go_home"]))
    op = draw(any_id)
    if action == "add_sensors":
        ids = sorted(draw(st.sets(any_id, min_size=1, max_size=4)))
        return OpsCommand(op, action, sensors=tuple(SensorSpec(i, draw(coords), draw(coords))
                                                     for i in ids))
    if action == "remove_sensors":
        return OpsCommand(op, action, ids=tuple(sorted(draw(st.sets(any_id, min_size=1)))))
    return OpsCommand(op, action, uav=draw(any_id))


messages_by_kind: dict[str, st.SearchStrategy[Message]] = {
    "status": st.builds(
        Status, any_id, st.integers(0, 2**62 - 1), st.integers(0, 2**62 - 1),
        st.integers(0, 2**62 - 1), coords, coords, st.floats(0, 1),
        st.sampled_from(["active", "leaving", "holding", "gone"]),
        st.none() | st.tuples(st.integers(0, 2**62 - 1), digests), digests,
        st.integers(0, 10**9), st.integers(0, 10_000), digests),
    "gossip": st.builds(Gossip, any_id, states()),
    "plan": st.builds(PlanMsg, any_id, plans()),
    "state_query": st.builds(StateQuery, any_id, st.none() | states().map(version_vector)),
    "state": st.builds(StateReply, any_id, states(), st.booleans(), digests,
                       st.lists(st.tuples(any_id, st.binary(min_size=1, max_size=64)),
                                max_size=3).map(tuple)),
    "ops": ops_commands(),
    "field_query": st.builds(FieldQuery, any_id, st.integers(-1, 2**62 - 1)),
    "field_reply": st.builds(FieldReply, any_id, coords, coords, readings),
    "beacon": st.builds(Beacon, any_id, coords, coords),
    "data": st.builds(DataMsg, any_id, any_id, readings),
    "data_ack": st.builds(DataAck, any_id, st.integers(-1, 2**62 - 1)),
    "sim": st.builds(SimControl, st.floats(0, 1), st.integers(0, 600_000),
                     st.integers(0, 2**63 - 1), sorted_ids),
}
messages: st.SearchStrategy[Message] = st.one_of(*messages_by_kind.values())
