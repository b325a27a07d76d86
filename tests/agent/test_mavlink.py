"""MAVLink vehicle: the lat/lon <-> local frame, message handling, and real processes over UDP."""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.autopilot_link import MavlinkError, check_url, open_link
from agent.cli import main
from agent.config import FAST, AgentConfig, MavlinkConfig
from agent.mavlink import MavlinkVehicle
from planner.fileio import from_enu, to_enu
from shared_state.plan import PlanRecord
from sim_harness.fleet import Fleet
from sim_harness.spawn import REPO, AgentProc, Child, Children, python_module
from tests.conftest import wait_until

os.environ.setdefault("MAVLINK20", "1")  # as agent.autopilot_link (imported above) already set it
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

COPTER = mavutil.mode_mapping_byname(mav.MAV_TYPE_QUADROTOR)

lats = st.floats(-80.0, 80.0)
lons = st.floats(-180.0, 180.0)
metres = st.floats(-50_000.0, 50_000.0)


@settings(max_examples=300, deadline=None)
@given(lats, lons, metres, metres)
def test_from_enu_inverts_to_enu(lat0: float, lon0: float, east: float, north: float) -> None:
    lat, lon = from_enu(east, north, (lat0, lon0))
    assert -90.0 <= lat <= 90.0 and -180.0 <= lon < 180.0
    e, n = to_enu(lat, lon, (lat0, lon0))
    assert abs(e - east) < 1e-6 and abs(n - north) < 1e-6


