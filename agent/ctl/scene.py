"""The pure part of `uav-ctl view`: what the live map draws, decided from what was heard.

A `Seen` (statuses, tokens, plan contents) and the fleet's replicated state (sensor
positions, present or removed) go in with the time; a scene comes out, a plain JSON map the
page draws as it is: the sensors (alive, dead, new), every UAV's path in its colour, each
UAV's position, heading and fuel, the adopted epoch, the partition sides when two plans
coexist, and the event log. `Tracker` keeps what one scene needs of the previous ones
(headings, the sensors there at the start, the events so far); it is a plain object with
`now` passed in, so the tests drive it with hand-made statuses.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agent.ctl.core import GONE_STATES, SHORT, PlanKey, Point, Seen, highest, plural, verdict
from shared_state.messages import Status
from shared_state.model import FleetState
from shared_state.plan import PlanRecord

SCENE_FORMAT = "uav-view/1"
EVENTS_KEPT = 40  # the page lists the newest; older ones are in `uav-ctl watch`'s log
MOVED_M = 0.5  # a position change below this keeps the previous heading (GPS-like jitter)
SPLIT_S = 2.0  # two plans held this long is a partition, not a replan in flight
# 20 colours that stay apart on white (tableau 10, then their darker/lighter companions)
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf", "#0b4f7c", "#b35806", "#1b7a1b", "#8e1b1b",
           "#5e3c99", "#5a3a2e", "#a6448c", "#4d4d4d", "#7a7a10", "#0e7f8a")


def uav_colour(uav: str) -> str:
    """A UAV's colour, the same in every scene: by its trailing number (uav-3 -> the 4th),
    else by a stable sum of its characters."""
    stem = uav.rstrip("0123456789")
    tail = uav[len(stem):]
    i = int(tail) if tail else sum(uav.encode())
    return PALETTE[i % len(PALETTE)]


def heading_deg(before: Point | None, after: Point, previous: float | None) -> float | None:
    """The compass heading (0 north, 90 east) of a move from `before` to `after`; the
    `previous` heading when it moved less than MOVED_M (or there is no `before`)."""
    if before is None:
        return previous
    dx, dy = after[0] - before[0], after[1] - before[1]
    if math.hypot(dx, dy) < MOVED_M:
        return previous
    return round(math.degrees(math.atan2(dx, dy)) % 360.0, 1)


def sensor_marks(state: FleetState, planned: Collection[str],
                 baseline: Collection[str] | None) -> list[dict[str, Any]]:
    """Every sensor of the replicated state with what the map shows it as: "dead" (removed
    or lost: present false), "new" (present but on no path of the adopted plan yet, or not
    there when the view started: `baseline`), else "alive"."""
    out = []
    for sid, r in state.sensors.items():  # sorted by id
        if not r.present:
            kind = "dead"
        elif sid not in planned or (baseline is not None and sid not in baseline):
            kind = "new"
        else:
            kind = "alive"
        out.append({"id": sid, "x": r.x, "y": r.y, "status": kind})
    return out


def path_points(plan: PlanRecord, uav: str, at: Mapping[str, Point]) -> list[list[float]]:
    """The points of `uav`'s closed path in `plan`, in flying order, where positions are known."""
    for p in plan.paths:
        if p.uav == uav:
            return [[at[s][0], at[s][1]] for s in p.sensors if s in at]
    return []


def sides(statuses: Mapping[str, Status], live: Collection[str]) -> list[dict[str, Any]]:
    """The live UAVs grouped by the plan they hold, highest plan first (one group: agreed)."""
    by_key: dict[PlanKey | None, list[str]] = {}
    for u in sorted(live):
        if u in statuses:
            by_key.setdefault(statuses[u].plan, []).append(u)
    ordered = sorted(by_key.items(), key=lambda kv: (kv[0] is not None, kv[0] or (0, "")),
                     reverse=True)
    return [{"epoch": k[0] if k else None, "digest": k[1] if k else None, "uavs": us}
            for k, us in ordered]


def bounds(points: Sequence[Sequence[float]]) -> list[float]:
    """[xmin, ymin, xmax, ymax] around the points, 6 % margin, never zero-sized."""
    if not points:
        return [-100.0, -100.0, 100.0, 100.0]
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    pad = max(max(xs) - min(xs), max(ys) - min(ys), 10.0) * 0.06
    return [min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad]


def nice_step(span: float, lines: int = 8) -> float:
    """A round grid step (1, 2 or 5 times a power of ten) giving about `lines` lines."""
    raw = max(span, 1e-9) / lines
    base = 10.0 ** math.floor(math.log10(raw))
    return next(m * base for m in (1.0, 2.0, 5.0, 10.0) if m * base >= raw)


