"""The link to an ArduPilot autopilot over MAVLink: opening it, and what its messages tell us."""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agent.config import MavlinkConfig
from planner.fileio import to_enu

# MAVLink 2 from the first message we send (ArduPilot and PX4 speak it; pymavlink picks the
# wire version from this variable when the dialect is loaded, and would start with MAVLink 1),
# and mavutil's default dialect at import: its own default, "all", costs 6.6 MB more resident
# memory per agent than ardupilotmega, the one we use
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

# one logger for every MAVLink line: "link lost" is logged by agent/mavlink.py and "link back" here,
# and an operator filtering on agent.mavlink should see both
log = logging.getLogger("agent.mavlink")
Point = tuple[float, float]
Record = Callable[[str, dict[str, Any]], None]

OUR_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191: a companion computer
ECHO_TOLERANCE = 5  # degE7 (~0.5 m): ArduPilot echoes the target rounded through its own frame
MAX_TEXTS = 64  # distinct STATUSTEXTs remembered for logging each once
# the old stream request waits this long for an accepted SET_MESSAGE_INTERVAL (ArduPilot
# answers in milliseconds; firmware before 4.0 never)
LEGACY_WAIT_S = 1.0
MAX_PARAMS = 64  # PARAM_VALUEs kept (a ground station's full parameter download is not ours)
# heartbeats from these are not an autopilot we could fly (ground stations, companions, ...)
NOT_AUTOPILOTS = frozenset({mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_GIMBAL,
                            mav.MAV_TYPE_ADSB, mav.MAV_TYPE_CAMERA, mav.MAV_TYPE_ANTENNA_TRACKER})
SCHEMES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")


class MavlinkError(Exception):
    """The autopilot cannot be used: no link, no heartbeat, no position, an unsupported type."""


