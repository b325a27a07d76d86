"""uav-sim: run the demo, a scenario file or a seeded random fault schedule; exit 0/1/2 by verdict."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from planner.fileio import read_field
from sim_harness.checkers import check_all, exit_code, measure_all, verdict
from sim_harness.proc import read_jsonl
from sim_harness.run import RunResult, print_progress, run_scenario
from sim_harness.scenario import Fault, Scenario, ScenarioError, load_scenario, random_scenario


def demo_scenario(netns: str = "off") -> Scenario:
    """The embedded default: field124, 16 UAVs, the paper's exceptions one after another."""
    return Scenario(
        name="demo", uavs=16, field="field124", time_scale=40.0, speed_mps=25.0,
        # Recovery ends as soon as one covering plan has held and every sensor was visited;
        # 30 s is only the limit. A dead sensor is reported after two silent visits, up to two
        # laps of its path (~10 s each at this scale), so a fixed 8 s failed on some plans.
        converge_timeout_s=25.0, recovery_s=30.0, netns=netns, faults=(
            Fault(0.5, "leave", "uav-10"),  # exception 1, the paper's figures 4-6
            Fault(4.0, "join", "uav-16"),  # exception 2
            Fault(7.5, "sensors_die", args={"sensors": ["s042"]}),  # exception 3
            Fault(11.0, "sensors_add", args={"count": 4, "prefix": "new"}),  # exception 4
        ))


def with_vehicle(sc: Scenario, vehicle: str | None, sitl: Path | None) -> Scenario:
    """The scenario with --vehicle and --sitl applied (--sitl implies mavlink)."""
    from dataclasses import replace

    if sitl is not None:
        if not (sitl.is_file() and os.access(sitl, os.X_OK)):
            raise ValueError(f"Expected --sitl to name an executable arducopter, got {sitl}")
        if vehicle == "sim":
            raise ValueError("Expected --vehicle mavlink (or none) with --sitl, got sim")
        return replace(sc, vehicle="mavlink", sitl=str(sitl.resolve()))
    return replace(sc, vehicle=vehicle or sc.vehicle, sitl="" if vehicle == "sim" else sc.sitl)


