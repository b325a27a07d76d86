"""`uav-plan plan`, `adapt` and `export` (DESIGN.md 3): files in, a plan or mission files out,
exit 2 on bad input."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path as FilePath
from typing import NoReturn

from planner.adapt import adapt, params_of
from planner.export import FORMATS, MissionParams, geojson, kml, qgc_plan, routes, wpl
from planner.fileio import InputError, plan_json, read_field, read_plan
from planner.model import Plan
from planner.params import FAST, QUALITY, PlannerParams
from planner.record import from_record, to_record
from planner.solve import plan as make_plan
from shared_state.model import MAX_UAVS
from shared_state.plan import ID_RE


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # One line, no usage block: bad input is reported like every other bad input.
        raise InputError(f"uav-plan: {message}")


def _uavs(text: str) -> list[str]:
    text = text.strip()
    if re.fullmatch(r"[+-]?\d+", text):  # a count, never a UAV named "-1"
        k = int(text)
        if not 1 <= k <= MAX_UAVS:
            raise InputError(f"Expected 1 <= k <= {MAX_UAVS} UAVs, got {k}")
        return [f"uav-{i}" for i in range(k)]
    ids = [t.strip() for t in text.split(",") if t.strip()]
    if not ids:
        raise InputError("Expected k >= 1 UAVs, got 0")
    for u in ids:
        if not ID_RE.match(u):
            raise InputError(f"Expected a UAV id matching {ID_RE.pattern}, got {u!r}")
    if len(set(ids)) != len(ids):
        raise InputError("Expected distinct UAV ids, got duplicates")
    if len(ids) > MAX_UAVS:
        raise InputError(f"Expected at most {MAX_UAVS} UAVs, got {len(ids)}")
    return ids


def _point(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise InputError(f"Expected --depot X,Y, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"Expected a finite --depot X,Y, got {text!r}")
    return (x, y)


MAX_STARTS = 64  # independent starts of one plan: more only multiplies the time

# How hard the search works: FAST (no ruin-and-recreate, what the agents use), the defaults, or
# QUALITY (6000 ruin-and-recreate rounds: 10-20 s at N = 1000).
EFFORTS = {"fast": FAST, "default": PlannerParams(), "quality": QUALITY}
_EFFORT_FIELDS = ("neighbours", "kmeans_iterations", "rounds", "max_evaluations", "perturbations")


def _with_effort(params: PlannerParams, effort: str, budget: int | None,
                 starts: int | None = None) -> PlannerParams:
    """`params` with the search effort of a preset, a move budget and a number of starts."""
    chosen = EFFORTS[effort]
    if starts is not None:
        if not 1 <= starts <= MAX_STARTS:
            raise InputError(f"Expected 1 <= --starts <= {MAX_STARTS}, got {starts}")
        params = replace(params, starts=starts)
    params = replace(params, **{f: getattr(chosen, f) for f in _EFFORT_FIELDS})
    if budget is not None:
        if budget < 1:
            raise InputError(f"Expected --budget >= 1, got {budget}")
        params = replace(params, max_evaluations=budget)
    return params


def _search_flags(p: argparse.ArgumentParser, starts: bool) -> None:
    p.add_argument("--effort", choices=sorted(EFFORTS), default="default",
                   help="fast | default | quality (6000 ruin-and-recreate rounds)")
    per = " (per start with --starts)" if starts else ""
    p.add_argument("--budget", type=int, help=f"at most this many candidate moves evaluated{per}")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="uav-plan", description="Plan or adapt closed UAV paths over a sensor field.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("plan", help="a fresh plan (paper 2.1)")
    p.add_argument("--sensors", required=True, help="CSV with id and x,y or lat,lon columns; GeoJSON; KML; TSPLIB .tsp")
    p.add_argument("--uavs", required=True, help="a count K (uav-0..uav-K-1) or comma-separated ids")
    obj = p.add_mutually_exclusive_group()
    obj.add_argument("--exponent", type=float, default=4.0, help="a in C = sum D_k^a (default 4)")
    obj.add_argument("--minmax", action="store_true", help="minimise the longest path")
    p.add_argument("--depot", help="X,Y: every path starts and ends there")
    p.add_argument("--seed", type=int, default=0, help="seeds the initial sensor choice")
    _search_flags(p, starts=True)
    p.add_argument("--starts", type=int,
                   help="independent starts from seeds S, S+1, ..., each with the whole budget; "
                        "the best plan wins (default: auto, up to 4 starts sharing one start's "
                        "rounds on small fields)")
    p.add_argument("--out", help="plan JSON file (default: stdout)")
    p.add_argument("--png", help="draw the plan to this PNG file")
    a = sub.add_parser("adapt", help="adapt a plan to new sensors and UAVs (paper 2.2)")
    a.add_argument("--plan", required=True, help="the previous plan JSON")
    a.add_argument("--sensors", required=True, help="the sensor field now")
    a.add_argument("--uavs", required=True, help="the UAVs now: a count or comma-separated ids")
    _search_flags(a, starts=False)
    a.add_argument("--out", help="plan JSON file (default: stdout)")
    a.add_argument("--png", help="draw before and after to this PNG file")
    e = sub.add_parser("export", help="mission files for autopilots and maps (docs/MISSION.md)")
    e.add_argument("plan", help="the plan JSON")
    e.add_argument("--format", required=True, choices=FORMATS,
                   help="qgc: QGroundControl .plan; wpl: QGC WPL 110 text; geojson; kml")
    e.add_argument("--sensors", required=True, help="the sensor file the plan was made from")
    e.add_argument("--out", required=True,
                   help="the file; qgc and wpl write one per UAV (F-<uav>.plan) without --uav")
    e.add_argument("--uav", help="only this UAV's path")
    e.add_argument("--alt", type=float, default=MissionParams().alt_m,
                   help="flight altitude above home, m (default 30)")
    e.add_argument("--repeat", type=int, default=MissionParams().repeat,
                   help="DO_JUMP repeat count: the loop is flown N+1 times (-1: forever on "
                        "ArduPilot; default 1)")
    e.add_argument("--origin", help="LAT,LON of the frame of a plan in metres (south or west: "
                                    "--origin=-33.86,151.21)")
    return ap


def _summary(verb: str, p: Plan, extra: str = "") -> str:
    n = sum(len(x.sensors) for x in p.paths)
    longest = max(p.lengths, default=0.0)
    return (f"uav-plan {verb}: {len(p.paths)} paths, {n} sensors, longest {longest:.1f}, "
            f"cost {p.cost:.6g}{extra}")


def _write_all(outputs: Sequence[tuple[FilePath, bytes]]) -> None:
    """Write every file or none: a failure takes back what this run wrote."""
    written: list[FilePath] = []
    for path, data in outputs:
        try:
            path.write_bytes(data)
        except OSError as e:
            for done in written:
                done.unlink(missing_ok=True)
            raise InputError(f"Cannot write {str(path)!r}: {e.strerror or e}") from None
        written.append(path)


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"Expected --origin LAT,LON in degrees, got {text!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 < lat < 90.0
            and -180.0 <= lon <= 180.0):
        raise InputError(f"Expected --origin LAT in (-90, 90), LON in [-180, 180], got {text!r}")
    return (lat, lon)


def per_uav_path(out: FilePath, uav: str) -> FilePath:
    """Where one UAV's mission goes when a plan has several: its id before the suffix of --out."""
    return out.with_name(f"{out.stem}-{uav}{out.suffix}")