@settings(max_examples=300, deadline=None)
@given(lats, lons, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_to_enu_then_from_enu_is_the_identity(lat0: float, lon0: float, dlat: float,
                                              dlon: float) -> None:
    lat, lon = lat0 + dlat, (lon0 + dlon + 180.0) % 360.0 - 180.0
    back = from_enu(*to_enu(lat, lon, (lat0, lon0)), (lat0, lon0))
    assert abs(back[0] - lat) < 1e-9
    # compare longitudes on the circle (the antimeridian wraps)
    assert abs(math.remainder(back[1] - lon, 360.0)) < 1e-9


def test_from_enu_by_hand() -> None:
    # on the equator a point 1 degree east lies a*sin(1 deg) east of the origin's tangent plane
    # (a chord, 111311.9 m, not the 111319.5 m arc), at north 0
    lat, lon = from_enu(6378137.0 * math.sin(math.radians(1.0)), 0.0, (0.0, 0.0))
    assert abs(lat) < 1e-12 and abs(lon - 1.0) < 1e-12
    assert from_enu(0.0, 0.0, (45.0, 7.0)) == (45.0, 7.0)


# ---- message handling: a real pymavlink autopilot end in this process, over UDP loopback ---


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (bind port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


ORIGIN = (37.7, -121.8)


class Clock:
    """A clock the test moves (the vehicle's link timeout and resend periods read it)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@dataclass
class Link:
    """A MavlinkVehicle on udpin and an autopilot end (udpout) that the test drives by hand."""

    vehicle: MavlinkVehicle
    ap: Any  # the autopilot's pymavlink connection (sysid 1, compid 1)
    port: int
    clock: Clock
    got: list[Any] = field(default_factory=list)  # what the autopilot end received

    def send(self, fn: str, *args: Any) -> None:
        getattr(self.ap.mav, fn + "_send")(*args)

    def heartbeat(self, mode: int = COPTER["LOITER"], armed: bool = True,
                  mav_type: int = mav.MAV_TYPE_QUADROTOR) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.send("heartbeat", mav_type, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode,
                  mav.MAV_STATE_ACTIVE)

    def position(self, lat: float, lon: float, rel_alt_m: float = 30.0) -> None:
        self.send("global_position_int", 0, round(lat * 1e7), round(lon * 1e7), 0,
                  round(rel_alt_m * 1000), 0, 0, 0, 65535)

    def settle(self, until: Callable[[], bool], what: str) -> None:
        """Poll the vehicle (and collect what it sent) until `until()` holds."""
        def check() -> bool:
            self.vehicle.poll()
            while (m := self.ap.recv_msg()) is not None:
                self.got.append(m)
            return until()

        wait_until(check, 5.0, what, poll_s=0.005)

    def sent(self, kind: str) -> list[Any]:
        return [m for m in self.got if m.get_type() == kind]

    def commands(self, command: int) -> list[Any]:
        return [m for m in self.sent("COMMAND_LONG") if m.command == command]


@pytest.fixture
def link() -> Iterator[Link]:
    port = free_udp_port()
    clock = Clock()
    cfg = MavlinkConfig(link_timeout_s=3.0)
    vehicle = MavlinkVehicle(open_link(f"udpin:127.0.0.1:{port}"), ORIGIN, cfg, clock=clock)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                    source_component=1, dialect="ardupilotmega")
    try:
        yield Link(vehicle, ap, port, clock)
    finally:
        ap.close()
        vehicle.close()


def locked(link: Link, mode: int = COPTER["LOITER"], armed: bool = True) -> None:
    """Heartbeat and a fix: the state the vehicle is in after `connect`."""
    link.heartbeat(mode, armed)
    link.position(*ORIGIN)
    link.settle(lambda: link.vehicle.target_system == 1 and link.vehicle.has_fix, "lock-on")


def test_locks_onto_the_autopilot_not_a_ground_station(link: Link) -> None:
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.port}", source_system=255,
                                     source_component=190, dialect="ardupilotmega")
    try:
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        link.settle(lambda: link.vehicle.counters.ignored >= 1, "the GCS heartbeat")
        assert link.vehicle.target_system == 0
    finally:
        gcs.close()
    link.clock.t += 1.0  # our next 1 Hz heartbeat is due (the first went to the GCS alone)
    link.heartbeat()
    link.settle(lambda: link.vehicle.target_system == 1 and bool(link.sent("HEARTBEAT"))
                and bool(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)), "lock-on")
    v = link.vehicle
    assert (v.target_system, v.target_component) == (1, 1)
    assert v.modes["GUIDED"] == 4 and v.mode_name(v.mode) == "LOITER"
    hb = link.sent("HEARTBEAT")[0]
    # a companion computer: our vehicle's sysid, component 191, type ONBOARD_CONTROLLER
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, mav.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    wanted = {int(m.param1): m.param2 for m in link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)}
    # position 10 Hz, SYS_STATUS and the target echo 2 Hz, BATTERY_STATUS and the land
    # detector (EXTENDED_SYS_STATE) 1 Hz
    assert wanted == {33: 1e5, 1: 5e5, 147: 1e6, 87: 5e5, 245: 1e6}


@pytest.mark.parametrize("answer", [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_UNSUPPORTED, None])
def test_the_old_stream_request_only_for_firmware_without_message_intervals(
        link: Link, answer: int | None) -> None:
    # REQUEST_DATA_STREAM sets whole groups to 10 Hz: ArduCopter SITL then sent 82 messages
    # (2.7 kB) a second, POWER_STATUS, MEMINFO, GPS_RAW_INT, ... none of them ours
    def reply(m: Any) -> None:
        if is_command(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL) and answer is not None:
            link.send("command_ack", mav.MAV_CMD_SET_MESSAGE_INTERVAL, answer)
        link.heartbeat()  # keep the link alive

    locked(link)  # the lock-on asks for the streams
    for m in link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL):
        reply(m)
    run_clock(link, 3.0, reply)
    assert len(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) == 5
    old = link.sent("REQUEST_DATA_STREAM")
    if answer == mav.MAV_RESULT_ACCEPTED:
        assert not old
    else:  # ArduPilot before 4.0: the old request, once
        assert sorted(m.req_stream_id for m in old) == [
            mav.MAV_DATA_STREAM_EXTENDED_STATUS, mav.MAV_DATA_STREAM_POSITION]
        assert {m.req_message_rate for m in old} == {10}


def test_position_and_battery_in_the_local_frame(link: Link) -> None:
    locked(link)
    v = link.vehicle
    assert v.position == pytest.approx((0.0, 0.0), abs=0.01)
    assert v.fuel == 1.0  # nothing reported yet
    link.position(37.7009, -121.7990)
    link.send("sys_status", 0, 0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0)  # -1: unknown
    link.settle(lambda: v.counters.received >= 4, "position and SYS_STATUS")
    east, north = to_enu(37.7009, -121.7990, ORIGIN)
    assert v.position == pytest.approx((east, north), abs=0.01)
    assert 87 < east < 89 and 99 < north < 101  # 0.001 deg of lon ~ 88 m here, of lat ~ 111 m
    assert v.fuel == 1.0
    link.send("sys_status", 0, 0, 0, 0, 0, 0, 42, 0, 0, 0, 0, 0, 0)
    link.settle(lambda: v.fuel == 0.42, "battery 42 %")
    link.send("battery_status", 1, 0, 0, 0, [65535] * 10, 0, 0, 0, 5)  # a second battery
    link.send("battery_status", 0, 0, 0, 0, [65535] * 10, 0, 0, 0, 30)
    link.settle(lambda: v.fuel == 0.30, "battery 30 %")


def test_malformed_and_foreign_messages_are_counted_and_dropped(link: Link) -> None:
    locked(link)
    v = link.vehicle
    before = v.position
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"\xfd\x09garbage that is no MAVLink frame", ("127.0.0.1", link.port))
        frame = bytearray(v.conn.mav.heartbeat_encode(2, 3, 0, 0, 0).pack(link.ap.mav))
        frame[-1] ^= 0xFF  # a bad CRC
        raw.sendto(bytes(frame), ("127.0.0.1", link.port))
    link.settle(lambda: v.counters.bad >= 2, "two undecodable frames counted")
    link.position(95.0, 10.0)  # latitude out of range
    link.send("sys_status", 0, 0, 0, 0, 0, 0, 120, 0, 0, 0, 0, 0, 0)  # 120 %
    link.settle(lambda: v.counters.bad >= 4, "two out-of-range messages counted")
    assert v.position == before and v.fuel == 1.0
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.port}", source_system=7,
                                       source_component=1, dialect="ardupilotmega")
    try:
        ignored = v.counters.ignored
        other.mav.global_position_int_send(0, 10, 10, 0, 0, 0, 0, 0, 0)
        link.settle(lambda: v.counters.ignored > ignored, "another system's position ignored")
    finally:
        other.close()
    assert v.position == before


def test_goto_switches_to_guided_then_commands_the_target(link: Link) -> None:
    locked(link, COPTER["LOITER"])
    v = link.vehicle
    v.goto((50.0, 20.0))
    link.settle(lambda: bool(link.commands(mav.MAV_CMD_DO_SET_MODE)), "DO_SET_MODE")
    cmd = link.commands(mav.MAV_CMD_DO_SET_MODE)[0]
    assert (cmd.param1, cmd.param2) == (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER["GUIDED"])
    assert not link.sent("SET_POSITION_TARGET_GLOBAL_INT")  # not before GUIDED
    link.heartbeat(COPTER["GUIDED"])
    link.settle(lambda: bool(link.sent("SET_POSITION_TARGET_GLOBAL_INT")), "the position target")
    t = link.sent("SET_POSITION_TARGET_GLOBAL_INT")[0]
    assert t.coordinate_frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert t.alt == v.cfg.alt_m and t.type_mask == 0b110111111000
    assert to_enu(t.lat_int / 1e7, t.lon_int / 1e7, ORIGIN) == pytest.approx((50.0, 20.0), abs=0.02)
    assert not v.step(0.25)  # still at the origin
    lat, lon = from_enu(48.0, 20.5, ORIGIN)  # 2.06 m short: inside the 3 m acceptance radius
    link.position(lat, lon)
    link.settle(lambda: v.step(0.25), "arrival")
    assert not v.step(0.25)  # arrival is reported once per target


def test_a_target_is_sent_once_when_echoed_and_at_most_three_times_otherwise(link: Link) -> None:
    link.vehicle = v = replace_cfg(link.vehicle, link_timeout_s=1000.0)  # no heartbeats
    locked(link, COPTER["GUIDED"])

    def targets() -> list[Any]:
        return link.sent("SET_POSITION_TARGET_GLOBAL_INT")

    v.goto((30.0, 0.0))
    link.settle(lambda: len(targets()) == 1, "the target")
    t = targets()[0]
    # the echo, off by one degE7 (ArduPilot rounds through its own frame)
    link.send("position_target_global_int", 0, 6, 0xFF8, t.lat_int + 1, t.lon_int - 1, 30.0,
              0, 0, 0, 0, 0, 0, 0, 0)
    link.settle(lambda: v.counters.received >= 3, "the echo")
    for _ in range(4):
        link.clock.t += 1.0
        v.poll()
    link.settle(lambda: True, "anything still in flight")
    assert len(targets()) == 1  # re-sending would restart ArduCopter's leg from rest
    v.goto((0.0, 30.0))  # this one is never echoed (lost, or old firmware)
    for n in range(1, 4):
        link.settle(lambda: len(targets()) == 1 + n, f"send {n} of the next target")  # noqa: B023
        link.clock.t += 1.0
    for _ in range(3):
        link.clock.t += 1.0
        v.poll()
    link.settle(lambda: True, "anything still in flight")
    assert len(targets()) == 4 and v.counters.unconfirmed == 1
    link.heartbeat(COPTER["LOITER"])  # the pilot takes it and hands it back: GUIDED starts
    link.settle(lambda: v.overridden, "LOITER")  # from where it is, so the target goes again
    link.heartbeat(COPTER["GUIDED"])
    link.settle(lambda: len(targets()) == 5, "the target again after re-entering GUIDED")


def test_goto_none_holds_where_the_vehicle_is(link: Link) -> None:
    locked(link, COPTER["GUIDED"])
    lat, lon = 37.7003, -121.7995
    link.position(lat, lon)
    link.settle(lambda: link.vehicle.position[1] > 30, "the new position")
    link.vehicle.goto(None)
    link.settle(lambda: bool(link.sent("SET_POSITION_TARGET_GLOBAL_INT")), "the hold target")
    t = link.sent("SET_POSITION_TARGET_GLOBAL_INT")[-1]
    assert (t.lat_int, t.lon_int) == (round(lat * 1e7), round(lon * 1e7))
    assert not link.vehicle.step(0.25)  # holding is never an arrival


def test_a_pilot_taking_over_is_not_overridden(link: Link) -> None:
    locked(link, COPTER["GUIDED"])
    v = link.vehicle
    v.goto((10.0, 0.0))
    link.settle(lambda: v.guided_once and bool(link.sent("SET_POSITION_TARGET_GLOBAL_INT")),
                "flying in GUIDED")
    link.heartbeat(COPTER["LOITER"])
    link.settle(lambda: v.overridden, "the mode change seen")
    n = len(link.got)
    link.clock.t += 5.0  # past every resend period
    link.heartbeat(COPTER["LOITER"])
    link.settle(lambda: v.counters.received >= 4, "another heartbeat")
    later = link.got[n:]
    assert not [m for m in later if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
                or (m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE)]
    link.heartbeat(COPTER["GUIDED"])  # the pilot hands it back
    link.settle(lambda: not v.overridden, "GUIDED again")


def test_takeoff_only_when_configured(link: Link) -> None:
    v = link.vehicle
    link.vehicle = v = replace_cfg(v, takeoff_alt_m=12.0)
    link.heartbeat(COPTER["GUIDED"], armed=False)
    link.position(*ORIGIN, rel_alt_m=0.0)
    link.settle(lambda: v.target_system == 1 and v.has_fix, "lock-on")
    v.goto((10.0, 0.0))
    link.settle(lambda: bool(link.commands(mav.MAV_CMD_COMPONENT_ARM_DISARM)), "ARM")
    assert link.commands(mav.MAV_CMD_COMPONENT_ARM_DISARM)[0].param1 == 1.0
    link.heartbeat(COPTER["GUIDED"], armed=True)
    link.clock.t += 1.0
    link.settle(lambda: bool(link.commands(mav.MAV_CMD_NAV_TAKEOFF)), "NAV_TAKEOFF")
    assert link.commands(mav.MAV_CMD_NAV_TAKEOFF)[0].param7 == 12.0
    assert not link.sent("SET_POSITION_TARGET_GLOBAL_INT")  # not while climbing
    link.position(*ORIGIN, rel_alt_m=11.5)
    link.settle(lambda: bool(link.sent("SET_POSITION_TARGET_GLOBAL_INT")), "the target, airborne")


def run_clock(link: Link, seconds: float, answer: Callable[[Any], None] | None = None,
              step_s: float = 0.25, tick: Callable[[], None] | None = None
              ) -> list[tuple[float, Any]]:
    """Step the test's clock `seconds` in `step_s` steps, polling the vehicle at each; what
    the autopilot end received, with the clock when it did (`answer` replies to each, `tick`
    runs before each poll)."""
    got: list[tuple[float, Any]] = []
    end = link.clock.t + seconds
    while link.clock.t < end:
        link.clock.t += step_s
        if tick is not None:
            tick()
        link.vehicle.poll()
        while (m := link.ap.recv_msg()) is not None:  # loopback: queued when sendto returned
            link.got.append(m)
            got.append((link.clock.t, m))
            if answer is not None:
                answer(m)
    return got


def is_command(m: Any, command: int) -> bool:
    return bool(m.get_type() == "COMMAND_LONG" and m.command == command)


def test_refused_arms_are_retried_backed_off_then_given_up(link: Link) -> None:
    # SITL refused 30-37 ARMs a start, one a second (PreArm checks): now 5 attempts, 2-16 s apart
    events: list[dict[str, Any]] = []
    link.vehicle = v = replace_cfg(link.vehicle, takeoff_alt_m=12.0)
    v.on_event = lambda kind, fields: events.append(fields)
    link.heartbeat(COPTER["GUIDED"], armed=False)
    link.position(*ORIGIN, rel_alt_m=0.0)
    link.settle(lambda: v.target_system == 1 and v.has_fix, "lock-on")
    v.goto((10.0, 0.0))

    def refuse(m: Any) -> None:
        if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM):
            link.send("command_ack", mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_FAILED)
        link.heartbeat(COPTER["GUIDED"], armed=False)  # keep the link alive

    got = run_clock(link, 120.0, refuse)
    arms = [t for t, m in got if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM)]
    total = len(link.commands(mav.MAV_CMD_COMPONENT_ARM_DISARM))
    assert total == 5, total  # the old code: one a second, 120
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(arms)]
    assert gaps == sorted(gaps) and gaps[-1] >= 16.0, gaps  # backed off: 2, 4, 8, 16 s (+ a step)
    names = [e["event"] for e in events]
    assert names.count("denied") == 1 and names.count("takeoff_failed") == 1
    assert names.count("takeoff_retry") == 4
    assert not link.commands(mav.MAV_CMD_NAV_TAKEOFF) and not link.sent("SET_POSITION_TARGET_GLOBAL_INT")


def sys_status(link: Link, prearm_ok: bool, pct: int = 90) -> None:
    """SYS_STATUS as ArduPilot sends it: pre-arm checks present, enabled, healthy or not."""
    bit = mav.MAV_SYS_STATUS_PREARM_CHECK
    link.send("sys_status", bit, bit, bit if prearm_ok else 0, 500, 12000, 1000, pct,
              0, 0, 0, 0, 0, 0)


def test_no_arm_while_the_autopilot_says_its_prearm_checks_fail(link: Link) -> None:
    # ArduCopter SITL fails its pre-arm checks for 30-45 s after its start (no position
    # estimate before its EKF uses GPS): the 5 attempts (2-16 s apart) were spent by then
    events: list[dict[str, Any]] = []
    link.vehicle = v = replace_cfg(link.vehicle, takeoff_alt_m=12.0)
    v.on_event = lambda kind, fields: events.append(fields)
    link.heartbeat(COPTER["GUIDED"], armed=False)
    link.position(*ORIGIN, rel_alt_m=0.0)
    sys_status(link, prearm_ok=False)
    link.settle(lambda: v.target_system == 1 and v.has_fix and v._prearm_ok is False, "lock-on")
    v.goto((10.0, 0.0))
    ready = [False]

    def refuse_until_ready(m: Any) -> None:
        if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM) and not ready[0]:
            link.send("command_ack", mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_FAILED)

    def tick() -> None:
        link.heartbeat(COPTER["GUIDED"], armed=False)  # keep the link alive
        sys_status(link, prearm_ok=ready[0])

    got = run_clock(link, 60.0, refuse_until_ready, tick=tick)
    assert not [m for _, m in got if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert [e["event"] for e in events if "prearm" in e["event"]] == ["waiting_prearm"]
    ready[0] = True  # the EKF uses GPS: the checks pass, the first attempt arms
    got = run_clock(link, 3.0, refuse_until_ready, tick=tick)
    assert len([m for _, m in got if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM)]) == 1
    done = [e for e in events if e["event"] == "prearm"]
    assert len(done) == 1 and done[0]["result"] == "passed" and done[0]["waited_s"] >= 60.0
    assert not [e for e in events if e["event"] in ("takeoff_retry", "takeoff_failed")]


def test_the_prearm_wait_is_bounded(link: Link) -> None:
    # an autopilot whose checks never pass: after PREARM_WAIT_S the attempts run and give up
    from agent.mavlink import PREARM_WAIT_S

    events: list[dict[str, Any]] = []
    link.vehicle = v = replace_cfg(link.vehicle, takeoff_alt_m=12.0)
    v.on_event = lambda kind, fields: events.append(fields)
    link.heartbeat(COPTER["GUIDED"], armed=False)
    link.position(*ORIGIN, rel_alt_m=0.0)
    sys_status(link, prearm_ok=False)
    link.settle(lambda: v.target_system == 1 and v._prearm_ok is False, "lock-on")
    v.goto((10.0, 0.0))

    def refuse(m: Any) -> None:
        if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM):
            link.send("command_ack", mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_FAILED)

    def tick() -> None:
        link.heartbeat(COPTER["GUIDED"], armed=False)
        sys_status(link, prearm_ok=False)

    got = run_clock(link, PREARM_WAIT_S + 60.0, refuse, step_s=0.5, tick=tick)
    arms = [t for t, m in got if is_command(m, mav.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert len(arms) == 5 and arms[0] - got[0][0] >= PREARM_WAIT_S - 1.0, arms
    names = [e["event"] for e in events]
    assert names.count("waiting_prearm") == 1 and names.count("takeoff_failed") == 1
    assert [e["result"] for e in events if e["event"] == "prearm"] == ["timeout"]


def test_takeoff_is_sent_once_and_not_repeated_while_climbing(link: Link) -> None:
    link.vehicle = v = replace_cfg(link.vehicle, takeoff_alt_m=12.0)
    events: list[dict[str, Any]] = []
    v.on_event = lambda kind, fields: events.append(fields)
    link.heartbeat(COPTER["GUIDED"], armed=True)
    link.position(*ORIGIN, rel_alt_m=0.0)
    link.settle(lambda: v.target_system == 1 and v.has_fix and v.armed, "lock-on, armed")
    v.goto((10.0, 0.0))
    alt = [0.0]

    def ack(m: Any) -> None:
        if is_command(m, mav.MAV_CMD_NAV_TAKEOFF):
            link.send("command_ack", mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_RESULT_ACCEPTED)

    def climb() -> None:
        alt[0] = min(12.0, alt[0] + 0.25) if link.commands(mav.MAV_CMD_NAV_TAKEOFF) else 0.0
        link.heartbeat(COPTER["GUIDED"], armed=True)
        link.position(*ORIGIN, rel_alt_m=alt[0])  # 1 m/s: 11 s to 90 % of 12 m

    run_clock(link, 14.0, ack, tick=climb)
    assert len(link.commands(mav.MAV_CMD_NAV_TAKEOFF)) == 1  # the old code: one a second
    assert link.sent("SET_POSITION_TARGET_GLOBAL_INT")  # airborne at 10.8 m: the target
    airborne = [e for e in events if e["event"] == "airborne"]
    assert len(airborne) == 1 and airborne[0]["attempt"] == 1
    assert not [e for e in events if e["event"] in ("takeoff_retry", "denied")]


def test_a_landed_copter_is_not_taken_into_guided_without_a_takeoff_alt(link: Link) -> None:
    # started before the operator's takeoff: no GUIDED, no target (ArduCopter refuses both
    # landed, and the old code then never sent the target again), until it flies
    events: list[dict[str, Any]] = []
    v = link.vehicle
    v.on_event = lambda kind, fields: events.append(fields)
    locked(link, COPTER["LOITER"], armed=False)
    v.goto((10.0, 0.0))

    def on_ground() -> None:
        link.heartbeat(COPTER["LOITER"], armed=False)
        link.position(*ORIGIN, rel_alt_m=0.0)

    run_clock(link, 10.0, tick=on_ground)
    assert not link.commands(mav.MAV_CMD_DO_SET_MODE) and not link.sent("SET_POSITION_TARGET_GLOBAL_INT")
    assert [e["event"] for e in events].count("waiting_takeoff") == 1

    def flying() -> None:  # the operator took off in LOITER: armed, land detector in air
        link.heartbeat(COPTER["GUIDED"] if link.commands(mav.MAV_CMD_DO_SET_MODE) else COPTER["LOITER"])
        link.send("extended_sys_state", 0, mav.MAV_LANDED_STATE_IN_AIR)
        link.position(*ORIGIN, rel_alt_m=8.0)

    run_clock(link, 3.0, tick=flying)
    assert link.commands(mav.MAV_CMD_DO_SET_MODE)[0].param2 == COPTER["GUIDED"]
    assert link.sent("SET_POSITION_TARGET_GLOBAL_INT")
    assert [e["event"] for e in events].count("airborne") == 1


def test_an_unconfirmed_target_is_resent_backed_off_and_never_given_up(link: Link) -> None:
    link.vehicle = v = replace_cfg(link.vehicle, link_timeout_s=1000.0)
    locked(link, COPTER["GUIDED"])
    v.goto((30.0, 0.0))
    t0 = link.clock.t
    got = run_clock(link, 80.0)
    sends = [round(t - t0) for t, m in got if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    # the first at goto (t0, read at the first step); then 1 s apart, then 5, 10, 20, 30 s
    assert sends == [0, 1, 2, 7, 17, 37, 67], sends  # the old code: 3 sends, then never again
    assert v.counters.unconfirmed == 1  # counted once per target


def test_arrival_needs_the_target_altitude(link: Link) -> None:
    locked(link, COPTER["GUIDED"])
    v = link.vehicle
    v.goto((10.0, 0.0))
    lat, lon = from_enu(10.0, 0.0, ORIGIN)
    link.position(lat, lon, rel_alt_m=0.5)  # on the ground under the target (or climbing)
    link.settle(lambda: v.position[0] > 9.0, "the fix under the target")
    assert not v.step(0.25)  # the old code: an arrival, a visit from the ground
    link.position(lat, lon, rel_alt_m=31.5)  # within accept_alt_m (2 m) of 30 m
    link.settle(lambda: v.step(0.25), "the arrival at altitude")


def test_off_its_layer_the_vehicle_climbs_where_it_is_before_the_leg(link: Link) -> None:
    # deconfliction by layers (issue #26 item 3): rank 2 flies at 30 + 2 x 5 = 40 m; at 30 m
    # it first climbs where it is, and the leg to the target goes out once within 2 m of 40
    locked(link, COPTER["GUIDED"])
    v = link.vehicle
    assert v.set_layer(2) == 40.0 and v.layer_alt_m == 40.0
    v.goto((50.0, 20.0))
    def legs() -> list[Any]:  # the targets, each once (an unechoed one is re-sent 1 s apart)
        out: list[Any] = []
        for m in link.sent("SET_POSITION_TARGET_GLOBAL_INT"):
            if not out or (m.lat_int, m.lon_int) != (out[-1].lat_int, out[-1].lon_int):
                out.append(m)
        return out

    link.settle(lambda: bool(legs()), "the first target")
    (climb,) = legs()
    assert climb.alt == 40.0
    assert to_enu(climb.lat_int / 1e7, climb.lon_int / 1e7, ORIGIN) == pytest.approx(
        (0.0, 0.0), abs=0.02), "a vertical move where the vehicle is"
    link.position(*ORIGIN, rel_alt_m=37.0)  # climbing: 3 m short of the layer
    run_clock(link, 2.0)
    assert len(legs()) == 1, "no leg before the layer"
    link.position(*ORIGIN, rel_alt_m=38.5)
    link.settle(lambda: len(legs()) == 2, "the leg")
    leg = legs()[1]
    assert leg.alt == 40.0
    assert to_enu(leg.lat_int / 1e7, leg.lon_int / 1e7, ORIGIN) == pytest.approx(
        (50.0, 20.0), abs=0.02)
    lat, lon = from_enu(50.0, 20.0, ORIGIN)
    link.position(lat, lon, rel_alt_m=31.0)  # over the target at the old altitude: not there
    link.settle(lambda: v.position[0] > 49.0, "the fix over the target")
    assert not v.step(0.25)
    link.position(lat, lon, rel_alt_m=40.5)
    link.settle(lambda: v.step(0.25), "the arrival at the layer")
    # on the layer already, the next leg goes out at once, without a vertical move
    v.goto((0.0, 0.0))
    link.settle(lambda: len(legs()) == 3, "the next leg")
    nxt = legs()[2]
    assert to_enu(nxt.lat_int / 1e7, nxt.lon_int / 1e7, ORIGIN) == pytest.approx(
        (0.0, 0.0), abs=0.02) and nxt.alt == 40.0


def flown(link: Link, **cfg: Any) -> list[dict[str, Any]]:
    """A vehicle flying in GUIDED at 30 m towards a target; its events from now on."""
    events: list[dict[str, Any]] = []
    link.vehicle = v = replace_cfg(link.vehicle, **cfg)
    v.on_event = lambda kind, fields: events.append(fields)
    locked(link, COPTER["GUIDED"])
    v.goto((10.0, 0.0))
    run_clock(link, 0.5)
    assert v.guided_once and v._airborne and v.unhealthy is None
    return events


def steps(link: Link, seconds: float, tick: Callable[[], None]) -> None:
    """Step the vehicle as the runtime does (its health is judged in step)."""
    def both() -> None:
        tick()
        link.vehicle.step(0.25)

    run_clock(link, seconds, tick=both)


@pytest.mark.parametrize(("armed", "alt", "landed_state", "expect"), [
    (False, 0.0, mav.MAV_LANDED_STATE_ON_GROUND, "disarmed"),
    (True, 0.0, mav.MAV_LANDED_STATE_ON_GROUND, "landed"),  # armed on the ground
    (True, 0.5, None, "landed"),  # no land detector: under 2 m above home
])
def test_a_vehicle_on_the_ground_after_flying_is_unhealthy_for_good(
        link: Link, armed: bool, alt: float, landed_state: int | None, expect: str) -> None:
    events = flown(link)
    v = link.vehicle

    def ground() -> None:
        link.heartbeat(COPTER["GUIDED"], armed=armed)
        if landed_state is not None:
            link.send("extended_sys_state", 0, landed_state)
        link.position(*ORIGIN, rel_alt_m=alt)

    steps(link, 4.5, ground)
    assert v.unhealthy is None  # under unhealthy_after_s (5 s)
    steps(link, 1.5, ground)
    assert v.unhealthy == expect  # the old code: in the fleet, holding its sensors, for ever
    def flying() -> None:
        link.heartbeat(COPTER["GUIDED"])
        link.position(*ORIGIN)

    steps(link, 2.0, flying)
    assert v.unhealthy == expect  # flying again does not undo it: the agent has left
    assert [e["event"] for e in events].count("unhealthy") == 1


def test_a_pilot_flying_it_for_long_and_a_lost_fix_are_unhealthy(link: Link) -> None:
    flown(link)
    v = link.vehicle

    def pilot() -> None:
        link.heartbeat(COPTER["LOITER"])
        link.position(*ORIGIN)

    steps(link, 29.0, pilot)
    assert v.overridden and v.unhealthy is None  # a pilot's correction: still in the fleet
    steps(link, 2.0, pilot)
    assert v.unhealthy == "overridden"


def test_no_position_fix_is_unhealthy(link: Link) -> None:
    flown(link)
    v = link.vehicle
    steps(link, 7.5, lambda: link.heartbeat(COPTER["GUIDED"]))  # heartbeats, no positions
    assert v.unhealthy is None  # stale after 3 s, then 5 s of it
    steps(link, 1.0, lambda: link.heartbeat(COPTER["GUIDED"]))
    assert v.unhealthy == "no_fix"


def test_on_the_ground_before_the_first_flight_is_not_unhealthy(link: Link) -> None:
    v = link.vehicle
    locked(link, COPTER["LOITER"], armed=False)
    v.goto((10.0, 0.0))

    def ground() -> None:
        link.heartbeat(COPTER["LOITER"], armed=False)
        link.position(*ORIGIN, rel_alt_m=0.0)

    steps(link, 20.0, ground)
    assert v.unhealthy is None  # waiting for the operator's takeoff (re-entry: not yet)


def test_autopilot_texts_are_logged_once_each(link: Link, caplog: pytest.LogCaptureFixture) -> None:
    locked(link)
    caplog.set_level(logging.DEBUG, logger="agent.mavlink")
    for _ in range(5):
        link.send("statustext", mav.MAV_SEVERITY_CRITICAL, b"PreArm: Need 3D Fix")
    link.send("statustext", mav.MAV_SEVERITY_INFO, b"EKF3 IMU0 is using GPS")
    link.settle(lambda: link.vehicle.counters.received >= 8, "the texts")
    info = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO
            and r.getMessage().startswith("autopilot:")]
    assert info == ["autopilot: PreArm: Need 3D Fix", "autopilot: EKF3 IMU0 is using GPS"]


def replace_cfg(v: MavlinkVehicle, **values: Any) -> MavlinkVehicle:
    """The same link with other config (a fresh vehicle, before it heard anything)."""
    return MavlinkVehicle(v.conn, v.origin, v.cfg.with_values(**values), clock=v.clock)


def test_lost_link_is_counted_and_survived(link: Link) -> None:
    events: list[dict[str, Any]] = []
    v = link.vehicle
    v.on_event = lambda kind, fields: events.append(fields)
    locked(link, COPTER["GUIDED"])
    v.goto((0.0, 0.0))
    link.clock.t += 3.5  # past link_timeout_s without a heartbeat
    assert not v.step(0.25)  # within the radius, but the position is stale: no arrival
    assert v.lost and v.counters.link_lost == 1
    assert v.position == pytest.approx((0.0, 0.0), abs=0.01)
    v.step(0.25)
    assert v.counters.link_lost == 1  # counted once per loss
    link.heartbeat(COPTER["GUIDED"])
    link.settle(lambda: not v.lost, "the link back")
    assert v.counters.link_back == 1
    assert [e["event"] for e in events if e["event"].startswith("link")] == ["link_lost", "link_back"]


def test_wait_ready_fails_clearly_without_an_autopilot(link: Link) -> None:
    v = link.vehicle
    v.clock = time.monotonic
    with pytest.raises(MavlinkError, match=r"no autopilot HEARTBEAT within 0\.2 s"):
        v.wait_ready(0.2)
    link.heartbeat()
    with pytest.raises(MavlinkError, match="no position fix"):
        v.wait_ready(0.3)


@pytest.mark.parametrize(("mav_type", "autopilot"), [
    (mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA),  # ArduPlane circles a target
    (mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA),  # ArduSub takes depths
    (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4),  # PX4 has no GUIDED mode
])
def test_unsupported_autopilots_are_refused(link: Link, mav_type: int, autopilot: int) -> None:
    link.send("heartbeat", mav_type, autopilot, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 4)
    link.position(*ORIGIN)
    link.vehicle.clock = time.monotonic
    with pytest.raises(MavlinkError, match="not supported: only ArduCopter and ArduRover"):
        link.vehicle.wait_ready(5.0)


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14550", "udpout:10.0.0.2:14550", "tcp:localhost:5760",
                                 "tcpin:0.0.0.0:5760", "/dev/ttyACM0", "/dev/ttyACM0,57600", "COM3,115200"])
def test_check_url_accepts_pymavlink_connection_strings(url: str) -> None:
    assert check_url(url) == url


@pytest.mark.parametrize("url", ["", "udpin:14550", "udp:host:port", "tcp:h:70000", "http://x",
                                 "/dev/ttyACM0,fast", "ttyACM0", "file.tlog"])
def test_check_url_refuses_the_rest(url: str) -> None:
    with pytest.raises(ValueError, match="Expected --mavlink"):
        check_url(url)


# ---- real processes: one uav-agent --vehicle mavlink and the fake autopilot over UDP -------

# a 40 m x 33 m rectangle of four sensors (lat/lon: the file fixes the local frame's origin)
FIELD = "id,lat,lon\na,37.7000,-121.8000\nb,37.7000,-121.79955\nc,37.7003,-121.79955\nd,37.7003,-121.8000\n"


@dataclass
class Autopilot:
    """The fake autopilot process (sim_harness.autopilot) and its JSON-lines log."""

    child: Child
    log: Path

    @property
    def proc(self) -> subprocess.Popen[bytes]:
        return self.child.popen

    def events(self, name: str | None = None) -> list[dict[str, Any]]:
        out = []
        if self.log.exists():
            for line in self.log.read_text(encoding="utf-8").splitlines():
                try:
                    e = json.loads(line)
                except json.JSONDecodeError:
                    break  # a line being written
                if name is None or e["event"] == name:
                    out.append(e)
        return out


class Autopilots:
    """Spawns fake autopilots; every one is stopped and reaped at the end of the test."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.children = Children(workdir, timeout_s=90.0)
        self.count = 0

    def spawn(self, port: int, *args: str) -> Autopilot:
        log = self.workdir / f"autopilot{self.count}.jsonl"
        argv = python_module("sim_harness.autopilot", "--connect", f"udpout:127.0.0.1:{port}",
                             "--log", str(log), "--timeout", "60", *args)
        child = self.children.spawn(f"autopilot{self.count}", argv, pipe=False,
                                    env={"PYTHONPATH": str(REPO)})
        self.count += 1
        return Autopilot(child, log)

    def close(self) -> None:
        self.children.close(timeout_s=6.0)


def mavlink_config(**mavlink: float) -> AgentConfig:
    """The tests' agent config with a 20 s autopilot connect timeout and `mavlink` values."""
    return FAST.with_values(mavlink=MavlinkConfig(connect_timeout_s=20.0).with_values(**mavlink))


@dataclass
class Flight:
    """A field file, a UDP port, a fleet for the agent and the fake autopilots."""

    fleet: Fleet
    autopilots: Autopilots
    port: int
    sensors: dict[str, tuple[float, float]]
    origin: tuple[float, float]
    workdir: Path

    def agent(self, index: int = 0, port: int | None = None, uav: str | None = None,
              **mavlink: float) -> AgentProc:
        return self.fleet.spawn(index, uav, cfg=mavlink_config(**mavlink), extra=(
            "--vehicle", "mavlink", "--mavlink", f"udpin:127.0.0.1:{port or self.port}"))

    def autopilot(self, *args: str, port: int | None = None) -> Autopilot:
        # home in the field's middle, airborne at 30 m, in GUIDED: what the operator hands over
        return self.autopilots.spawn(port or self.port, "--home", "37.70015,-121.799775",
                                     "--alt", "30", "--armed", "--mode", "GUIDED", "--speed",
                                     "40", "--reach", "3.0", *args)

    def sensor_at(self, event: dict[str, Any]) -> str | None:
        """The sensor within 3.5 m of where an autopilot event happened, if one."""
        x, y = to_enu(event["lat"], event["lon"], self.origin)
        near = [s for s, (sx, sy) in sorted(self.sensors.items()) if math.hypot(sx - x, sy - y) <= 3.5]
        return near[0] if near else None


@pytest.fixture
def flight(tmp_path: Path) -> Iterator[Flight]:
    yield from _flight(tmp_path, secure=False)


@pytest.fixture
def secure_flight(tmp_path: Path) -> Iterator[Flight]:
    """A flight over mutual TLS with signed messages (the default of uav-sim)."""
    yield from _flight(tmp_path, secure=True)


def _flight(tmp_path: Path, secure: bool) -> Iterator[Flight]:
    from agent.pki import make_fleet
    from planner.fileio import read_sensors

    field_csv = tmp_path / "field.csv"
    field_csv.write_text(FIELD, encoding="utf-8")
    sensors, origin = read_sensors(field_csv)
    assert origin is not None
    if secure:
        make_fleet(tmp_path / "pki", ["uav-0", "uav-1", "uav-19", "observer"])
        fleet = Fleet(tmp_path / "fleet", field_csv, timeout_s=60.0, tls=tmp_path / "pki",
                      pki=True)
    else:
        fleet = Fleet(tmp_path / "fleet", field_csv, timeout_s=60.0, insecure=True)
    aps = Autopilots(tmp_path)
    try:
        yield Flight(fleet, aps, free_udp_port(), sensors, origin, tmp_path)
    finally:
        fleet.close()
        aps.close()


def mavlink_events(a: AgentProc, name: str) -> list[dict[str, Any]]:
    return [h for h in a.history_lines() if h["kind"] == "mavlink" and h["event"] == name]


@pytest.mark.integration
@pytest.mark.serial
def test_the_agent_flies_its_planned_path_through_the_autopilot(flight: Flight) -> None:
    ap = flight.autopilot()
    agent = flight.agent()
    sensors = sorted(flight.sensors)

    def loop_done() -> bool:
        assert agent.alive(), agent.stderr.read_text()
        reached = [flight.sensor_at(e) for e in ap.events("reached")]
        return len(reached) >= 5 and set(reached) == set(sensors)

    wait_until(loop_done, 25.0, "the autopilot to reach every sensor and one more")
    ready = mavlink_events(agent, "ready")
    assert ready and ready[0]["mode"] == "GUIDED" and ready[0]["sysid"] == 1
    connected = mavlink_events(agent, "connected")  # happens before the history is attached
    assert len(connected) == 1 and connected[0]["sysid"] == 1
    plans: dict[str, PlanRecord] = {}
    with flight.fleet.observe() as obs:
        wait_until(lambda: obs.status("uav-0") is not None, 5.0, "a status")

        def got_plan() -> bool:
            # the first query of a fresh session can miss its reply (docs/zenoh-notes.md 7): ask again
            plans.update(obs.plans("uav-0"))
            return "uav-0" in plans

        wait_until(got_plan, 10.0, "the agent's plan")
        plan = plans["uav-0"]
        st = obs.status("uav-0")
        assert st is not None and st.fuel == 1.0 and st.state == "active"
    path = plan.paths[0].sensors
    assert sorted(path) == sensors
    # the published plan places itself on a map: the lat/lon field's origin (issue #26 item 7)
    assert plan.origin is not None and plan.origin == pytest.approx(flight.origin, abs=1e-12)
    # every arrival is the sensor after the previous one on the closed path, and each
    # target the agent commanded is a sensor (within the 3 m acceptance radius)
    reached = [flight.sensor_at(e) for e in ap.events("reached")]
    for prev, nxt in itertools.pairwise(reached):
        assert prev is not None and nxt == path[(path.index(prev) + 1) % len(path)], reached
    assert not ap.events("target_again")  # each target sent once: the echo confirmed it
    targets = [to_enu(e["to_lat"], e["to_lon"], flight.origin) for e in ap.events("target")]
    for x, y in targets:
        assert min(math.hypot(x - sx, y - sy) for sx, sy in flight.sensors.values()) < 0.02
    assert all(e["to_alt"] == 30.0 for e in ap.events("target"))
    companions = ap.events("companion")
    assert companions and companions[0]["type"] == mav.MAV_TYPE_ONBOARD_CONTROLLER


@pytest.mark.integration
@pytest.mark.serial
def test_from_the_ground_the_agent_takes_off_when_configured(flight: Flight) -> None:
    # on the ground, disarmed, in LOITER: GUIDED, arm, take off to 10 m, then the path at 30 m
    ap = flight.autopilots.spawn(flight.port, "--home", "37.70015,-121.799775", "--mode",
                                 "LOITER", "--speed", "40", "--climb", "10", "--reach", "3.0")
    agent = flight.fleet.spawn(0, cfg=mavlink_config(), extra=(
        "--vehicle", "mavlink", "--mavlink", f"udpin:127.0.0.1:{flight.port}",
        "--mavlink-takeoff-alt", "10"))
    wait_until(lambda: bool(ap.events("reached")), 20.0, "the first sensor reached")
    order = [e["event"] for e in ap.events() if e["event"] in ("mode", "armed", "takeoff", "target")]
    assert order[:4] == ["mode", "armed", "takeoff", "target"], order
    assert ap.events("mode")[0]["mode"] == "GUIDED" and ap.events("takeoff")[0]["to"] == 10.0
    first = ap.events("target")[0]
    assert first["alt"] >= 9.0 and first["to_alt"] == 30.0  # no target before 90 % of 10 m
    assert flight.sensor_at(ap.events("reached")[0]) is not None
    assert mavlink_events(agent, "airborne")


@pytest.mark.integration
@pytest.mark.serial
def test_low_battery_leaves_the_fleet_and_returns_home(flight: Flight) -> None:
    ap = flight.autopilot("--battery", "32", "--drain", "2.5")  # 25 % after ~3 s
    agent = flight.agent()
    wait_until(lambda: agent.proc.poll() is not None, 25.0, "the agent to leave and exit")
    assert agent.proc.returncode == 0, agent.stderr.read_text()
    kinds = [h["kind"] for h in agent.history_lines()]
    assert "leave" in kinds and kinds[-1] == "stop"
    stop = agent.history_lines()[-1]
    assert stop["left"] is True and stop["mavlink"]["bad"] == 0
    assert mavlink_events(agent, "rtl")
    wait_until(lambda: any(e.get("mode") == "RTL" for e in ap.events("mode")), 5.0,
               "the autopilot in RTL")
    battery = next(e["battery"] for e in ap.events("mode") if e.get("mode") == "RTL")
    # left at the 25 % reserve: a 4 Hz step is 0.6 %, the 0.2 s exit 0.5 %; the lower bound
    # leaves 4 s for a loaded machine to stall the agent
    assert 15.0 <= battery <= 26.0


@pytest.mark.integration
@pytest.mark.serial
def test_a_dead_autopilot_does_not_kill_the_agent(flight: Flight) -> None:
    ap = flight.autopilot()
    agent = flight.agent(link_timeout_s=1.0)
    wait_until(lambda: len(ap.events("reached")) >= 1, 20.0, "the first waypoint")
    ap.proc.kill()
    ap.proc.wait(5.0)
    killed = time.monotonic()
    wait_until(lambda: bool(mavlink_events(agent, "link_lost")), 5.0, "the agent to see the link lost")
    lost_after = time.monotonic() - killed
    with flight.fleet.observe() as obs:
        t0 = time.monotonic()
        wait_until(lambda: obs.status_since("uav-0", t0) is not None, 5.0,
                   "a status from the agent after the link was lost")
    assert agent.alive()
    # a new autopilot on the same port: the agent notices and commands it again
    ap2 = flight.autopilot()
    wait_until(lambda: bool(mavlink_events(agent, "link_back")), 10.0, "the link back")
    wait_until(lambda: bool(ap2.events("target")), 5.0, "a target sent to the new autopilot")
    # 1 s timeout + up to 1 s of heartbeat phase + a 0.25 s step, and slack for a loaded CI
    assert agent.alive() and lost_after < 4.0
    flight.fleet.terminate("uav-0")
    stop = agent.history_lines()[-1]
    assert stop["kind"] == "stop" and stop["mavlink"]["link_lost"] == 1
    assert stop["mavlink"]["link_back"] == 1


def moved_vertically_first(flight: Flight, ap: Autopilot, alt: float, since: float = 0.0) -> None:
    """The first target at `alt` after `since` is where the copter was (a vertical move), and
    the next (the leg) came once the copter was within 2 m of `alt`."""
    targets = [e for e in ap.events("target") if e["t"] >= since and e["to_alt"] == alt]
    assert len(targets) >= 2, targets
    climb, leg = targets[0], targets[1]
    here = to_enu(climb["lat"], climb["lon"], flight.origin)
    there = to_enu(climb["to_lat"], climb["to_lon"], flight.origin)
    # where the latest fix put it: 40 m/s x the 0.1 s between fixes
    assert math.dist(here, there) < 6.0, (climb, "not a vertical move where it was")
    assert abs(climb["alt"] - alt) > 2.0, climb
    assert abs(leg["alt"] - alt) <= 2.1, (leg, "the leg before the layer was reached")
    assert flight.sensor_at({"lat": leg["to_lat"], "lon": leg["to_lon"]}) is not None, leg


@pytest.mark.integration
@pytest.mark.serial
def test_uavs_fly_their_own_layers_and_a_dead_uavs_layer_stays_free(
        secure_flight: Flight) -> None:
    # issue #26 item 3: on SITL a survivor came within 0.1 m (3-D) of a dead UAV's copter,
    # every UAV flew at 30 m. Now uav-0 flies at 30 m (layer 0), uav-1 at 35 m (layer 1),
    # climbing where it is first; when uav-0 dies uav-1 stays at 35 m (uav-0's copter hovers
    # at 30 m). uav-19 then joins: 19 mod 19 layers asks for layer 0, which uav-0's row in
    # the view keeps as an obstacle (by the plan alone it went to 30 m, into uav-0's
    # copter), so it flies at 40 m (layer 2) and uav-1 stays at 35 m. uav-19 never heard
    # uav-0: it learns uav-0's row from uav-1's state reply, uav-0's own signed gossip
    flight = secure_flight
    port1, port2 = free_udp_port(), free_udp_port()
    ap0, ap1 = flight.autopilot(), flight.autopilot(port=port1)
    a0 = flight.agent(0)
    a1 = flight.agent(1, port=port1)

    def layers() -> list[dict[str, Any]]:
        return [h for h in a1.history_lines() if h["kind"] == "layer"]

    def both_reached() -> bool:
        assert a0.alive() and a1.alive(), a1.stderr.read_text()
        return all(any(flight.sensor_at(e) for e in ap.events("reached")) for ap in (ap0, ap1))

    wait_until(both_reached, 25.0, "both copters at a sensor")
    wait_until(lambda: len([e for e in ap1.events("target") if e["to_alt"] == 35.0]) >= 2,
               10.0, "uav-1's leg at its layer")
    assert [(h["layer"], h["alt_m"]) for h in layers()] == [(1, 35.0)], layers()
    assert {e["to_alt"] for e in ap0.events("target")} == {30.0}
    assert {e["to_alt"] for e in ap1.events("target")} == {35.0}
    moved_vertically_first(flight, ap1, 35.0)
    killed = time.time()
    flight.fleet.kill("uav-0")

    def covers_all() -> bool:
        adopts = [h for h in a1.history_lines() if h["kind"] == "adopt" and h["t"] >= killed]
        return bool(adopts) and adopts[-1]["uavs"] == ["uav-1"]

    wait_until(covers_all, 10.0, "uav-1 alone in the plan after uav-0 died")
    wait_until(lambda: any(e["t"] >= killed for e in ap1.events("reached")), 10.0,
               "uav-1 on to its next sensor")
    assert len(layers()) == 1, layers()  # no layer change: uav-0's layer stays free
    assert {e["to_alt"] for e in ap1.events("target")} == {35.0}
    joined = time.time()
    ap2 = flight.autopilot(port=port2)
    a19 = flight.agent(2, port=port2, uav="uav-19")

    def both_planned() -> bool:
        adopts = [h for h in a1.history_lines() if h["kind"] == "adopt" and h["t"] >= joined]
        return bool(adopts) and adopts[-1]["uavs"] == ["uav-1", "uav-19"]

    wait_until(both_planned, 20.0, "uav-1 and uav-19 in one plan")
    wait_until(lambda: len([e for e in ap2.events("target") if e["to_alt"] == 40.0]) >= 2,
               15.0, "uav-19's leg at layer 2")
    moved_vertically_first(flight, ap2, 40.0)
    witnessed = [h for h in a19.history_lines() if h["kind"] == "witness"]
    assert [(h["peer"], h["from"]) for h in witnessed] == [("uav-0", "uav-1")], witnessed
    # its first plan may come before uav-1's state reply (a layer 0 for that moment): then
    # it goes to layer 2 at once, and no leg at 30 m goes out after the witness
    lines = [(h["layer"], h["alt_m"]) for h in a19.history_lines() if h["kind"] == "layer"]
    assert lines in ([(2, 40.0)], [(0, 30.0), (2, 40.0)]), lines
    assert a19.alive()
    assert not [e for e in ap2.events("target")
                if e["t"] > witnessed[0]["t"] + 0.3 and e["to_alt"] != 40.0]
    wait_until(lambda: any(e["t"] >= joined for e in ap1.events("target")), 10.0,
               "uav-1 sent on after the join")
    assert len(layers()) == 1, layers()  # uav-1 never left 35 m
    assert {e["to_alt"] for e in ap1.events("target")} == {35.0}


@pytest.mark.integration
@pytest.mark.serial
def test_an_autopilot_without_a_failsafe_for_a_dead_agent_is_warned_about(flight: Flight) -> None:
    # issue #26 item 2: ArduCopter's defaults (FS_GCS_ENABLE 0, MAV_GCS_SYSID 255): a dead
    # agent leaves the copter hovering; the agent says so once and changes nothing
    ap = flight.autopilot()
    agent = flight.agent()
    wait_until(lambda: bool(mavlink_events(agent, "failsafe")), 20.0, "the failsafe check")
    (fs,) = mavlink_events(agent, "failsafe")
    assert fs["ok"] is False and fs["set"] == [] and len(fs["problems"]) == 2, fs
    assert fs["params"] == {"FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5, "MAV_GCS_SYSID": 255}
    warned = [line for line in agent.stderr.read_text().splitlines() if "dead agent" in line]
    assert len(warned) == 1 and "FS_GCS_ENABLE=0" in warned[0] and "WARNING" in warned[0]
    assert not ap.events("param_set")
    wait_until(lambda: bool(ap.events("reached")), 20.0, "the path flown all the same")


@pytest.mark.integration
@pytest.mark.serial
@pytest.mark.parametrize("firmware", [(), ("--param", "MAV_GCS_SYSID=", "--param",
                                           "SYSID_MYGCS=255")], ids=["4.7", "before-4.7"])
def test_set_failsafe_makes_the_autopilot_return_home_when_the_agent_dies(
        flight: Flight, firmware: tuple[str, ...]) -> None:
    ap = flight.autopilot("--param", "FS_GCS_TIMEOUT=2", *firmware)
    agent = flight.fleet.spawn(0, cfg=mavlink_config(), extra=(
        "--vehicle", "mavlink", "--mavlink", f"udpin:127.0.0.1:{flight.port}",
        "--mavlink-set-failsafe"))
    wait_until(lambda: bool(ap.events("reached")), 20.0, "the first sensor reached")
    (fs,) = mavlink_events(agent, "failsafe")
    name = "SYSID_MYGCS" if firmware else "MAV_GCS_SYSID"
    assert fs["ok"] is True and fs["set"] == sorted(["FS_GCS_ENABLE", name]), fs
    assert fs["params"]["FS_GCS_ENABLE"] == 1 and fs["params"][name] == 1
    assert {(e["name"], e["value"]) for e in ap.events("param_set")} == {
        ("FS_GCS_ENABLE", 1.0), (name, 1.0)}
    # no failsafe warning (the first line is --insecure's: this fleet runs without TLS)
    assert not [line for line in agent.stderr.read_text().splitlines()
                if "WARNING" in line and "--insecure" not in line]
    assert not ap.events("failsafe_gcs"), "the agent's heartbeat keeps the failsafe quiet"
    killed = time.time()
    flight.fleet.kill("uav-0")
    wait_until(lambda: any(e.get("mode") == "RTL" for e in ap.events("mode")), 10.0,
               "the autopilot's failsafe RTL after the agent died")
    (fired,) = ap.events("failsafe_gcs")
    # FS_GCS_TIMEOUT (2 s) after the last heartbeat (1-1.25 s apart): 0.75-2 s after the
    # kill, and slack for a loaded machine
    assert 0.7 <= fired["t"] - killed <= 4.0, fired["t"] - killed


def ap_targets_since(ap: Any, t0: float) -> list[tuple[float, float]]:
    return [(e["to_lat"], e["to_lon"]) for e in ap.events() if e["t"] >= t0
            and e["event"] in ("target", "target_again")]


@pytest.mark.integration
@pytest.mark.serial
def test_sigterm_hold_reaches_a_slow_autopilot_before_the_link_closes(flight: Flight) -> None:
    # the autopilot handles what it receives 0.5 s late and drops what it had not handled when
    # the companion closes: the hold must be confirmed (the target echo) before the close
    ap = flight.autopilot("--input-lag", "0.5")
    agent = flight.agent()
    wait_until(lambda: bool(ap.events("reached")), 20.0, "the first sensor reached")
    t0 = time.time()
    assert flight.fleet.terminate("uav-0", timeout_s=12.0) == 0, agent.stderr.read_text()
    holds = mavlink_events(agent, "hold")
    assert holds and holds[0]["confirmed"] is True, agent.history_lines()[-5:]
    hold = (holds[0]["lat"], holds[0]["lon"])
    # the old finish() sent the hold and closed at once: the autopilot dropped it unread
    assert hold in ap_targets_since(ap, t0), (hold, ap.events()[-10:])
    assert 0.4 <= holds[0]["waited_s"] <= 3.0  # the lag, at most the configured wait
    assert not mavlink_events(agent, "hold_failed")


@pytest.mark.integration
@pytest.mark.serial
def test_low_battery_rtl_reaches_a_slow_autopilot_before_the_link_closes(flight: Flight) -> None:
    ap = flight.autopilot("--battery", "32", "--drain", "2.5", "--input-lag", "0.5")
    agent = flight.agent()
    wait_until(lambda: agent.proc.poll() is not None, 25.0, "the agent to leave and exit")
    assert agent.proc.returncode == 0, agent.stderr.read_text()
    wait_until(lambda: any(e.get("mode") == "RTL" for e in ap.events("mode")), 5.0,
               "the autopilot in RTL")
    rtl = mavlink_events(agent, "rtl")
    assert rtl and rtl[0]["confirmed"] is True and 0.4 <= rtl[0]["waited_s"] <= 3.0


@pytest.mark.integration
@pytest.mark.serial
def test_started_on_the_ground_the_agent_waits_for_the_operators_takeoff(flight: Flight) -> None:
    # default takeoff alt 0, the copter landed and disarmed in LOITER; the operator takes off
    # (GUIDED, arm, climb to 30 m) 7 s later. On SITL the old agent took GUIDED on the ground,
    # its target was refused and never sent again: the copter hovered over home 45 s
    ap = flight.autopilots.spawn(flight.port, "--home", "37.70015,-121.799775", "--mode",
                                 "LOITER", "--speed", "40", "--climb", "10", "--reach", "3.0",
                                 "--script", "7:takeoff:30")
    agent = flight.agent()
    wait_until(lambda: bool(ap.events("reached")), 25.0, "a sensor reached after the takeoff")
    takeoff = ap.events("script")[0]["t"]
    assert all(e["t"] >= takeoff for e in ap.events("mode")), ap.events("mode")  # no GUIDED landed
    assert not ap.events("target_refused")
    assert mavlink_events(agent, "waiting_takeoff") and mavlink_events(agent, "airborne")


@pytest.mark.integration
@pytest.mark.serial
def test_a_vehicle_that_lands_leaves_the_fleet(flight: Flight) -> None:
    # the pilot switches to LAND 3 s in: it descends at 15 m/s, lands and disarms; 2 s later
    # the agent leaves the fleet (exception 1) and commands nothing more
    ap = flight.autopilot("--climb", "15", "--script", "3:mode:LAND")
    agent = flight.agent(unhealthy_after_s=2.0)
    wait_until(lambda: agent.proc.poll() is not None, 25.0, "the agent to leave and exit")
    assert agent.proc.returncode == 0, agent.stderr.read_text()
    leave = [h for h in agent.history_lines() if h["kind"] == "leave"]
    assert leave and leave[0]["reason"] in ("vehicle landed", "vehicle disarmed"), leave
    bad = mavlink_events(agent, "unhealthy")
    assert len(bad) == 1 and bad[0]["for_s"] >= 2.0 and bad[0]["alt_m"] <= 0.1
    assert ap.events("landed")
    landed_at = ap.events("landed")[0]["t"]
    # no RTL or hold after the leave, and no target once it was down
    assert not [e for e in ap.events() if e["t"] >= landed_at and e["event"] in ("mode", "target")]
    assert agent.history_lines()[-1]["left"] is True


def test_bad_mavlink_flags_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    geo = tmp_path / "geo.csv"
    geo.write_text(FIELD, encoding="utf-8")
    xy = tmp_path / "xy.csv"
    xy.write_text("id,x,y\na,0,0\nb,10,0\n", encoding="utf-8")
    bad_action = tmp_path / "agent.toml"
    bad_action.write_text("[mavlink]\nfailsafe_action = 2\n", encoding="utf-8")  # deprecated
    base = ["--id", "uav-0", "--fleet", "f", "--insecure"]
    cases = [
        (["--sensors", str(geo), "--vehicle", "mavlink"], "needs --mavlink URL"),
        (["--sensors", str(geo), "--mavlink", "udpin:127.0.0.1:9"], "needs --vehicle mavlink"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "bogus"], "Expected --mavlink"),
        (["--sensors", str(xy), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9"],
         "needs the frame's lat/lon"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9",
          "--mavlink-origin", "37.7,-121.8"], "fixes the origin"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9",
          "--mavlink-alt", "-5"], "Expected alt_m > 0"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9",
          "--mavlink-alt-step", "-1"], "Expected alt_step_m >= 0"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9",
          "--mavlink-alt", "50", "--mavlink-alt-max", "40"], "Expected alt_max_m >= alt_m"),
        (["--sensors", str(geo), "--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:9",
          "--config", str(bad_action)], "Expected failsafe_action one of"),
    ]
    for args, message in cases:
        assert main([*base, *args]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err


def test_no_autopilot_exits_2_after_the_connect_timeout(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    xy = tmp_path / "xy.csv"
    xy.write_text("id,x,y\na,0,0\nb,10,0\n", encoding="utf-8")
    cfg = tmp_path / "agent.toml"
    cfg.write_text("[mavlink]\nconnect_timeout_s = 0.3\n", encoding="utf-8")
    port = free_udp_port()
    assert main(["--id", "uav-0", "--fleet", "f", "--sensors", str(xy), "--config", str(cfg),
                 "--vehicle", "mavlink", "--mavlink", f"udpin:127.0.0.1:{port}",
                 "--mavlink-origin", "37.7,-121.8", "--insecure"]) == 2
    err = capsys.readouterr().err
    assert f"udpin:127.0.0.1:{port}: no autopilot HEARTBEAT within 0.3 s" in err


def test_tcp_link_and_a_peer_that_goes_away(tmp_path: Path) -> None:
    with socket.socket() as s:  # a TCP port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    with pytest.raises(MavlinkError, match="cannot open MAVLink link"):
        open_link(f"tcp:127.0.0.1:{port}", timeout_s=0.1)  # nobody listens: one dial, no wait
    server = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=1,
                                        source_component=1, dialect="ardupilotmega")
    v = MavlinkVehicle(open_link(f"tcp:127.0.0.1:{port}"), ORIGIN, MavlinkConfig())
    try:
        def hear() -> bool:
            server.recv_msg()  # accepts the connection
            server.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)
            v.poll()
            return v.target_system == 1

        wait_until(hear, 5.0, "a heartbeat over TCP")
        server.close()
        for _ in range(3):
            v.poll()  # the peer is gone: counted, retried, never raised
        assert v.counters.errors >= 1
    finally:
        v.close()


