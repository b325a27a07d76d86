"""Watch and steer one real autopilot (ArduCopter SITL) from a second MAVLink link, as a GCS.

`python -m sim_harness.mavtrack --connect tcp:127.0.0.1:5762 --home LAT,LON --log F` writes
the fake autopilot's log format (sim_harness/autopilot.py): a `pos` line every `--track` s
(lat, lon, alt above home, mode, armed), `mode` on each HEARTBEAT mode change, `target` on
each new POSITION_TARGET_GLOBAL_INT echo. It says `{"ready": true}` on stdout after the
first HEARTBEAT and position, and obeys JSON lines on stdin: `{"cmd": "mode", "mode":
"LOITER"}` (a pilot's switch: SET_MODE from system 255, a ground station), `{"cmd":
"battery", "pct": 20}` (MAV_CMD_BATTERY_RESET: ArduPilot sets the remaining capacity),
`{"cmd": "stop"}`; EOF, SIGTERM and SIGINT stop it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("MAVLINK20", "1")  # as agent.autopilot_link
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_harness.proc import command_queue, ready

COPTER = mavutil.mode_mapping_byname(mav.MAV_TYPE_QUADROTOR)
GCS_SYSID = 255
READY_TIMEOUT_S = 120.0  # SITL waits for the agent's link on SERIAL0 before it runs at all


class Tracker:
    """The GCS side of one link: latest fix and mode, a JSON-lines log."""

    def __init__(self, url: str, log: IO[str]) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID,
                                               source_component=mav.MAV_COMP_ID_MISSIONPLANNER,
                                               dialect="ardupilotmega", autoreconnect=True,
                                               retries=0)  # one dial: connect() loops
        self.log = log
        self.sysid: int | None = None
        self.fix: tuple[float, float, float] | None = None  # lat, lon, alt above home
        self.mode: str | None = None
        self.armed = False
        self.target: tuple[int, int] | None = None
        self.beat = 0.0

    def record(self, event: str, **fields: Any) -> None:
        lat, lon, alt = self.fix or (math.nan, math.nan, math.nan)
        line = {"t": round(time.time(), 4), "event": event, **fields}
        if self.fix is not None:
            line.update(lat=lat, lon=lon, alt=round(alt, 3))
        self.log.write(json.dumps(line, sort_keys=True) + "\n")
        self.log.flush()

    def poll(self) -> None:
        """Read what arrived; send our GCS heartbeat at 1 Hz and ask for the streams."""
        now = time.monotonic()
        if now - self.beat >= 1.0:
            self.beat = now
            self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if self.sysid is not None:
                for msg_id, hz in ((mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
                                   (mav.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, 2.0)):
                    self.conn.mav.command_long_send(self.sysid, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                    0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        for _ in range(1000):
            m = self.conn.recv_msg()
            if m is None:
                return
            self.handle(m)

    def handle(self, m: Any) -> None:
        kind = m.get_type()
        src = m.get_srcSystem()
        if kind == "HEARTBEAT" and m.type != mav.MAV_TYPE_GCS and src != GCS_SYSID and \
                m.autopilot != mav.MAV_AUTOPILOT_INVALID:
            self.sysid = self.sysid or src
            if src != self.sysid:
                return
            name = next((k for k, v in sorted(COPTER.items()) if v == m.custom_mode), None)
            self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if name != self.mode:
                self.mode = name
                self.record("mode", mode=name)
        elif src != self.sysid:
            return
        elif kind == "GLOBAL_POSITION_INT" and (m.lat, m.lon) != (0, 0):
            self.fix = (m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1000.0)
        elif kind == "POSITION_TARGET_GLOBAL_INT" and (m.lat_int, m.lon_int) != self.target:
            self.target = (m.lat_int, m.lon_int)
            self.record("target", to_lat=m.lat_int / 1e7, to_lon=m.lon_int / 1e7,
                        to_alt=float(m.alt))

    def command(self, cmd: dict[str, Any]) -> None:
        """A fault of the harness: a pilot's mode switch, or the battery's remaining capacity."""
        if self.sysid is None:
            return
        if cmd.get("cmd") == "mode" and cmd.get("mode") in COPTER:
            self.record("control", cmd="mode", mode=cmd["mode"])
            self.conn.mav.command_long_send(self.sysid, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                            COPTER[str(cmd["mode"])], 0, 0, 0, 0, 0)
        elif cmd.get("cmd") == "battery" and isinstance(cmd.get("pct"), int | float):
            self.record("control", cmd="battery", pct=cmd["pct"])
            self.conn.mav.command_long_send(self.sysid, 1, mav.MAV_CMD_BATTERY_RESET, 0,
                                            1, float(cmd["pct"]), 0, 0, 0, 0, 0)
        else:
            self.record("control_refused", cmd=str(cmd.get("cmd")))


def connect(url: str, log: IO[str], until: float,
            control: queue.Queue[dict[str, Any]]) -> Tracker | None:
    """The tracker's link, dialled again until `until` (monotonic) or a stop command: SITL
    binds its second port only once the agent has connected to its first."""
    while True:
        try:
            return Tracker(url, log)
        except OSError:
            stopped = not control.empty() and control.get_nowait().get("cmd") == "stop"
            if stopped or time.monotonic() >= until:
                return None
            time.sleep(0.5)  # a dial every half second (a process, not a test)


def main(argv: Sequence[str] | None = None) -> int:
    """Track until stopped or --timeout; exit 2 when no autopilot answered in time."""
    p = argparse.ArgumentParser(prog="sim_harness.mavtrack", description=__doc__)
    p.add_argument("--connect", required=True, help="e.g. tcp:127.0.0.1:5762")
    p.add_argument("--home", help="LAT,LON (informative: SITL reports relative altitude)")
    p.add_argument("--track", type=float, default=0.1, help="a pos line every S seconds")
    p.add_argument("--log", type=Path, required=True)
    p.add_argument("--timeout", type=float, default=600.0, help="exit after this long (s)")
    args = p.parse_args(argv)
    if not args.track > 0:
        p.error(f"Expected --track > 0, got {args.track}")
    control = command_queue()
    deadline = time.monotonic() + args.timeout
    with args.log.open("a", encoding="utf-8") as log:
        until = min(deadline, time.monotonic() + READY_TIMEOUT_S)
        t = connect(args.connect, log, until, control)
        if t is None:
            sys.stderr.write(f"mavtrack: error: could not connect to {args.connect}\n")
            return 2
        t.record("start", url=args.connect)
        while t.fix is None or t.sysid is None:
            if time.monotonic() > until or (
                    not control.empty() and control.get_nowait().get("cmd") == "stop"):
                sys.stderr.write("mavtrack: error: no autopilot heartbeat and position\n")
                return 2
            t.poll()
            time.sleep(0.02)  # the tracker's tick (a process, not a test)
        ready(sysid=t.sysid)
        last = 0.0
        while time.monotonic() < deadline:
            while not control.empty():
                cmd = control.get_nowait()
                if cmd.get("cmd") == "stop":
                    t.record("stop")
                    return 0
                t.command(cmd)
            t.poll()
            now = time.monotonic()
            if now - last >= args.track:
                last = now
                t.record("pos", mode=t.mode, armed=t.armed)
            time.sleep(0.02)
        t.record("stop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
