"""The vehicle as a real ArduPilot autopilot (GUIDED mode) over MAVLink, in the plan's frame."""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable

from agent.autopilot_link import AutopilotLink, MavlinkError, Point, Record, open_link
from agent.config import MavlinkConfig
from agent.flight_rules import airborne, backoff_s, layer_alt_m, layer_count, since
from agent.flight_rules import unhealthy as first_unhealthy
from planner.fileio import from_enu

os.environ.setdefault("MAVLINK20", "1")  # as agent.autopilot_link (imported above) already set it
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink.dialects.v20 import ardupilotmega as mav

log = logging.getLogger(__name__)

HEARTBEAT_S = 1.0  # MAVLink's heartbeat rate; ArduPilot marks a silent component lost at 3 s
CONFIRM_RESEND_S = 0.5  # at the end, re-send an unconfirmed RTL or hold this often
RESEND_S = 1.0  # repeat a pending mode/arm/takeoff command or an unconfirmed target this often
# A position target is sent once and confirmed by the autopilot's POSITION_TARGET_GLOBAL_INT
# echo (ArduCopter >= 3.6 streams it in GUIDED): re-sending a target makes ArduCopter start the
# leg again from rest (S-curves; ArduPilot#17795, and its autotest sends targets once), so an
# unconfirmed one (a lost packet, or firmware that does not echo) is repeated only this often.
TARGET_SENDS = 3
# the operator-less takeoff (mavlink_takeoff_alt_m > 0): bounded, backed-off attempts; SITL
# refused 30-37 ARMs a start at one a second before (issue #26)
TAKEOFF_ATTEMPTS = 5
TAKEOFF_BACKOFF_S, TAKEOFF_BACKOFF_CAP_S = 2.0, 30.0  # 2, 4, 8, 16 s between attempts
ARM_WAIT_S = 3.0  # an ARM not seen in the HEARTBEAT by then failed
# While the autopilot says its pre-arm checks fail (SYS_STATUS), no attempt starts: ArduCopter
# SITL fails them for 30-45 s after its start (no position estimate until its EKF uses GPS),
# as long as the 5 attempts last; a cold GPS on a real copter may take minutes. After this
# long the attempts start anyway (and fail, and give up, as above).
PREARM_WAIT_S = 180.0
ACK_WAIT_S = 3.0  # a NAV_TAKEOFF without COMMAND_ACK by then failed
MIN_CLIMB_MPS = 0.5  # an accepted takeoff climbs at least this fast, else the attempt failed
# an unconfirmed target after TARGET_SENDS: again after 5, 10, 20, 30, 30, ... s
SLOW_RESEND_S, SLOW_RESEND_CAP_S = 5.0, 30.0
MAX_PER_POLL = 1000  # messages read per poll: bounds one step even if a flood arrives
# position only: ignore velocity, acceleration, yaw and yaw rate (POSITION_TARGET_TYPEMASK)
POSITION_ONLY = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
                 | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                 | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


