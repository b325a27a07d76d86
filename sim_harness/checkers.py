"""Pure checkers over a run's history: agreement, coverage, nothing lost and the fleet's measures.

A history is a list of event maps, each with a wall time `t` (seconds) and a `kind`:

- truth, written by the harness (it knows what it did): `run` (uavs, sensors), `uav_up` /
  `uav_down` (uav), `sensor_up` / `sensor_down` (sensor), `partition` (groups), `heal`,
  `fault` (the record, informational), `phase` (name);
- seen from outside by the observer: `status` and `plan` (uav, epoch, digest; a `plan` also
  carries `paths`, uav -> sensors, and `source` "put" or "query"), `gossip` (uav), `alive`
  (uav, state put/delete);
- written by the field and the ground station: `visit` (sensor, uav), `field_final` (sensors:
  id -> {produced: n, held: [seq]}), `ground_final` (delivered: id -> [seq]);
- with MAVLink vehicles, from each UAV's autopilot (the run's `run` event says `vehicle`
  "mavlink" and `min_separation_m`): `position` (uav, x, y: m in the run's frame, z: m above
  home), `autopilot` (uav, event: target, reached, mode, ...; a target names the `sensor` it
  is at, or null).

Every checker returns a `Check` whose `valid` is True, False or None (unknown), like maelstrom.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

Event = Mapping[str, Any]
PlanKey = tuple[int, str]
CHANGE_KINDS = ("run", "uav_up", "uav_down", "sensor_up", "sensor_down", "heal")
MESSAGE_KINDS = ("plan", "gossip")
# A status goes out at most status_min_gap_s after an adoption and comes every
# status_interval_s (0.5 s) anyway: a plan first reported this long before the end had its
# time to reach every UAV's report.
SPREAD_S = 1.0


@dataclass(frozen=True, slots=True)
class Check:
    """One checker's verdict (True, False or None for unknown) and what it measured."""

    name: str
    valid: bool | None
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_map(self) -> dict[str, Any]:
        """The verdict as a plain JSON-able map."""
        return {"name": self.name, "valid": self.valid, **dict(self.detail)}


def verdict(checks: Iterable[Check]) -> bool | None:
    """False if any check failed, else None if any is unknown, else True."""
    vs = [c.valid for c in checks]
    if any(v is False for v in vs):
        return False
    return None if any(v is None for v in vs) else True


def exit_code(valid: bool | None) -> int:
    """The process exit code of a verdict: 0 valid, 1 invalid, 2 unknown."""
    return 0 if valid is True else 1 if valid is False else 2