def test_a_refused_mode_change_is_retried_and_reported_once(link: Link) -> None:
    events: list[dict[str, Any]] = []
    v = link.vehicle
    v.on_event = lambda kind, fields: events.append(fields)
    locked(link, COPTER["LOITER"])
    v.goto((5.0, 5.0))
    for n in range(1, 4):  # the autopilot refuses GUIDED (no GPS lock, say) three times
        link.settle(lambda: len(link.commands(mav.MAV_CMD_DO_SET_MODE)) >= n, "DO_SET_MODE")  # noqa: B023
        link.send("command_ack", mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED)
        link.settle(lambda: v.counters.denied >= n, "the refusal")  # noqa: B023
        link.clock.t += 1.0  # the retry is due
    assert [e["event"] for e in events].count("denied") == 1


int32 = st.integers(-(2**31), 2**31 - 1)


@settings(max_examples=200, deadline=None)
@given(garbage=st.binary(max_size=300), lat=int32, lon=int32, rel_alt=int32,
       pct=st.integers(-128, 127), mode=st.integers(0, 2**32 - 1), base=st.integers(0, 255))
def test_no_input_breaks_the_vehicle(garbage: bytes, lat: int, lon: int, rel_alt: int, pct: int,
                                     mode: int, base: int) -> None:
    # the real parser of a real connection, fed what a broken or hostile link could carry:
    # random bytes, then well-formed frames with any field values
    conn = open_link(f"udpin:127.0.0.1:{free_udp_port()}")
    try:
        v = MavlinkVehicle(conn, ORIGIN, MavlinkConfig())
        ap = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        frames = [garbage,
                  ap.heartbeat_encode(2, 3, base, mode, 4).pack(ap),
                  ap.global_position_int_encode(0, lat, lon, 0, rel_alt, 0, 0, 0, 0).pack(ap),
                  ap.sys_status_encode(0, 0, 0, 0, 0, 0, pct, 0, 0, 0, 0, 0, 0).pack(ap),
                  ap.battery_status_encode(0, 0, 0, 0, [0] * 10, 0, 0, 0, pct).pack(ap)]
        for data in frames:
            for m in conn.mav.parse_buffer(data) or []:
                v.handle(m, 0.0)
        x, y = v.position
        assert math.isfinite(x) and math.isfinite(y) and 0.0 <= v.fuel <= 1.0
        assert v.step(0.25) is False  # no target: never an arrival, never an exception
    finally:
        conn.close()


