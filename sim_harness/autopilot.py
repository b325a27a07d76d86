"""A fake ArduCopter speaking real MAVLink over UDP: GUIDED targets, point-mass flight, a battery.

For tests and demos of `uav-agent --vehicle mavlink` without SITL: `python -m
sim_harness.autopilot --connect udpout:127.0.0.1:14550 --home 37.7,-121.8`. It answers
DO_SET_MODE / SET_MODE, ARM, NAV_TAKEOFF, BATTERY_RESET and SET_MESSAGE_INTERVAL with
COMMAND_ACK, flies
toward each SET_POSITION_TARGET_GLOBAL_INT (in GUIDED, armed) at a fixed speed, flies home and
lands in RTL, streams HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS, BATTERY_STATUS and (in
GUIDED) the POSITION_TARGET_GLOBAL_INT echo and EXTENDED_SYS_STATE (its land detector), lands
and disarms in LAND, plays `--script` acts of an operator (takeoff, mode switches, disarm, a
lost fix) at set times, drains its battery, and writes what it did as JSON
lines (`--log`): target, target_again (a repeated one), reached, mode, ... With `--track S`
it also writes a `pos` line every S seconds (what a run's separation check reads), and with
`--stdin-control` it says `{"ready": true}` on stdout and obeys JSON lines on stdin (the
harness's faults): `{"cmd": "mode", "mode": "LOITER"}` (a pilot's switch), `{"cmd":
"battery", "pct": 20, "drain_pct_s": 0}`, `{"cmd": "stop"}`; EOF stops it too.

`--input-lag S` handles each received message S seconds after it arrived, and what is still
unhandled when the companion's port closes (the ICMP port-unreachable of our next datagram)
is dropped (`dropped_unread`): as ArduPilot behind a TCP link, whose reset discards the bytes
not yet read, the loss of commands a companion sends just before it closes its link.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import queue
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

os.environ.setdefault("MAVLINK20", "1")  # as agent.autopilot_link
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from planner.fileio import from_enu, to_enu
from sim_harness.proc import command_queue, ready

COPTER = mavutil.mode_mapping_byname(mav.MAV_TYPE_QUADROTOR)  # ArduCopter's mode numbers
GUIDED, RTL, LAND = COPTER["GUIDED"], COPTER["RTL"], COPTER["LAND"]
# the parameters it has (ArduCopter 4.7's names and defaults; --param changes or removes one)
# and their MAV_PARAM_TYPE; names it does not have are not answered, as ArduPilot
PARAMS: dict[str, tuple[float, int]] = {
    "FS_GCS_ENABLE": (0.0, mav.MAV_PARAM_TYPE_INT8),
    "FS_GCS_TIMEOUT": (5.0, mav.MAV_PARAM_TYPE_REAL32),
    "MAV_GCS_SYSID": (255.0, mav.MAV_PARAM_TYPE_INT16),
    "SYSID_MYGCS": (255.0, mav.MAV_PARAM_TYPE_INT16),  # before 4.7; removed by default below
}
DEFAULT_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "MAV_GCS_SYSID")


@dataclass
class FakeCopter:
    """The autopilot's state: position in ENU metres around home, mode, battery, target."""

    home: tuple[float, float]  # (lat, lon)
    speed_mps: float
    climb_mps: float
    x: float = 0.0
    y: float = 0.0
    alt_m: float = 0.0  # above home
    mode: int = COPTER["LOITER"]
    armed: bool = False
    battery_pct: float = 100.0
    drain_pct_s: float = 0.0
    target: tuple[float, float] | None = None  # ENU m
    target_int: tuple[int, int] | None = None  # degE7 as commanded, echoed back
    target_alt_m: float | None = None
    reached: bool = True
    reach_m: float = 0.01  # "reached" is reported within this distance of the target
    intervals_s: dict[int, float] = field(default_factory=dict)

    def fly(self, dt_s: float) -> str | None:
        """Advance `dt_s`; "reached" when the horizontal target was reached, "landed" at home."""
        self.battery_pct = max(0.0, self.battery_pct - self.drain_pct_s * dt_s)
        if not self.armed:
            return None
        if self.target_alt_m is not None:
            dz = self.target_alt_m - self.alt_m
            self.alt_m += max(-self.climb_mps * dt_s, min(self.climb_mps * dt_s, dz))
        if self.mode == RTL:
            self.target = (0.0, 0.0)
        if self.mode == LAND:
            self.target, self.target_alt_m = None, 0.0
        if self.mode == LAND and self.alt_m <= 0.0:
            self.armed = False
            return "landed"
        if self.target is None:
            return None
        dx, dy = self.target[0] - self.x, self.target[1] - self.y
        d, reach = math.hypot(dx, dy), self.speed_mps * dt_s
        if d > reach:
            self.x, self.y = self.x + dx / d * reach, self.y + dy / d * reach
            d -= reach
            if self.mode != RTL and not self.reached and d <= self.reach_m:
                self.reached = True
                return "reached"
            return None
        self.x, self.y = self.target
        if self.mode == RTL:
            self.target_alt_m = 0.0
            if self.alt_m <= 0.0:
                self.armed, self.target = False, None
                return "landed"
            return None
        if not self.reached:
            self.reached = True
            return "reached"
        return None


