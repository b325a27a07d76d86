"""The ground station: stores forwarded readings durably, deduplicated, and acknowledges them.

A queryable on `uavfleet/<fleet>/data/*` takes a DataMsg, appends each new (sensor, seq) to a
store of framed records (fsynced before the ack goes out, so an ack always means stored),
and replies DataAck(sensor, upto) with the highest seq up to which it holds every reading:
the sensor drops exactly those, so a gap (a lost forward) is never acknowledged away.

It needs `--pki DIR` or `--insecure` (plain tcp/: any peer's readings are stored).
With `--pki DIR` (mutual TLS, CN `ground`, the field network's ACL) it stores a reading only
if the field vouched for it (`vouch/<sensor>`, a put only CN `field` may make): a reading a
UAV made up is counted (`unvouched`) and not stored. Each ack is also put on `ack/<sensor>`,
the only acknowledgement the field believes under TLS.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import queue
import sys
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from agent.credentials import field_network_tls
from agent.insecure import GROUND_RISK, decide, warning
from agent.zenoh_transport import (
    SessionSpec,
    close_within,
    in_order,
    open_session,
    payload_bytes,
    put_blocking,
)
from shared_state.keys import Keys
from shared_state.links import MAX_READINGS, DataAck, DataMsg, FieldReply, Reading
from shared_state.wire import DecodeError, decode, encode
from sim_harness.proc import JsonLines, command_queue, ready

log = logging.getLogger(__name__)


class StoreError(OSError):
    """A write to the store failed (a full disk): the readings were not stored, nor acked."""


class Store:
    """Readings received per sensor, in an append-only file of framed records.

    Each record is one line `<crc32 hex> <length> <json>`: a torn record (a full disk, a
    kill mid-write) fails its length or checksum. On open the file is read up to its last
    whole record and cut there, so an append never follows a torn tail (which would hide
    the acknowledged reading after it at the next restart). A record is acknowledged only
    after it, and on creation the directory entry, reached the disk (fsync).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seqs: dict[str, set[int]] = {}
        self.upto: dict[str, int] = {}
        self.duplicates = 0
        self.torn_bytes = 0  # cut from the tail when the store was opened
        path.parent.mkdir(parents=True, exist_ok=True)
        created = not path.exists()
        self._f = path.open("ab+")
        self._f.seek(0)
        good = 0
        for rec, end in _records(self._f.read()):
            self._note(str(rec["sensor"]), int(rec["seq"]))
            good = end
        size = self._f.seek(0, os.SEEK_END)
        if size > good:
            self.torn_bytes = size - good
            self._f.truncate(good)
            os.fsync(self._f.fileno())
        self.size = good
        if created:
            _fsync_dir(path.parent)

    def _note(self, sensor: str, seq: int) -> bool:
        got = self.seqs.setdefault(sensor, set())
        if seq in got:
            return False
        got.add(seq)
        upto = self.upto.get(sensor, 0)
        while upto + 1 in got:
            upto += 1
        self.upto[sensor] = upto
        return True

    def receive(self, msg: DataMsg) -> DataAck:
        """Store the new readings of `msg` (durably) and return the acknowledgement."""
        held = self.seqs.get(msg.sensor, set())
        new = [r for r in msg.readings if r.seq not in held]  # seqs are unique in a message
        self.duplicates += len(msg.readings) - len(new)
        if new:
            data = b"".join(_frame({"sensor": msg.sensor, "seq": r.seq, "uav": msg.uav,
                                    "time_ms": r.time_ms, "value": r.value}) for r in new)
            self._append(data)
            for r in new:
                self._note(msg.sensor, r.seq)
        return DataAck(msg.sensor, self.upto.get(msg.sensor, 0))

    def _append(self, data: bytes) -> None:
        try:
            self._f.seek(self.size)
            self._f.write(data)
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError as e:
            # take the torn part back: nothing of this message is stored or acknowledged
            with contextlib.suppress(OSError):
                self._f.truncate(self.size)
                os.fsync(self._f.fileno())
            raise StoreError(e.errno, f"cannot store readings: {e.strerror or e}") from None
        self.size += len(data)

    def final(self) -> dict[str, Any]:
        return {s: sorted(q) for s, q in sorted(self.seqs.items())}

    def close(self) -> None:
        self._f.close()


class Vouchers:
    """The readings the field handed out and the ground station has not stored yet."""

    def __init__(self, cap: int = 2 * MAX_READINGS) -> None:
        self.cap = cap  # per sensor: the oldest go first (the field vouches again next visit)
        self.by_sensor: dict[str, dict[int, Reading]] = {}
        self.unvouched = 0  # readings offered that the field never handed out

    def vouch(self, reply: FieldReply) -> None:
        held = self.by_sensor.setdefault(reply.sensor, {})
        for r in reply.readings:
            held[r.seq] = r
        if len(held) > self.cap:
            for seq in sorted(held)[: len(held) - self.cap]:
                del held[seq]

    def screened(self, msg: DataMsg, stored: set[int]) -> DataMsg:
        """`msg` with only the readings the field vouched for (the same seq, time, value), or
        already `stored` (a duplicate from a second UAV: the store keeps the first)."""
        held = self.by_sensor.get(msg.sensor, {})
        good = tuple(r for r in msg.readings if r.seq in stored or held.get(r.seq) == r)
        self.unvouched += len(msg.readings) - len(good)
        return msg if len(good) == len(msg.readings) else DataMsg(msg.sensor, msg.uav, good)

    def stored(self, sensor: str, upto: int) -> None:
        held = self.by_sensor.get(sensor, {})
        for seq in [q for q in held if q <= upto]:
            del held[seq]