def test_positions_that_stop_are_stale_and_asked_for_again(link: Link) -> None:
    events: list[str] = []
    v = link.vehicle
    v.on_event = lambda kind, fields: events.append(fields["event"])
    locked(link, COPTER["GUIDED"])
    v.goto((0.0, 0.0))
    asked = len(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL))
    link.clock.t += 3.5  # heartbeats go on, positions do not
    link.heartbeat(COPTER["GUIDED"])
    link.settle(lambda: len(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) > asked,
                "the streams asked for again")
    assert not v.lost and not v.step(0.25)  # at the target, but the fix is old: no arrival
    asked = len(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL))
    link.clock.t += 3.5  # the request may have been lost: asked again once per timeout
    link.heartbeat(COPTER["GUIDED"])
    link.settle(lambda: len(link.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) > asked,
                "the streams asked for a second time")
    link.position(*ORIGIN)
    link.settle(lambda: "fix_back" in events, "a fresh fix")
    assert v.step(0.25)
    assert events.count("fix_stale") == 1


def finish_answered(link: Link, left: bool, answer: bool = True) -> list[dict[str, Any]]:
    """v.finish(left) on a thread while the autopilot end answers its RTL (the HEARTBEAT's
    mode) or its hold (the target echo), or stays silent; the vehicle's events."""
    v = link.vehicle
    events: list[dict[str, Any]] = []
    v.on_event = lambda kind, fields: events.append(fields)
    done = threading.Event()

    def run() -> None:
        v.finish(left)
        done.set()

    worker = threading.Thread(target=run, daemon=True)
    worker.start()

    def answered() -> bool:
        while (m := link.ap.recv_msg()) is not None:
            link.got.append(m)
            if not answer:
                continue
            if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE:
                link.heartbeat(int(m.param2))
            elif m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
                link.send("position_target_global_int", 0, 6, 0xFF8, m.lat_int, m.lon_int,
                          m.alt, 0, 0, 0, 0, 0, 0, 0, 0)
        return done.is_set()

    wait_until(answered, v.cfg.confirm_s + 5.0, "finish() to return", poll_s=0.005)
    worker.join(5.0)
    return events


