"""Integration: an agent services a tiny field (store and forward, lost and new sensors)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from agent.zenoh_transport import SessionSpec, open_session
from shared_state import wire
from shared_state.links import Beacon, DataAck, DataMsg, FieldQuery, FieldReply, Reading
from sim_harness.fleet import Fleet
from tests.conftest import wait_until

pytestmark = pytest.mark.integration

SQUARE = {"a": (0.0, 0.0), "b": (200.0, 0.0), "c": (200.0, 200.0), "d": (0.0, 200.0)}


class TinyField:
    """Sensors as queryables (each keeps readings until acked) and a ground station."""

    def __init__(self, session: Any, prefix: str) -> None:
        self.session, self.prefix = session, prefix
        self.lock = threading.Lock()
        self.made: dict[str, int] = {}  # sensor -> readings produced (seq 1..n)
        self.acked: dict[str, int] = {}  # sensor -> highest ack_upto a UAV carried back
        self.ground: dict[str, set[int]] = {}  # sensor -> seqs stored at the ground station
        self.stop = threading.Event()
        self.queryables: list[Any] = []
        self.threads: list[threading.Thread] = []

    def sensor(self, sid: str) -> None:
        q = self.session.declare_queryable(self.prefix + "field/" + sid)
        self.queryables.append(q)
        self._serve(q, lambda query: self._field(sid, query))

    def station(self) -> None:
        q = self.session.declare_queryable(self.prefix + "data/*")
        self.queryables.append(q)
        self._serve(q, self._data)

    def _serve(self, q: Any, answer: Any) -> None:
        # replies from our own thread: never call zenoh inside a callback
        def run() -> None:
            while not self.stop.is_set():
                query = q.try_recv()
                if query is None:
                    time.sleep(0.005)
                    continue
                answer(query)
                query.drop()

        t = threading.Thread(target=run, daemon=True)
        t.start()
        self.threads.append(t)

    def _field(self, sid: str, query: Any) -> None:
        fq = wire.decode(bytes(query.payload.to_bytes()), FieldQuery)
        with self.lock:
            self.acked[sid] = max(self.acked.get(sid, -1), fq.ack_upto)
            self.made[sid] = self.made.get(sid, 0) + 1  # one new reading per visit
            held = [Reading(s, s * 10, float(s)) for s in range(fq.ack_upto + 1, self.made[sid] + 1)
                    if s >= 1]
        x, y = SQUARE.get(sid, (100.0, 100.0))
        query.reply(query.key_expr, wire.encode(FieldReply(sid, x, y, tuple(held))))

    def _data(self, query: Any) -> None:
        dm = wire.decode(bytes(query.payload.to_bytes()), DataMsg)
        with self.lock:
            got = self.ground.setdefault(dm.sensor, set())
            got.update(r.seq for r in dm.readings)
            upto = max(got)
        query.reply(query.key_expr, wire.encode(DataAck(dm.sensor, upto)))

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2)
        for q in self.queryables:
            q.undeclare()


def test_store_and_forward_lost_and_new_sensors(tmp_path: Path) -> None:
    csv = tmp_path / "square.csv"
    csv.write_text("id,x,y\n" + "".join(f"{k},{x},{y}\n" for k, (x, y) in SQUARE.items()))
    with Fleet(tmp_path / "fleet", csv, timeout_s=120.0, service=True,
                   insecure=True) as fleet:
        uav = fleet.spawn(0, extra=["--start", "0,0"])
        # the sensors and the ground station: a peer of the agent, outside the observer
        radio = open_session(SessionSpec(connect=(uav.endpoint,)))
        with fleet.observe() as obs:
            fld = TinyField(radio, obs.prefix)
            try:
                fld.station()
                for sid in ("a", "b", "c"):  # d is dead: it never answers
                    fld.sensor(sid)

                def plan_sensors() -> set[str]:
                    p = obs.plans("uav-0").get("uav-0")
                    return set(p.assignment()) if p else set()

                wait_until(lambda: plan_sensors() == set(SQUARE), 20.0, "the first plan")
                wait_until(lambda: all(fld.acked.get(s, -1) >= 1 for s in "abc"), 30.0,
                           "acks carried back to sensors a, b, c")
                wait_until(lambda: plan_sensors() == {"a", "b", "c"}, 30.0,
                           "d reported lost after two silent visits (exception 3)")
                fld.sensor("e")
                radio.put(obs.prefix + "field/e", wire.encode(Beacon("e", 100.0, 100.0)),
                          congestion_control=zenoh.CongestionControl.BLOCK)
                wait_until(lambda: plan_sensors() == {"a", "b", "c", "e"}, 20.0,
                           "e added from its beacon (exception 4)")
                with fld.lock:
                    for sid in "abc":
                        # nothing lost: every reading a sensor dropped (acked) is at the station
                        assert set(range(1, fld.acked[sid] + 1)) <= fld.ground[sid]
            finally:
                fld.close()
                radio.close()


def test_field_connect_services_the_field_over_a_second_session(tmp_path: Path) -> None:
    from sim_harness.spawn import free_port

    csv = tmp_path / "square.csv"
    csv.write_text("id,x,y\n" + "".join(f"{k},{x},{y}\n" for k, (x, y) in SQUARE.items()))
    port = free_port()
    # the sensors' radio network: a separate zenoh session the mesh knows nothing about
    radio = open_session(SessionSpec(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        with Fleet(tmp_path / "fleet", csv, timeout_s=120.0, service=True,
                   insecure=True) as fleet:
            fleet.spawn(0, extra=["--start", "0,0", "--field-connect", f"tcp/127.0.0.1:{port}"])
            fld = TinyField(radio, f"uavfleet/{fleet.name}/")
            try:
                fld.station()
                for sid in ("a", "b", "c"):
                    fld.sensor(sid)
                with fleet.observe() as obs:
                    wait_until(lambda: all(fld.acked.get(s, -1) >= 1 for s in "abc"), 30.0,
                               "acks carried back over the radio session")

                    def plan_sensors() -> set[str]:
                        p = obs.plans("uav-0").get("uav-0")
                        return set(p.assignment()) if p else set()

                    wait_until(lambda: plan_sensors() == {"a", "b", "c"}, 30.0,
                               "d reported lost, seen on the mesh")
            finally:
                fld.close()
    finally:
        radio.close()
