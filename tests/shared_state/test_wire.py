"""The wire codec: round trips for every kind, golden bytes, and a DecodeError for anything wrong."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared_state.canonical import plan_digest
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
from shared_state.messages import (
    Gossip,
    Message,
    PlanMsg,
    StateQuery,
    StateReply,
    Status,
    view_digest,
)
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord
from shared_state.sync import state_digest, version_vector
from shared_state.wire import KINDS, DecodeError, decode, decode_any, encode
from tests.shared_state.strategies import RELAXED, messages, messages_by_kind

GOLDEN = Path(__file__).resolve().parent.parent / "data" / "wire_golden.json"


@RELAXED
@given(messages)
def test_every_kind_round_trips_canonically(m: Message) -> None:
    data = encode(m)
    back = decode(data, type(m))
    assert back == m
    assert encode(back) == data
    assert decode_any(data) == m


def test_every_kind_has_a_golden_vector() -> None:
    assert {type(m).KIND for m in golden_messages().values()} == set(KINDS)


@settings(RELAXED, max_examples=20)
@given(st.data())
def test_the_round_trip_strategy_covers_every_kind(data: st.DataObject) -> None:
    assert sorted(messages_by_kind) == sorted(KINDS)
    for kind, strategy in sorted(messages_by_kind.items()):
        assert isinstance(data.draw(strategy), KINDS[kind])


def golden_messages() -> dict[str, Message]:
    """Small hand-checkable messages, one or more per kind, pinned byte for byte."""
    h = Hlc(1_700_000_000_000, 2, "uav-0")
    view = FleetState.of(
        [SensorRecord("s1", 10.0, -20.5, True, h, "uav-0"),
         SensorRecord("s2", 0.0, 0.0, False, Hlc(1_700_000_000_001, 0, "uav-1"), "ops")],
        [UavRecord("uav-0", "active", 1.5, 2.5, 0.75, 3, 42, 1_700_000_000_000)])
    plan = PlanRecord(epoch=2, exponent=4.0, cost=2.56e10, parent="0" * 32,
                      paths=(PathRecord("uav-0", ("a", "b", "c", "d"), 400.0),
                             PathRecord("uav-1", (), 0.0)))
    reading = (Reading(0, 1000, 21.5), Reading(1, 2000, -3.0))
    return {
        "status": Status("uav-0", 3, 42, 1_700_000_000_000, 1.5, 2.5, 0.75, "active",
                         (plan.epoch, plan.digest), state_digest(view), 1, 2,
                         view_digest(("uav-0", "uav-1"))),
        "status_no_plan": Status("uav-1", 0, 0, 0, 0.0, 0.0, 1.0, "holding", None,
                                 state_digest(FleetState()), 0, 0, view_digest(())),
        "gossip": Gossip("uav-0", view),
        "plan": PlanMsg("uav-1", plan),
        "state_query": StateQuery("uav-1", version_vector(view)),
        "state_query_full": StateQuery("observer"),
        "state": StateReply("uav-0", view, True, state_digest(view)),
        "ops_add": OpsCommand("op-1", "add_sensors", time_ms=1_700_000_000_000,
                              sensors=(SensorSpec("n1", 5.0, 6.0), SensorSpec("n2", -1.0, 0.5))),
        "ops_remove": OpsCommand("op-2", "remove_sensors", ids=("s1", "s2"), time_ms=1),
        "ops_home": OpsCommand("op-3", "go_home", uav="uav-0", time_ms=2**40),
        "field_query": FieldQuery("uav-0", -1),
        "field_reply": FieldReply("s1", 10.0, -20.5, reading),
        "beacon": Beacon("n1", 5.0, 6.0),
        "data": DataMsg("s1", "uav-0", reading),
        "data_ack": DataAck("s", 3),
        "sim": SimControl(0.25, 50, 7, ("uav-2",)),
    }


def test_golden_vectors_pin_the_canonical_bytes() -> None:
    pinned = json.loads(GOLDEN.read_text())
    built = golden_messages()
    assert sorted(pinned) == sorted(built)
    for name, m in built.items():
        assert encode(m).hex() == pinned[name]["hex"], f"encoding of {name} changed"
        assert decode(bytes.fromhex(pinned[name]["hex"]), type(m)) == m


def test_golden_state_and_plan_digests_are_pinned() -> None:
    pinned = json.loads(GOLDEN.read_text())
    built = golden_messages()
    assert state_digest(built["state"].state) == pinned["state"]["state_digest"]  # type: ignore[attr-defined]
    assert built["plan"].plan.digest == pinned["plan"]["plan_digest"]  # type: ignore[attr-defined]


def test_a_hand_assembled_vector() -> None:
    # {"k": "data_ack", "sensor": "s", "upto": 3, "v": 1}: a fixmap of 4, keys sorted.
    want = (b"\x84" + b"\xa1k" + b"\xa8data_ack" + b"\xa6sensor" + b"\xa1s"
            + b"\xa4upto" + b"\x03" + b"\xa1v" + b"\x01")
    assert encode(DataAck("s", 3)) == want
    assert decode(want, DataAck) == DataAck("s", 3)


def _raw(m: Message) -> dict[str, Any]:
    out: dict[str, Any] = msgpack.unpackb(encode(m))
    return out


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)  # type: ignore[no-any-return]


def _mutated(name: str, **changes: Any) -> tuple[bytes, type[Message]]:
    m = golden_messages()[name]
    raw = _raw(m)
    for k, v in changes.items():
        if v is KeyError:
            del raw[k]
        else:
            raw[k] = v
    return _pack(raw), type(m)


MUTATIONS: list[tuple[str, str, dict[str, Any], str]] = [
    ("old version", "status", {"v": 1}, "status version 2"),
    ("unknown version", "status", {"v": 3}, "status version 2"),
    ("bool version", "status", {"v": True}, "status version 2"),
    ("no version", "status", {"v": KeyError}, "status version 2"),
    ("ops of version 1", "ops_home", {"v": 1}, "ops version 2"),
    ("unknown kind", "status", {"k": "statuz"}, "known kind"),
    ("missing field", "status", {"fuel": KeyError}, "missing \\['fuel'\\]"),
    ("extra field", "status", {"extra": 1}, "extra \\['extra'\\]"),
    ("nan", "status", {"x": math.nan}, "finite"),
    ("infinity", "beacon", {"y": -math.inf}, "finite"),
    ("coordinate too far", "beacon", {"x": 1.5e8}, "finite number in"),
    ("fuel above one", "status", {"fuel": 1.01}, "fuel"),
    ("negative time", "status", {"time_ms": -1}, "time_ms"),
    ("huge int", "status", {"seq": 2**63}, "seq"),
    ("float as int", "status", {"seq": 1.0}, "seq"),
    ("bool as number", "beacon", {"x": True}, "number"),
    ("bad id", "status", {"uav": "uav 0"}, "id matching"),
    ("empty id", "beacon", {"sensor": ""}, "id matching"),
    ("long id", "beacon", {"sensor": "s" * 65}, "id matching"),
    ("bytes id", "beacon", {"sensor": b"s1"}, "id matching"),
    ("negative live_n", "status", {"live_n": -1}, "live_n"),
    ("too many live", "status", {"live_n": 10_001}, "live_n"),
    ("bad view", "status", {"view": "uav-0,uav-1"}, "hex digest"),
    ("bad state", "status", {"state": "flying"}, "state one of"),
    ("bad plan pair", "status", {"plan": [1]}, "plan"),
    ("bad digest", "status", {"state_digest": "XYZ"}, "hex digest"),
    ("ack below -1", "field_query", {"ack_upto": -2}, "ack_upto"),
    ("readings out of order", "data", {"readings": [[1, 0, 0.0], [0, 0, 0.0]]}, "increasing"),
    ("short reading", "data", {"readings": [[1, 0]]}, "reading"),
    ("loss above one", "sim", {"loss": 1.5}, "loss"),
    ("ops with two fields", "ops_home", {"ids": ["s1"]}, "only the field"),
    ("ops add with nothing", "ops_add", {"sensors": []}, "only the field"),
    ("unknown action", "ops_home", {"action": "self_destruct"}, "action one of"),
    ("vv not a map", "state_query", {"vv": [1, 2]}, "vv"),
    ("state not a map", "gossip", {"state": []}, "state"),
    ("state rows unsorted", "gossip",
     {"state": {"sensors": [["s2", 0.0, 0.0, True, 1, 0, "u", "u"],
                            ["s1", 0.0, 0.0, True, 1, 0, "u", "u"]], "uavs": []}}, "sorted"),
    ("state row too long", "gossip",
     {"state": {"sensors": [["s2", 0.0, 0.0, True, 1, 0, "u", "u", 9]], "uavs": []}}, "at most 8"),
    ("state row with a bad stamp", "state",
     {"state": {"sensors": [["s2", 0.0, 0.0, True, -5, 0, "u", "u"]], "uavs": []}}, "wall_ms"),
    ("witnesses present but empty", "state", {"witnesses": []}, "omitted when empty"),
    ("too many witnesses", "state", {"witnesses": [["uav-1", b"x"]] * 65}, "at most 64"),
    ("witness not a pair", "state", {"witnesses": [["uav-1"]]}, "witness \\[uav, proof\\]"),
    ("witness proof not bytes", "state", {"witnesses": [["uav-1", "x"]]}, "proof of 1"),
    ("witness proof too big", "state", {"witnesses": [["uav-1", b"x" * 16385]]}, "proof of 1"),
    ("witness bad id", "state", {"witnesses": [["uav 1", b"x"]]}, "id matching"),
]


@pytest.mark.parametrize(("what", "name", "changes", "match"), MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_decode_rejects(what: str, name: str, changes: dict[str, Any], match: str) -> None:
    data, kind = _mutated(name, **changes)
    with pytest.raises(DecodeError, match=match):
        decode(data, kind)
    with pytest.raises(DecodeError):
        decode_any(data)


def test_plan_digest_is_rechecked() -> None:
    raw = _raw(golden_messages()["plan"])
    raw["plan"]["paths"][0]["sensors"] = ["a", "c", "b", "d"]  # a tampered path, old digest
    with pytest.raises(DecodeError, match="digest"):
        decode(_pack(raw), PlanMsg)
    raw["plan"]["digest"] = None
    with pytest.raises(DecodeError, match="digest"):
        decode(_pack(raw), PlanMsg)


@pytest.mark.parametrize(("field", "value", "match"), [
    ("depot", [2e8, 0.0], "depot x"), ("origin", [91.0, 0.0], "origin lat"),
    ("origin", [0.0, -181.0], "origin lon"), ("cost", -1.0, ">= 0")])
def test_plan_depot_origin_and_cost_are_bounded(field: str, value: Any, match: str) -> None:
    p = golden_messages()["plan"].plan  # type: ignore[attr-defined]
    m = {**p.to_map(), field: value, "digest": None}
    m["digest"] = plan_digest(m)  # a consistent digest: only the bound can reject it
    with pytest.raises(DecodeError, match=match):
        decode(_pack({"v": 1, "k": "plan", "proposer": "u", "plan": m}), PlanMsg)


@RELAXED
@given(messages)
def test_messages_are_hashable_and_equal_messages_hash_alike(m: Message) -> None:
    assert hash(m) == hash(decode(encode(m), type(m)))


def test_plan_with_extra_or_missing_fields_is_rejected() -> None:
    raw = _raw(golden_messages()["plan"])
    raw["plan"]["note"] = "hi"
    with pytest.raises(DecodeError, match="extra"):
        decode(_pack(raw), PlanMsg)
    raw = _raw(golden_messages()["plan"])
    del raw["plan"]["paths"][1]["length"]
    with pytest.raises(DecodeError, match="missing"):
        decode(_pack(raw), PlanMsg)


def test_size_limit_is_checked_before_unpacking() -> None:
    junk = b"\xc1" * (Status.MAX_BYTES + 1)  # 0xc1 is never valid msgpack
    with pytest.raises(DecodeError, match="payload <= 4096"):
        decode(junk, Status)
    big_status = _pack({**_raw(golden_messages()["status"]), "pad": "x" * 5000})
    with pytest.raises(DecodeError, match="payload"):
        decode_any(big_status)  # decode_any applies the cap of the kind it finds


def test_wrong_kind_is_rejected() -> None:
    with pytest.raises(DecodeError, match="Expected kind 'status', got 'data_ack'"):
        decode(encode(DataAck("s", 1)), Status)


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1", b"\x91" * 100_000, b"\x80\x80", b"\xa3abc", b"\x92\x01\x02",
     _pack({"v": 1, "k": "beacon", "sensor": "s", "x": 0.0, "y": msgpack.ExtType(5, b"x")}),
     _pack({1: 2}), b"\x82\xa1v\x01\xa1v\x01",  # non-string key; a duplicate key
     bytes.fromhex("84a16ba6626561636f6ea673656e736f72a273ffa178cb000000000000000001")],
    ids=["empty", "never-used", "deep nesting", "trailing bytes", "not a map", "a list",
         "ext type", "int key", "duplicate key", "invalid utf-8"],
)
def test_malformed_msgpack_raises_decode_error(data: bytes) -> None:
    with pytest.raises(DecodeError):
        decode(data, Beacon)
    with pytest.raises(DecodeError):
        decode_any(data)


def test_non_bytes_input_is_a_decode_error() -> None:
    with pytest.raises(DecodeError, match="bytes"):
        decode("not bytes", Status)  # type: ignore[call-overload]


def test_floats_travel_as_float64_and_ints_are_accepted_for_floats() -> None:
    b = Beacon("n", 1, 2)
    assert b.x == 1.0 and isinstance(b.x, float)
    assert b"\xcb" in encode(b)  # float64 marker, never float32
    from_ints = _pack({"v": 1, "k": "beacon", "sensor": "n", "x": 1, "y": 2})
    assert encode(decode(from_ints, Beacon)) == encode(b)


def test_negative_zero_is_normalised_so_equal_views_have_equal_digests() -> None:
    # Found by the fuzzer: -0.0 == 0.0, yet they encode differently.
    h = Hlc(1, 0, "u")
    a = FleetState.of([SensorRecord("s", -0.0, 0.0, True, h, "u")])
    b = FleetState.of([SensorRecord("s", 0.0, 0.0, True, h, "u")])
    assert a == b
    assert state_digest(a) == state_digest(b)
    assert encode(Beacon("n", -0.0, 0.0)) == encode(Beacon("n", 0.0, 0.0))


def test_encode_refuses_an_oversized_message() -> None:
    top = 2**62 - 1
    status = Status("u" * 64, top, top, top, -1e8, 1e8, 0.5, "active", (top, "f" * 32),
                    "0" * 32, top, 10_000, "f" * 32)
    assert len(encode(status)) < 4096  # the largest status: it no longer grows with the fleet
    # 70 000 ids of 64 characters: a valid ops command by its fields, over the 4 MiB cap
    ops = OpsCommand("o" * 64, "remove_sensors", ids=tuple(sorted(f"{i:064d}" for i in range(70_000))))
    with pytest.raises(ValueError, match="payload <= "):
        encode(ops)


if __name__ == "__main__":  # regenerate the golden file (only when the format changes, on purpose)
    out = {}
    for name, m in golden_messages().items():
        entry: dict[str, str] = {"kind": m.KIND, "hex": encode(m).hex()}
        if isinstance(m, StateReply):
            entry["state_digest"] = state_digest(m.state)
        if isinstance(m, PlanMsg):
            entry["plan_digest"] = m.plan.digest
        out[name] = entry
    GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
