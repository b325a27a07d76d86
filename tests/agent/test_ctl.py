"""`uav-ctl`: the pure parts (table, checks, commands, "does this plan reflect it") without
zenoh, then the command line against one shared fleet of real agents on loopback."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from agent.ctl import core
from agent.ctl.cli import build_parser, checked
from agent.ctl.core import CtlError, Seen
from agent.insecure import TOOL_RISK, warning
from planner.fileio import plan_json, read_plan, read_sensors
from planner.geodesy import from_enu
from shared_state.links import SensorSpec
from shared_state.messages import Status, view_digest
from shared_state.plan import PathRecord, PlanRecord
from sim_harness.fleet import Fleet
from sim_harness.spawn import free_port
from tests.conftest import FIELD124, wait_until

HEX_A, HEX_B = "a" * 32, "b" * 32
WARNING = f"uav-ctl: WARNING: {warning(TOOL_RISK)}\n"  # the first line of every --insecure run
CTL_TIMEOUT_S = 60.0  # hard limit of every uav-ctl process a test runs


def status(uav: str, plan: tuple[int, str] | None = (1, HEX_A), seq: int = 1,
           state: str = "active", incarnation: int = 7, live: Sequence[str] = ()) -> Status:
    ids = set(live) | {uav}
    return Status(uav, incarnation, seq, 1000, 10.0, 20.0, 0.5, state, plan, HEX_B,
                  live_n=len(ids), view=view_digest(ids))


def plan_of(paths: dict[str, Sequence[str]], epoch: int = 1,
            origin: tuple[float, float] | None = None) -> PlanRecord:
    return PlanRecord(epoch, 4.0, tuple(PathRecord(u, tuple(s), 1.0) for u, s in sorted(paths.items())),
                      1.0, origin=origin)


def seen_of(statuses: dict[str, Status], tokens: Sequence[str] | None = None,
            plans: Sequence[PlanRecord] = (), t: float = 10.0) -> Seen:
    return Seen({u: (t, st) for u, st in statuses.items()},
                set(statuses if tokens is None else tokens), {p.digest: p for p in plans})


# --- pure: what was heard --------------------------------------------------------------------


def test_a_status_heard_twice_or_older_is_not_kept() -> None:
    s = Seen()
    assert s.heard(1.0, status("uav-0", seq=5))
    assert not s.heard(2.0, status("uav-0", seq=5))  # the same one through another session
    assert not s.heard(3.0, status("uav-0", seq=4))
    assert s.statuses["uav-0"][0] == 1.0
    assert s.heard(4.0, status("uav-0", seq=1, incarnation=8))  # a restart starts over
    assert s.since(3.5) == {"uav-0": status("uav-0", seq=1, incarnation=8)}


def test_live_is_tokens_minus_announced_departures() -> None:
    s = seen_of({"uav-0": status("uav-0"), "uav-1": status("uav-1", state="leaving")},
                tokens=["uav-0", "uav-1", "uav-2"])
    assert s.live() == ["uav-0", "uav-2"]


def test_the_table_shows_every_uav_and_its_path_size() -> None:
    p = plan_of({"uav-0": ["a", "b"], "uav-1": ["c"]})
    s = seen_of({"uav-0": status("uav-0", (1, p.digest)), "uav-1": status("uav-1", (1, p.digest)),
                 "uav-3": status("uav-3", None)}, tokens=["uav-0", "uav-1", "uav-2"], plans=[p])
    table = core.rows(s)
    assert [(r.uav, r.state, r.sensors) for r in table] == [
        ("uav-0", "active", 2), ("uav-1", "active", 1), ("uav-2", "silent", None),
        ("uav-3", "lost", None)]
    lines = core.render(table).splitlines()
    assert lines[0].split() == ["UAV", "STATE", "X", "Y", "FUEL", "EPOCH", "DIGEST", "SENSORS"]
    assert lines[1].split() == ["uav-0", "active", "10", "20", "50%", "1", p.digest[:8], "2"]
    assert lines[3].split() == ["uav-2", "silent", "-", "-", "-", "-", "-", "-"]
    assert len({len(line) for line in lines[:3]}) == 1  # aligned columns


def test_verdict_agreement_disagreement_and_silence() -> None:
    one = seen_of({u: status(u) for u in ("uav-0", "uav-1")})
    assert core.verdict(one).agreed == (1, HEX_A)
    split = seen_of({"uav-0": status("uav-0"), "uav-1": status("uav-1", (2, HEX_B))})
    v = core.verdict(split)
    assert v.agreed is None
    assert v.line == f"UAVs disagree: epoch 1 {HEX_A[:8]}: uav-0; epoch 2 {HEX_B[:8]}: uav-1"
    silent = seen_of({"uav-0": status("uav-0")}, tokens=["uav-0", "uav-1"])
    assert core.verdict(silent).silent == ("uav-1",)
    assert core.verdict(one, since=11.0).agreed is None  # nothing heard since then
    assert core.verdict(seen_of({"uav-0": status("uav-0", None)})).line == "no plan yet on uav-0"
    assert core.status_map(one, 0.0, "demo")["agreed"] == {"epoch": 1, "digest": HEX_A}


def test_a_uav_named_live_but_not_linked_is_waited_for() -> None:
    # with TLS only a linked UAV is heard: uav-0 holds uav-1 live (its view, and the plan it
    # flies covers exactly that view), and we cannot hear uav-1
    p = plan_of({"uav-0": ["a"], "uav-1": ["b"]})
    s = seen_of({"uav-0": status("uav-0", (1, p.digest), live=["uav-0", "uav-1"])}, plans=[p])
    assert s.live() == ["uav-0", "uav-1"]
    assert [(r.uav, r.state) for r in core.rows(s)] == [("uav-0", "active"), ("uav-1", "unlinked")]
    v = core.verdict(s)
    assert v.agreed is None and v.silent == ("uav-1",)
    assert v.line == "uav-1 named live by the fleet but not heard (with TLS, --connect every agent)"


def test_a_uav_counted_live_but_not_nameable_is_still_missing() -> None:
    # the plan uav-0 names is not fetched (or is for another view): only the count says two
    s = seen_of({"uav-0": status("uav-0", live=["uav-0", "uav-1"])})
    assert s.live() == ["uav-0"] and s.unnamed() == 1
    v = core.verdict(s)
    assert v.agreed is None
    assert v.line == "1 more UAV live in the fleet but not heard (with TLS, --connect every agent)"
    p = plan_of({"uav-0": ["a"]})  # a plan for a smaller view does not name uav-1
    stale = seen_of({"uav-0": status("uav-0", (1, p.digest), live=["uav-0", "uav-1"])}, plans=[p])
    assert stale.named() == set() and stale.unnamed() == 1


def test_status_listens_two_periods_of_a_large_fleet() -> None:
    from agent.ctl.cli import listen_s

    small = seen_of({"uav-0": status("uav-0", live=[f"uav-{i}" for i in range(16)])})
    assert listen_s(2.0, small) == 2.0  # 2 Hz each: two beats fit in the default wait
    big = seen_of({"uav-0": status("uav-0", live=[f"uav-{i}" for i in range(64)])})
    assert listen_s(2.0, big) == 4.5  # every 2 s at 64 UAVs: two periods and a margin
    assert listen_s(10.0, big) == 10.0
    liar = Status("uav-9", 1, 1, 1000, 0.0, 0.0, 1.0, "active", None, HEX_B, live_n=10_000,
                  view=HEX_A)
    one_liar = seen_of({"uav-0": status("uav-0", live=["uav-1"]),
                        "uav-1": status("uav-1", live=["uav-0"]), "uav-9": liar})
    assert listen_s(2.0, one_liar) == 2.0  # the median size, 2: not 625 s for one claim


def test_watch_events_name_entries_losses_and_new_epochs() -> None:
    before = seen_of({"uav-0": status("uav-0"), "uav-1": status("uav-1")})
    after = seen_of({"uav-0": status("uav-0", (2, HEX_B)), "uav-2": status("uav-2", (2, HEX_B))},
                    tokens=["uav-0", "uav-2"])
    assert core.watch_events(before, after) == [
        "uav-2 entered", "uav-1 lost", f"epoch 2 {HEX_B[:8]} adopted by uav-0, uav-2"]
    assert core.watch_events(after, after) == []


# --- pure: commands, checked before anything is sent ---------------------------------------------


def test_sensor_pairs_parse_and_bad_ones_are_one_clear_error() -> None:
    assert core.sensor_args(["n1", "5,6", "n2", "-1e3,0"], None, False) == {
        "n1": (5.0, 6.0), "n2": (-1000.0, 0.0)}
    for items, msg in ((["n1"], "pairs"), (["n1", "5"], "X,Y"), (["n1", "a,b"], "numbers"),
                       (["n1", "nan,1"], "finite"), (["n1", "1,2", "n1", "3,4"], "twice"),
                       (["bad/id", "1,2"], "bad sensor id")):
        with pytest.raises(CtlError, match=msg):
            core.sensor_args(items, None, False)


def test_latlon_pairs_are_projected_with_the_plans_origin() -> None:
    origin = (37.7, -121.8)
    lat, lon = from_enu(120.0, -80.0, origin)
    (x, y), = core.sensor_args(["n1", f"{lat!r},{lon!r}"], origin, True).values()
    assert (x, y) == pytest.approx((120.0, -80.0), abs=1e-6)
    with pytest.raises(CtlError, match="origin"):
        core.sensor_args(["n1", "37.7,-121.8"], None, True)
    with pytest.raises(CtlError, match="LAT in"):
        core.sensor_args(["n1", "91,0"], origin, True)


def test_add_remove_home_are_checked_against_the_adopted_plan() -> None:
    p = plan_of({"uav-0": ["a", "b"], "uav-1": ["c"]}, epoch=3)
    assert core.check_add({"n2": (1.0, 2.0), "n1": (0.0, 0.0)}, p) == (
        SensorSpec("n1", 0.0, 0.0), SensorSpec("n2", 1.0, 2.0))
    with pytest.raises(CtlError, match="already on uav-0's path"):
        core.check_add({"a": (0.0, 0.0)}, p)
    with pytest.raises(CtlError, match="out of range"):
        core.check_add({"n1": (2e8, 0.0)}, p)
    assert core.check_remove(["c", "a"], p) == ("a", "c")
    with pytest.raises(CtlError, match="unknown sensor 'z': on no path of epoch 3"):
        core.check_remove(["a", "z"], p)
    with pytest.raises(CtlError, match="twice"):
        core.check_remove(["a", "a"], p)
    assert core.check_home("uav-1", p, ["uav-0", "uav-1"]) == "uav-1"
    with pytest.raises(CtlError, match="unknown UAV 'uav-9'"):
        core.check_home("uav-9", p, ["uav-0", "uav-1"])
    with pytest.raises(CtlError, match="last live UAV"):
        core.check_home("uav-0", p, ["uav-0"])


def test_missing_says_what_a_plan_lacks_for_each_command() -> None:
    p = plan_of({"uav-0": ["a", "n1"], "uav-1": ["c"]})
    add = core.command("ctl-1", 5, add=[SensorSpec("n1", 0, 0), SensorSpec("n2", 0, 0)])
    assert core.missing(p, add) == ["n2 on no path"]
    assert core.missing(p, core.command("ctl-2", 5, remove=["a", "b"])) == ["a still on uav-0's path"]
    assert core.missing(p, core.command("ctl-3", 5, home="uav-1")) == ["uav-1 still has a path"]
    assert core.missing(p, core.command("ctl-4", 5, home="uav-2")) == []


def test_progress_waits_for_every_live_uav_on_a_reflecting_plan() -> None:
    old = plan_of({"uav-0": ["a"], "uav-1": ["c"]}, epoch=1)
    new = plan_of({"uav-0": ["a", "n1"], "uav-1": ["c"]}, epoch=2)
    cmd = core.command("ctl-1", 5, add=[SensorSpec("n1", 0, 0)])
    on = {u: status(u, new.key) for u in ("uav-0", "uav-1")}
    assert core.progress(seen_of(on, plans=[old, new]), cmd, 5.0).done == new.key
    assert "no status from" in core.progress(seen_of(on, plans=[new]), cmd, 11.0).line
    assert "not fetched" in core.progress(seen_of(on, plans=[old]), cmd, 5.0).line
    mixed = {"uav-0": status("uav-0", new.key), "uav-1": status("uav-1", old.key)}
    assert "disagree" in core.progress(seen_of(mixed, plans=[old, new]), cmd, 5.0).line
    newer = plan_of({"uav-0": ["a"], "uav-1": ["c"]}, epoch=3)  # a refinement, without n1
    both = {"uav-0": status("uav-0", newer.key), "uav-1": status("uav-1", old.key)}
    assert core.progress(seen_of(both, plans=[old, newer]), cmd, 5.0).line.endswith(
        "; epoch 3: n1 on no path")
    stale = {u: status(u, old.key) for u in ("uav-0", "uav-1")}
    assert core.progress(seen_of(stale, plans=[old]), cmd, 5.0).line.endswith("n1 on no path")
    # the UAV sent home is not waited for, whether its token is still there or not
    home = core.command("ctl-2", 5, home="uav-1")
    gone = plan_of({"uav-0": ["a", "c"]}, epoch=2)
    left = {"uav-0": status("uav-0", gone.key), "uav-1": status("uav-1", old.key)}
    assert core.progress(seen_of(left, plans=[gone]), home, 5.0).done == gone.key


# --- flags: one line, exit 2, nothing opened ----------------------------------------------


NO_CREDENTIALS = ["--fleet", "demo", "--connect", "tcp/127.0.0.1:7447"]
BASE = [*NO_CREDENTIALS, "--insecure"]


@pytest.mark.parametrize(("argv", "msg"), [
    (["status"], "--fleet"),
    (["status", *BASE, "--wait", "0"], "--wait"),
    (["frobnicate", *BASE], "invalid choice"),
    (["sensors", "add", "n1", *BASE], "pairs"),
    (["sensors", "add", "n1", "x,1", *BASE], "numbers"),
    (["sensors", "add", "n1", "1,2", "--file", "f.csv", *BASE], "not both"),
    (["status", "--fleet", "a/b", "--connect", "tcp/127.0.0.1:1"], "bad --fleet"),
    (["status", "--fleet", "demo", "--connect", "127.0.0.1:1", "--insecure"], "endpoint"),
    (["status", *NO_CREDENTIALS, "--tls-ca", "ca.pem"], "go together"),
    (["status", *NO_CREDENTIALS, "--tls-peers", "uav-0"], "--tls-peers needs"),
    (["status", *NO_CREDENTIALS], "no credentials: make a fleet's with 'uav-pki DIR"),
    (["home", "uav-1", *BASE, "--pki", "pki"], "--insecure with --pki or --tls-*"),
    (["status", *BASE, "--tls-ca", "ca.pem"], "not both"),
])
def test_bad_flags_exit_2_with_one_line(argv: list[str], msg: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from agent.ctl.cli import run

    try:
        code, _ = run(argv, sys.stdout)
    except SystemExit as e:
        code = int(e.code or 0)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("uav-ctl: error:") and msg in err


def test_tls_flags_need_tls_endpoints_and_no_peer_list(tmp_path: Path) -> None:
    for name in ("ca", "cert", "key"):
        (tmp_path / f"{name}.pem").write_text("x")
    tls = ["--tls-ca", str(tmp_path / "ca.pem"), "--tls-cert", str(tmp_path / "cert.pem"),
           "--tls-key", str(tmp_path / "key.pem")]
    p = build_parser()
    with pytest.raises(CtlError, match="tls/ endpoints"):
        checked(p.parse_args(["status", *NO_CREDENTIALS, *tls]))
    with pytest.raises(CtlError, match="tls/ endpoints"):
        checked(p.parse_args(["status", *NO_CREDENTIALS, *tls, "--tls-peers", "uav-{0..3}"]))
    spec = checked(p.parse_args(["status", "--fleet", "demo", "--connect", "tls/127.0.0.1:1",
                                 *tls, "--tls-peers", "uav-{0..3}"]))
    assert spec is not None and spec.peers == ("uav-0", "uav-1", "uav-2", "uav-3")
    # admission is by certificate: no list of UAV ids is needed
    spec = checked(p.parse_args(["status", "--fleet", "demo", "--connect", "tls/127.0.0.1:1",
                                 *tls]))
    assert spec is not None and spec.peers == ()


def test_the_console_script_is_agent_ctl_main() -> None:
    import tomllib

    from agent.ctl import main
    from tests.conftest import REPO

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["uav-ctl"] == "agent.ctl:main" and callable(main)


# --- real agents ------------------------------------------------------------------------


def ctl(*argv: str, timeout_s: float = CTL_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """Run `uav-ctl` (the module of the console script) with a hard timeout; always reaped."""
    return subprocess.run([sys.executable, "-m", "agent.ctl", *argv], capture_output=True,
                          text=True, timeout=timeout_s, check=False)


@pytest.fixture(scope="module")
def fleet4(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    """Four agents on field124 that agree on a first plan; shared by the tests below (in file
    order: the last one sends a UAV home)."""
    f = Fleet(tmp_path_factory.mktemp("ctl-fleet"), FIELD124, timeout_s=200.0, insecure=True)
    try:
        f.start(4)
        wait_until(lambda: ctl("status", *on(f)).returncode == 0, 60.0,
                   "uav-ctl status: four agents on one plan", poll_s=0.1)
        yield f
    finally:
        f.close()


def stacks(pid: int) -> str:
    """The Python stacks of process `pid` (py-spy dump), or why there are none."""
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    try:
        r = subprocess.run([spy, "dump", "--pid", str(pid)], capture_output=True, text=True,
                           timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"(no stacks: {e})"
    return r.stdout + r.stderr


def on(f: Fleet, n: int = 2) -> list[str]:
    """--fleet and --connect flags for the first `n` agents (without TLS one is enough), and
    --insecure for a fleet without TLS."""
    return ["--fleet", f.name, *[a for ep in f.endpoints()[:n] for a in ("--connect", ep)],
            *(["--insecure"] if f.tls is None else [])]


def after_warning(r: subprocess.CompletedProcess[str]) -> str:
    """stderr of an --insecure run after its warning line (which must come first)."""
    assert r.stderr.startswith(WARNING), r.stderr
    return r.stderr.removeprefix(WARNING)


def one_line_json(r: subprocess.CompletedProcess[str]) -> dict[str, object]:
    assert r.returncode == 0, r.stderr
    out: dict[str, object] = json.loads(r.stdout)
    return out


def ops_lines(f: Fleet) -> int:
    """Operator commands the agents applied or refused, by their histories."""
    return sum(1 for a in f.agents.values() for line in a.history_lines()
               if line.get("kind") in ("ops", "ops_refused"))


def adopted(f: Fleet, uav: str, digest: object) -> bool:
    return any(line.get("kind") == "adopt" and line.get("digest") == digest
               for line in f.agents[uav].history_lines())


@pytest.mark.integration
def test_status_json_lists_four_uavs_on_one_epoch(fleet4: Fleet) -> None:
    r = ctl("status", "--json", *on(fleet4))
    doc = one_line_json(r)
    uavs = doc["uavs"]
    assert isinstance(uavs, list)
    assert [u["uav"] for u in uavs] == ["uav-0", "uav-1", "uav-2", "uav-3"]
    assert len({(u["epoch"], u["digest"]) for u in uavs}) == 1
    assert sum(u["sensors"] for u in uavs) == 124
    assert doc["agreed"] == {"epoch": uavs[0]["epoch"], "digest": uavs[0]["digest"]}


@pytest.mark.integration
def test_plan_out_is_the_plan_json_contract_and_exports(fleet4: Fleet, tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    r = ctl("plan", "--out", str(out), *on(fleet4))
    assert r.returncode == 0, r.stderr
    record = read_plan(out)
    assert out.read_text() == plan_json(record)  # the bytes uav-plan writes for this record
    assert sorted(s for p in record.paths for s in p.sensors) == sorted(read_sensors(FIELD124)[0])
    mission = tmp_path / "m.plan"
    e = subprocess.run([sys.executable, "-m", "planner.cli", "export", str(out), "--format", "qgc",
                        "--sensors", str(FIELD124), "--origin", "37.7,-121.8", "--out",
                        str(mission)], capture_output=True, text=True, timeout=60, check=False)
    assert e.returncode == 0, e.stderr
    files = sorted(tmp_path.glob("m-*.plan"))
    assert [f.name for f in files] == [f"m-uav-{i}.plan" for i in range(4)]
    assert json.loads(files[0].read_text())["fileType"] == "Plan"
    stdout = ctl("plan", *on(fleet4, 1))
    assert stdout.returncode == 0 and read_plan_text(stdout.stdout).epoch >= record.epoch


def read_plan_text(text: str) -> PlanRecord:
    from shared_state.plan import plan_from_map

    return plan_from_map(json.loads(text))


@pytest.mark.integration
def test_sensors_add_then_remove_return_the_epoch_that_reflects_them(fleet4: Fleet) -> None:
    added = one_line_json(ctl("sensors", "add", "n1", "5000,5000", "--json", *on(fleet4)))
    assert added["action"] == "add_sensors"
    wait_until(lambda: all(adopted(fleet4, u, added["digest"]) for u in fleet4.live()), 10.0,
               "every agent's history: adopted the plan uav-ctl returned")
    st = one_line_json(ctl("status", "--json", *on(fleet4)))
    assert all(u["epoch"] >= added["epoch"] for u in st["uavs"])  # type: ignore[attr-defined]
    plan = read_plan_text(ctl("plan", *on(fleet4, 1)).stdout)
    assert plan.epoch >= added["epoch"]  # type: ignore[operator]
    assert "n1" in plan.assignment()
    applied = ops_lines(fleet4)
    again = ctl("sensors", "add", "n1", "5000,5000", *on(fleet4))
    assert again.returncode == 2 and "already on" in again.stderr
    assert ops_lines(fleet4) == applied  # refused before sending: no agent saw a command
    removed = one_line_json(ctl("sensors", "remove", "n1", "--json", *on(fleet4)))
    assert removed["epoch"] > added["epoch"]  # type: ignore[operator]
    assert "n1" not in read_plan_text(ctl("plan", *on(fleet4, 1)).stdout).assignment()
    unknown = ctl("sensors", "remove", "n1", *on(fleet4))
    assert unknown.returncode == 2 and "unknown sensor 'n1'" in unknown.stderr


@pytest.mark.integration
def test_sensors_from_a_file_latlon_refused_and_a_timeout_says_what_is_missing(
        fleet4: Fleet, tmp_path: Path) -> None:
    extra = tmp_path / "extra.csv"
    extra.write_text("id,x,y\nf1,100,200\nf2,9000,300\n")
    added = one_line_json(ctl("sensors", "add", "--file", str(extra), "--json", *on(fleet4)))
    assert {"f1", "f2"} <= set(read_plan_text(ctl("plan", *on(fleet4, 1)).stdout).assignment())
    assert added["action"] == "add_sensors"
    # field124 is in metres: its plans have no origin to project degrees with
    latlon = ctl("sensors", "add", "g1", "37.7,-121.8", "--latlon", *on(fleet4))
    assert latlon.returncode == 2 and after_warning(latlon).count("\n") == 1
    assert "origin" in latlon.stderr
    # too short a wait: exit 1, one line naming what the fleet's plan still lacks
    late = ctl("sensors", "remove", "f1", "f2", "--timeout", "0.001", *on(fleet4))
    assert late.returncode == 1, late.stderr
    assert after_warning(late).count("\n") == 1 and "timed out" in late.stderr
    # what the plan(s) held lack; or, caught mid-replan, which UAVs hold which epoch
    assert "f1 still on" in late.stderr or "UAVs disagree" in late.stderr, late.stderr
    # the command was sent all the same: the fleet carries it out
    wait_until(lambda: not {"f1", "f2"} & set(
        read_plan_text(ctl("plan", *on(fleet4, 1)).stdout).assignment()), 20.0,
        "the fleet's plan without f1 and f2", poll_s=0.2)


@pytest.mark.integration
def test_watch_for_prints_the_table_in_line_mode(fleet4: Fleet) -> None:
    r = ctl("watch", "--for", "1.5", *on(fleet4))
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].split()[:2] == ["UAV", "STATE"]
    assert "\x1b[" not in r.stdout  # not a tty: no ANSI redraw


@pytest.mark.integration
def test_watch_exits_0_on_ctrl_c(fleet4: Fleet) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "agent.ctl", "watch", *on(fleet4)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # the table's header: it is watching
        assert first.split()[:2] == ["UAV", "STATE"]
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            pytest.fail(f"uav-ctl watch still running 10 s after SIGINT:\n{stacks(proc.pid)}")
        assert proc.returncode == 0
        assert proc.stderr is not None and proc.stderr.read() == WARNING
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10.0)
        for pipe in (proc.stdout, proc.stderr):
            if pipe is not None:
                pipe.close()


@pytest.mark.integration
def test_home_sends_one_uav_home_and_the_plan_drops_it(fleet4: Fleet) -> None:
    bad = ctl("home", "uav-9", *on(fleet4))
    assert bad.returncode == 2 and after_warning(bad).count("\n") == 1
    assert "unknown UAV" in bad.stderr
    r = ctl("home", "uav-3", "--json", *on(fleet4))
    doc = one_line_json(r)
    wait_until(lambda: not fleet4.agents["uav-3"].alive(), 10.0, "uav-3's process exits")
    plan = read_plan_text(ctl("plan", *on(fleet4, 1)).stdout)
    assert plan.uavs() == ("uav-0", "uav-1", "uav-2") and plan.epoch >= doc["epoch"]  # type: ignore[operator]
    st = one_line_json(ctl("status", "--json", *on(fleet4)))
    assert [u["uav"] for u in st["uavs"]] == ["uav-0", "uav-1", "uav-2"]  # type: ignore[attr-defined]


@pytest.mark.integration
def test_an_unreachable_fleet_exits_2_with_one_line(fleet4: Fleet) -> None:
    port = free_port()
    r = ctl("status", "--fleet", "nobody", "--connect", f"tcp/127.0.0.1:{port}", "--insecure")
    assert r.returncode == 2
    assert r.stderr == f"{WARNING}uav-ctl: error: no agent reachable at tcp/127.0.0.1:{port}\n"
    # an agent listens there, but of another fleet: nobody answers
    other = ctl("status", "--fleet", "nobody", "--connect", fleet4.endpoints()[0], "--wait", "0.5",
                "--insecure")
    assert other.returncode == 2
    assert other.stderr == (f"{WARNING}uav-ctl: error: no agent of fleet 'nobody' answered "
                            "within 0.5 s\n")


# --- TLS: the operator's certificate, one session per agent ----------------------------------


@pytest.fixture(scope="module")
def tls_fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    from agent.pki import make_fleet

    pki = tmp_path_factory.mktemp("ctl-pki")
    make_fleet(pki, ["uav-0", "uav-1", "uav-2", "operator"])
    f = Fleet(tmp_path_factory.mktemp("ctl-tls-fleet"), FIELD124, timeout_s=200.0, tls=pki,
              tls_peers="uav-{0..15}")
    try:
        f.start(3)
        yield f
    finally:
        f.close()


def tls_flags(f: Fleet, cn: str = "operator", n: int = 3) -> list[str]:
    assert f.tls is not None
    return [*on(f, n), "--tls-ca", str(f.tls / "ca.pem"), "--tls-cert", str(f.tls / f"{cn}.pem"),
            "--tls-key", str(f.tls / f"{cn}.key"), "--tls-peers", f.tls_peers]


@pytest.mark.integration
def test_tls_status_and_a_command_through_every_agents_session(tls_fleet: Fleet) -> None:
    wait_until(lambda: ctl("status", *tls_flags(tls_fleet)).returncode == 0, 60.0,
               "uav-ctl status over TLS: three agents on one plan", poll_s=0.1)
    # one endpoint: its agent forwards the others' statuses, each still signed by its sender
    # (agent.identity), so the whole fleet is heard and checked through it
    one = ctl("status", *tls_flags(tls_fleet, n=1))
    assert one.returncode == 0 and "uav-2" in one.stdout, one.stdout
    as_uav = ctl("sensors", "add", "t1", "10,10", *tls_flags(tls_fleet, "uav-0"))
    if shutil.which("openssl"):
        assert as_uav.returncode == 2 and "CN 'uav-0'" in as_uav.stderr
    added = one_line_json(ctl("sensors", "add", "t1", "10,10", "--json", *tls_flags(tls_fleet)))
    wait_until(lambda: all(adopted(tls_fleet, u, added["digest"]) for u in tls_fleet.live()), 10.0,
               "every TLS agent adopted the plan with t1")