@pytest.mark.parametrize(("left", "leave_mode", "expect"), [
    (True, "RTL", "rtl"), (True, "hold", "hold"), (False, "RTL", "hold")])
def test_finish_returns_home_after_a_leave_and_holds_otherwise(
        link: Link, left: bool, leave_mode: str, expect: str) -> None:
    link.vehicle = v = replace_cfg(link.vehicle, leave_mode=leave_mode)
    locked(link, COPTER["GUIDED"])
    v.goto((20.0, 0.0))
    link.settle(lambda: len(link.sent("SET_POSITION_TARGET_GLOBAL_INT")) == 1, "flying")
    lat, lon = 37.70001, -121.79990
    link.position(lat, lon)
    link.settle(lambda: v.position[0] > 5.0, "the next fix")
    events = finish_answered(link, left)
    done = [e for e in events if e["event"] in ("rtl", "hold", "rtl_failed", "hold_failed")]
    assert [e["event"] for e in done] == [expect] and done[0]["confirmed"] is True
    assert done[0]["sends"] == 1 and done[0]["waited_s"] < 1.0  # answered at once: no resend
    if expect == "rtl":
        assert link.commands(mav.MAV_CMD_DO_SET_MODE)[0].param2 == COPTER["RTL"]
        assert done[0]["by"] == "heartbeat"
        assert not [e for e in events if e["event"] == "overridden"]  # our own RTL
    else:
        hold = link.sent("SET_POSITION_TARGET_GLOBAL_INT")[-1]
        assert (hold.lat_int, hold.lon_int) == (round(lat * 1e7), round(lon * 1e7))
        assert not link.commands(mav.MAV_CMD_DO_SET_MODE) and done[0]["by"] == "echo"


