"""The autopilots of a MAVLink run: one per UAV (the fake one, or ArduCopter SITL and a tracker),
the faults done to them (a pilot's mode switch, the battery), and their logs as history.

Every autopilot is a child of the run (`Children`: a hard timeout, reaped at the end) with a
JSON command pipe: the fake autopilot itself (`--stdin-control`), or for SITL the tracker
`sim_harness.mavtrack` on SITL's second MAVLink port. Both write the same JSON-lines log
(`pos` every TRACK_S, `target`, `reached`, `mode`, ...), which `autopilot_events` turns into
the history's `position` and `autopilot` events for the separation checker.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.config import MavlinkConfig
from agent.flight_rules import layer, layer_alt_m, layer_count
from planner.fileio import from_enu, to_enu
from sim_harness.spawn import REPO, Child, Children, python_module

TRACK_S = 0.1  # a position every 0.1 s: 3 m apart at 30 m/s, interpolated by the checker
SENSOR_NEAR_M = 5.0  # a commanded target this near a sensor is a target to that sensor
SITL_PORT = 5760  # SERIAL0 (the agent's link; SITL waits for it before it starts)
SITL_TRACK_PORT = 5762  # SERIAL1, MAVLink by default: the tracker's link
# The fake's GCS failsafe timeout: a killed agent's copter leaves 2 s after its last
# heartbeat, within every run's fault phase (ArduCopter's default is 5 s; under 2 s it would
# fire between two heartbeats of a live agent)
FS_GCS_TIMEOUT_S = 2.0
# A field given in metres still needs a place on Earth for the autopilots: LLNL, Livermore
DEFAULT_ORIGIN = (37.6879, -121.7060)


@dataclass
class Autopilot:
    """One UAV's autopilot: the child taking commands, its log, the agent's --mavlink URL."""

    uav: str
    control: Child  # the fake autopilot, or SITL's tracker
    log: Path
    url: str
    sitl: Child | None = None

    def pilot_mode(self, mode: str) -> None:
        """A pilot's mode switch on the RC (or a ground station's)."""
        self.control.send({"cmd": "mode", "mode": mode})

    def battery(self, pct: float | None = None, drain_pct_s: float | None = None) -> None:
        """Set the remaining battery (%) and/or its drain (%/s; SITL: pct only)."""
        cmd: dict[str, Any] = {"cmd": "battery"}
        if pct is not None:
            cmd["pct"] = pct
        if drain_pct_s is not None:
            cmd["drain_pct_s"] = drain_pct_s
        self.control.send(cmd)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on `host` that was free a moment ago (bind port 0: never a fixed port)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def layer_altitude_m(uav: str, uavs: Sequence[str], cfg: MavlinkConfig) -> float:
    """The altitude of `uav`'s layer in a plan of `uavs` (agent/flight_rules.py): where its
    copter starts, so that no copter crosses another's layer on its way to its own."""
    n = layer(sorted(uavs), uav, layer_count(cfg.alt_m, cfg.alt_step_m, cfg.alt_max_m))
    return layer_alt_m(n or 0, cfg.alt_m, cfg.alt_step_m)


def spawn_fake(kids: Children, uav: str, home: tuple[float, float], alt_m: float,
               speed_mps: float, log: Path, timeout_s: float,
               netns: str | None = None) -> Autopilot:
    """The fake autopilot of `uav`: airborne at `alt_m` over `home`, in GUIDED, armed (what an
    operator hands over), its telemetry to the agent's `udpin` port."""
    port = free_udp_port()
    argv = python_module(
        "sim_harness.autopilot", "--connect", f"udpout:127.0.0.1:{port}",
        "--home", f"{home[0]:.9f},{home[1]:.9f}", "--alt", f"{alt_m:g}", "--armed",
        "--mode", "GUIDED", "--speed", f"{speed_mps:g}", "--reach", "1.0",
        "--track", str(TRACK_S), "--stdin-control", "--log", str(log),
        "--timeout", f"{timeout_s:.0f}", "--param", f"FS_GCS_TIMEOUT={FS_GCS_TIMEOUT_S:g}")
    child = kids.spawn(f"autopilot-{uav}", argv, netns=netns, env={"PYTHONPATH": str(REPO)})
    child.wait_ready(30)
    return Autopilot(uav, child, log, f"udpin:127.0.0.1:{port}")