def _frame(rec: dict[str, Any]) -> bytes:
    body = json.dumps(rec, sort_keys=True).encode()
    return f"{zlib.crc32(body):08x} {len(body)} ".encode() + body + b"\n"


def _records(data: bytes) -> Iterator[tuple[dict[str, Any], int]]:
    """The whole records at the start of `data`, each with the offset just after it."""
    at = 0
    while True:
        nl = data.find(b"\n", at)
        if nl < 0:
            return
        head, _, rest = data[at:nl].partition(b" ")
        length, _, body = rest.partition(b" ")
        try:
            ok = len(body) == int(length) and zlib.crc32(body) == int(head, 16)
            rec = json.loads(body) if ok else None
        except ValueError:
            return
        if not isinstance(rec, dict) or "sensor" not in rec or "seq" not in rec:
            return
        at = nl + 1
        yield rec, at


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def main(argv: list[str] | None = None) -> int:
    """Run the ground station until stdin closes or a stop command or SIGTERM arrives."""
    ap = argparse.ArgumentParser(prog="uav-sim-ground", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", required=True, help="the field network's endpoint")
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--history", type=Path, required=True)
    ap.add_argument("--pki", type=Path, metavar="DIR",
                    help="mutual TLS + the field network's ACL: ca.pem, ground.pem, ground.key")
    ap.add_argument("--insecure", action="store_true",
                    help="without TLS (plain tcp/): any peer's readings are stored")
    a = ap.parse_args(argv)
    try:
        decide(a.pki is not None, a.insecure, GROUND_RISK)  # secure unless told otherwise
        tls = field_network_tls(a.pki, "ground", a.fleet) if a.pki is not None else None
        spec = SessionSpec(connect=(a.connect,), tls=tls)
    except ValueError as e:
        sys.stderr.write(f"uav-sim-ground: {e}\n")
        return 2
    logging.basicConfig(level=logging.INFO, format="ground %(levelname)s %(message)s")
    if a.insecure:
        log.warning("%s", warning(GROUND_RISK))
    store = Store(a.store)
    hist = JsonLines(a.history)
    keys = Keys(a.fleet)
    cmds = command_queue()
    session = open_session(spec)
    bad = 0
    vouchers = Vouchers() if tls is not None else None
    try:
        # in_order: a voucher is put before the reply that lets a UAV forward its readings,
        # so on the one link from the field it arrives first; handled in that order too
        qbl = session.declare_queryable(keys.any("data"),
                                        in_order(lambda q: cmds.put({"cmd": "query", "q": q})))
        vouches = (session.declare_subscriber(
            keys.any("vouch"), in_order(lambda s: cmds.put({"cmd": "vouch", "s": s})))
            if tls else None)
        ready()
        while True:
            try:
                cmd = cmds.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd["cmd"] == "stop":
                break
            if cmd["cmd"] == "vouch" and vouchers is not None:
                sample = cmd["s"]
                try:
                    reply = decode(payload_bytes(sample.payload), FieldReply)
                except DecodeError:
                    bad += 1
                    continue
                if str(sample.key_expr) == keys.of("vouch", reply.sensor):
                    vouchers.vouch(reply)
                continue
            if cmd["cmd"] == "query":
                q = cmd["q"]
                try:
                    msg = decode(payload_bytes(q.payload), DataMsg)
                except DecodeError:
                    bad += 1
                    q.drop()  # end the query now: the sender need not wait for its timeout
                    continue
                if str(q.key_expr) != keys.of("data", msg.sensor):
                    bad += 1  # readings must travel on their own sensor's key
                    q.drop()
                    continue
                if vouchers is not None:
                    msg = vouchers.screened(msg, store.seqs.get(msg.sensor, set()))
                try:
                    ack = store.receive(msg)
                except StoreError as e:
                    log.error("%s", e)  # no ack: the UAV keeps the readings and retries
                    q.drop()
                    continue
                if vouchers is not None:
                    vouchers.stored(ack.sensor, ack.upto)
                    # the field believes this, not the UAV's word: it goes out before the reply
                    put_blocking(session, keys.of("ack", ack.sensor), encode(ack))
                q.reply(q.key_expr, encode(ack))
                q.drop()
        qbl.undeclare()
        if vouches is not None:
            vouches.undeclare()
    finally:
        hist.write("ground_final", delivered=store.final(), duplicates=store.duplicates, bad=bad,
                   unvouched=vouchers.unvouched if vouchers is not None else 0)
        hist.close()
        store.close()
        close_within([session])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