VIEW_DEFAULT = "127.0.0.1:8080"  # uav-ctl view's default: loopback only


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # Bad arguments: one clear line, exit 2 (DESIGN.md 3), never a traceback.
        sys.stderr.write(f"uav-sim: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The uav-sim command line."""
    p = _Parser(prog="uav-sim", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="the embedded default scenario (field124, 16 UAVs)")
    r = sub.add_parser("run", help="run a scenario TOML file")
    r.add_argument("scenario", type=Path)
    r.add_argument("--vehicle", choices=("sim", "mavlink"),
                   help="the scenario's vehicle: sim (simulated kinematics) or mavlink (a fake "
                        "autopilot per UAV over MAVLink/UDP, or SITL with --sitl)")
    r.add_argument("--sitl", type=Path, metavar="PATH",
                   help="an arducopter SITL binary: one instance per UAV, each in its own "
                        "network namespace (root); implies --vehicle mavlink")
    x = sub.add_parser("random", help="a seeded random fault schedule (soak runs)")
    x.add_argument("--seed", type=int, required=True)
    x.add_argument("--faults", type=int, default=4)
    x.add_argument("--uavs", type=int, default=5)
    x.add_argument("--sensors", type=int, default=40)
    c = sub.add_parser("check", help="run the checkers again over a run's history.jsonl")
    c.add_argument("history", type=Path)
    for q in (d, r, x):
        q.add_argument("--out", type=Path, help="results directory (default results/<name>-<time>)")
        q.add_argument("--netns", choices=("auto", "on", "off"),
                       help="partitions by network namespaces (root) or in-agent filters")
        q.add_argument("--insecure", action="store_true",
                       help="every session plain tcp/ (each process --insecure); by default a "
                            "throwaway fleet CA in the results folder and mutual TLS everywhere")
        q.add_argument("--tls", action="store_true",
                       help="the default now (accepted for one release; refused with --insecure)")
        q.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
        q.add_argument("--quiet", action="store_true", help="no live progress")
        q.add_argument("--view", nargs="?", const=VIEW_DEFAULT, metavar="HOST:PORT",
                       help=f"serve the live map of the run's fleet (uav-ctl view) here "
                            f"(default {VIEW_DEFAULT})")
    return p


def report(res: RunResult) -> None:
    """The summary on stdout: one line per check, then the verdict and where results are."""
    for c in res.checks:
        mark = {True: "ok     ", False: "FAILED ", None: "unknown"}[c.valid]
        brief = {k: v for k, v in c.detail.items()
                 if k in ("p50_s", "p90_s", "max_s", "initial_s", "produced", "delivered",
                          "held", "lost", "mean", "total", "plans", "errors", "never_converged",
                          "p50_mean_interval_s", "unvisited", "reason", "min_m", "pair",
                          "limit_m")}
        print(f"  {mark} {c.name:20} {brief}")
    for c in res.checks:
        if c.name == "convergence":
            for kind, target, lat in c.detail.get("by_change", []):
                print(f"           {kind:11} {target:10} -> one covering plan in {lat:.3f} s")
    for m in res.measures:
        if m.valid is not None:
            print(f"  (measure) {m.name:18} {m.valid} "
                  f"{m.detail.get('partitions', m.detail.get('kills'))}")
    verdict = {True: "VALID", False: "INVALID", None: "UNKNOWN"}[res.valid]
    print(f"{verdict}: results in {res.out}")


def recheck(path: Path) -> int:
    """Judge an existing history again (the checkers are pure: same history, same verdict)."""
    if not path.is_file():
        sys.stderr.write(f"uav-sim: error: Expected a history.jsonl file, got {path}\n")
        return 2
    history = read_jsonl(path)
    checks = check_all(history)
    report(RunResult(path.parent, checks, verdict(checks), measures=measure_all(history)))
    return exit_code(verdict(checks))


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, build the scenario, run it, print the summary; exit 0 valid, 1 invalid, 2 unknown."""
    a = build_parser().parse_args(argv)
    if a.cmd == "check":
        return recheck(a.history)
    try:
        if a.cmd == "demo":
            sc = demo_scenario(a.netns or "off")
        elif a.cmd == "run":
            sc = load_scenario(a.scenario)
        else:
            sc = random_scenario(a.seed, a.faults, a.uavs, a.sensors)
        if a.cmd == "run" and (a.vehicle is not None or a.sitl is not None):
            sc = with_vehicle(sc, a.vehicle, a.sitl)
        # a bad field file: one line now, not mid-run; the reader's notes come after the run,
        # so that bad input is still exactly one line (as uav-plan does)
        notes = read_field(sc.field_path()).notes
        if a.view is not None:
            from agent.ctl.view import parse_http

            parse_http(a.view, "--view")  # CtlError is a ValueError: one line, exit 2
    except (OSError, ScenarioError, ValueError) as e:
        sys.stderr.write(f"uav-sim: error: {e}\n")
        return 2
    if a.tls and a.insecure:
        sys.stderr.write("uav-sim: error: --tls and --insecure: TLS is the default, give "
                         "--insecure alone to run without it\n")
        return 2
    if a.netns is not None and a.cmd != "demo":
        from dataclasses import replace
        sc = replace(sc, netns=a.netns)
    out = a.out or Path("results") / sc.name
    if a.out is None and (out / "truth.jsonl").exists():
        shutil.rmtree(out)  # our own previous run of the same name (README: results/demo/)
    # SIGTERM unwinds like Ctrl-C, so every child is reaped and every namespace deleted.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    t0 = time.monotonic()
    if a.insecure:
        from agent.insecure import warning

        sys.stderr.write(f"uav-sim: WARNING: {warning()}\n")
    try:
        res = run_scenario(sc, out, None if a.quiet else print_progress, draw=not a.no_figures,
                           view=a.view, tls=not a.insecure)
    except (PermissionError, FileExistsError, TimeoutError) as e:
        # TimeoutError: a child never said ready (an autopilot or SITL that did not answer)
        sys.stderr.write(f"uav-sim: error: {e}\n")
        return 2
    for note in notes:
        sys.stderr.write(f"uav-sim: note: {note}\n")
    print(f"{sc.name}: {len(sc.faults)} faults, {time.monotonic() - t0:.1f} s")
    report(res)
    return exit_code(res.valid)


if __name__ == "__main__":
    raise SystemExit(main())
