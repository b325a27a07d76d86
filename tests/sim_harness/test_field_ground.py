"""The field and the ground station as real processes over real zenoh: store and forward."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.zenoh_transport import SessionSpec, open_session, payload_bytes
from shared_state.links import DataAck, DataMsg, FieldQuery, FieldReply
from shared_state.wire import decode, encode
from sim_harness.checkers import check_nothing_lost
from sim_harness.proc import read_jsonl
from sim_harness.spawn import Children, free_port, python_module
from tests.conftest import FIELD124, wait_until

pytestmark = pytest.mark.integration


def ask(session: object, key: str, payload: bytes) -> list[bytes]:
    replies = session.get(key, payload=payload, timeout=2.0)  # type: ignore[attr-defined]
    return [payload_bytes(r.ok.payload) for r in replies if r.ok is not None]


def test_readings_are_kept_until_acked_and_nothing_is_lost(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    kids = Children(tmp_path / "logs")
    try:
        field = kids.spawn("field", python_module(
            "sim_harness.field", "--fleet", "t", "--sensors", str(FIELD124), "--only", "3",
            "--listen", ep, "--interval", "0.05", "--history", str(tmp_path / "field.jsonl"),
            "--insecure"))
        field.wait_ready(20)
        ground = kids.spawn("ground", python_module(
            "sim_harness.ground", "--fleet", "t", "--connect", ep,
            "--store", str(tmp_path / "store.jsonl"), "--history", str(tmp_path / "ground.jsonl"),
            "--insecure"))
        ground.wait_ready(20)
        with open_session(SessionSpec(connect=(ep,), mode="client", gossip=False)) as uav:
            def visit(ack: int) -> FieldReply:
                got: list[FieldReply] = []
                def one() -> bool:
                    got[:] = [decode(b, FieldReply) for b in
                              ask(uav, "uavfleet/t/field/s000", encode(FieldQuery("uav-0", ack)))]
                    return bool(got) and bool(got[0].readings)
                wait_until(one, 10, "a reply with readings from s000")
                return got[0]

            first = visit(-1)
            assert first.sensor == "s000" and first.readings[0].seq == 1
            acks: list[DataAck] = []

            def acked() -> bool:
                acks.extend(decode(b, DataAck) for b in ask(
                    uav, "uavfleet/t/data/s000", encode(DataMsg("s000", "uav-0", first.readings))))
                return bool(acks)
            wait_until(acked, 10, "the ground station's ack")
            upto = acks[0].upto
            assert upto == first.readings[-1].seq
            second = visit(upto)  # the ack carried back: the sensor dropped <= upto
            assert second.readings[0].seq == upto + 1
            # a dead sensor answers nothing
            field.send({"cmd": "die", "sensors": ["s001"]})
            wait_until(lambda: not ask(uav, "uavfleet/t/field/s001", encode(FieldQuery("uav-0"))),
                       5, "s001 to fall silent")
    finally:
        kids.close()
    history = read_jsonl(tmp_path / "field.jsonl") + read_jsonl(tmp_path / "ground.jsonl")
    final = next(e for e in history if e["kind"] == "field_final")["sensors"]
    assert final["s000"]["held"][0] == upto + 1 and not final["s001"]["alive"]
    c = check_nothing_lost(history)
    assert c.valid is True and c.detail["delivered"] == upto, json.dumps(c.to_map())
    assert [e["sensor"] for e in history if e["kind"] == "visit"][:1] == ["s000"]
    # The ground's store is durable: a fresh load sees the same readings.
    from sim_harness.ground import Store
    assert Store(tmp_path / "store.jsonl").upto == {"s000": upto}


def test_deeply_nested_queries_kill_neither_the_field_nor_the_ground(tmp_path: Path) -> None:
    import msgpack

    from tests.agent.test_attacks import nested

    ep = f"tcp/127.0.0.1:{free_port()}"
    kids = Children(tmp_path / "logs")
    try:
        field = kids.spawn("field", python_module(
            "sim_harness.field", "--fleet", "t", "--sensors", str(FIELD124), "--only", "2",
            "--listen", ep, "--interval", "0.05", "--history", str(tmp_path / "field.jsonl"),
            "--insecure"))
        field.wait_ready(20)
        ground = kids.spawn("ground", python_module(
            "sim_harness.ground", "--fleet", "t", "--connect", ep,
            "--store", str(tmp_path / "store.jsonl"), "--history", str(tmp_path / "ground.jsonl"),
            "--insecure"))
        ground.wait_ready(20)
        with open_session(SessionSpec(connect=(ep,), mode="client", gossip=False)) as uav:
            for key, msg in (("field/s000", FieldQuery("uav-0", -1)),
                             ("data/s000", DataMsg("s000", "uav-0", ()))):
                body = msgpack.unpackb(encode(msg))
                body["uav"] = nested(1010)
                assert ask(uav, f"uavfleet/t/{key}", msgpack.packb(body)) == []
            wait_until(lambda: bool(ask(uav, "uavfleet/t/field/s000",
                                        encode(FieldQuery("uav-0", -1)))), 10, "a field reply")
            wait_until(lambda: bool(ask(uav, "uavfleet/t/data/s000",
                                        encode(DataMsg("s000", "uav-0", ())))),
                       10, "a ground station ack")
            got = ask(uav, "uavfleet/t/data/s000", encode(DataMsg("s000", "uav-0", ())))
            assert [decode(b, DataAck) for b in got] == [DataAck("s000", 0)]
        assert field.alive() and ground.alive()
    finally:
        kids.close()


def test_the_ground_store_cuts_a_torn_tail_and_keeps_every_acknowledged_reading(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from shared_state.links import Reading
    from sim_harness.ground import Store, StoreError

    path = tmp_path / "store.log"
    s = Store(path)
    assert s.receive(DataMsg("a", "uav-0", (Reading(1, 1, 1.0), Reading(2, 2, 2.0)))).upto == 2
    s.close()
    whole = path.read_bytes()
    with path.open("ab") as fh:  # a kill or a full disk mid-record
        fh.write(whole[: len(whole) // 3])
    s = Store(path)
    assert s.upto == {"a": 2} and s.torn_bytes == len(whole) // 3
    assert s.receive(DataMsg("a", "uav-0", (Reading(3, 3, 3.0),))).upto == 3
    s.close()
    s = Store(path)
    assert s.upto == {"a": 3} and s.torn_bytes == 0, "the reading after the cut is kept"
    # a write that fails half-way is taken back and not acknowledged
    real = s._f.write

    def half(data: bytes) -> int:
        real(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(s._f, "write", half)
    with pytest.raises(StoreError, match="No space"):
        s.receive(DataMsg("b", "uav-0", (Reading(1, 1, 1.0),)))
    monkeypatch.undo()
    assert "b" not in s.upto
    s.close()
    s = Store(path)
    assert s.upto == {"a": 3} and s.torn_bytes == 0
    s.close()
