"""The pure part of `uav-ctl`: what the operator sees and sends, decided from what was heard.

No zenoh, no clock, no terminal: a `Seen` (the statuses, liveliness tokens and plan contents
gathered so far, each status with its arrival time) goes in, a table, a verdict, a command or
a list of what is still missing comes out. `agent/ctl/link.py` gathers, `agent/ctl/cli.py`
decides when to stop and prints; the tests drive these functions with hand-made statuses.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from shared_state.checks import MAX_COORD_M
from shared_state.links import OpsCommand, SensorSpec
from shared_state.messages import Status, view_digest
from shared_state.plan import ID_RE, PlanRecord

PlanKey = tuple[int, str]
Point = tuple[float, float]
GONE_STATES = ("leaving", "gone")  # a UAV in one of these is not waited for
SHORT = 8  # hex digits of a digest shown in a table


class CtlError(ValueError):
    """Bad input from the operator: one line on stderr, exit 2, nothing sent."""


@dataclass(slots=True)
class Seen:
    """What the fleet told us: latest status per UAV (with its arrival time), the UAVs whose
    liveliness token is present, and the plan contents we fetched (digest -> plan)."""

    statuses: dict[str, tuple[float, Status]] = field(default_factory=dict)
    tokens: set[str] = field(default_factory=set)
    plans: dict[str, PlanRecord] = field(default_factory=dict)

    def heard(self, t: float, st: Status) -> bool:
        """Keep `st` if it is newer than the status held for its UAV (True: kept).

        One status can arrive through several sessions (one per --connect endpoint), and a
        restarted UAV starts a new incarnation: (incarnation, seq) orders them.
        """
        old = self.statuses.get(st.uav)
        if old is not None and (old[1].incarnation, old[1].seq) >= (st.incarnation, st.seq):
            return False
        self.statuses[st.uav] = (t, st)
        return True

    def named(self) -> set[str]:
        """The UAVs that UAVs with a token hold alive, where we can name them.

        A status carries its sender's live set as a count and a digest (`live_n`, `view`),
        not a list. When the plan it names is fetched and that plan's UAVs are exactly the
        sender's view (their digest is `view`), those are the ids. With TLS a UAV is heard
        only through a session linked to it: one named here without a token of its own is a
        member we are not linked to, not a member that is gone.
        """
        out: set[str] = set()
        for v, (_, st) in self.statuses.items():
            plan = self.plans.get(st.plan[1]) if st.plan is not None else None
            if v in self.tokens and plan is not None:
                uavs = [p.uav for p in plan.paths]
                if view_digest(uavs) == st.view:
                    out.update(uavs)
        return out

    def unnamed(self) -> int:
        """How many UAVs a linked UAV counts live beyond those we know (0: none missing)."""
        known = self.tokens | self.named()
        return max((st.live_n - len(known) for v, (_, st) in self.statuses.items()
                    if v in self.tokens and st.state not in GONE_STATES), default=0)

    def live(self) -> list[str]:
        """The UAVs to wait for: a token present or named alive by one that has one, and not
        announced leaving by their own status."""
        return sorted(u for u in self.tokens | self.named()
                      if u not in self.statuses or self.statuses[u][1].state not in GONE_STATES)

    def since(self, t: float) -> dict[str, Status]:
        """The latest status of each UAV that arrived at or after `t`."""
        return {u: st for u, (ts, st) in self.statuses.items() if ts >= t}

    def wanted_digests(self) -> set[str]:
        """Plan digests named by a status whose contents we have not fetched yet."""
        return {st.plan[1] for _, st in self.statuses.values()
                if st.plan is not None and st.plan[1] not in self.plans}


# --- status: the table and the verdict --------------------------------------------------


@dataclass(frozen=True, slots=True)
class Row:
    """One line of the fleet table."""

    uav: str
    # the status's state; "silent": a token, no status; "lost": a status, no token;
    # "unlinked": named alive by others, neither heard nor a token (give its endpoint)
    state: str
    x: float | None
    y: float | None
    fuel: float | None
    plan: PlanKey | None
    sensors: int | None  # sensors on this UAV's path in its adopted plan (None: unknown)

    def to_map(self) -> dict[str, Any]:
        return {"uav": self.uav, "state": self.state, "x": self.x, "y": self.y,
                "fuel": self.fuel, "epoch": self.plan[0] if self.plan else None,
                "digest": self.plan[1] if self.plan else None, "sensors": self.sensors}


def path_sizes(plan: PlanRecord) -> dict[str, int]:
    """uav -> number of sensors on its path."""
    return {p.uav: len(p.sensors) for p in plan.paths}


def rows(seen: Seen, since: float = -math.inf) -> list[Row]:
    """The table: every UAV with a token or a status heard since `since`, sorted by id."""
    heard = seen.since(since)
    out = []
    for uav in sorted(seen.tokens | set(heard) | seen.named()):
        st = heard.get(uav)
        if st is None:
            state = "silent" if uav in seen.tokens else "unlinked"
            out.append(Row(uav, state, None, None, None, None, None))
            continue
        plan = seen.plans.get(st.plan[1]) if st.plan is not None else None
        n = path_sizes(plan).get(uav, 0) if plan is not None else None
        state = st.state if uav in seen.tokens else "lost"
        out.append(Row(uav, state, st.x, st.y, st.fuel, st.plan, n))
    return out


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def render(table: Sequence[Row]) -> str:
    """The rows as aligned text columns (no trailing newline)."""
    head = ("UAV", "STATE", "X", "Y", "FUEL", "EPOCH", "DIGEST", "SENSORS")
    body = [(r.uav, r.state, _num(r.x, ".0f"), _num(r.y, ".0f"),
             "-" if r.fuel is None else f"{100 * r.fuel:.0f}%",
             "-" if r.plan is None else str(r.plan[0]),
             "-" if r.plan is None else r.plan[1][:SHORT],
             "-" if r.sensors is None else str(r.sensors)) for r in table]
    widths = [max(len(c[i]) for c in (head, *body)) for i in range(len(head))]
    right = {2, 3, 4, 5, 7}  # numbers are right-aligned

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    return "\n".join(line(c) for c in (head, *body))


@dataclass(frozen=True, slots=True)
class Verdict:
    """Whether the live UAVs hold one plan: `agreed` is its key, else None and `line` says why."""

    agreed: PlanKey | None
    line: str
    silent: tuple[str, ...] = ()  # live UAVs that did not report


def verdict(seen: Seen, since: float = -math.inf) -> Verdict:
    """Do all live UAVs report the same plan (statuses heard since `since`)?"""
    live = seen.live()
    heard = seen.since(since)
    silent = tuple(u for u in live if u not in heard)
    if not live:
        return Verdict(None, "no live UAV (no liveliness token)")
    by_key: dict[PlanKey | None, list[str]] = {}
    for u in live:
        if u in heard:
            by_key.setdefault(heard[u].plan, []).append(u)
    missing = seen.unnamed()
    if silent or missing > 0:
        return Verdict(None, _silence(silent, seen.tokens, missing), silent)
    if len(by_key) == 1:
        key = next(iter(by_key))
        if key is None:
            return Verdict(None, f"no plan yet on {', '.join(live)}")
        return Verdict(key, f"{len(live)} UAVs on epoch {key[0]} {key[1][:SHORT]}")
    return Verdict(None, _disagreement(by_key))


def _disagreement(by_key: Mapping[PlanKey | None, Sequence[str]]) -> str:
    parts = [f"{'no plan' if k is None else f'epoch {k[0]} {k[1][:SHORT]}'}: {', '.join(us)}"
             for k, us in sorted(by_key.items(), key=lambda kv: (kv[0] is None, kv[0] or (0, "")))]
    return "UAVs disagree: " + "; ".join(parts)


def _silence(silent: Sequence[str], tokens: Collection[str], missing: int = 0) -> str:
    quiet = [u for u in silent if u in tokens]
    unlinked = [u for u in silent if u not in tokens]
    parts = [f"no status from {', '.join(quiet)}"] if quiet else []
    if unlinked:
        parts.append(f"{', '.join(unlinked)} named live by the fleet but not heard "
                     "(with TLS, --connect every agent)")
    if missing > 0:
        parts.append(f"{missing} more UAV{'s' if missing > 1 else ''} live in the fleet but not "
                     "heard (with TLS, --connect every agent)")
    return "; ".join(parts)


def highest(seen: Seen, uavs: Collection[str] | None = None) -> PlanKey | None:
    """The highest plan key reported (by `uavs` if given): the plan the fleet moves to."""
    keys = [st.plan for u, (_, st) in seen.statuses.items()
            if st.plan is not None and (uavs is None or u in uavs)]
    return max(keys) if keys else None


def status_map(seen: Seen, since: float, fleet: str) -> dict[str, Any]:
    """`uav-ctl status --json`: the table and the verdict."""
    v = verdict(seen, since)
    return {"fleet": fleet, "uavs": [r.to_map() for r in rows(seen, since)],
            "agreed": None if v.agreed is None else {"epoch": v.agreed[0], "digest": v.agreed[1]},
            "verdict": v.line}


def watch_events(before: Seen, after: Seen) -> list[str]:
    """The event lines between two snapshots: UAVs entered or lost, and each new best epoch."""
    out = [f"{u} entered" for u in sorted(after.tokens - before.tokens)]
    out += [f"{u} lost" for u in sorted(before.tokens - after.tokens)]
    old, new = highest(before), highest(after)
    if new is not None and (old is None or new > old):
        holders = sorted(u for u, (_, st) in after.statuses.items() if st.plan == new)
        out.append(f"epoch {new[0]} {new[1][:SHORT]} adopted by {', '.join(holders)}")
    return out


# --- commands: validated before anything is sent -----------------------------------------


def parse_pair(text: str, what: str) -> Point:
    """`A,B` as two finite numbers (CtlError otherwise)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise CtlError(f"expected {what}, got {text!r}")
    try:
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise CtlError(f"expected {what} numbers, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise CtlError(f"expected finite {what}, got {text!r}")
    return a, b


def _check_id(sid: str, what: str = "sensor id") -> str:
    if not ID_RE.match(sid):
        raise CtlError(f"bad {what} {sid!r} (must match {ID_RE.pattern})")
    return sid


def sensor_args(items: Sequence[str], origin: Point | None, latlon: bool) -> dict[str, Point]:
    """`ID X,Y ...` (or `ID LAT,LON ...` with `latlon`, projected around the plan's `origin`)
    -> id -> (x, y) metres in the plan's frame."""
    if not items or len(items) % 2:
        raise CtlError("expected pairs ID X,Y (or ID LAT,LON with --latlon), "
                       f"got {len(items)} argument{'s' if len(items) != 1 else ''}")
    if latlon and origin is None:
        raise CtlError("--latlon needs a plan with a lat/lon origin; the adopted plan is in "
                       "metres (give X,Y)")
    from planner.geodesy import to_enu  # here: the planner package imports numpy and scipy

    out: dict[str, Point] = {}
    for sid, text in zip(items[::2], items[1::2], strict=True):
        _check_id(sid)
        if sid in out:
            raise CtlError(f"sensor {sid!r} given twice")
        if latlon:
            assert origin is not None
            lat, lon = parse_pair(text, "LAT,LON")
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise CtlError(f"expected LAT in [-90, 90] and LON in [-180, 180] for {sid!r}, "
                               f"got {text!r}")
            out[sid] = to_enu(lat, lon, origin)
        else:
            out[sid] = parse_pair(text, "X,Y")
    return out


def check_add(sensors: Mapping[str, Point], plan: PlanRecord) -> tuple[SensorSpec, ...]:
    """The sensors to add, if none is already on a path of `plan` and all are in range."""
    if not sensors:
        raise CtlError("no sensors to add")
    held = plan.assignment()
    for sid, (x, y) in sorted(sensors.items()):
        _check_id(sid)
        if sid in held:
            raise CtlError(f"sensor {sid!r} is already on {held[sid]}'s path (epoch {plan.epoch})")
        if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > MAX_COORD_M:
            raise CtlError(f"sensor {sid!r} at ({x:g}, {y:g}) is out of range "
                           f"(|x|, |y| <= {MAX_COORD_M:g} m)")
    return tuple(SensorSpec(sid, x, y) for sid, (x, y) in sorted(sensors.items()))


def check_remove(ids: Sequence[str], plan: PlanRecord) -> tuple[str, ...]:
    """The sensors to remove, if each is on a path of `plan` and given once."""
    if not ids:
        raise CtlError("no sensors to remove")
    held = plan.assignment()
    seen: set[str] = set()
    for sid in ids:
        _check_id(sid)
        if sid in seen:
            raise CtlError(f"sensor {sid!r} given twice")
        seen.add(sid)
        if sid not in held:
            raise CtlError(f"unknown sensor {sid!r}: on no path of epoch {plan.epoch}")
    return tuple(sorted(seen))


def check_home(uav: str, plan: PlanRecord | None, live: Collection[str]) -> str:
    """The UAV to send home, if it is live or has a path, and is not the last one."""
    _check_id(uav, "UAV id")
    known = set(live) | set(plan.uavs() if plan is not None else ())
    if uav not in known:
        raise CtlError(f"unknown UAV {uav!r} (known: {', '.join(sorted(known)) or 'none'})")
    if set(live) <= {uav}:
        raise CtlError(f"{uav} is the last live UAV: no fleet would be left to replan")
    return uav


def command(op: str, time_ms: int, *, add: Sequence[SensorSpec] = (),
            remove: Sequence[str] = (), home: str | None = None) -> OpsCommand:
    """The OpsCommand of exactly one action (the wire's own checks apply: ValueError)."""
    if add:
        return OpsCommand(op, "add_sensors", sensors=tuple(add), time_ms=time_ms)
    if remove:
        return OpsCommand(op, "remove_sensors", ids=tuple(remove), time_ms=time_ms)
    return OpsCommand(op, "go_home", uav=home, time_ms=time_ms)


def missing(plan: PlanRecord, cmd: OpsCommand) -> list[str]:
    """What `plan` still lacks to reflect `cmd` (empty: it does): added sensors all on some
    path, removed ones on none, the UAV sent home without a path."""
    held = plan.assignment()
    if cmd.action == "add_sensors":
        return [f"{s.id} on no path" for s in cmd.sensors if s.id not in held]
    if cmd.action == "remove_sensors":
        return [f"{sid} still on {held[sid]}'s path" for sid in cmd.ids if sid in held]
    return [f"{cmd.uav} still has a path"] if cmd.uav in plan.uavs() else []


@dataclass(frozen=True, slots=True)
class Progress:
    """Where the fleet stands after a command: `done` is the plan key that reflects it."""

    done: PlanKey | None
    line: str


def progress(seen: Seen, cmd: OpsCommand, since: float) -> Progress:
    """Has every live UAV (the one sent home excluded) reported, since `since`, one plan that
    reflects `cmd`? Else one line saying what is still missing: what the plan they hold
    lacks, first; then who has not reported since the command."""
    live = [u for u in seen.live() if u != cmd.uav]
    if not live:
        return Progress(None, "no live UAV left")
    heard = seen.since(since)
    silent = [u for u in live if u not in heard]
    latest = {u: seen.statuses[u][1] for u in live if u in seen.statuses}
    by_key: dict[PlanKey | None, list[str]] = {}
    for u, st in sorted(latest.items()):
        by_key.setdefault(st.plan, []).append(u)
    if len(by_key) > 1:  # a replan on its way: say what the highest plan still lacks
        best = max(k for k in by_key if k is not None)
        plan = seen.plans.get(best[1])
        lacking = missing(plan, cmd) if plan is not None else []
        tail = f"; epoch {best[0]}: {', '.join(lacking)}" if lacking else ""
        return Progress(None, _disagreement(by_key) + tail)
    key = next(iter(by_key), None)
    if key is None:
        return Progress(None, _silence(silent, seen.tokens) if silent else "no plan yet")
    plan = seen.plans.get(key[1])
    if plan is None:
        return Progress(None, f"epoch {key[0]} {key[1][:SHORT]}: contents not fetched yet")
    lacking = missing(plan, cmd)
    if lacking:
        return Progress(None, f"epoch {key[0]} (held by {plural(len(latest), 'live UAV')}): "
                        + ", ".join(lacking))
    if silent:
        return Progress(None, _silence(silent, seen.tokens) + " since the command")
    return Progress(key, f"epoch {key[0]} {key[1][:SHORT]} adopted by {len(live)} UAVs")


def op_id(prefix: str, token: str) -> str:
    """A fresh op id `ctl-<token>` (never a UAV id: agents drop ops on a key with their id)."""
    return _check_id(f"{prefix}-{token}"[:64], "op id")


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def without(seen: Seen, revoked: set[str], since: float) -> tuple[tuple[int, str] | None, str]:
    """Whether every UAV heard since `since`, the revoked ones aside, holds one plan (fetched)
    that has none of `revoked`: ((epoch, digest), line) when so, else (None, what is missing)."""
    recent = {u: st for u, (t, st) in seen.statuses.items() if t >= since and u not in revoked}
    if not recent:
        return None, "no status since the CRL went out"
    keys = {st.plan for st in recent.values()}
    if len(keys) != 1 or None in keys:
        return None, f"{len(recent)} UAVs on {len(keys)} plans"
    (key,) = keys
    assert key is not None
    plan = seen.plans.get(key[1])
    if plan is None:
        return None, f"plan {key[0]} not fetched yet"
    still = sorted(set(plan.uavs()) & revoked)
    if still:
        return None, f"plan {key[0]} still has {', '.join(still)}"
    return key, f"{len(recent)} UAVs adopted it"