def _export(args: argparse.Namespace) -> int:
    """`uav-plan export`: the plan's paths as mission files, in degrees; all files or none."""
    record = read_plan(args.plan)
    plan_name, out = FilePath(args.plan).name, FilePath(args.out)
    try:
        mission = MissionParams(alt_m=args.alt, repeat=args.repeat)
    except ValueError as e:
        raise InputError(str(e)) from None
    origin = record.origin
    if args.origin is not None:
        if origin is not None:
            raise InputError(f"Expected --origin only for a plan in metres; {plan_name} has its "
                             f"origin {origin[0]:g},{origin[1]:g}")
        origin = _latlon(args.origin)
    for given in (args.plan, args.sensors):
        if out.resolve() == FilePath(given).resolve():
            raise InputError(f"Expected --out to differ from the input {given!r}")
    field = read_field(args.sensors, origin=origin)
    origin = origin if origin is not None else field.origin
    if origin is None:
        raise InputError(f"Expected --origin LAT,LON: {plan_name} and {FilePath(args.sensors).name} "
                         "are in metres, and mission files need latitude and longitude")
    on_paths = {s for p in record.paths for s in p.sensors}
    missing = sorted(on_paths - set(field.sensors))
    if missing:
        raise InputError(f"Expected every sensor of {plan_name} in {FilePath(args.sensors).name}, "
                         f"missing {len(missing)}: {', '.join(missing[:3])}"
                         f"{', ...' if len(missing) > 3 else ''}")
    notes = list(field.notes)
    unused = len(set(field.sensors) - on_paths)
    if unused:
        notes.append(f"{unused} sensor{'s' if unused > 1 else ''} of "
                     f"{FilePath(args.sensors).name} on no path of {plan_name}: not exported")
    rts = routes(record, field.sensors, origin)
    if args.uav is not None:
        rts = tuple(r for r in rts if r.uav == args.uav)
        if not rts:
            raise InputError(f"Expected --uav to be a UAV of {plan_name} "
                             f"({', '.join(record.uavs()[:4])}{', ...' if len(record.uavs()) > 4 else ''}), "
                             f"got {args.uav!r}")
    outputs: list[tuple[FilePath, bytes]] = []
    if args.format in ("qgc", "wpl"):  # one autopilot mission per UAV
        flying = [r for r in rts if r.sensors]
        idle = [r.uav for r in rts if not r.sensors]
        if not flying:
            raise InputError(f"Expected a path with sensors to fly, {args.uav or 'every path'} "
                             f"of {plan_name} is empty")
        if idle:
            notes.append(f"no mission for {', '.join(idle)}: an empty path")
        several = len(rts) > 1
        for r in flying:
            body = (json.dumps(qgc_plan(r, mission), indent=4, allow_nan=False) + "\n"
                    if args.format == "qgc" else wpl(r, mission))
            outputs.append((per_uav_path(out, r.uav) if several else out, body.encode()))
        where = (f"one file per UAV next to {args.out}: {outputs[0][0].name} .. {outputs[-1][0].name}"
                 if several else args.out)
    elif args.format == "geojson":
        doc = geojson(rts, record.epoch)
        feats = ",\n".join(json.dumps(f, allow_nan=False) for f in doc["features"])
        outputs.append((out, f'{{"type": "FeatureCollection", "features": [\n{feats}\n]}}\n'.encode()))
        where = args.out
    else:
        outputs.append((out, kml(rts, record.epoch, mission.alt_m, plan_name).encode()))
        where = args.out
    _write_all(outputs)
    for note in notes:
        sys.stderr.write(f"uav-plan: note: {note}\n")
    n = sum(len(r.sensors) for r in rts)
    alt = f", altitude {mission.alt_m:g} m" if args.format != "geojson" else ""
    sys.stderr.write(f"uav-plan export: {args.format}, {len(rts)} path{'s' if len(rts) > 1 else ''}, "
                     f"{n} sensors{alt} -> {where}\n")
    return 0