class Autopilot:
    """The MAVLink side: one connection, the copter, a JSON-lines log."""

    def __init__(self, url: str, copter: FakeCopter, sysid: int, log: IO[str] | None,
                 input_lag_s: float = 0.0) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=1,
                                               dialect="ardupilotmega")
        self.c = copter
        self.log = log
        self.sent: dict[int, float] = {}
        self.companions: set[tuple[int, int]] = set()
        self.input_lag_s = input_lag_s
        self.pending: collections.deque[tuple[float, Any]] = collections.deque()  # (due, msg)
        self.sock: Any = None
        self.script: list[tuple[float, str, str]] = []  # (at s after start, action, argument)
        self.fix = True  # False: GLOBAL_POSITION_INT says "no position" (lat = lon = 0)
        self.params: dict[str, tuple[float, int]] = {n: PARAMS[n] for n in DEFAULT_PARAMS}
        self.gcs_seen: float | None = None  # the last HEARTBEAT from the GCS sysid it watches
        self.gcs_failsafe = False
        self.track_s = 0.0  # > 0: a `pos` line this often
        self.tracked = -math.inf
        self.control: queue.Queue[dict[str, Any]] | None = None  # --stdin-control commands
        if url.startswith("udpout:") and input_lag_s > 0:
            # connected: a datagram to a closed port comes back as ECONNREFUSED on recv
            self.sock = self.conn.port
            self.sock.connect(self.conn.destination_addr)

    def record(self, event: str, **fields: Any) -> None:
        if self.log is not None:
            lat, lon = from_enu(self.c.x, self.c.y, self.c.home)
            line = {"t": round(time.time(), 4), "event": event, "lat": lat, "lon": lon,
                    "alt": round(self.c.alt_m, 3), "battery": round(self.c.battery_pct, 2),
                    **fields}
            self.log.write(json.dumps(line, sort_keys=True) + "\n")
            self.log.flush()

    def ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def set_mode(self, mode: int) -> bool:
        if mode not in COPTER.values():
            return False
        if mode != self.c.mode:
            self.c.mode = mode
            name = next(k for k, v in sorted(COPTER.items()) if v == mode)
            self.record("mode", mode=name)
            # as ArduCopter: entering GUIDED targets where it is; other modes drop the target
            c = self.c
            c.target, c.target_int, c.reached = ((c.x, c.y), None, True) if mode == GUIDED else (
                None, None, True)
        return True

    def handle(self, m: Any) -> None:
        kind = m.get_type()
        c = self.c
        if kind == "HEARTBEAT":
            src = (m.get_srcSystem(), m.get_srcComponent())
            if src not in self.companions:
                self.companions.add(src)
                self.record("companion", sysid=src[0], compid=src[1], type=int(m.type))
            if src[0] == self.gcs_sysid():  # ArduPilot's GCS_MAVLINK::handle_heartbeat
                self.gcs_seen = time.monotonic()
        elif kind == "PARAM_REQUEST_READ":
            name = str(m.param_id).rstrip("\x00")
            if m.param_index >= 0:
                names = sorted(self.params)
                name = names[m.param_index] if m.param_index < len(names) else ""
            if name in self.params:
                self.send_param(name)
            self.record("param_read", name=name, known=name in self.params)
        elif kind == "PARAM_SET":
            name = str(m.param_id).rstrip("\x00")
            if name in self.params and math.isfinite(m.param_value):
                self.params[name] = (float(m.param_value), self.params[name][1])
                self.record("param_set", name=name, value=float(m.param_value))
                self.send_param(name)
        elif kind == "SET_MODE":
            self.set_mode(int(m.custom_mode))
        elif kind == "COMMAND_LONG":
            cmd = int(m.command)
            if cmd == mav.MAV_CMD_DO_SET_MODE:
                ok = self.set_mode(int(m.param2))
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED)
            elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                c.armed = m.param1 > 0.5
                self.record("armed" if c.armed else "disarmed")
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED)
            elif cmd == mav.MAV_CMD_NAV_TAKEOFF:
                ok = c.armed and c.mode == GUIDED and m.param7 > 0
                if ok:
                    c.target_alt_m = float(m.param7)
                    self.record("takeoff", to=c.target_alt_m)
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED)
            elif cmd == mav.MAV_CMD_BATTERY_RESET and 0.0 <= m.param2 <= 100.0:
                c.battery_pct = float(m.param2)  # ArduPilot: the remaining capacity, in %
                self.record("battery_reset", pct=c.battery_pct)
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED)
            elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                if m.param2 > 0:
                    c.intervals_s[int(m.param1)] = m.param2 / 1e6
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED)
            else:
                self.ack(cmd, mav.MAV_RESULT_UNSUPPORTED)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            # ArduCopter takes position targets in GUIDED only, and only once flying
            if c.mode != GUIDED or not c.armed:
                self.record("target_refused", mode=c.mode, armed=c.armed)
                return
            x, y = to_enu(m.lat_int / 1e7, m.lon_int / 1e7, c.home)
            again = (m.lat_int, m.lon_int) == c.target_int  # ArduCopter restarts the leg
            if not again:  # a target where it is already (a climb in place) is no arrival
                c.reached = math.hypot(x - c.x, y - c.y) <= c.reach_m
            self.record("target_again" if again else "target", to_lat=m.lat_int / 1e7,
                        to_lon=m.lon_int / 1e7, to_alt=float(m.alt))
            c.target, c.target_alt_m = (x, y), float(m.alt)
            c.target_int = (int(m.lat_int), int(m.lon_int))

    def send_param(self, name: str) -> None:
        names = sorted(self.params)
        value, kind = self.params[name]
        self.conn.mav.param_value_send(name.encode("ascii"), value, kind, len(names),
                                       names.index(name))

    def gcs_sysid(self) -> int:
        """The system id whose heartbeat the GCS failsafe watches."""
        for name in ("MAV_GCS_SYSID", "SYSID_MYGCS"):
            if name in self.params:
                return round(self.params[name][0])
        return 255

    def failsafe(self, now: float) -> None:
        """ArduCopter's failsafe_gcs_check: FS_GCS_ENABLE acts once the watched heartbeat,
        seen at least once, stopped for FS_GCS_TIMEOUT s (here: RTL, or LAND for 4, 5, 7)."""
        enable = round(self.params.get("FS_GCS_ENABLE", (0.0, 0))[0])
        timeout = self.params.get("FS_GCS_TIMEOUT", (5.0, 0))[0]
        if enable == 0 or self.gcs_seen is None:
            return
        silent = now - self.gcs_seen > timeout
        if silent and not self.gcs_failsafe:
            self.gcs_failsafe = True
            self.record("failsafe_gcs", action=enable, silent_s=round(now - self.gcs_seen, 3))
            if self.c.armed:
                self.set_mode(LAND if enable in (4, 5, 7) else RTL)
        elif not silent and self.gcs_failsafe:
            self.gcs_failsafe = False
            self.record("failsafe_gcs_off")

    def telemetry(self, now: float) -> None:
        c = self.c
        due = {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
               mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: c.intervals_s.get(33, 0.25),
               mav.MAVLINK_MSG_ID_SYS_STATUS: c.intervals_s.get(1, 0.5),
               mav.MAVLINK_MSG_ID_BATTERY_STATUS: c.intervals_s.get(147, 0.5),
               mav.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: c.intervals_s.get(87, 1.0),
               mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: c.intervals_s.get(245, 1.0)}
        for msg_id, interval in due.items():
            if now - self.sent.get(msg_id, -math.inf) < interval:
                continue
            self.sent[msg_id] = now
            pct = round(c.battery_pct)
            if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mav.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base, c.mode, mav.MAV_STATE_ACTIVE)
            elif msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                flying = c.armed and c.alt_m > 0.1
                self.conn.mav.extended_sys_state_send(
                    0, mav.MAV_LANDED_STATE_IN_AIR if flying else mav.MAV_LANDED_STATE_ON_GROUND)
            elif msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                lat, lon = from_enu(c.x, c.y, c.home) if self.fix else (0.0, 0.0)
                alt_mm = round(c.alt_m * 1000)
                self.conn.mav.global_position_int_send(
                    int(now * 1000) & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7), alt_mm,
                    alt_mm, 0, 0, 0, 65535)
            elif msg_id == mav.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT:
                if c.mode == GUIDED and c.target_int is not None:  # ArduCopter's echo
                    self.conn.mav.position_target_global_int_send(
                        int(now * 1000) & 0xFFFFFFFF, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        0xFF8, c.target_int[0], c.target_int[1], c.target_alt_m or 0.0,
                        0, 0, 0, 0, 0, 0, 0, 0)
            elif msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
                self.conn.mav.sys_status_send(0, 0, 0, 500, 12000, 1000, pct, 0, 0, 0, 0, 0, 0)
            else:
                self.conn.mav.battery_status_send(0, 0, 0, 2000, [3700] * 4 + [65535] * 6, 1000,
                                                  -1, -1, pct)

    def act(self, action: str, arg: str) -> None:
        """A scripted act of the operator or the vehicle (--script T:ACTION[:ARG])."""
        c = self.c
        self.record("script", action=action, arg=arg)
        if action == "takeoff":  # the operator: GUIDED, arm, take off to ARG m
            self.set_mode(GUIDED)
            c.armed, c.target_alt_m = True, float(arg)
        elif action == "mode":
            self.set_mode(COPTER[arg])
        elif action == "disarm":
            c.armed = False
        elif action == "nofix":
            self.fix = False
        elif action == "fix":
            self.fix = True
        else:
            raise ValueError(f"unknown script action {action!r}")

    def command(self, cmd: dict[str, Any], stop: list[bool]) -> None:
        """One control command of the harness (--stdin-control): a fault, or stop."""
        name = cmd.get("cmd")
        if name == "stop":
            stop.append(True)
        elif name == "mode" and cmd.get("mode") in COPTER:
            self.record("control", cmd="mode", mode=cmd["mode"])
            self.set_mode(COPTER[str(cmd["mode"])])
        elif name == "battery":
            pct, drain = cmd.get("pct"), cmd.get("drain_pct_s")
            if isinstance(pct, int | float) and math.isfinite(pct):
                self.c.battery_pct = min(100.0, max(0.0, float(pct)))
            if isinstance(drain, int | float) and math.isfinite(drain) and drain >= 0:
                self.c.drain_pct_s = float(drain)
            self.record("control", cmd="battery", pct=pct, drain_pct_s=drain)
        else:
            self.record("control_refused", cmd=str(name))

    def receive(self, now: float) -> None:
        """Queue what arrived (due after the input lag); handle what is due."""
        if self.sock is None:
            while (m := self.conn.recv_msg()) is not None:
                self.pending.append((now + self.input_lag_s, m))
        else:
            while True:
                try:
                    data = self.sock.recv(65535)
                except BlockingIOError:
                    break
                except ConnectionRefusedError:  # the companion's port is closed
                    if self.pending:
                        self.record("dropped_unread", count=len(self.pending),
                                    kinds=sorted({m.get_type() for _, m in self.pending}))
                        self.pending.clear()
                    break
                for m in self.conn.mav.parse_buffer(data) or []:
                    self.pending.append((now + self.input_lag_s, m))
        while self.pending and self.pending[0][0] <= now:
            m = self.pending.popleft()[1]
            if m.get_type() != "BAD_DATA":
                self.handle(m)

    def run(self, rate_hz: float, deadline: float, stop: list[bool]) -> None:
        last = start = time.monotonic()
        script = sorted(self.script)
        while not stop and time.monotonic() < deadline:
            self.receive(time.monotonic())
            now = time.monotonic()
            while script and script[0][0] <= now - start:
                self.act(*script.pop(0)[1:])
            while self.control is not None and not self.control.empty():
                self.command(self.control.get_nowait(), stop)
            self.failsafe(now)
            event = self.c.fly(now - last)
            last = now
            if event is not None:
                self.record(event)
            if self.track_s > 0 and now - self.tracked >= self.track_s:
                self.tracked = now
                self.record("pos", mode=next(k for k, v in sorted(COPTER.items())
                                             if v == self.c.mode), armed=self.c.armed)
            self.telemetry(now)
            time.sleep(1.0 / rate_hz)  # the simulator's tick (a process, not a test)


