"""The autopilot's failsafe for a dead companion computer (issue #26 item 2): read, check, set.

A dead agent (kill -9, a crashed companion computer) stops commanding its copter, which then
hovers on its last target until the battery is flat. ArduPilot can act by itself: its GCS
failsafe (FS_GCS_ENABLE) fires after FS_GCS_TIMEOUT s without a HEARTBEAT from the system id
in MAV_GCS_SYSID (4.7+) or SYSID_MYGCS (before). At start the agent reads these with
PARAM_REQUEST_READ, says once (a log line and a `failsafe` history line) whether the copter
would act when this agent's heartbeat stops, and, only when asked (`[mavlink] set_failsafe`,
`--mavlink-set-failsafe`), sets them with PARAM_SET, each confirmed by the PARAM_VALUE echo.
The rules are pure (agent/flight_rules.py); here is the bounded exchange at start.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from agent.config import FAILSAFE_ACTIONS
from agent.flight_rules import (
    FS_ENABLE,
    FS_TIMEOUT,
    GCS_SYSID_NAMES,
    failsafe_problems,
    failsafe_settings,
    gcs_sysid,
)
from agent.mavlink import MavlinkVehicle

log = logging.getLogger("agent.mavlink")
NAMES = (FS_ENABLE, FS_TIMEOUT, *GCS_SYSID_NAMES)
RESEND_S = 0.5  # a PARAM_REQUEST_READ or PARAM_SET not answered is sent again this often


def values(v: MavlinkVehicle) -> dict[str, float]:
    """The parameters read so far, by name."""
    return {name: value for name, (value, _) in v.params.items()}


def exchange(v: MavlinkVehicle, send: Callable[[str], None], pending: Callable[[], list[str]],
             done: Callable[[], bool], timeout_s: float) -> None:
    """Send `send(name)` for each pending name, again every RESEND_S, polling the link (our
    heartbeat goes on), until `done()` or `timeout_s` on the wall clock."""
    start = time.monotonic()
    next_send = start
    while not done():
        now = time.monotonic()
        if now - start >= timeout_s:
            return
        if now >= next_send:
            for name in pending():
                send(name)
            next_send = now + RESEND_S
        v.poll()
        time.sleep(0.01)  # a bounded start-up wait for the autopilot's answer, not a test


def read(v: MavlinkVehicle, timeout_s: float) -> dict[str, float]:
    """FS_GCS_ENABLE, FS_GCS_TIMEOUT and the GCS sysid parameter (whichever name the firmware
    has); done once the first two and one of the names answered, else after `timeout_s`."""
    def request(name: str) -> None:
        v.request_param(name)

    def missing() -> list[str]:
        have = values(v)
        wanted = [n for n in (FS_ENABLE, FS_TIMEOUT) if n not in have]
        return wanted + ([] if gcs_sysid(have) is not None else list(GCS_SYSID_NAMES))

    exchange(v, request, missing, lambda: not missing(), timeout_s)
    return {n: x for n, x in values(v).items() if n in NAMES}


def write(v: MavlinkVehicle, settings: dict[str, float], timeout_s: float
          ) -> tuple[list[str], list[str]]:
    """PARAM_SET each of `settings` (with the type its PARAM_VALUE gave) until the echo shows
    the value; (the names confirmed, the names not confirmed within `timeout_s`)."""
    def unconfirmed() -> list[str]:
        have = values(v)
        return [n for n, x in sorted(settings.items())
                if n not in have or round(have[n]) != round(x)]

    def put(name: str) -> None:
        v.set_param(name, settings[name], v.params[name][1])

    exchange(v, put, unconfirmed, lambda: not unconfirmed(), timeout_s)
    failed = unconfirmed()
    return [n for n in sorted(settings) if n not in failed], failed


def check(v: MavlinkVehicle, set_it: bool) -> list[str]:
    """Read the failsafe, set it when `set_it` and needed; one log line and one `failsafe`
    event either way. Returns what is still wrong (empty: a dead agent's copter acts)."""
    cfg = v.cfg
    sysid = v.target_system
    start = time.monotonic()
    params = read(v, cfg.param_timeout_s)
    problems = failsafe_problems(params, sysid)
    done: list[str] = []
    failed: list[str] = []
    if problems and set_it:
        wanted = failsafe_settings(params, sysid, cfg.failsafe_action)
        if wanted:
            done, failed = write(v, wanted, cfg.param_timeout_s)
            params = {n: x for n, x in values(v).items() if n in NAMES}
            problems = failsafe_problems(params, sysid)
    fields = {"ok": not problems, "problems": problems, "sysid": sysid,
              "params": {n: _number(x) for n, x in sorted(params.items())},
              "set": done, "set_failed": failed,
              "waited_s": round(time.monotonic() - start, 3)}
    v.record("failsafe", **fields)
    if problems:
        hint = "" if set_it else " (--mavlink-set-failsafe sets it)"
        log.warning("MAVLink: a dead agent leaves this copter hovering: %s%s",
                    "; ".join(problems), hint)
    else:
        action = FAILSAFE_ACTIONS.get(round(params[FS_ENABLE]), f"action {params[FS_ENABLE]:g}")
        timeout = params.get(FS_TIMEOUT, math.nan)
        log.info("MAVLink: failsafe: %s after %g s without this agent's heartbeat%s", action,
                 timeout, f" (set {', '.join(done)})" if done else "")
    return problems


def _number(x: float) -> float | int:
    return round(x) if float(x).is_integer() else x

