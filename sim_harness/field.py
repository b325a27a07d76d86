"""The simulated sensor field: every sensor a zenoh queryable that keeps readings until acked.

One process serves every sensor on `uavfleet/<fleet>/field/<sensor>`. A sensor makes one
reading per interval (computed lazily from its birth time, so nothing is held in memory per
reading), answers a UAV's FieldQuery with its unacknowledged readings after dropping those up
to the UAV's `ack_upto`, records each visit, beacons while it is new and unvisited, and stops
answering when it dies (commands on stdin). At the end it writes what each sensor produced and
still holds, for the nothing-lost checker.

It needs `--pki DIR` or `--insecure` (plain tcp/, which lets any peer answer for a sensor).
With `--pki DIR` the field network is mutual TLS with its ACL (agent.zenoh_transport,
`field_acl_config`): only this process (CN `field`) may answer or beacon on `field/**`, and a
sensor believes an ack only as far as the ground station (CN `ground`) itself acknowledged it
on `ack/<sensor>`: a UAV's `ack_upto` beyond that deletes nothing. Each reply is also put on
`vouch/<sensor>`, so the ground station stores only readings this field handed out.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import queue
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.credentials import field_network_tls
from agent.insecure import FIELD_RISK, decide, warning
from agent.zenoh_transport import (
    SessionSpec,
    close_within,
    in_order,
    open_session,
    payload_bytes,
    put_blocking,
)
from planner.fileio import InputError, read_field
from shared_state.keys import Keys
from shared_state.links import Beacon, DataAck, FieldQuery, FieldReply, Reading
from shared_state.wire import DecodeError, decode, encode
from sim_harness.proc import JsonLines, command_queue, ready

log = logging.getLogger(__name__)
BEACON_PERIOD_S = 0.5
MAX_REPLY = 5000  # readings per reply: well under FieldReply's 1 MiB cap


def load_field(path: Path, only: int = 0) -> tuple[list[tuple[str, float, float]], tuple[float, float] | None]:
    """Sensors (id, x, y metres) of any file uav-plan reads, sorted by id (the first `only` if
    > 0), and the (lat, lon) origin of a file in degrees (planner.fileio projects it)."""
    f = read_field(path)
    return _rows(f.sensors, only), f.origin


def _rows(sensors: dict[str, tuple[float, float]], only: int) -> list[tuple[str, float, float]]:
    rows = sorted((sid, x, y) for sid, (x, y) in sensors.items())
    return rows[:only] if only > 0 else rows


def load_sensors(path: Path, only: int = 0) -> list[tuple[str, float, float]]:
    """Sensors (id, x, y metres) of any file uav-plan reads, sorted by id; the first `only` if > 0."""
    return load_field(path, only)[0]


def reading_value(sensor: str, seq: int) -> float:
    """A reproducible reading value (the ground station could verify it)."""
    h = hashlib.blake2b(f"{sensor}:{seq}".encode(), digest_size=8).digest()
    return float(struct.unpack(">Q", h)[0]) / 2**64 * 100.0


@dataclass(slots=True)
class SimSensor:
    """One sensor: readings 1..produced made so far; those <= acked were dropped."""

    id: str
    x: float
    y: float
    born_s: float
    interval_s: float
    new: bool = False
    died_s: float | None = None
    acked: int = 0
    visits: int = 0
    ground_upto: int = 0  # the ground station's own ack (believed with ground_acks only)

    def produced(self, now: float) -> int:
        end = now if self.died_s is None else min(now, self.died_s)
        return max(0, math.floor((end - self.born_s) / self.interval_s))

    def held(self, now: float) -> range:
        return range(self.acked + 1, self.produced(now) + 1)

    def reading(self, seq: int) -> Reading:
        t_ms = int((self.born_s + seq * self.interval_s) * 1000)
        return Reading(seq, t_ms, reading_value(self.id, seq))


class Field:
    """The field's state and its answers; the process loop does the zenoh calls."""

    def __init__(self, interval_s: float, ground_acks: bool = False) -> None:
        self.interval_s = interval_s
        self.sensors: dict[str, SimSensor] = {}
        # True: a query's ack_upto drops readings only as far as the ground station's own
        # ack (under TLS, where that ack is known to come from the ground's identity)
        self.ground_acks = ground_acks
        self.unbacked_acks = 0  # queries whose ack_upto went beyond the ground's ack

    def ground_acked(self, ack: DataAck) -> None:
        """The ground station stored every reading of `ack.sensor` up to `ack.upto`."""
        s = self.sensors.get(ack.sensor)
        if s is not None:
            s.ground_upto = max(s.ground_upto, ack.upto)

    def add(self, sid: str, x: float, y: float, now: float, new: bool) -> None:
        if sid not in self.sensors:
            self.sensors[sid] = SimSensor(sid, x, y, now, self.interval_s, new=new)

    def kill(self, sid: str, now: float) -> None:
        s = self.sensors.get(sid)
        if s is not None and s.died_s is None:
            s.died_s = now

    def answer(self, sid: str, q: FieldQuery, now: float) -> FieldReply | None:
        """A live sensor drops what the UAV says was acked and replies with the rest."""
        s = self.sensors.get(sid)
        if s is None or s.died_s is not None:
            return None
        upto = q.ack_upto
        if self.ground_acks and upto > s.ground_upto:
            self.unbacked_acks += 1
            upto = s.ground_upto
        s.acked = max(s.acked, min(upto, s.produced(now)))
        s.visits += 1
        held = s.held(now)
        return FieldReply(sid, s.x, s.y, tuple(s.reading(i) for i in held[:MAX_REPLY]))

    def final(self, now: float) -> dict[str, Any]:
        return {sid: {"produced": s.produced(now), "held": list(s.held(now)),
                      "alive": s.died_s is None, "visits": s.visits}
                for sid, s in sorted(self.sensors.items())}