def grid(box: Sequence[float], origin: Point | None = None) -> dict[str, Any]:
    """The map's grid lines, each [position m, label]: metres ("2000 m"), or with a lat/lon
    `origin` the longitude (x) and latitude (y) of each line read along the map's centre."""
    x0, y0, x1, y1 = box
    step = nice_step(max(x1 - x0, y1 - y0))

    def at(lo: float, hi: float) -> list[float]:
        k = math.ceil(lo / step)
        out = []
        while k * step <= hi:
            out.append(round(k * step, 6))
            k += 1
        return out

    xs, ys = at(x0, x1), at(y0, y1)
    if origin is None:
        return {"unit": "m", "step_m": step, "x": [[v, f"{v:g} m"] for v in xs],
                "y": [[v, f"{v:g} m"] for v in ys]}
    from planner.geodesy import from_enu  # the planner package imports numpy: here only

    xc, yc = (x0 + x1) / 2, (y0 + y1) / 2
    # enough decimals that neighbouring lines differ: ~111 km per degree
    digits = max(0, math.ceil(-math.log10(step / 111_000.0)) + 1)
    return {"unit": "deg", "step_m": step,
            "x": [[v, f"{from_enu(v, yc, origin)[1]:.{digits}f}°"] for v in xs],
            "y": [[v, f"{from_enu(xc, v, origin)[0]:.{digits}f}°"] for v in ys]}