def run(argv: Sequence[str] | None = None) -> int:
    """Parse, compute, then write; raise InputError before anything is written."""
    args = _parser().parse_args(argv)
    if args.command == "export":
        return _export(args)
    outputs: list[tuple[FilePath, bytes]] = []
    if args.command == "plan":
        if not (math.isfinite(args.exponent) and 1.0 <= args.exponent <= 64.0):
            raise InputError(f"Expected --exponent in [1, 64], got {args.exponent}")
        if args.seed < 0:
            raise InputError(f"Expected --seed >= 0, got {args.seed}")
        uavs = _uavs(args.uavs)
        field = read_field(args.sensors)
        sensors, origin = field.sensors, field.origin
        depot = _point(args.depot) if args.depot else None
        params = _with_effort(PlannerParams(exponent=args.exponent, minmax=args.minmax,
                                            depot=depot, seed=args.seed), args.effort, args.budget,
                              args.starts)
        result = make_plan(sensors, uavs, params)
        record = to_record(result, origin=origin)
        line = _summary("plan", result)
        if args.png:
            from planner.draw import render_plan

            outputs.append((FilePath(args.png), render_plan(result, sensors, origin=origin)))
    else:
        old = read_plan(args.plan)
        previous = from_record(old)
        params = _with_effort(params_of(previous), args.effort, args.budget)
        uavs = _uavs(args.uavs)
        field = read_field(args.sensors, origin=old.origin)
        sensors, origin = field.sensors, field.origin
        adapted = adapt(previous, sensors, uavs, params)
        result = adapted.plan
        record = to_record(result, epoch=old.epoch + 1, parent=old.digest,
                           origin=origin if origin is not None else old.origin)
        applied = ",".join(adapted.applied) or "none"
        line = _summary("adapt", result, f", churn {adapted.churn} ({applied})")
        if args.png:
            from planner.draw import distance_text, render_pair

            titles = (f"before: epoch {old.epoch}, {len(previous.paths)} UAVs, longest path "
                      f"{distance_text(max(previous.lengths, default=0.0))}",
                      f"after: epoch {record.epoch}, {len(result.paths)} UAVs, longest path "
                      f"{distance_text(max(result.lengths, default=0.0))}, churn {adapted.churn}")
            outputs.append((FilePath(args.png), render_pair(previous, result, sensors, titles,
                                                            origin=record.origin)))
    text = plan_json(record)
    if args.out:
        outputs.insert(0, (FilePath(args.out), text.encode()))
    _write_all(outputs)
    if not args.out:
        sys.stdout.write(text)
    for note in field.notes:  # after the work, so bad input still reports exactly one line
        sys.stderr.write(f"uav-plan: note: {note}\n")
    sys.stderr.write(line + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `uav-plan` console script."""
    from planner.draw import DrawError

    try:
        return run(argv)
    except (InputError, DrawError, ValueError) as e:
        msg = " ".join(str(e).split())
        sys.stderr.write(f"{msg if msg.startswith('uav-plan') else 'uav-plan: ' + msg}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
