"""The ground station: stores forwarded readings durably, deduplicated, and acknowledges them.

A queryable on `uavfleet/<fleet>/data/*` takes a DataMsg, appends each new (sensor, seq) to a
JSON-lines store (flushed and fsynced before the ack goes out, so an ack always means stored),
and replies DataAck(sensor, upto) with the highest seq up to which it holds every reading:
the sensor drops exactly those, so a gap (a lost forward) is never acknowledged away.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
from pathlib import Path
from typing import Any

from agent.zenoh_transport import SessionSpec, close_within, open_session, payload_bytes
from shared_state.keys import Keys
from shared_state.links import DataAck, DataMsg
from shared_state.wire import DecodeError, decode, encode
from sim_harness.proc import JsonLines, command_queue, read_jsonl, ready

log = logging.getLogger(__name__)


class Store:
    """Readings received per sensor, rebuilt from the durable store on start."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seqs: dict[str, set[int]] = {}
        self.upto: dict[str, int] = {}
        self.duplicates = 0
        for rec in read_jsonl(path):
            self._note(str(rec["sensor"]), int(rec["seq"]))
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = path.open("a", encoding="utf-8")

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
        lines = []
        for r in msg.readings:
            if self._note(msg.sensor, r.seq):
                lines.append(json.dumps({"sensor": msg.sensor, "seq": r.seq, "uav": msg.uav,
                                         "time_ms": r.time_ms, "value": r.value}))
            else:
                self.duplicates += 1
        if lines:
            self._f.write("\n".join(lines) + "\n")
            self._f.flush()
            os.fsync(self._f.fileno())
        return DataAck(msg.sensor, self.upto.get(msg.sensor, 0))

    def final(self) -> dict[str, Any]:
        return {s: sorted(q) for s, q in sorted(self.seqs.items())}

    def close(self) -> None:
        self._f.close()


def main(argv: list[str] | None = None) -> int:
    """Run the ground station until stdin closes or a stop command or SIGTERM arrives."""
    ap = argparse.ArgumentParser(prog="uav-sim-ground", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", required=True, help="the field network's endpoint")
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--history", type=Path, required=True)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="ground %(levelname)s %(message)s")
    store = Store(a.store)
    hist = JsonLines(a.history)
    keys = Keys(a.fleet)
    cmds = command_queue()
    session = open_session(SessionSpec(connect=(a.connect,)))
    bad = 0
    try:
        qbl = session.declare_queryable(keys.any("data"), lambda q: cmds.put({"cmd": "query", "q": q}))
        ready()
        while True:
            try:
                cmd = cmds.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd["cmd"] == "stop":
                break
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
                q.reply(q.key_expr, encode(store.receive(msg)))
                del q
        qbl.undeclare()
    finally:
        hist.write("ground_final", delivered=store.final(), duplicates=store.duplicates, bad=bad)
        hist.close()
        store.close()
        close_within([session])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