def sitl_defaults(binary: Path) -> list[Path]:
    """ArduCopter's SITL parameter defaults next to a build (build/sitl/bin/arducopter in a
    checkout: Tools/autotest/default_params/copter.parm), if there."""
    up = binary.resolve().parents
    if len(up) < 4:
        return []
    parm = up[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
    return [parm] if parm.is_file() else []


def spawn_sitl(kids: Children, binary: Path, uav: str, index: int, home: tuple[float, float],
               workdir: Path, timeout_s: float, netns: str | None) -> Autopilot:
    """ArduCopter SITL for `uav` in its own namespace (its listeners bind every interface, so
    all instances use instance 0's ports), on the ground at `home`, and its tracker."""
    workdir.mkdir(parents=True, exist_ok=True)  # SITL writes eeprom.bin and logs in its cwd
    # the build's own defaults only: the agent arms and takes off itself, and sets the GCS
    # failsafe (--mavlink-set-failsafe); parameter names differ between firmware versions
    defaults = [x for p in sitl_defaults(binary) for x in ("--defaults", str(p))]
    argv = [str(binary), "--model", "+", "--speedup", "1", "-I", "0",
            "--home", f"{home[0]:.9f},{home[1]:.9f},0,0", "--sysid", str(index + 1), *defaults]
    sitl = kids.spawn(f"sitl-{uav}", argv, pipe=False, netns=netns, cwd=workdir)
    log = workdir / "track.jsonl"
    track = kids.spawn(f"track-{uav}", python_module(
        "sim_harness.mavtrack", "--connect", f"tcp:127.0.0.1:{SITL_TRACK_PORT}",
        "--home", f"{home[0]:.9f},{home[1]:.9f}", "--track", str(TRACK_S), "--log", str(log),
        "--timeout", f"{timeout_s:.0f}"), netns=netns, env={"PYTHONPATH": str(REPO)})
    # not ready yet: SITL runs once the agent dialled its first port (the run waits then)
    return Autopilot(uav, track, log, f"tcp:127.0.0.1:{SITL_PORT}", sitl)


def nearest_sensor(x: float, y: float, sensors: Iterable[tuple[str, float, float]]) -> str | None:
    """The sensor within SENSOR_NEAR_M of (x, y), the nearest (ties by id), or None."""
    best = min(((math.hypot(sx - x, sy - y), sid) for sid, sx, sy in sensors), default=None)
    return best[1] if best is not None and best[0] <= SENSOR_NEAR_M else None


KEPT = ("target", "reached", "mode", "failsafe_gcs", "landed", "control")


def autopilot_events(uav: str, records: Iterable[dict[str, Any]], origin: tuple[float, float],
                     sensors: Sequence[tuple[str, float, float]]) -> list[dict[str, Any]]:
    """An autopilot's log as history events in the run's frame: `position` (x, y, z: m above
    home, mode, armed) and `autopilot` (event, and for a target the sensor it is near)."""
    out: list[dict[str, Any]] = []
    for r in records:
        ev = r.get("event")
        if ev not in ("pos", *KEPT) or "lat" not in r:
            continue
        x, y = to_enu(float(r["lat"]), float(r["lon"]), origin)
        e: dict[str, Any] = {"t": float(r["t"]), "uav": uav, "x": round(x, 3), "y": round(y, 3),
                             "z": float(r["alt"])}
        if ev == "pos":
            e.update(kind="position", mode=r.get("mode"), armed=r.get("armed"))
        else:
            e.update(kind="autopilot", event=ev)
            if ev == "target":
                tx, ty = to_enu(float(r["to_lat"]), float(r["to_lon"]), origin)
                e.update(to_x=round(tx, 3), to_y=round(ty, 3), to_z=float(r["to_alt"]),
                         sensor=nearest_sensor(tx, ty, sensors))
            elif ev == "mode":
                e["mode"] = r.get("mode")
        out.append(e)
    return out


def flying(records: Iterable[dict[str, Any]], min_alt_m: float) -> bool:
    """The autopilot's latest `pos` line says armed and at least `min_alt_m` above home."""
    last = None
    for r in records:
        if r.get("event") == "pos":
            last = r
    return (last is not None and bool(last.get("armed"))
            and float(last.get("alt", math.nan)) >= min_alt_m)


def home_of(start: tuple[float, float], origin: tuple[float, float]) -> tuple[float, float]:
    """The (lat, lon) of a start point in the run's frame."""
    return from_enu(start[0], start[1], origin)