@pytest.mark.parametrize(("left", "expect"), [(True, "rtl_failed"), (False, "hold_failed")])
def test_an_unconfirmed_finish_is_resent_then_recorded_as_failed(link: Link, left: bool,
                                                                 expect: str) -> None:
    link.vehicle = v = replace_cfg(link.vehicle, confirm_s=1.2)
    locked(link, COPTER["GUIDED"])
    v.goto((20.0, 0.0))
    link.settle(lambda: len(link.sent("SET_POSITION_TARGET_GLOBAL_INT")) == 1, "flying")
    t0 = time.monotonic()
    events = finish_answered(link, left, answer=False)
    took = time.monotonic() - t0
    names = [e["event"] for e in events]
    assert expect in names and expect[:-len("_failed")] not in names  # never recorded as done
    failed = events[names.index(expect)]
    assert failed["confirmed"] is False and failed["sends"] == 3  # at 0, 0.5 and 1.0 s
    assert 1.2 <= took < 4.0
    link.settle(lambda: True, "what was in flight")
    sent = (link.commands(mav.MAV_CMD_DO_SET_MODE) if left
            else link.sent("SET_POSITION_TARGET_GLOBAL_INT")[1:])
    assert len(sent) == 3


def test_finish_leaves_a_vehicle_the_pilot_took_alone(link: Link) -> None:
    v = link.vehicle
    locked(link, COPTER["GUIDED"])
    v.goto((20.0, 0.0))
    link.heartbeat(COPTER["LOITER"])
    link.settle(lambda: v.overridden and bool(link.sent("SET_POSITION_TARGET_GLOBAL_INT")),
                "the pilot's LOITER")
    link.settle(lambda: True, "what was in flight")
    n = len(link.got)
    v.finish(left=True)
    # a marker from another socket: on loopback a datagram is queued at the receiver when
    # sendto returns, so anything finish() sent is read before the marker
    marker = mavutil.mavlink_connection(f"udpout:{':'.join(map(str, link.ap.port.getsockname()))}",
                                        source_system=99, dialect="ardupilotmega")
    try:
        marker.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

        def marker_read() -> bool:
            while (m := link.ap.recv_msg()) is not None:
                link.got.append(m)
            return any(m.get_srcSystem() == 99 for m in link.got[n:])

        wait_until(marker_read, 5.0, "the marker")
    finally:
        marker.close()
    assert [m.get_srcSystem() for m in link.got[n:]] == [99]  # finish() sent nothing