def check_url(url: str) -> str:
    """`url` if it is a connection string we accept (pymavlink's), else a one-line ValueError."""
    if url.startswith(SCHEMES):
        host, _, port = url.split(":", 1)[1].rpartition(":")
        if host and port.isdigit() and 0 <= int(port) <= 65535:
            return url
    elif url.startswith("/") or url.upper().startswith("COM"):
        _, comma, baud = url.partition(",")
        if not comma or (baud.isdigit() and int(baud) > 0):
            return url
    raise ValueError("Expected --mavlink udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                     f"tcpin:HOST:PORT or a serial DEVICE[,BAUD], got {url!r}")


def open_link(url: str, timeout_s: float = 1.0) -> Any:
    """A pymavlink connection for `url` (see check_url), as a companion computer (sysid 1)."""
    check_url(url)
    kw: dict[str, Any] = {"source_system": 1, "source_component": OUR_COMPONENT,
                          "dialect": "ardupilotmega"}
    device = url
    if not url.startswith(SCHEMES):
        device, _, baud = url.partition(",")
        kw.update(baud=int(baud or 115200), autoreconnect=True)
    elif url.startswith("tcp:"):
        # dial once a second until timeout_s (SITL may still be starting); a dropped link is
        # dialled again from recv, once per poll, so a reconnect never stalls the agent's loop
        kw.update(autoreconnect=True, retries=max(1, math.ceil(timeout_s)))
    try:
        conn = mavutil.mavlink_connection(device, **kw)
        if url.startswith("tcp:"):
            conn.retries = 1
        return conn
    except (OSError, ValueError) as e:
        raise MavlinkError(f"cannot open MAVLink link {url!r}: {e}") from None
    except ImportError as e:  # serial ports need pyserial
        raise MavlinkError(f"cannot open MAVLink link {url!r}: {e} (pip install pyserial)") from None


@dataclass
class LinkCounters:
    """What the vehicle counts about its link (logged at close, in the history)."""

    received: int = 0  # messages from our autopilot
    bad: int = 0  # malformed (bad CRC, unknown id) or out-of-range messages, dropped
    errors: int = 0  # receive errors of the link itself (a closed TCP peer, a serial port)
    ignored: int = 0  # well-formed messages we have no use for, or from other systems
    link_lost: int = 0  # times the autopilot's heartbeat stopped for link_timeout_s
    link_back: int = 0  # times it came back
    denied: int = 0  # COMMAND_ACKs other than accepted / in progress
    unconfirmed: int = 0  # targets sent TARGET_SENDS (agent.mavlink) times without a POSITION_TARGET echo

    def as_map(self) -> dict[str, int]:
        return dict(vars(self))


@dataclass
class AutopilotLink:
    """One MAVLink connection locked on to an autopilot: what its messages say, what we send it."""

    conn: Any  # a pymavlink mavfile
    origin: Point  # (lat, lon) of the plan's local frame
    cfg: MavlinkConfig
    clock: Callable[[], float] = time.monotonic
    on_event: Record | None = None  # history lines ("mavlink" events) for the harness
    counters: LinkCounters = field(default_factory=LinkCounters)
    # what the autopilot told us (read by the CLI and the tests)
    target_system: int = field(init=False, default=0)  # 0 until a heartbeat locked us on
    target_component: int = field(init=False, default=0)
    mav_type: int = field(init=False, default=-1)
    modes: dict[str, int] = field(init=False, default_factory=dict)  # name -> custom_mode
    mode: int = field(init=False, default=-1)  # custom_mode of the last heartbeat
    armed: bool = field(init=False, default=False)
    lost: bool = field(init=False, default=False)
    # GUIDED seen since our first goto: from then on a switch away is the pilot's decision
    guided_once: bool = field(init=False, default=False)
    overridden: bool = field(init=False, default=False)  # left GUIDED after guided_once
    _pos: Point = field(init=False, default=(0.0, 0.0))
    _latlon: tuple[int, int] | None = field(init=False, default=None)  # degE7, latest fix
    _rel_alt_m: float = field(init=False, default=0.0)
    _battery: float | None = field(init=False, default=None)
    # SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK: True passing (or armed), False failing, None
    # not reported (ArduPilot before 4.0, or arming checks disabled)
    _prearm_ok: bool | None = field(init=False, default=None)
    _target: Point | None = field(init=False, default=None)
    _target_ll: tuple[int, int] | None = field(init=False, default=None)  # degE7 commanded
    _arrived: bool = field(init=False, default=False)
    # the layer (agent.mavlink.set_layer): its altitude above home, and the horizontal target
    # held back while the vehicle climbs or descends to it where it is
    _layer_alt_m: float = field(init=False, default=math.nan)
    _leg_ll: tuple[int, int] | None = field(init=False, default=None)
    _airborne: bool = field(init=False, default=False)
    _active: bool = field(init=False, default=False)  # goto was called: we want GUIDED
    _last_hb_rx: float | None = field(init=False, default=None)
    _fix_rx: float | None = field(init=False, default=None)  # when the latest fix came
    _fix_stale: bool = field(init=False, default=False)
    _streams_at: float = field(init=False, default=-math.inf)  # when we last asked for them
    _legacy_at: float | None = field(init=False, default=None)  # see legacy_streams
    _interval_acks: int = field(init=False, default=0)  # accepted intervals before that ask
    _last_hb_tx: float = field(init=False, default=-math.inf)
    _next_target_at: float = field(init=False, default=-math.inf)  # when the target is due
    _target_sends: int = field(init=False, default=0)  # of the current target
    _confirmed: bool = field(init=False, default=False)  # the autopilot echoed it
    _sent_cmd_at: float = field(init=False, default=-math.inf)
    _waiting: bool = field(init=False, default=False)  # said once: waiting for the takeoff
    # the takeoff attempts of agent.mavlink._takeoff
    _attempt: int = field(init=False, default=0)
    _attempt_live: bool = field(init=False, default=False)
    _attempt_until: float = field(init=False, default=0.0)
    _retry_at: float = field(init=False, default=-math.inf)
    _takeoff_sent: bool = field(init=False, default=False)
    _takeoff_acked: bool = field(init=False, default=False)
    _gave_up: bool = field(init=False, default=False)
    _prearm_since: float | None = field(init=False, default=None)  # waiting for pre-arm since
    _prearm_waited_s: float = field(init=False, default=0.0)  # the waits that ended
    _acks_at_start: tuple[int, int, int] = field(init=False, default=(0, 0, 0))
    _bad_since: dict[str, float] = field(init=False, default_factory=dict)  # health conditions
    _unhealthy: str | None = field(init=False, default=None)  # why it left the fleet
    _refused: set[int] = field(init=False, default_factory=set)  # refused, not yet accepted
    _accepted: dict[int, int] = field(init=False, default_factory=dict)  # command -> accepted acks
    _denied: dict[int, int] = field(init=False, default_factory=dict)  # command -> refusals
    _landed_state: int | None = field(init=False, default=None)  # EXTENDED_SYS_STATE, if sent
    _texts: dict[str, int] = field(init=False, default_factory=dict)  # STATUSTEXT -> times seen
    _unsent: list[tuple[str, dict[str, Any]]] = field(init=False, default_factory=list)
    _finishing: bool = field(init=False, default=False)  # finish(): our own mode change follows
    # PARAM_VALUEs received: name -> (value, MAV_PARAM_TYPE) (agent/failsafe.py asks for them)
    params: dict[str, tuple[float, int]] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self._airborne = False  # seen flying (or climbed to takeoff_alt_m) since the start
        self._layer_alt_m = self.cfg.alt_m  # layer 0 until a plan gives this UAV its own

    # ---- what the autopilot tells us -------------------------------------------------

    def handle(self, msg: Any, now: float) -> None:
        """Take one received message into the state; a malformed one is counted and dropped."""
        try:
            kind = msg.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                self.counters.bad += 1
                return
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if kind == "HEARTBEAT" and self.target_system == 0:
                self._lock_on(msg, src)
            if src != (self.target_system, self.target_component) or self.target_system == 0:
                self.counters.ignored += 1
                return
            self.counters.received += 1
            handler = _HANDLERS.get(kind)
            if handler is None:
                self.counters.ignored += 1
            elif not handler(self, msg, now):
                self.counters.bad += 1
                log.debug("dropped an out-of-range %s", kind)
        except (AttributeError, TypeError, ValueError, KeyError, OverflowError) as e:
            self.counters.bad += 1  # a message object without the fields its type promises
            log.debug("dropped a malformed MAVLink message: %s", e)

    def _lock_on(self, hb: Any, src: tuple[int, int]) -> None:
        if hb.autopilot == mav.MAV_AUTOPILOT_INVALID or hb.type in NOT_AUTOPILOTS:
            return
        if self.cfg.sysid not in (0, src[0]):
            return
        self.target_system, self.target_component = src
        self.mav_type = int(hb.type)
        self.conn.target_system, self.conn.target_component = src
        self.conn.mav.srcSystem = src[0]  # a companion computer shares its vehicle's sysid
        # ArduCopter and ArduRover hold a GUIDED position target; a plane circles it (at
        # WP_LOITER_RAD, so never within the acceptance radius) and a sub takes depths
        numbers = mavutil.mode_mapping_bynumber(self.mav_type)
        flyable = (hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
                   and numbers in (mavutil.mode_mapping_acm, mavutil.mode_mapping_rover))
        self.modes = {name: n for n, name in numbers.items()} if flyable else {}
        log.info("MAVLink: autopilot %d/%d, type %d, autopilot %d", *src, hb.type, hb.autopilot)
        self._event("connected", sysid=src[0], compid=src[1], type=int(hb.type),
                    autopilot=int(hb.autopilot))
        self.request_streams()

    def _on_heartbeat(self, hb: Any, now: float) -> bool:
        mode, base = int(hb.custom_mode), int(hb.base_mode)
        if mode < 0 or not 0 <= base <= 255:
            return False
        if self.lost:
            self.lost = False
            self.counters.link_back += 1
            log.warning("MAVLink link back after %.1f s", now - (self._last_hb_rx or now))
            self._event("link_back", after_s=round(now - (self._last_hb_rx or now), 3))
            self.request_streams()  # the autopilot may have rebooted and forgotten them
            self._resend_target()
        self._last_hb_rx = now
        if mode != self.mode:
            self._event("mode", mode=self.mode_name(mode))
            if mode == self.modes.get("GUIDED"):
                self._resend_target()  # entering GUIDED, ArduPilot targets where it is
        self.mode, self.armed = mode, bool(base & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        guided = self.modes.get("GUIDED")
        if self._active and mode == guided:
            self.guided_once, self.overridden = True, False
        elif self.guided_once and not self.overridden and not self._finishing:
            self.overridden = True
            log.warning("MAVLink: the autopilot left GUIDED for %s: not taking it back",
                        self.mode_name(mode))
            self._event("overridden", mode=self.mode_name(mode))
        return True

    def _on_position(self, m: Any, now: float) -> bool:
        lat, lon = int(m.lat), int(m.lon)
        if not (abs(lat) <= 900_000_000 and abs(lon) <= 1_800_000_000):
            return False
        if lat == 0 and lon == 0:
            return True  # ArduPilot's "no position yet": well-formed, nothing to use
        self._latlon, self._fix_rx = (lat, lon), now
        if self._fix_stale:
            self._fix_stale = False
            self._event("fix_back")
        self._rel_alt_m = int(m.relative_alt) / 1000.0
        self._pos = to_enu(lat / 1e7, lon / 1e7, self.origin)
        if self._active and self._target_ll is None:
            self._target_ll = self._latlon  # a hold asked for before the first fix
        return True

    def _on_target(self, m: Any, now: float) -> bool:
        lat, lon = int(m.lat_int), int(m.lon_int)
        if not (abs(lat) <= 900_000_000 and abs(lon) <= 1_800_000_000):
            return False
        t = self._target_ll
        if t is not None and abs(lat - t[0]) <= ECHO_TOLERANCE and abs(lon - t[1]) <= ECHO_TOLERANCE:
            self._confirmed = True
        return True

    def _resend_target(self) -> None:
        self._next_target_at, self._target_sends, self._confirmed = -math.inf, 0, False

    def _on_sys_status(self, m: Any, now: float) -> bool:
        # ArduPilot reports its pre-arm checks here (present and enabled while any arming
        # check is on; healthy while they pass or it is armed): SITL fails them for 30-45 s
        # after its start, until the EKF uses GPS (issue #26)
        bit = mav.MAV_SYS_STATUS_PREARM_CHECK
        present = int(m.onboard_control_sensors_present) & int(m.onboard_control_sensors_enabled)
        self._prearm_ok = bool(int(m.onboard_control_sensors_health) & bit) if present & bit else None
        return self._on_battery(m, now)

    def _on_battery(self, m: Any, now: float) -> bool:
        if m.get_type() == "BATTERY_STATUS" and int(m.id) != 0:
            return True  # the first battery speaks for the vehicle
        pct = int(m.battery_remaining)
        if not -1 <= pct <= 100:
            return False
        if pct >= 0:
            self._battery = pct / 100.0
        return True

    def _on_ack(self, m: Any, now: float) -> bool:
        cmd, result = int(m.command), int(m.result)
        if result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS):
            self._refused.discard(cmd)
            if result == mav.MAV_RESULT_ACCEPTED:
                self._accepted[cmd] = self._accepted.get(cmd, 0) + 1
            return True
        self.counters.denied += 1
        self._denied[cmd] = self._denied.get(cmd, 0) + 1
        if cmd not in self._refused:  # a mode change is retried each second: say it once
            self._refused.add(cmd)
            log.warning("MAVLink: command %d refused (result %d)", cmd, result)
            self._event("denied", command=cmd, result=result)
        return True

    def _on_text(self, m: Any, now: float) -> bool:
        # ArduPilot repeats its PreArm reasons every 30 s and at each refused ARM: each text
        # is logged once at INFO, its repeats at DEBUG (the count at close)
        text = str(m.text).rstrip("\x00")[:200]
        seen = self._texts.get(text, 0)
        if seen == 0 and len(self._texts) >= MAX_TEXTS:
            self._texts.clear()
        self._texts[text] = seen + 1
        log.log(logging.INFO if seen == 0 else logging.DEBUG, "autopilot: %s", text)
        return True

    def _on_param(self, m: Any, now: float) -> bool:
        name = str(m.param_id).rstrip("\x00")[:16]
        value, kind = float(m.param_value), int(m.param_type)
        if not name or not math.isfinite(value):
            return False
        if name in self.params or len(self.params) < MAX_PARAMS:  # a full dump is not for us
            self.params[name] = (value, kind)
        return True

    def _on_extended_state(self, m: Any, now: float) -> bool:
        state = int(m.landed_state)
        if not 0 <= state <= 4:
            return False
        self._landed_state = state
        return True

    # ---- commands ---------------------------------------------------------------------

    def request_streams(self) -> None:
        """Ask for position at mavlink_stream_hz, the battery and pre-arm state slower
        (SET_MESSAGE_INTERVAL; the old stream request follows in `legacy_streams` if no
        interval was accepted)."""
        self._streams_at = self.clock()
        hz = self.cfg.stream_hz
        self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                      1e6 / hz)
        # a battery drains over minutes and the reserve has margin: SYS_STATUS (remaining
        # charge, pre-arm checks) at 2 Hz, BATTERY_STATUS (per-battery detail) at 1 Hz, which
        # saves ~0.6 kB/s of a 57,600 baud telemetry link against both at 10 Hz
        self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYS_STATUS,
                      1e6 / min(hz, 2.0))
        self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_BATTERY_STATUS,
                      1e6 / min(hz, 1.0))
        # the land detector (landed_state): 1 Hz tells flying from standing on the ground
        self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6)
        # the target echo only confirms a send: 2 Hz is enough
        self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                      mav.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, 5e5)
        self._legacy_at = self._streams_at + LEGACY_WAIT_S
        self._interval_acks = self._accepted.get(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0)

    def legacy_streams(self, now: float) -> None:
        """REQUEST_DATA_STREAM (ArduPilot before 4.0 only knows it), LEGACY_WAIT_S after a
        request_streams whose SET_MESSAGE_INTERVALs were not accepted. Not otherwise: it sets
        whole groups of messages to the rate (EXTENDED_STATUS at 10 Hz adds POWER_STATUS,
        MEMINFO, GPS_RAW_INT, NAV_CONTROLLER_OUTPUT and MISSION_CURRENT at 10 Hz each:
        2.7 kB/s from ArduCopter SITL instead of 0.6)."""
        if self._legacy_at is None or now < self._legacy_at:
            return
        self._legacy_at = None
        if self._accepted.get(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0) > self._interval_acks:
            return
        rate = max(1, round(self.cfg.stream_hz))
        for stream in (mav.MAV_DATA_STREAM_POSITION, mav.MAV_DATA_STREAM_EXTENDED_STATUS):
            self._send(self.conn.mav.request_data_stream_send, self.target_system,
                       self.target_component, stream, rate, 1)

    def mode_name(self, mode: int) -> str:
        return next((k for k, v in sorted(self.modes.items()) if v == mode), f"MODE({mode})")

    def set_mode(self, name: str) -> bool:
        """Ask for a mode by name (MAV_CMD_DO_SET_MODE); False if this vehicle has none such."""
        number = self.modes.get(name)
        if number is None:
            return False
        self._command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        return True

    def request_param(self, name: str) -> None:
        """PARAM_REQUEST_READ of one parameter by name (the answer lands in `params`)."""
        self._send(self.conn.mav.param_request_read_send, self.target_system,
                   self.target_component, name.encode("ascii"), -1)

    def set_param(self, name: str, value: float, kind: int) -> None:
        """PARAM_SET of one parameter (`kind`: the MAV_PARAM_TYPE its PARAM_VALUE gave);
        ArduPilot answers with the PARAM_VALUE it now holds."""
        self._send(self.conn.mav.param_set_send, self.target_system, self.target_component,
                   name.encode("ascii"), value, kind)

    def record(self, name: str, **fields: Any) -> None:
        """A `mavlink` history line (kept until the history is attached)."""
        self._event(name, **fields)

    def _command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._send(self.conn.mav.command_long_send, self.target_system, self.target_component,
                   command, 0, *p)

    def _send(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except OSError as e:  # a serial port unplugged, a TCP link down: the next poll retries
            log.debug("MAVLink send failed: %s", e)

    def _event(self, name: str, **fields: Any) -> None:
        if self.on_event is None:  # before the history is attached (connect): kept for it
            self._unsent.append((name, fields))
            return
        self.on_event("mavlink", {"event": name, **fields})

    def attach(self, on_event: Record) -> None:
        """Record events from now on with `on_event`, first those that came before it
        (`connected` happens in `connect`, before the history exists)."""
        self.on_event = on_event
        unsent, self._unsent = self._unsent, []
        for name, fields in unsent:
            self._event(name, **fields)

    def close(self) -> None:
        """Close the link (pymavlink's TCP close raises once a reconnect has failed)."""
        try:
            self.conn.close()
        except (OSError, AttributeError) as e:
            log.debug("MAVLink close failed: %s", e)


_HANDLERS: dict[str, Callable[[AutopilotLink, Any, float], bool]] = {
    "HEARTBEAT": AutopilotLink._on_heartbeat,
    "GLOBAL_POSITION_INT": AutopilotLink._on_position,
    "SYS_STATUS": AutopilotLink._on_sys_status,
    "BATTERY_STATUS": AutopilotLink._on_battery,
    "COMMAND_ACK": AutopilotLink._on_ack,
    "POSITION_TARGET_GLOBAL_INT": AutopilotLink._on_target,
    "STATUSTEXT": AutopilotLink._on_text,
    "EXTENDED_SYS_STATE": AutopilotLink._on_extended_state,
    "PARAM_VALUE": AutopilotLink._on_param,
}