def main(argv: list[str] | None = None) -> int:
    """Run the field until stdin closes or a stop command or SIGTERM arrives."""
    ap = argparse.ArgumentParser(prog="uav-sim-field", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--sensors", type=Path, required=True)
    ap.add_argument("--only", type=int, default=0)
    ap.add_argument("--listen", required=True)
    ap.add_argument("--interval", type=float, default=0.5)
    ap.add_argument("--history", type=Path, required=True)
    ap.add_argument("--pki", type=Path, metavar="DIR",
                    help="mutual TLS + the field network's ACL: ca.pem, field.pem, field.key")
    ap.add_argument("--insecure", action="store_true",
                    help="without TLS (plain tcp/): any peer may answer for a sensor")
    a = ap.parse_args(argv)
    try:  # started by hand beside real autopilots, a bad file is one line too, not a traceback
        decide(a.pki is not None, a.insecure, FIELD_RISK)  # secure unless told otherwise
        read = read_field(a.sensors)
        tls = field_network_tls(a.pki, "field", a.fleet) if a.pki is not None else None
        spec = SessionSpec(listen=(a.listen,), tls=tls)
    except (InputError, ValueError) as e:
        sys.stderr.write(f"uav-sim-field: {e}\n")
        return 2
    logging.basicConfig(level=logging.INFO, format="field %(levelname)s %(message)s")
    if a.insecure:
        log.warning("%s", warning(FIELD_RISK))
    for note in read.notes:
        log.info("note: %s", note)
    hist = JsonLines(a.history)
    field = Field(a.interval, ground_acks=tls is not None)
    now = time.time()
    for sid, x, y in _rows(read.sensors, a.only):
        field.add(sid, x, y, now, new=False)
    keys = Keys(a.fleet)
    cmds = command_queue()
    session = open_session(spec)
    try:
        qbl = session.declare_queryable(keys.any("field"),
                                        in_order(lambda q: cmds.put({"cmd": "query", "q": q})))
        acks = (session.declare_subscriber(
            keys.any("ack"), in_order(lambda s: cmds.put({"cmd": "ack", "s": s})))
            if tls else None)
        ready(listen=a.listen)
        next_beacon = 0.0
        while True:
            try:
                cmd = cmds.get(timeout=0.05)
            except queue.Empty:
                cmd = {"cmd": "tick"}
            now = time.time()
            if cmd["cmd"] == "stop":
                break
            if cmd["cmd"] == "query":
                q = cmd["q"]
                sid = keys.split(str(q.key_expr))[1]
                try:
                    fq = decode(payload_bytes(q.payload), FieldQuery)
                except DecodeError:
                    q.drop()  # a malformed uplink request is dropped, like radio noise
                    continue
                reply = field.answer(sid, fq, now)
                if reply is not None:
                    if tls is not None and reply.readings:  # before the reply: it arrives first
                        put_blocking(session, keys.of("vouch", sid), encode(reply))
                    q.reply(q.key_expr, encode(reply))
                    hist.write("visit", sensor=sid, uav=fq.uav, readings=len(reply.readings))
                q.drop()  # end the query now (a dead sensor's silence is the end of it too)
            elif cmd["cmd"] == "ack":
                sample = cmd["s"]
                try:
                    ack = decode(payload_bytes(sample.payload), DataAck)
                except DecodeError:
                    continue
                if str(sample.key_expr) == keys.of("ack", ack.sensor):
                    field.ground_acked(ack)
            elif cmd["cmd"] == "die":
                for sid in cmd["sensors"]:
                    field.kill(sid, now)
            elif cmd["cmd"] == "add":
                for sid, x, y in cmd["sensors"]:
                    field.add(sid, float(x), float(y), now, new=True)
            if now >= next_beacon:
                next_beacon = now + BEACON_PERIOD_S
                for s in field.sensors.values():
                    if s.new and s.visits == 0 and s.died_s is None:
                        session.put(keys.of("field", s.id), encode(Beacon(s.id, s.x, s.y)))
        qbl.undeclare()
        if acks is not None:
            acks.undeclare()
    finally:
        hist.write("field_final", sensors=field.final(time.time()),
                   unbacked_acks=field.unbacked_acks)
        hist.close()
        close_within([session])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
