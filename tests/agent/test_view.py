"""`uav-ctl view`: the scene (pure) from hand-made statuses and states, the flags, the server's
assets, then the page in a real headless Chromium against a running fleet of real agents."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import tomllib
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from agent.ctl import scene
from agent.ctl.core import CtlError, Seen
from agent.ctl.scene import Tracker
from agent.ctl.view import ASSETS, CSP, asset, parse_http
from agent.insecure import TOOL_RISK, warning
from shared_state.links import SimControl
from shared_state.messages import Status, view_digest
from shared_state.model import FleetState, Hlc, SensorRecord
from shared_state.plan import PathRecord, PlanRecord
from sim_harness.fleet import Fleet
from sim_harness.spawn import free_port
from tests.agent.browser import Browser, BrowserError, chromium
from tests.conftest import FIELD124, REPO, wait_until

HEX_B = "b" * 32
VIEW_TIMEOUT_S = 60.0  # hard limit of every uav-ctl process these tests run


def status(uav: str, plan: PlanRecord | None, x: float = 0.0, y: float = 0.0, seq: int = 1,
           state: str = "active", fuel: float = 0.8, live: Sequence[str] = ()) -> Status:
    ids = set(live) | {uav}
    return Status(uav, 7, seq, 1000, x, y, fuel, state, plan.key if plan else None, HEX_B,
                  live_n=len(ids), view=view_digest(ids))


def plan_of(paths: dict[str, Sequence[str]], epoch: int = 1,
            origin: tuple[float, float] | None = None) -> PlanRecord:
    return PlanRecord(epoch, 4.0, tuple(PathRecord(u, tuple(s), 100.0)
                                        for u, s in sorted(paths.items())), 1.0, origin=origin)


def field(points: dict[str, tuple[float, float]], dead: Sequence[str] = ()) -> FleetState:
    return FleetState.of([SensorRecord(s, x, y, s not in dead, Hlc(1, 0, "uav-0"), "uav-0")
                          for s, (x, y) in sorted(points.items())])


SQUARE = {"a": (0.0, 0.0), "b": (100.0, 0.0), "c": (100.0, 100.0), "d": (0.0, 100.0)}


def seen_of(statuses: Sequence[Status], plans: Sequence[PlanRecord],
            tokens: Sequence[str] | None = None, t: float = 1.0) -> Seen:
    return Seen({st.uav: (t, st) for st in statuses},
                {st.uav for st in statuses} if tokens is None else set(tokens),
                {p.digest: p for p in plans})


# --- pure: the scene -------------------------------------------------------------------------


def test_heading_is_the_compass_bearing_of_the_last_move() -> None:
    assert scene.heading_deg((0.0, 0.0), (0.0, 10.0), None) == 0.0  # north
    assert scene.heading_deg((0.0, 0.0), (10.0, 0.0), None) == 90.0  # east
    assert scene.heading_deg((0.0, 0.0), (0.0, -10.0), None) == 180.0
    assert scene.heading_deg((0.0, 0.0), (-10.0, 0.0), None) == 270.0
    assert scene.heading_deg((0.0, 0.0), (0.1, 0.1), 42.0) == 42.0  # jitter keeps the old one
    assert scene.heading_deg(None, (5.0, 5.0), None) is None


def test_colours_are_stable_per_uav_and_differ_between_neighbours() -> None:
    assert scene.uav_colour("uav-3") == scene.uav_colour("uav-3") == scene.PALETTE[3]
    assert len({scene.uav_colour(f"uav-{i}") for i in range(20)}) == 20
    assert scene.uav_colour("scout") in scene.PALETTE


def test_a_scene_draws_a_path_per_uav_its_position_fuel_and_the_epoch() -> None:
    p = plan_of({"uav-0": ["a", "b"], "uav-1": ["c", "d"]}, epoch=3)
    t = Tracker("demo")
    seen = seen_of([status("uav-0", p, 0, 0, fuel=0.5), status("uav-1", p, 100, 100)], [p])
    s = t.step(seen, field(SQUARE), 0.0, 1000)
    assert s["format"] == "uav-view/1" and s["fleet"] == "demo"
    assert (s["epoch"], s["digest"], s["agreed"]) == (3, p.digest, True)
    assert [(q["uav"], q["points"]) for q in s["paths"]] == [
        ("uav-0", [[0.0, 0.0], [100.0, 0.0]]), ("uav-1", [[100.0, 100.0], [0.0, 100.0]])]
    assert [(v["uav"], v["state"], v["fuel"], v["sensors"], v["heading_deg"]) for v in s["uavs"]] == [
        ("uav-0", "active", 0.5, 2, None), ("uav-1", "active", 0.8, 2, None)]
    assert {q["status"] for q in s["sensors"]} == {"alive"}
    assert s["counts"] == {"alive": 4, "new": 0, "dead": 0}
    assert s["sides"] == [] and s["grid"]["unit"] == "m"
    x0, y0, x1, y1 = s["bounds"]
    assert x0 < 0 < 100 < x1 and y0 < 0 < 100 < y1
    json.dumps(s)  # the page gets it as JSON
    moved = seen_of([status("uav-0", p, 10, 0, seq=2), status("uav-1", p, 100, 100)], [p])
    assert t.step(moved, field(SQUARE), 0.5, 1500)["uavs"][0]["heading_deg"] == 90.0
    assert [e["kind"] for e in t.events] == ["epoch"]  # the first plan, and nothing else


def test_sensors_are_alive_new_or_dead_and_their_changes_are_events() -> None:
    p = plan_of({"uav-0": ["a", "b", "c", "d"]})
    t = Tracker("demo")
    t.step(seen_of([status("uav-0", p)], [p]), field(SQUARE), 0.0, 1000)
    later = field({**SQUARE, "n1": (50.0, 50.0)}, dead=["d"])
    s = t.step(seen_of([status("uav-0", p, seq=2)], [p]), later, 1.0, 2000)
    marks = {q["id"]: q["status"] for q in s["sensors"]}
    assert marks == {"a": "alive", "b": "alive", "c": "alive", "d": "dead", "n1": "new"}
    assert [e["text"] for e in t.events][1:] == ["1 sensor added: n1",
                                                "1 sensor removed or lost: d"]
    # once planned, a sensor added after the start stays "new" (it was not there at first)
    q = plan_of({"uav-0": ["a", "b", "c", "n1"]}, epoch=2)
    s2 = t.step(seen_of([status("uav-0", q, seq=3)], [p, q]), later, 2.0, 3000)
    assert {x["id"]: x["status"] for x in s2["sensors"]}["n1"] == "new"
    assert t.events[-1]["text"] == f"epoch 2 {q.digest[:8]} adopted by uav-0"


def test_a_lost_uav_and_a_partition_are_events_and_sides() -> None:
    old = plan_of({"uav-0": ["a", "b"], "uav-1": ["c"], "uav-2": ["d"]}, epoch=1)
    left = plan_of({"uav-0": ["a", "b", "c", "d"]}, epoch=2)
    right = plan_of({"uav-1": ["c", "d"], "uav-2": ["a", "b"]}, epoch=3)
    t = Tracker("demo")
    t.step(seen_of([status(u, old) for u in ("uav-0", "uav-1", "uav-2")], [old]),
           field(SQUARE), 0.0, 1000)
    split = seen_of([status("uav-0", left, seq=2), status("uav-1", right, seq=2),
                     status("uav-2", right, seq=2)], [old, left, right])
    s = t.step(split, field(SQUARE), 1.0, 2000)
    assert [g["uavs"] for g in s["sides"]] == [["uav-1", "uav-2"], ["uav-0"]]
    # each UAV's path from the plan it holds itself: both sides drawn
    assert {q["uav"]: q["epoch"] for q in s["paths"]} == {"uav-0": 2, "uav-1": 3, "uav-2": 3}
    assert not any(e["kind"] == "partition" for e in t.events)  # a replan in flight, so far
    assert s["partition"] is False
    assert t.step(split, field(SQUARE), 1.0 + scene.SPLIT_S, 4000)["partition"] is True
    assert t.events[-1]["kind"] == "partition"
    assert t.events[-1]["text"] == (f"two plans coexist: epoch 3 {right.digest[:8]}: uav-1, "
                                    f"uav-2 | epoch 2 {left.digest[:8]}: uav-0")
    # uav-0 dies: its token goes; the others heal onto one plan
    healed = seen_of([status("uav-0", left, seq=2), status("uav-1", right, seq=3),
                      status("uav-2", right, seq=3)], [old, left, right],
                     tokens=["uav-1", "uav-2"])
    s = t.step(healed, field(SQUARE), 5.0, 5000)
    kinds = [e["kind"] for e in t.events]
    assert kinds[-2:] == ["lost", "healed"] and t.events[-2]["text"] == "uav-0 lost"
    assert [(v["uav"], v["state"]) for v in s["uavs"]] == [
        ("uav-0", "lost"), ("uav-1", "active"), ("uav-2", "active")]
    assert s["sides"] == []


def test_the_grid_is_in_metres_or_degrees_with_the_plans_origin() -> None:
    g = scene.grid([-50.0, -50.0, 1050.0, 550.0])
    assert g["unit"] == "m" and g["step_m"] == 200.0
    assert g["x"][0] == [0.0, "0 m"] and g["x"][-1] == [1000.0, "1000 m"]
    assert [v for v, _ in g["y"]] == [0.0, 200.0, 400.0]
    deg = scene.grid([-50.0, -50.0, 1050.0, 550.0], origin=(46.5, 6.6))
    assert deg["unit"] == "deg" and all(label.endswith("°") for _, label in deg["x"] + deg["y"])
    lons = [float(label[:-1]) for _, label in deg["x"]]
    assert lons == sorted(set(lons)) and 6.59 < lons[0] < lons[-1] < 6.62
    assert scene.nice_step(11_000) == 2000.0 and scene.nice_step(7) == 1.0


def test_a_scene_changes_only_when_something_but_its_time_does() -> None:
    a = {"time_ms": 1, "epoch": 2}
    assert not scene.changed(a, {"time_ms": 9, "epoch": 2})
    assert scene.changed(a, {"time_ms": 1, "epoch": 3}) and scene.changed(None, a)


# --- flags and the server's assets ---------------------------------------------------------------


def test_http_flag_parsing() -> None:
    assert parse_http("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_http("[::1]:0") == ("::1", 0)
    for bad in ("8080", "127.0.0.1:", ":80", "127.0.0.1:70000", "127.0.0.1:http"):
        with pytest.raises(CtlError, match="HOST:PORT"):
            parse_http(bad)


def test_an_sse_stream_gets_the_newest_scene_then_each_new_one() -> None:
    from agent.ctl.view import Hub, _Server, handler

    hub = Hub()
    hub.publish(b'{"epoch":1}')
    server = _Server(("127.0.0.1", 0), handler(hub))
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                              daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/"
        with urllib.request.urlopen(url + "events", timeout=10.0) as r:
            data = (line for line in r if line.startswith(b"data: "))
            assert next(data) == b'data: {"epoch":1}\n'  # the newest, at once
            hub.publish(b'{"epoch":2}')
            assert next(data) == b'data: {"epoch":2}\n'  # pushed, not asked for
            hub.close()
            assert list(data) == []  # the stream ends when the view stops
        with urllib.request.urlopen(url + "scene.json", timeout=5.0) as r:
            assert r.read() == b'{"epoch":2}'
    finally:
        hub.close()
        server.shutdown()
        server.server_close()
        thread.join(timeout=5.0)


def ctl(*argv: str, timeout_s: float = VIEW_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """`uav-ctl` on a fleet without TLS (--insecure: its warning is stderr's first line)."""
    return subprocess.run([sys.executable, "-m", "agent.ctl", *argv, "--insecure"],
                          capture_output=True, text=True, timeout=timeout_s, check=False)


WARNING = f"uav-ctl: WARNING: {warning(TOOL_RISK)}\n"


def test_bad_http_flag_and_unreachable_fleet_exit_2_with_one_line() -> None:
    bad = ctl("view", "--fleet", "demo", "--connect", "tcp/127.0.0.1:1", "--http", "localhost")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--http HOST:PORT" in bad.stderr
    port = free_port()
    gone = ctl("view", "--fleet", "demo", "--connect", f"tcp/127.0.0.1:{port}",
               "--http", "127.0.0.1:0")
    assert gone.returncode == 2
    assert gone.stderr == f"{WARNING}uav-ctl: error: no agent reachable at tcp/127.0.0.1:{port}\n"
    assert gone.stdout == ""  # nothing was served


def test_the_page_is_package_data_and_loads_nothing_from_elsewhere() -> None:
    data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "ctl/static/*" in data["agent"]
    for name, _ in ASSETS.values():
        text = asset(name).decode()
        # the only URL is the SVG namespace: no CDN, no font, no remote script
        assert set(re.findall(r"https?://[^\s\"'`)]+", text)) <= {"http://www.w3.org/2000/svg"}
    html = asset("index.html").decode()
    assert '<script src="view.js">' in html and '<link rel="stylesheet" href="view.css">' in html
    assert "<script>" not in html and " style=" not in html  # CSP: no inline script or style
    assert "default-src 'self'" in CSP


# --- the page in a real browser, against real agents ------------------------------------------


@pytest.fixture(scope="module")
def fleet4(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    """Four agents on field124 on one plan, shared in file order (the last test kills uav-3)."""
    f = Fleet(tmp_path_factory.mktemp("view-fleet"), FIELD124, timeout_s=150.0,
              sim_control=True, insecure=True)  # the partition test blocks sides in the agents
    try:
        f.start(4)
        wait_until(lambda: ctl("status", "--fleet", f.name, "--connect", f.endpoints()[0],
                               "--wait", "1").returncode == 0,
                   40.0, "uav-ctl status: four agents on one plan", poll_s=0.1)
        yield f
    finally:
        f.close()


class View:
    """`uav-ctl view --http 127.0.0.1:0` on a fleet, with a hard timeout; reaped on close."""

    def __init__(self, f: Fleet, log: Path) -> None:
        self.err = open(log, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "agent.ctl", "view", "--fleet", f.name, "--connect",
             f.endpoints()[0], "--http", "127.0.0.1:0", "--for", str(VIEW_TIMEOUT_S),
             "--insecure"],
            stdout=subprocess.PIPE, stderr=self.err, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # printed once it listens
        m = re.match(r"uav-ctl view: (http://127\.0\.0\.1:\d+/) ", line)
        assert m, (line, log.read_text())
        self.url = m.group(1)

    def close(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            code = self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(timeout=10.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self.err.close()
        return code


def drawn(b: Browser) -> list[list[Any]]:
    """The page's path polygons: [uav, stroke colour, number of points] each."""
    paths: list[list[Any]] = b.evaluate(
        "[...document.querySelectorAll('#map polygon.path')]"
        ".map(p => [p.dataset.uav, p.getAttribute('stroke'), p.points.numberOfItems])")
    return paths


def shown(b: Browser) -> dict[str, str]:
    """What the page says it shows (the attributes view.js writes on <body>)."""
    value = b.evaluate("JSON.stringify(Object.assign({}, document.body.dataset))")
    return json.loads(value) if isinstance(value, str) else {}


@pytest.mark.integration
def test_the_server_pushes_scenes_and_serves_only_its_assets(fleet4: Fleet, tmp_path: Path) -> None:
    view = View(fleet4, tmp_path / "view.log")
    try:
        with urllib.request.urlopen(view.url + "events", timeout=10.0) as r:
            assert r.headers["Content-Type"] == "text/event-stream"
            first = next(line for line in r if line.startswith(b"data: "))
        pushed = json.loads(first[len(b"data: "):])
        assert pushed["format"] == "uav-view/1" and pushed["fleet"] == fleet4.name
        wait_until(lambda: len(json.loads(urllib.request.urlopen(
            view.url + "scene.json", timeout=5.0).read())["paths"]) == 4, 10.0,
            "/scene.json: a path per UAV", poll_s=0.1)
        for path, ctype in (("", "text/html"), ("view.js", "text/javascript"),
                            ("view.css", "text/css")):
            with urllib.request.urlopen(view.url + path, timeout=5.0) as r:
                assert r.headers["Content-Type"].startswith(ctype)
                assert r.headers["Content-Security-Policy"] == CSP
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(view.url + "../pyproject.toml", timeout=5.0)
        assert e.value.code == 404
    finally:
        assert view.close() == 0


@pytest.mark.integration
def test_an_address_in_use_exits_2_with_one_line(fleet4: Fleet) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = ctl("view", "--fleet", fleet4.name, "--connect", fleet4.endpoints()[0],
                "--http", f"127.0.0.1:{port}")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith(
        f"{WARNING}uav-ctl: error: cannot listen on --http 127.0.0.1:{port}: ")
    assert r.stderr.count("\n") == 2


def scene_of(view: View) -> dict[str, Any]:
    with urllib.request.urlopen(view.url + "scene.json", timeout=5.0) as r:
        out: dict[str, Any] = json.loads(r.read())
        return out


@pytest.mark.integration
def test_a_partition_shows_both_sides_then_heals(fleet4: Fleet, tmp_path: Path) -> None:
    a, b = ["uav-0", "uav-1"], ["uav-2", "uav-3"]
    view = View(fleet4, tmp_path / "view.log")
    try:
        with fleet4.observe() as obs:
            for side, other in ((a, b), (b, a)):
                for u in side:
                    obs.sim(u, SimControl(blocked=tuple(other)))
            # the map's client still hears both sides (the filters are in the agents)
            wait_until(lambda: scene_of(view)["partition"], 20.0,
                       "the scene: two plans held for 2 s, a partition", poll_s=0.1)
            s = scene_of(view)
            assert sorted(sorted(g["uavs"]) for g in s["sides"]) == [a, b]
            assert {p["uav"]: p["epoch"] for p in s["paths"]}.keys() == set(a + b)
            # each side its own plan (often the same epoch: both adapt the same parent)
            assert len({p["digest"] for p in s["paths"]}) == 2
            told = [e["text"] for e in s["events"] if e["kind"] == "partition"]
            assert len(told) == 1 and told[0].startswith("two plans coexist: epoch ")
            for u in a + b:
                obs.sim(u, SimControl())
            wait_until(lambda: (h := scene_of(view))["sides"] == [] and h["agreed"], 20.0,
                       "the scene: one plan again", poll_s=0.1)
            healed = [e["text"] for e in scene_of(view)["events"] if e["kind"] == "healed"]
            assert healed and healed[0].startswith("one plan again: epoch "), healed
    finally:
        assert view.close() == 0


@pytest.mark.integration
@pytest.mark.skipif(chromium() is None,
                    reason="no Chromium installed (Debian: apt-get install chromium; .ci/run does)")
def test_the_page_shows_the_fleet_live_in_headless_chromium(fleet4: Fleet, tmp_path: Path) -> None:
    exe = chromium()
    assert exe is not None
    view = View(fleet4, tmp_path / "view.log")
    try:
        with urllib.request.urlopen(view.url, timeout=5.0) as r:
            assert r.headers["Content-Security-Policy"] == CSP
        with Browser(exe, tmp_path / "chromium-profile", timeout_s=45.0) as b:
            b.open(view.url)
            # (after the partition test the fleet may still be refining: wait for agreement,
            # and for the paths drawn to be those of the agreed plan: each UAV's path is
            # drawn from the plan it holds, so mid-refinement a sensor is on two of them)
            wait_until(lambda: (s := shown(b)).get("uavs") == "4" and s.get("paths") == "4"
                       and s.get("epoch") != "" and s.get("sensors") == "124"
                       and s.get("agreed") == "true"
                       and sum(p[2] for p in drawn(b)) == 124, 20.0,
                       "the page: 4 UAVs on one plan, a path each, 124 sensors", poll_s=0.1)
            first = shown(b)
            assert first["state"] == "live"
            paths = drawn(b)
            assert [p[0] for p in paths] == ["uav-0", "uav-1", "uav-2", "uav-3"]
            assert len({p[1] for p in paths}) == 4
            rows = b.evaluate("[...document.querySelectorAll('#uavs tbody tr')]"
                              ".map(r => r.dataset.uav + ' ' + r.cells[3].textContent)")
            assert len(rows) == 4 and all(re.fullmatch(r"uav-\d \d+%", r) for r in rows), rows
            # pushed, not reloaded: a sensor added now appears on the same page, on a new epoch
            add = ctl("sensors", "add", "n1", "5000,5000", "--fleet", fleet4.name,
                      "--connect", fleet4.endpoints()[0], "--json")
            assert add.returncode == 0, add.stderr
            epoch = json.loads(add.stdout)["epoch"]
            wait_until(lambda: int(shown(b).get("epoch") or -1) >= epoch and b.evaluate(
                "!!document.querySelector('#map [data-id=\"n1\"]')"), 10.0,
                "the page: sensor n1 on the map, the epoch that covers it", poll_s=0.1)
            fleet4.kill("uav-3")
            wait_until(lambda: shown(b).get("uavs") == "3" and "uav-3 lost" in b.evaluate(
                "document.getElementById('events').textContent"), 10.0,
                "the page: 3 live UAVs and the event 'uav-3 lost'", poll_s=0.1)
            assert int(shown(b)["updates"]) > int(first["updates"])
            size = b.screenshot(tmp_path / "view.png")
            assert size > 10_000  # a drawn page, not a blank one
    except BrowserError as e:
        pytest.fail(f"headless Chromium: {e}")
    finally:
        code = view.close()
    assert code == 0  # SIGTERM: a clean stop