def quantile(xs: Sequence[float], q: float) -> float:
    """The q-quantile of `xs` by linear interpolation between order statistics."""
    if not xs:
        raise ValueError("Expected at least one value, got 0")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"Expected q in [0, 1], got {q}")
    s = sorted(xs)
    pos = q * (len(s) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


@dataclass(slots=True)
class FleetView:
    """The replayed state at one moment: the truth and what each UAV last reported.

    `converged()` is the one definition of convergence that the checkers, the harness's run,
    the tests and the benchmarks use: every live UAV reports the same plan in a report newer
    than the last change, and that plan covers every live sensor exactly once with live UAVs
    only (and the fleet is not partitioned).
    """

    uavs: set[str] = field(default_factory=set)
    sensors: set[str] = field(default_factory=set)
    partitioned: bool = False
    groups: list[set[str]] = field(default_factory=list)
    # An agent adopts the highest plan it has seen and proposes only above it, so the highest
    # key it ever reported is the one it holds now; `fresh` counts reports since the last change.
    latest: dict[str, PlanKey] = field(default_factory=dict)
    fresh: dict[str, PlanKey] = field(default_factory=dict)
    plans: dict[str, dict[str, tuple[str, ...]]] = field(default_factory=dict)

    def apply(self, e: Event) -> None:
        kind = e["kind"]
        if kind in CHANGE_KINDS:
            self.fresh = {}  # what a UAV held before a change says nothing about after it
        if kind == "run":
            self.uavs = set(e["uavs"])
            self.sensors = set(e["sensors"])
        elif kind == "uav_up":
            self.uavs.add(e["uav"])
        elif kind == "uav_down":
            self.uavs.discard(e["uav"])
        elif kind == "sensor_up":
            self.sensors.add(e["sensor"])
        elif kind == "sensor_down":
            self.sensors.discard(e["sensor"])
        elif kind == "partition":
            self.partitioned = True
            self.groups = [set(g) for g in e["groups"]]
        elif kind == "heal":
            self.partitioned = False
            self.groups = []
        elif kind in ("status", "plan") and e.get("epoch") is not None:  # None: no plan yet
            key = (int(e["epoch"]), str(e["digest"]))
            for held in (self.latest, self.fresh):
                if key > held.get(e["uav"], (-1, "")):
                    held[e["uav"]] = key
            if kind == "plan" and "paths" in e:
                self.plans[key[1]] = {u: tuple(s) for u, s in e["paths"].items()}

    def agreed(self, uavs: set[str] | None = None, fresh: bool = False) -> PlanKey | None:
        """The one plan every live UAV (of `uavs`, default all) holds, if they agree; with
        `fresh`, as reported since the last change."""
        held = self.fresh if fresh else self.latest
        keys = {held.get(u) for u in sorted(self.uavs if uavs is None else uavs)}
        if len(keys) != 1 or None in keys:
            return None
        return next(iter(keys))

    def coverage_errors(self, key: PlanKey, uavs: set[str] | None = None) -> list[str]:
        """Why the plan `key` does not cover every live sensor once with live UAVs only."""
        paths = self.plans.get(key[1])
        if paths is None:
            return ["plan contents unknown"]
        errors = []
        live = self.uavs if uavs is None else uavs
        if set(paths) != live:
            errors.append(f"plan UAVs {sorted(paths)} != live UAVs {sorted(live)}")
        on_paths = [s for u in sorted(paths) for s in paths[u]]
        twice = sorted(s for s, n in Counter(on_paths).items() if n > 1)
        if twice:
            errors.append(f"sensors on two paths: {twice}")
        missing, extra = sorted(self.sensors - set(on_paths)), sorted(set(on_paths) - self.sensors)
        if missing:
            errors.append(f"live sensors on no path: {missing}")
        if extra:
            errors.append(f"dead or unknown sensors on a path: {extra}")
        return errors

    def converged(self) -> PlanKey | None:
        """The agreed plan if the fleet is converged (one plan reported since the last change,
        covering, not partitioned)."""
        if self.partitioned:
            return None
        key = self.agreed(fresh=True)
        return key if key is not None and not self.coverage_errors(key) else None

    def sides_converged(self) -> list[bool]:
        """During a partition: has each side (its live UAVs) one plan covering every sensor?"""
        out = []
        for g in self.groups:
            side = g & self.uavs
            key = self.agreed(side, fresh=True) if side else None
            out.append(key is not None and not self.coverage_errors(key, side))
        return out


def _ordered(history: Iterable[Event]) -> list[Event]:
    # A stable sort by time: the harness, observer and field write separate files.
    return sorted(history, key=lambda e: float(e["t"]))


def _settled(history: Iterable[Event]) -> FleetView:
    """The replayed state at the run's end, taken just before any plan still spreading then.

    The end is the harness's `final` phase mark. A plan first reported less than SPREAD_S
    before it, or after it, may be adopted by one UAV and not yet reported by the others: an
    adoption in flight, not a disagreement (a refinement one UAV adopted 30 ms before the
    observers stopped failed a run whose fleet had agreed for 3 s). Such a run is judged at
    the moment before that plan's first report, where every earlier plan had had its time to
    spread. A history without the mark (hand-written, or cut short) is judged as it stands.
    """
    events = _ordered(history)
    marks = [float(e["t"]) for e in events if e["kind"] == "phase" and e.get("name") == "final"]
    cut = math.inf
    if marks:
        first: dict[PlanKey, float] = {}
        for e in events:
            if e["kind"] in ("status", "plan") and e.get("epoch") is not None:
                first.setdefault((int(e["epoch"]), str(e["digest"])), float(e["t"]))
        cut = min((t for t in first.values() if t > marks[-1] - SPREAD_S), default=math.inf)
    fleet = FleetView()
    for e in events:
        if float(e["t"]) >= cut:
            break
        fleet.apply(e)
    return fleet


def check_agreement(history: Iterable[Event]) -> Check:
    """At the end, every live UAV holds the same plan (unknown if one never reported); a
    plan still spreading at the end is not judged yet (_settled)."""
    fleet = _settled(history)
    held = {u: fleet.latest.get(u) for u in sorted(fleet.uavs)}
    if not held or any(k is None for k in held.values()):
        silent = sorted(u for u, k in held.items() if k is None)
        return Check("agreement", None, {"silent_uavs": silent, "live_uavs": sorted(fleet.uavs)})
    keys = sorted({k for k in held.values() if k is not None})
    detail = {"plans": [[e, d] for e, d in keys], "live_uavs": sorted(fleet.uavs)}
    return Check("agreement", len(keys) == 1, detail)


def check_coverage(history: Iterable[Event]) -> Check:
    """At the end (_settled), the agreed plan puts every live sensor on exactly one live UAV's
    path."""
    fleet = _settled(history)
    key = fleet.agreed()
    if key is None:
        return Check("coverage", None, {"reason": "no agreed plan"})
    errors = fleet.coverage_errors(key)
    if errors == ["plan contents unknown"]:
        return Check("coverage", None, {"reason": errors[0], "plan": list(key)})
    return Check("coverage", not errors, {"plan": list(key), "errors": errors,
                                           "live_sensors": len(fleet.sensors)})


def check_nothing_lost(history: Iterable[Event]) -> Check:
    """Every reading a sensor produced was delivered to the ground station or is still held."""
    finals = [e for e in history if e["kind"] == "field_final"]
    grounds = [e for e in history if e["kind"] == "ground_final"]
    if not finals or not grounds:
        return Check("nothing_lost", None, {"reason": "no field_final or ground_final record"})
    delivered = {s: set(seqs) for s, seqs in grounds[-1]["delivered"].items()}
    lost: dict[str, list[int]] = {}
    produced_total = delivered_total = held_total = 0
    for sensor in sorted(finals[-1]["sensors"]):
        rec = finals[-1]["sensors"][sensor]
        held, got = set(rec["held"]), delivered.get(sensor, set())
        produced_total += rec["produced"]
        held_total += len(held)
        delivered_total += len(got & set(range(1, rec["produced"] + 1)))
        missing = [q for q in range(1, rec["produced"] + 1) if q not in got and q not in held]
        if missing:
            lost[sensor] = missing
    return Check("nothing_lost", not lost, {
        "produced": produced_total, "delivered": delivered_total, "held": held_total,
        "lost": sum(len(v) for v in lost.values()), "lost_by_sensor": lost,
    })


def convergence_times(history: Iterable[Event],
                      start: FleetView | None = None) -> list[tuple[Event, float | None]]:
    """Each change of the truth and the seconds until the fleet next converged (None: never).

    The replay starts from `start` (default: nothing known), e.g. with plan contents already seen.
    """
    fleet = start if start is not None else FleetView()
    pending: list[Event] = []
    out: list[tuple[Event, float | None]] = []
    for e in _ordered(history):
        fleet.apply(e)
        if e["kind"] in CHANGE_KINDS:
            pending.append(e)
        if pending and fleet.converged() is not None:
            out += [(c, float(e["t"]) - float(c["t"])) for c in pending]
            pending = []
    return out + [(c, None) for c in pending]


def check_convergence(history: Iterable[Event]) -> Check:
    """After every change the fleet converged again; latency quantiles from change to agreement."""
    times = convergence_times(history)
    if not times:
        return Check("convergence", None, {"reason": "no change in the history"})
    never = [c["kind"] for c, lat in times if lat is None]
    lats = [lat for c, lat in times if lat is not None and c["kind"] != "run"]
    initial = [lat for c, lat in times if c["kind"] == "run"]
    detail: dict[str, Any] = {
        "changes": len(times), "never_converged": never,
        "initial_s": initial[0] if initial else None,
    }
    if lats:
        detail.update({f"p{int(q * 100)}_s": round(quantile(lats, q), 4) for q in (0.5, 0.9, 0.99)})
        detail["max_s"] = round(max(lats), 4)
        detail["by_change"] = [[c["kind"], c.get("uav", c.get("sensor", "")), round(lat, 4)]
                               for c, lat in times if lat is not None and c["kind"] != "run"]
    return Check("convergence", not never, detail)


def check_messages(history: Iterable[Event]) -> Check:
    """Plan and gossip messages seen between each change and the next convergence."""
    events = _ordered(history)
    times = [(c, lat) for c, lat in convergence_times(events) if lat is not None]
    if not times:
        return Check("messages_per_change", None, {"reason": "no converged change"})
    stamps = [(float(e["t"]), e["kind"]) for e in events if e["kind"] in MESSAGE_KINDS
              and e.get("source", "put") == "put"]
    per = [sum(1 for t, _ in stamps if float(c["t"]) <= t <= float(c["t"]) + lat) for c, lat in times]
    totals = {k: sum(1 for _, kind in stamps if kind == k) for k in MESSAGE_KINDS}
    statuses = sum(1 for e in events if e["kind"] == "status")
    return Check("messages_per_change", True, {
        "mean": round(sum(per) / len(per), 2), "max": max(per), "totals": totals,
        "status_total": statuses,
    })


def _transitions(history: Iterable[Event]) -> tuple[list[tuple[PlanKey, int, float]],
                                                    list[tuple[int, bool]]]:
    """The converged plans in order, (plan, changes seen so far, time), and per transition
    between two of them (sensors moved, whether it is a refinement: same UAVs and sensors)."""
    fleet = FleetView()
    converged: list[tuple[PlanKey, int, float]] = []
    changes = 0
    for e in _ordered(history):
        fleet.apply(e)
        changes += e["kind"] in CHANGE_KINDS
        key = fleet.converged()
        if key is not None and (not converged or converged[-1][0] != key):
            converged.append((key, changes, float(e["t"])))
    steps: list[tuple[int, bool]] = []
    for (a, _, _), (b, _, _) in itertools.pairwise(converged):
        pa = {s: u for u, ss in fleet.plans[a[1]].items() for s in ss}
        pb = {s: u for u, ss in fleet.plans[b[1]].items() for s in ss}
        n = sum(1 for s in sorted(set(pa) & set(pb)) if pa[s] != pb[s])
        steps.append((n, set(pa) == set(pb) and set(fleet.plans[a[1]]) == set(fleet.plans[b[1]])))
    return converged, steps


def refinements(history: Iterable[Event]) -> list[tuple[float, int, int]]:
    """(first adoption, epoch, sensors moved) of every refinement plan a UAV adopted: a plan
    whose parent, as its record says, has the same sensors and the same UAVs (the fleet
    improving its plan with no exception), whether or not the fleet converged on either."""
    records: dict[str, Mapping[str, Any]] = {}
    out: list[tuple[float, int, int]] = []
    for e in _ordered(history):
        rec = e.get("record") if e["kind"] == "plan" else None
        if not isinstance(rec, Mapping) or e.get("digest") in records:
            continue
        records[str(e["digest"])] = rec
        parent = records.get(str(rec.get("parent")))
        if parent is None:
            continue
        held = {s: p["uav"] for p in parent["paths"] for s in p["sensors"]}
        now = {s: p["uav"] for p in rec["paths"] for s in p["sensors"]}
        if set(held) == set(now) and ({p["uav"] for p in parent["paths"]}
                                      == {p["uav"] for p in rec["paths"]}):
            out.append((float(e["t"]), int(rec["epoch"]),
                        sum(1 for s in sorted(now) if held[s] != now[s])))
    return out


def check_churn(history: Iterable[Event], max_refinements: int = 3) -> Check:
    """How many sensors changed UAV between consecutive converged plans, split by cause.

    A transition between two plans of the same UAVs and the same sensors is a refinement
    (the fleet improving its plan, no exception). Refinements in a row, with no change and
    no exception plan between them, may be at most `max_refinements` (the agents'
    refine_max_epochs); churn is reported for the exceptions and for the refinements apart.
    """
    converged, steps = _transitions(history)
    if not converged:
        return Check("churn", None, {"reason": "never converged"})
    moves: list[int] = []
    refined: list[int] = []
    run, most, last = 0, 0, -1  # refinements in a row since the last change or exception plan
    for (_, at, _), (n, same) in zip(converged[1:], steps, strict=True):
        (refined if same else moves).append(n)
        run = 0 if not same or at != last else run
        run, last = run + same, at
        most = max(most, run)
    return Check("churn", most <= max_refinements, {
        "transitions": moves, "total": sum(moves), "refinements": refined,
        "refinement_churn": sum(refined), "most_refinements_per_change": most,
        "plans": [[e, d] for (e, d), _, _ in converged]})


def check_revisits(history: Iterable[Event]) -> Check:
    """Revisit interval per sensor; every sensor alive from start to end was visited."""
    events = _ordered(history)
    visits: dict[str, list[float]] = {}
    for e in events:
        if e["kind"] == "visit":
            visits.setdefault(e["sensor"], []).append(float(e["t"]))
    if not visits:
        return Check("revisits", None, {"reason": "no visits recorded"})
    start = next((set(e["sensors"]) for e in events if e["kind"] == "run"), set())
    ever_down = {e["sensor"] for e in events if e["kind"] == "sensor_down"}
    unvisited = sorted(s for s in start - ever_down if s not in visits)
    gaps = {s: [b - a for a, b in itertools.pairwise(ts)] for s, ts in sorted(visits.items())}
    means = [sum(g) / len(g) for g in gaps.values() if g]
    detail: dict[str, Any] = {"sensors_visited": len(visits), "unvisited": unvisited,
                              "mean_interval_s": {s: round(sum(g) / len(g), 3)
                                                  for s, g in gaps.items() if g}}
    if means:
        detail["p50_mean_interval_s"] = round(quantile(means, 0.5), 3)
        detail["max_interval_s"] = round(max(max(g) for g in gaps.values() if g), 3)
    return Check("revisits", not unvisited, detail)


def check_partition_sides(history: Iterable[Event]) -> Check:
    """While split, each side agreed on its own plan covering every sensor with its own UAVs."""
    fleet = FleetView()
    results: list[dict[str, Any]] = []
    current: dict[str, Any] | None = None
    for e in _ordered(history):
        fleet.apply(e)
        t = float(e["t"])
        if e["kind"] == "partition":
            current = {"t": t, "sides": [sorted(g) for g in fleet.groups],
                       "latency_s": [None] * len(fleet.groups)}
            results.append(current)
        elif e["kind"] == "heal":
            current = None
        if current is not None:
            for i, ok in enumerate(fleet.sides_converged()):
                if ok and current["latency_s"][i] is None:
                    current["latency_s"][i] = round(t - current["t"], 4)
    if not results:
        return Check("partition_sides", None, {"reason": "no partition in the history"})
    never = [r["sides"][i] for r in results for i, lat in enumerate(r["latency_s"]) if lat is None]
    lats = [lat for r in results for lat in r["latency_s"] if lat is not None]
    detail: dict[str, Any] = {"partitions": [{"sides": r["sides"], "latency_s": r["latency_s"]}
                                             for r in results], "never_agreed": never}
    if lats:
        detail["max_s"] = max(lats)
    return Check("partition_sides", not never, detail)


AIRBORNE_M = 1.0  # a copter lower than this (m above home) is on the ground: not a conflict
TRACK_GAP_S = 1.0  # positions further apart in time than this are a gap, not a straight line


def _closest_on_segment(p0: Sequence[float], p1: Sequence[float]) -> float:
    """The least norm of p0 + s (p1 - p0) for s in [0, 1]: the closest approach of two
    copters flying straight between two samples (their relative position p0, then p1)."""
    d = [b - a for a, b in zip(p0, p1, strict=True)]
    dd = sum(v * v for v in d)
    s = 0.0 if dd == 0.0 else min(1.0, max(0.0, -sum(a * v for a, v in zip(p0, d, strict=True)) / dd))
    return math.sqrt(sum((a + s * v) ** 2 for a, v in zip(p0, d, strict=True)))


def _at(track: Sequence[tuple[float, float, float, float]], i: int, t: float
        ) -> tuple[float, float, float] | None:
    """The position at `t` on the segment from sample i to i + 1 (linear), None in a gap."""
    ta, xa, ya, za = track[i]
    tb, xb, yb, zb = track[i + 1]
    if tb - ta > TRACK_GAP_S:
        return None
    f = 0.0 if tb == ta else (t - ta) / (tb - ta)
    return (xa + f * (xb - xa), ya + f * (yb - ya), za + f * (zb - za))


def closest_approach(a: Sequence[tuple[float, float, float, float]],
                     b: Sequence[tuple[float, float, float, float]]) -> tuple[float, float] | None:
    """The least 3-D distance between two tracks of (t, x, y, z) while both are airborne, and
    when. Each track is a straight line between its samples (samples more than TRACK_GAP_S
    apart are a gap), so between two consecutive sample times of either track the relative
    position is a straight line too and its minimum is exact. None: never both airborne."""
    if len(a) < 2 or len(b) < 2:
        return None
    lo, hi = max(a[0][0], b[0][0]), min(a[-1][0], b[-1][0])
    times = sorted({s[0] for s in (*a, *b) if lo <= s[0] <= hi})
    best: tuple[float, float] | None = None
    prev: tuple[float, float, float] | None = None  # the relative position at the last time
    ia = ib = 0
    for t in times:
        while ia < len(a) - 2 and a[ia + 1][0] < t:
            ia += 1
        while ib < len(b) - 2 and b[ib + 1][0] < t:
            ib += 1
        pa, pb = _at(a, ia, t), _at(b, ib, t)
        if pa is None or pb is None or min(pa[2], pb[2]) < AIRBORNE_M:
            prev = None
            continue
        rel = (pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2])
        d = math.sqrt(sum(v * v for v in rel)) if prev is None else _closest_on_segment(prev, rel)
        if best is None or d < best[0] - 1e-12:
            best = (d, t)
        prev = rel
    return best