@pytest.mark.parametrize(("field", "flags", "expect"), [
    (FIELD, ["--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:14550"], (37.70015, -121.799775)),
    ("id,x,y\na,0,0\nb,40,30\n", ["--vehicle", "mavlink", "--mavlink", "udpin:127.0.0.1:14550",
                                  "--mavlink-origin", "37.71,-121.81"], (37.71, -121.81)),
    (FIELD, [], (37.70015, -121.799775)),  # the centre; a simulated vehicle over a lat/lon field
    ("id,x,y\na,0,0\nb,40,30\n", [], None),  # metres, no frame: nothing to place
])
def test_the_plans_an_agent_makes_carry_the_fields_origin(
        tmp_path: Path, field: str, flags: list[str], expect: tuple[float, float] | None) -> None:
    # issue #26 item 7: PaperPlanner.first passed no origin, so an outside tool could not put
    # a MAVLink fleet's plan on a map; adapt and refine keep the parent's
    from agent.cli import build_parser, checked
    from agent.planning import PaperPlanner

    path = tmp_path / "field.csv"
    path.write_text(field, encoding="utf-8")
    args = build_parser().parse_args(["--id", "uav-0", "--fleet", "f", "--sensors", str(path),
                                      "--insecure", *flags])
    setup = checked(args)
    assert setup.frame == (pytest.approx(expect) if expect is not None else None)
    planner = PaperPlanner(origin=setup.frame)
    first = planner.first(setup.sensors, ["uav-0", "uav-1"])
    assert first.origin == setup.frame
    assert planner.adapt(first, setup.sensors, ["uav-0"]).origin == setup.frame
    assert PaperPlanner().adapt(first, setup.sensors, ["uav-1"]).origin == setup.frame
    assert planner.refine(first, setup.sensors, ["uav-0", "uav-1"], 8).origin == setup.frame