class MavlinkVehicle(AutopilotLink):
    """`Vehicle` over a MAVLink connection: GUIDED position targets at this UAV's layer.

    Single-threaded: the agent's loop calls `step` at 4 Hz, which reads every queued message
    without blocking, sends our heartbeat at 1 Hz and (re)sends what is pending. Position
    is the latest GLOBAL_POSITION_INT in the local ENU frame at `origin`; it goes stale, and
    nothing arrives, while the link is lost, but nothing raises.
    """

    # ---- the Vehicle protocol -------------------------------------------------------------

    @property
    def position(self) -> Point:
        """The latest reported position (m, local frame); stale while the link is lost."""
        return self._pos

    @property
    def fuel(self) -> float:
        """battery_remaining / 100; 1.0 until the autopilot reports a percentage."""
        return 1.0 if self._battery is None else self._battery

    @property
    def has_fix(self) -> bool:
        return self._latlon is not None

    def goto(self, target: Point | None) -> None:
        """Fly to `target` (local m) at this UAV's layer; None: hold where we are now. Off
        the layer by more than accept_alt_m, the vehicle first climbs or descends where it
        is, then flies the horizontal leg (see _to_layer)."""
        self._read()  # the latest fix: a vertical move is commanded where the vehicle is now
        self._active = True
        self._target, self._arrived, self._leg_ll = target, False, None
        if target is not None:
            lat, lon = from_enu(target[0], target[1], self.origin)
            self._target_ll = (round(lat * 1e7), round(lon * 1e7))
        else:
            self._target_ll = self._latlon  # None without a fix: nothing to hold yet
        self._resend_target()  # at once, not at the next step
        self._drive(self.clock())

    def set_layer(self, layer: int) -> float:
        """Fly at `layer` (0: `[mavlink] alt_m`, each next one `alt_step_m` higher, at most
        `alt_max_m`; agent/flight_rules.py `layer`) from the next goto on; its altitude above
        home. The runtime calls it on each adopted plan, before the goto."""
        cfg = self.cfg
        layer %= layer_count(cfg.alt_m, cfg.alt_step_m, cfg.alt_max_m)
        alt = layer_alt_m(layer, cfg.alt_m, cfg.alt_step_m)
        if alt != self._layer_alt_m:
            log.info("MAVLink: layer %d: %.1f m above home, was %.1f m", layer, alt,
                     self._layer_alt_m)
            self._layer_alt_m = alt
        return alt

    @property
    def layer_alt_m(self) -> float:
        """The altitude (m above home) of this UAV's layer."""
        return self._layer_alt_m

    @property
    def unhealthy(self) -> str | None:
        """Why this vehicle can no longer serve the fleet, once (see `health`), else None."""
        return self._unhealthy

    def step(self, dt_s: float) -> bool:
        """Read what arrived, send what is due; True once when within the acceptance radius
        and near the target altitude. Judges the vehicle's health."""
        self.poll()
        self.health(self.clock())
        if (self.lost or self._fix_stale or self._target is None or self._arrived
                or not self.has_fix or self._unhealthy is not None):
            return False
        dx, dy = self._target[0] - self._pos[0], self._target[1] - self._pos[1]
        if (math.sqrt(dx * dx + dy * dy) <= self.cfg.accept_m
                and abs(self._rel_alt_m - self._layer_alt_m) <= self.cfg.accept_alt_m):
            self._arrived = True
            return True
        return False

    def health(self, now: float) -> str | None:
        """Health is membership (issue #26): once the vehicle flew, landed, disarmed or without
        a position fix for `[mavlink] unhealthy_after_s`, or flown by someone else (not
        GUIDED) for `override_limit_s`, it is unhealthy for good (the agent leaves the
        fleet); a takeoff given up is at once. Logged and recorded (`unhealthy`) once."""
        if self._unhealthy is not None:
            return self._unhealthy
        flying = airborne(self.armed, self._rel_alt_m, self._landed_state)
        flown = self._airborne
        self._bad_since = since(self._bad_since, {
            "disarmed": flown and not self.armed and not self.lost,
            "landed": flown and not flying and not self.lost,
            "no_fix": not self.lost and (self._fix_stale or not self.has_fix),
            "overridden": self.overridden and not self.lost,
        }, now)
        limit = self.cfg.unhealthy_after_s
        reason = "takeoff_failed" if self._gave_up else first_unhealthy(self._bad_since, now, {
            "disarmed": limit, "landed": limit, "no_fix": limit,
            "overridden": self.cfg.override_limit_s})
        if reason is not None:
            self._unhealthy = reason
            held = round(now - self._bad_since.get(reason, now), 3)
            log.warning("MAVLink: vehicle %s for %.1f s: leaving the fleet", reason, held)
            self._event("unhealthy", reason=reason, for_s=held, armed=self.armed,
                        alt_m=round(self._rel_alt_m, 2), mode=self.mode_name(self.mode))
        return reason

    # ---- each step: read the link, send our heartbeat, notice silence, drive --------------

    def poll(self) -> None:
        """Handle every queued message, our heartbeat, the link timeout, and pending commands."""
        self._read()
        now = self.clock()
        if now - self._last_hb_tx >= HEARTBEAT_S:
            self._last_hb_tx = now
            self._send(self.conn.mav.heartbeat_send, mav.MAV_TYPE_ONBOARD_CONTROLLER,
                       mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        if (not self.lost and self._last_hb_rx is not None
                and now - self._last_hb_rx > self.cfg.link_timeout_s):
            self.lost = True
            self.counters.link_lost += 1
            log.warning("MAVLink link lost: no HEARTBEAT from %d/%d for %.1f s (position stale)",
                        self.target_system, self.target_component, now - self._last_hb_rx)
            self._event("link_lost", since_s=round(now - self._last_hb_rx, 3))
        timeout = self.cfg.link_timeout_s
        if not self.lost and self._fix_rx is not None and now - self._fix_rx > timeout:
            # heartbeats but no positions: the streams were turned off (a GCS setting SRx_
            # rates to 0, a reboot we did not see); no arrivals meanwhile, and ask again
            # (once per timeout: the request itself may be lost)
            if not self._fix_stale:
                self._fix_stale = True
                log.warning("MAVLink: no GLOBAL_POSITION_INT for %.1f s: position stale",
                            now - self._fix_rx)
                self._event("fix_stale", since_s=round(now - self._fix_rx, 3))
            if now - self._streams_at >= timeout:
                self.request_streams()
        if not self.lost:
            self.legacy_streams(now)
            self._drive(now)

    def _read(self) -> None:
        """Handle every queued message (at most MAX_PER_POLL)."""
        for _ in range(MAX_PER_POLL):
            try:
                msg = self.conn.recv_msg()
            except OSError as e:  # a TCP peer gone, a serial port unplugged: the next poll retries
                self.counters.errors += 1
                log.debug("MAVLink receive failed: %s", e)
                break
            except (ValueError, mav.MAVError) as e:  # a frame the parser could not take
                self.counters.bad += 1
                log.debug("MAVLink parse failed: %s", e)
                break
            if msg is None:
                break
            self.handle(msg, self.clock())

    # ---- commands: what goto asked for ---------------------------------------------------

    def _drive(self, now: float) -> None:
        # what goto asked for, one step at a time: (with takeoff_alt_m 0) wait until the
        # operator has it flying, GUIDED, then (if configured) arm and take off, then the
        # position target; see _takeoff and _send_due_target for the retry schedules
        if not self._active or self.target_system == 0 or self.lost:
            return
        if self.cfg.takeoff_alt_m == 0.0 and not self._airborne:
            # never GUIDED on a landed copter: ArduCopter refuses its targets, and the
            # operator's takeoff (in GUIDED, or LOITER then handed over) comes first
            if not airborne(self.armed, self._rel_alt_m, self._landed_state):
                if not self._waiting:
                    self._waiting = True
                    log.info("MAVLink: on the ground: waiting for the operator's takeoff")
                    self._event("waiting_takeoff", armed=self.armed,
                                alt_m=round(self._rel_alt_m, 2))
                return
            self._airborne = True
            log.info("MAVLink: airborne at %.1f m", self._rel_alt_m)
            self._event("airborne", alt_m=round(self._rel_alt_m, 2))
        guided = self.modes.get("GUIDED")
        if self.mode != guided:
            if not self.guided_once and now - self._sent_cmd_at >= RESEND_S:
                self._sent_cmd_at = now
                self.set_mode("GUIDED")
            return
        self.guided_once = True  # ours from now on, until a pilot or a failsafe switches away
        if not self._airborne:
            if self.armed and self._rel_alt_m >= 0.9 * self.cfg.takeoff_alt_m:
                self._airborne = True
                log.info("MAVLink: airborne at %.1f m (takeoff attempt %d)", self._rel_alt_m,
                         self._attempt)
                self._event("airborne", alt_m=round(self._rel_alt_m, 2), attempt=self._attempt)
            else:
                self._takeoff(now)
                return
        self._to_layer()
        self._send_due_target(now)

    def _to_layer(self) -> None:
        # deconfliction by layers: a target not yet sent while the vehicle is off its layer
        # becomes a vertical move where the vehicle is (the leg is held back); once within
        # accept_alt_m of the layer the leg goes out. A copter crossing other layers on a
        # slant would pass through the other UAVs' altitudes over their paths.
        tolerance = self.cfg.accept_alt_m
        off = abs(self._rel_alt_m - self._layer_alt_m) > tolerance
        if self._leg_ll is not None:
            if not off:
                self._target_ll, self._leg_ll = self._leg_ll, None
                self._resend_target()
                self._event("layer_reached", alt_m=round(self._rel_alt_m, 2),
                            layer_alt_m=self._layer_alt_m)
            return
        here = self._latlon
        if (off and self._target_ll is not None and here is not None and self._target_sends == 0
                and not self._confirmed and self._target_ll != here):
            self._leg_ll, self._target_ll = self._target_ll, here
            self._resend_target()
            log.info("MAVLink: %.1f m above home, the layer is at %.1f m: vertical move first",
                     self._rel_alt_m, self._layer_alt_m)
            self._event("to_layer", alt_m=round(self._rel_alt_m, 2), layer_alt_m=self._layer_alt_m)

    def _takeoff(self, now: float) -> None:
        # An attempt: ARM (if disarmed), then NAV_TAKEOFF once, then the climb; it fails on a
        # refused ARM or takeoff, no ARM within ARM_WAIT_S, no ack of the takeoff within
        # ACK_WAIT_S, a disarm, or no climb in time. Failed attempts are retried after
        # backoff_s(TAKEOFF_BACKOFF_S, TAKEOFF_BACKOFF_CAP_S), at most TAKEOFF_ATTEMPTS.
        if self._gave_up:
            return
        if self._attempt_live:
            why = self._attempt_failure(now)
            if why is None:
                if self.armed and not self._takeoff_sent:
                    self._takeoff_sent, self._attempt_until = True, now + ACK_WAIT_S
                    log.info("MAVLink: armed: NAV_TAKEOFF to %.1f m", self.cfg.takeoff_alt_m)
                    self._command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0,
                                  self.cfg.takeoff_alt_m)
                return
            self._attempt_live = False
            if self._attempt >= TAKEOFF_ATTEMPTS:
                self._gave_up = True
                log.warning("MAVLink: takeoff failed %d times (last: %s): giving up",
                            self._attempt, why)
                self._event("takeoff_failed", attempts=self._attempt, reason=why)
                return
            wait = backoff_s(self._attempt, TAKEOFF_BACKOFF_S, TAKEOFF_BACKOFF_CAP_S)
            self._retry_at = now + wait
            log.info("MAVLink: takeoff attempt %d failed (%s): again in %.0f s",
                     self._attempt, why, wait)
            self._event("takeoff_retry", attempt=self._attempt, reason=why, in_s=wait)
            return
        if now < self._retry_at or self._waiting_prearm(now):
            return
        self._attempt += 1
        self._attempt_live, self._takeoff_sent, self._takeoff_acked = True, False, False
        self._acks_at_start = (self._denied.get(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0),
                               self._denied.get(mav.MAV_CMD_NAV_TAKEOFF, 0),
                               self._accepted.get(mav.MAV_CMD_NAV_TAKEOFF, 0))
        self._attempt_until = now + ARM_WAIT_S
        if not self.armed:
            log.info("MAVLink: takeoff attempt %d: arming", self._attempt)
            self._command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        else:
            self._takeoff(now)  # armed already: the takeoff at once

    def _waiting_prearm(self, now: float) -> bool:
        # True while a disarmed autopilot reports failing pre-arm checks, PREARM_WAIT_S at
        # most over the whole takeoff; each wait is recorded at its start and its end
        failing = not self.armed and self._prearm_ok is False
        if failing and self._prearm_since is None and self._prearm_waited_s < PREARM_WAIT_S:
            self._prearm_since = now
            log.info("MAVLink: the autopilot's pre-arm checks fail: waiting before arming")
            self._event("waiting_prearm", attempt=self._attempt)
        if self._prearm_since is None:
            return False
        waited = now - self._prearm_since
        if failing and self._prearm_waited_s + waited < PREARM_WAIT_S:
            return True
        self._prearm_waited_s += waited
        self._prearm_since = None
        how = "timeout" if failing else "passed"
        log.info("MAVLink: pre-arm checks %s after %.1f s", how, waited)
        self._event("prearm", result=how, waited_s=round(waited, 3))
        return False

    def _attempt_failure(self, now: float) -> str | None:
        arm_no, takeoff_no, takeoff_ok = self._acks_at_start
        if self._denied.get(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) > arm_no:
            return "arm refused"
        if self._denied.get(mav.MAV_CMD_NAV_TAKEOFF, 0) > takeoff_no:
            return "takeoff refused"
        if not self._takeoff_sent:
            return "not armed" if now >= self._attempt_until else None
        if not self.armed:
            return "disarmed"
        if not self._takeoff_acked and self._accepted.get(mav.MAV_CMD_NAV_TAKEOFF, 0) > takeoff_ok:
            self._takeoff_acked = True  # climbing: at least MIN_CLIMB_MPS, and some slack
            self._attempt_until = now + self.cfg.takeoff_alt_m / MIN_CLIMB_MPS + ACK_WAIT_S
            log.info("MAVLink: takeoff accepted: climbing")
        if now >= self._attempt_until:
            return "no climb" if self._takeoff_acked else "no takeoff ack"
        return None

    def _send_due_target(self, now: float) -> None:
        # sent once; repeated RESEND_S apart while unconfirmed up to TARGET_SENDS, then
        # (firmware without the echo, or a target refused while landed) backed off from
        # SLOW_RESEND_S to SLOW_RESEND_CAP_S, so an unconfirmed target is never given up
        if self._target_ll is None or self._confirmed or now < self._next_target_at:
            return
        self._target_sends += 1
        n = self._target_sends
        if n == TARGET_SENDS:
            self.counters.unconfirmed += 1  # never echoed: old firmware, or a lossy link
            log.info("MAVLink: target not echoed after %d sends: re-sending from every %.0f s",
                     n, SLOW_RESEND_S)
        self._next_target_at = now + (RESEND_S if n < TARGET_SENDS else backoff_s(
            n - TARGET_SENDS + 1, SLOW_RESEND_S, SLOW_RESEND_CAP_S))
        self._send_target(self._target_ll)

    def _send_target(self, target: tuple[int, int]) -> None:
        lat, lon = target
        self._send(self.conn.mav.set_position_target_global_int_send,
                   int(self.clock() * 1000) & 0xFFFFFFFF, self.target_system,
                   self.target_component, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
                   lat, lon, self._layer_alt_m, 0, 0, 0, 0, 0, 0, 0, 0)

    # ---- start and end ----------------------------------------------------------------

    def wait_ready(self, timeout_s: float, started: float | None = None) -> None:
        """Block until an autopilot's heartbeat and a position fix arrive `timeout_s` after
        `started` (default now, on self.clock), or raise MavlinkError."""
        deadline = (self.clock() if started is None else started) + timeout_s
        while self.target_system == 0 or not self.has_fix:
            if self.clock() >= deadline:
                if self.target_system == 0:
                    raise MavlinkError(f"no autopilot HEARTBEAT within {timeout_s:g} s")
                raise MavlinkError(f"autopilot {self.target_system} sent no position fix "
                                   f"(GLOBAL_POSITION_INT) within {timeout_s:g} s")
            self.poll()
            time.sleep(0.02)  # a bounded start-up wait, not a test
        if "GUIDED" not in self.modes:
            raise MavlinkError(f"autopilot {self.target_system} (MAV_TYPE {self.mav_type}) is not "
                               "supported: only ArduCopter and ArduRover (GUIDED position targets)")

    def finish(self, left: bool) -> None:
        """At the agent's end: RTL after a leave (if configured), else hold; then close.

        The command is confirmed before the link closes (an autopilot may drop what it had
        not read when its peer goes, issue #26): RTL by the HEARTBEAT's mode or an accepted
        COMMAND_ACK, a hold by the POSITION_TARGET_GLOBAL_INT echo; it is re-sent every
        CONFIRM_RESEND_S within `[mavlink] confirm_s`, and recorded as done only once
        confirmed (`rtl`, `hold`), else as `rtl_failed` / `hold_failed`.
        """
        if self._unhealthy is not None:  # landed, disarmed, a pilot's, no fix: leave it be
            log.info("MAVLink: vehicle %s: no RTL or hold at the end", self._unhealthy)
        elif (self.target_system != 0 and not self.lost and self.guided_once
              and not self.overridden):
            self._finishing = True  # our own RTL is no pilot's override
            if left and self.cfg.leave_mode == "RTL" and "RTL" in self.modes:
                self._finish_rtl()
            else:
                self._finish_hold()
        self.close()

    def _finish_rtl(self) -> None:
        rtl = self.modes["RTL"]
        acks = self._accepted.get(mav.MAV_CMD_DO_SET_MODE, 0)
        waited, sends = self.confirm(lambda: self.set_mode("RTL"), lambda: (
            "heartbeat" if self.mode == rtl else
            "ack" if self._accepted.get(mav.MAV_CMD_DO_SET_MODE, 0) > acks else None))
        if waited is not None:
            log.info("MAVLink: left the fleet, RTL (confirmed after %.2f s)", waited[0])
            self._event("rtl", confirmed=True, by=waited[1], waited_s=round(waited[0], 3),
                        sends=sends)
        else:
            log.warning("MAVLink: RTL not confirmed within %.1f s (%d sends)",
                        self.cfg.confirm_s, sends)
            self._event("rtl_failed", confirmed=False, waited_s=self.cfg.confirm_s, sends=sends)

    def _finish_hold(self) -> None:
        self._active = True
        self._target, self._arrived, self._target_ll = None, False, self._latlon
        self._leg_ll = None  # hold here, at the layer
        self._resend_target()
        hold = self._target_ll
        if hold is None:
            return
        waited, sends = self.confirm(lambda: self._send_target(hold), lambda: (
            "echo" if self._confirmed else None))
        fields = {"lat": hold[0] / 1e7, "lon": hold[1] / 1e7, "sends": sends}
        if waited is not None:
            log.info("MAVLink: holding (confirmed after %.2f s)", waited[0])
            self._event("hold", confirmed=True, by=waited[1], waited_s=round(waited[0], 3),
                        **fields)
        else:
            log.warning("MAVLink: hold not confirmed within %.1f s (%d sends)",
                        self.cfg.confirm_s, sends)
            self._event("hold_failed", confirmed=False, waited_s=self.cfg.confirm_s, **fields)

    def confirm(self, send: Callable[[], object], confirmed: Callable[[], str | None]
                ) -> tuple[tuple[float, str] | None, int]:
        """Send, and re-send every CONFIRM_RESEND_S, until `confirmed()` names how (then
        (seconds waited, how)) or `[mavlink] confirm_s` passed (None); and the sends made.
        A bounded blocking wait on the wall clock, at the agent's end only."""
        start = time.monotonic()
        next_send, sends = start, 0
        while True:
            self._read()
            now = time.monotonic()
            how = confirmed() if sends else None
            if how is not None:
                return (now - start, how), sends
            if now - start >= self.cfg.confirm_s:
                return None, sends
            if now >= next_send:
                send()
                sends += 1
                next_send = now + CONFIRM_RESEND_S
            time.sleep(0.01)  # a bounded wait for the autopilot's answer, not a test

def connect(url: str, origin: Point, cfg: MavlinkConfig,
            on_event: Record | None = None) -> MavlinkVehicle:
    """Open `url`, wait (bounded by cfg.connect_timeout_s) for the autopilot, return it."""
    start = time.monotonic()  # one budget for a TCP dial and the wait
    v = MavlinkVehicle(open_link(url, cfg.connect_timeout_s), origin, cfg,
                       on_event=on_event)
    try:
        v.wait_ready(cfg.connect_timeout_s, started=start)
    except MavlinkError as e:
        v.close()
        raise MavlinkError(f"{url}: {e}") from None
    return v