def check_separation(history: Iterable[Event]) -> Check:
    """Over the run, two airborne copters were never closer (3-D) than the run's
    `min_separation_m`: the altitude layers' promise, from the autopilots' positions."""
    events = _ordered(history)
    run = next((e for e in events if e["kind"] == "run"), {})
    limit = float(run.get("min_separation_m", 0.0))
    tracks: dict[str, list[tuple[float, float, float, float]]] = {}
    for e in events:
        if e["kind"] == "position":
            tracks.setdefault(e["uav"], []).append(
                (float(e["t"]), float(e["x"]), float(e["y"]), float(e["z"])))
    if len(tracks) < 2:
        return Check("separation", None, {"reason": "fewer than two copters tracked",
                                          "copters": sorted(tracks), "limit_m": limit})
    pairs: dict[str, float] = {}
    best: tuple[float, float, str, str] | None = None
    for u, v in itertools.combinations(sorted(tracks), 2):
        if len(tracks[u]) < 2 or len(tracks[v]) < 2:
            continue
        c = closest_approach(tracks[u], tracks[v])
        if c is None:
            continue
        pairs[f"{u}|{v}"] = round(c[0], 3)
        if best is None or c[0] < best[0]:
            best = (c[0], c[1], u, v)
    detail: dict[str, Any] = {"limit_m": limit, "copters": sorted(tracks), "pairs": pairs,
                              "samples": sum(len(t) for t in tracks.values())}
    if best is None:
        return Check("separation", None, {**detail, "reason": "no two copters airborne at once"})
    detail.update(min_m=round(best[0], 3), t=round(best[1], 3), pair=[best[2], best[3]])
    return Check("separation", best[0] >= limit, detail)