@dataclass
class Tracker:
    """What the scenes remember between two steps: the last position and heading of each
    UAV, the sensors present at the first state (later ones are "new"), the tokens and plan
    of the previous step (for the events), since when two plans coexist, and the events."""

    fleet: str
    positions: dict[str, Point] = field(default_factory=dict)
    headings: dict[str, float | None] = field(default_factory=dict)
    baseline: set[str] | None = None
    tokens: set[str] = field(default_factory=set)
    present: set[str] = field(default_factory=set)
    best: PlanKey | None = None
    split_since: float | None = None
    split_told: bool = False
    started: bool = False
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))

    def _event(self, wall_ms: int, kind: str, text: str) -> None:
        self.events.append({"time_ms": wall_ms, "kind": kind, "text": text})

    def step(self, seen: Seen, state: FleetState | None, now: float, wall_ms: int) -> dict[str, Any]:
        """The scene of `seen` and `state` at `now` (monotonic s; `wall_ms` stamps events)."""
        live = seen.live()
        statuses = {u: st for u, (_, st) in seen.statuses.items()}
        self._moves(statuses)
        if state is not None and self.baseline is None:
            self.baseline = {s for s, r in state.sensors.items() if r.present}
            self.present = set(self.baseline)
        groups = sides(statuses, live)
        self._events(seen, state, statuses, groups, now, wall_ms)
        self.started = True
        return self._scene(seen, state, statuses, live, groups, wall_ms)

    def _moves(self, statuses: Mapping[str, Status]) -> None:
        for u, st in sorted(statuses.items()):
            here, before = (st.x, st.y), self.positions.get(u)
            if before is None or math.dist(before, here) >= MOVED_M:
                self.headings[u] = heading_deg(before, here, self.headings.get(u))
                self.positions[u] = here

    def _events(self, seen: Seen, state: FleetState | None, statuses: Mapping[str, Status],
                groups: Sequence[Mapping[str, Any]], now: float, wall_ms: int) -> None:
        tokens = set(seen.tokens)
        if self.started:  # what was there at the first step did not just happen
            for u in sorted(tokens - self.tokens):
                self._event(wall_ms, "joined", f"{u} joined")
            for u in sorted(self.tokens - tokens):
                left = u in statuses and statuses[u].state in GONE_STATES
                self._event(wall_ms, "left" if left else "lost",
                            f"{u} {'left (announced)' if left else 'lost'}")
        self.tokens = tokens
        if state is not None and self.baseline is not None:
            present = {s for s, r in state.sensors.items() if r.present}
            added, gone = sorted(present - self.present), sorted(self.present - present)
            if added:
                self._event(wall_ms, "sensors_added", f"{plural(len(added), 'sensor')} added: "
                            + _names(added))
            if gone:
                self._event(wall_ms, "sensors_removed", f"{plural(len(gone), 'sensor')} "
                            "removed or lost: " + _names(gone))
            self.present = present
        best = highest(seen, seen.live() or None)
        if best is not None and (self.best is None or best > self.best):
            holders = sorted(u for u, st in statuses.items() if st.plan == best)
            self._event(wall_ms, "epoch", f"epoch {best[0]} {best[1][:SHORT]} adopted by "
                        + _names(holders))
            self.best = best
        planned = [g for g in groups if g["epoch"] is not None]
        if len(planned) > 1:
            if self.split_since is None:
                self.split_since = now
            if not self.split_told and now - self.split_since >= SPLIT_S:
                # both sides adapt the same parent: often the same epoch, other digests
                self._event(wall_ms, "partition", "two plans coexist: " + " | ".join(
                    f"epoch {g['epoch']} {g['digest'][:SHORT]}: {_names(g['uavs'])}"
                    for g in planned))
                self.split_told = True
        else:
            if self.split_told:
                self._event(wall_ms, "healed", "one plan again"
                            + (f": epoch {planned[0]['epoch']}" if planned else ""))
            self.split_since, self.split_told = None, False

    def _scene(self, seen: Seen, state: FleetState | None, statuses: Mapping[str, Status],
               live: Sequence[str], groups: Sequence[Mapping[str, Any]],
               wall_ms: int) -> dict[str, Any]:
        best = highest(seen, live or None)
        plan = seen.plans.get(best[1]) if best is not None else None
        at = {s: (r.x, r.y) for s, r in state.sensors.items()} if state is not None else {}
        planned = set(plan.assignment()) if plan is not None else set()
        uavs: list[dict[str, Any]] = []
        for u in sorted(set(live) | set(statuses), key=_natural):
            st = statuses.get(u)
            if st is None:
                uavs.append({"uav": u, "colour": uav_colour(u), "state": "silent"})
                continue
            held = seen.plans.get(st.plan[1]) if st.plan is not None else None
            uavs.append({
                "uav": u, "colour": uav_colour(u),
                "state": st.state if u in seen.tokens or st.state in GONE_STATES else "lost",
                "x": st.x, "y": st.y, "heading_deg": self.headings.get(u), "fuel": st.fuel,
                "epoch": st.plan[0] if st.plan else None,
                "sensors": sum(len(p.sensors) for p in held.paths if p.uav == u)
                if held is not None else None})
        # each UAV's path in the plan it holds itself (in a partition each side its own);
        # the paths of the adopted plan's UAVs we do not hear, from that plan
        adopted = list(plan.uavs()) if plan is not None else []
        outside = [u for u in live if u not in adopted]  # e.g. the other side of a partition
        paths: list[dict[str, Any]] = []
        for u in sorted(adopted, key=_natural) + sorted(outside, key=_natural):
            st = statuses.get(u)
            own = seen.plans.get(st.plan[1]) if st is not None and st.plan is not None else None
            src = own if own is not None and u in own.uavs() else plan
            if src is None or u not in src.uavs():
                continue
            length = next(p.length for p in src.paths if p.uav == u)
            paths.append({"uav": u, "colour": uav_colour(u), "epoch": src.epoch,
                          "digest": src.digest,
                          "length_m": round(length, 1), "points": path_points(src, u, at)})
        sensors = sensor_marks(state, planned, self.baseline) if state is not None else []
        pts = [[s["x"], s["y"]] for s in sensors]
        pts += [[v["x"], v["y"]] for v in uavs if "x" in v]
        if plan is not None and plan.depot is not None:
            pts.append(list(plan.depot))
        v = verdict(seen)
        box = bounds(pts)
        origin = plan.origin if plan is not None else None
        return {
            "format": SCENE_FORMAT, "fleet": self.fleet, "time_ms": wall_ms,
            "epoch": best[0] if best else None, "digest": best[1] if best else None,
            "agreed": v.agreed is not None, "verdict": v.line,
            "origin": list(origin) if origin is not None else None,
            "depot": list(plan.depot) if plan is not None and plan.depot else None,
            "uavs": uavs, "paths": paths, "sensors": sensors,
            "counts": {k: sum(1 for s in sensors if s["status"] == k)
                       for k in ("alive", "new", "dead")},
            "sides": list(groups) if len(groups) > 1 else [],
            "partition": self.split_told,  # the sides have held SPLIT_S: not a replan
            "events": list(self.events), "bounds": [round(b, 1) for b in box],
            "grid": grid(box, origin)}


def _names(ids: Sequence[str], shown: int = 6) -> str:
    head = ", ".join(ids[:shown])
    return head + (f" and {len(ids) - shown} more" if len(ids) > shown else "")


def _natural(uav: str) -> tuple[str, int, str]:
    stem = uav.rstrip("0123456789")
    tail = uav[len(stem):]
    return (stem, int(tail) if tail else -1, uav)


def changed(a: Mapping[str, Any] | None, b: Mapping[str, Any]) -> bool:
    """Whether scene `b` says something `a` did not (its time stamp aside)."""
    if a is None:
        return True
    return {k: v for k, v in a.items() if k != "time_ms"} != \
        {k: v for k, v in b.items() if k != "time_ms"}