def _pair(text: str) -> tuple[float, float]:
    a, b = (float(v) for v in text.split(","))
    return (a, b)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the fake autopilot until SIGTERM or --timeout."""
    p = argparse.ArgumentParser(prog="sim_harness.autopilot", description=__doc__)
    p.add_argument("--connect", required=True, help="e.g. udpout:127.0.0.1:14550")
    p.add_argument("--home", type=_pair, required=True, help="LAT,LON of home")
    p.add_argument("--at", type=_pair, help="LAT,LON to start at (default home)")
    p.add_argument("--alt", type=float, default=0.0, help="start altitude above home (m)")
    p.add_argument("--mode", default="LOITER", choices=sorted(COPTER), help="start mode")
    p.add_argument("--armed", action="store_true", help="start armed (airborne with --alt)")
    p.add_argument("--speed", type=float, default=20.0, help="horizontal speed (m/s)")
    p.add_argument("--climb", type=float, default=5.0, help="climb rate (m/s)")
    p.add_argument("--reach", type=float, default=0.01,
                   help="report a target reached within this distance (m)")
    p.add_argument("--battery", type=float, default=100.0, help="start battery (%%)")
    p.add_argument("--drain", type=float, default=0.0, help="battery drain (%%/s)")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--rate", type=float, default=50.0, help="simulation tick (Hz)")
    p.add_argument("--input-lag", type=float, default=0.0,
                   help="handle each message this long after it arrived; drop the rest when "
                        "the companion closes (s)")
    p.add_argument("--script", action="append", default=[], metavar="T:ACTION[:ARG]",
                   help="at T s after the start: takeoff:ALT (the operator: GUIDED, arm, climb), "
                        "mode:NAME (a pilot's switch), disarm, nofix, fix")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter's value (NAME= removes it; SYSID_MYGCS=255 with "
                        "MAV_GCS_SYSID= is a firmware before 4.7); default FS_GCS_ENABLE=0, "
                        "FS_GCS_TIMEOUT=5, MAV_GCS_SYSID=255")
    p.add_argument("--log", type=Path, help="JSON-lines log of what it did")
    p.add_argument("--track", type=float, default=0.0, metavar="S",
                   help="log a `pos` line every S seconds (0: none)")
    p.add_argument("--stdin-control", action="store_true",
                   help="print a ready line, obey JSON commands on stdin (mode, battery, stop)")
    p.add_argument("--timeout", type=float, default=120.0, help="exit after this long (s)")
    args = p.parse_args(argv)
    c = FakeCopter(args.home, args.speed, args.climb, mode=COPTER[args.mode], armed=args.armed,
                   alt_m=args.alt, battery_pct=args.battery, drain_pct_s=args.drain,
                   reach_m=args.reach)
    if args.at is not None:
        c.x, c.y = to_enu(args.at[0], args.at[1], args.home)
    log = args.log.open("a", encoding="utf-8") if args.log else None
    stop: list[bool] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.append(True)

    if args.track < 0 or not math.isfinite(args.track):
        p.error(f"Expected --track >= 0, got {args.track}")
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    ap = Autopilot(args.connect, c, args.sysid, log, args.input_lag)
    ap.track_s = args.track
    if args.stdin_control:
        ap.control = command_queue()  # SIGTERM, SIGINT and EOF enqueue a stop
    for item in args.param:
        name, _, value = item.partition("=")
        if name not in PARAMS:
            p.error(f"unknown parameter {name!r} (known: {', '.join(sorted(PARAMS))})")
        if value:
            ap.params[name] = (float(value), PARAMS[name][1])
        else:
            ap.params.pop(name, None)
    for item in args.script:
        t, action, *arg = item.split(":", 2)
        ap.script.append((float(t), action, arg[0] if arg else ""))
    ap.record("start", mode=args.mode)
    if args.stdin_control:
        ready(sysid=args.sysid)
    ap.run(args.rate, time.monotonic() + args.timeout, stop)
    ap.record("stop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