def check_kill_targets(history: Iterable[Event]) -> Check:
    """After each kill -9: how soon a survivor holding a plan without the dead UAV had its
    autopilot sent a new target, and one at a sensor of the dead UAV's path (in the plan it
    held when killed); informative."""
    fleet = FleetView()
    kills: list[dict[str, Any]] = []
    for e in _ordered(history):
        fleet.apply(e)
        t = float(e["t"])
        if e["kind"] == "uav_down" and e.get("how") == "kill9":
            key = fleet.latest.get(e["uav"])
            path = fleet.plans.get(key[1], {}).get(e["uav"], ()) if key is not None else ()
            kills.append({"uav": e["uav"], "t": t, "orphans": set(path),
                          "first_target_s": None, "orphan_target_s": None, "by": None})
        elif e["kind"] == "autopilot" and e.get("event") == "target":
            held = fleet.latest.get(e["uav"])
            paths = fleet.plans.get(held[1]) if held is not None else None
            for k in kills:
                # a survivor, flying a plan without the dead UAV (reported to the observer)
                if e["uav"] == k["uav"] or e["uav"] not in fleet.uavs or paths is None \
                        or k["uav"] in paths:
                    continue
                if k["first_target_s"] is None:
                    k["first_target_s"] = round(t - k["t"], 4)
                if k["orphan_target_s"] is None and e.get("sensor") in k["orphans"]:
                    k["orphan_target_s"], k["by"] = round(t - k["t"], 4), e["uav"]
    if not kills:
        return Check("kill_to_new_target", None, {"reason": "no kill -9 of a tracked UAV"})
    out = [{"uav": k["uav"], "first_target_s": k["first_target_s"],
            "orphan_target_s": k["orphan_target_s"], "by": k["by"],
            "orphans": sorted(k["orphans"])} for k in kills]
    return Check("kill_to_new_target", all(k["orphan_target_s"] is not None for k in out),
                 {"kills": out})


CHECKERS = (check_agreement, check_coverage, check_nothing_lost, check_convergence,
            check_messages, check_churn, check_revisits)
# Informative, not part of the verdict: a side too short-lived (a split shorter than a
# lease plus a replan) cannot agree before the heal, and the schedule decides that.
MEASURES = (check_partition_sides,)


def flies_copters(history: Iterable[Event]) -> bool:
    """The run flew MAVLink vehicles (its `run` event says so, or autopilots were tracked)."""
    return any(e["kind"] == "position" or (e["kind"] == "run" and e.get("vehicle") == "mavlink")
               for e in history)


def check_all(history: Sequence[Event]) -> list[Check]:
    """Every checker over one history (the verdict's checks; with copters, separation too)."""
    extra = (check_separation,) if flies_copters(history) else ()
    return [c(history) for c in (*CHECKERS, *extra)]


def measure_all(history: Sequence[Event]) -> list[Check]:
    """The informative measures over one history (reported, not part of the verdict)."""
    extra = (check_kill_targets,) if flies_copters(history) else ()
    return [m(history) for m in (*MEASURES, *extra)]
