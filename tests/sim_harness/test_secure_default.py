"""Secure unless told otherwise (issue #24) in the harness: a default run is mutual TLS, on
loopback and in network namespaces, and no outsider links to it; the field, the ground station
and the observer refuse to start without credentials; `uav-sim --insecure` opts out."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from agent.insecure import FIELD_RISK, GROUND_RISK, MAKE_PKI, TOOL_RISK, warning
from agent.pki import make_fleet
from sim_harness.checkers import check_all
from sim_harness.cli import main as sim_main
from sim_harness.field import main as field_main
from sim_harness.ground import main as ground_main
from sim_harness.net import is_root, leftover_namespaces
from sim_harness.observer import main as observer_main
from sim_harness.run import Run
from sim_harness.scenario import Scenario
from sim_harness.spawn import python_module
from tests.conftest import FIELD124, REPO
from tests.sim_harness.test_faults import SCENARIOS, TIME_SCALE

NO_CREDENTIALS = f"no credentials: make a fleet's with '{MAKE_PKI}' and give --pki DIR"


def one_line(capsys: pytest.CaptureFixture[str], prefix: str, *needles: str) -> None:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(prefix), err
    for n in needles:
        assert n in err, err


@pytest.mark.parametrize(("main", "prog", "flags", "risk"), [
    (field_main, "uav-sim-field: ", ["--sensors", str(FIELD124), "--listen", "tcp/127.0.0.1:9"],
     FIELD_RISK),
    (ground_main, "uav-sim-ground: ", ["--connect", "tcp/127.0.0.1:9", "--store", "STORE"],
     GROUND_RISK),
    (observer_main, "uav-sim-observer: error: ", [], TOOL_RISK),
])
def test_field_ground_and_observer_need_credentials_or_insecure(
        main: object, prog: str, flags: list[str], risk: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--fleet", "f", "--history", str(tmp_path / "h.jsonl"),
            *[str(tmp_path / "store") if f == "STORE" else f for f in flags]]
    assert main(argv) == 2  # type: ignore[operator]
    one_line(capsys, prog, NO_CREDENTIALS, f"or run with --insecure ({risk})")
    assert main([*argv, "--insecure", "--pki", str(tmp_path)]) == 2  # type: ignore[operator]
    one_line(capsys, prog, "--insecure with --pki", "not both")
    assert not (tmp_path / "h.jsonl").exists() and not (tmp_path / "store").exists()


def test_uav_sim_refuses_tls_with_insecure(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert sim_main(["run", str(SCENARIOS / "kill.toml"), "--tls", "--insecure",
                     "--out", str(tmp_path / "x")]) == 2
    one_line(capsys, "uav-sim: error: --tls and --insecure")
    assert not (tmp_path / "x").exists()


@pytest.mark.integration
def test_uav_sim_insecure_runs_every_process_without_tls(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plain"
    code = sim_main(["random", "--seed", "4", "--faults", "1", "--uavs", "3", "--sensors", "12",
                     "--netns", "off", "--insecure", "--quiet", "--no-figures", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert err.startswith(f"uav-sim: WARNING: {warning()}\n"), err
    assert json.loads((out / "results.json").read_text())["scenario"]["tls"] is False
    assert not (out / "pki").exists()
    logs = {p.stem: p.read_text() for p in (out / "logs").glob("*.log")}
    assert {"field", "ground", "observer", "uav-0"} <= set(logs)
    for name in ("field", "ground", "observer", "uav-0"):
        assert "WARNING" in logs[name] and "--insecure: no TLS" in logs[name], name


def outsider_results(run: Run, rogue: Path) -> dict[str, dict[str, bool]]:
    """Run the probe of tests/sim_harness/outsider.py where an outsider on the run's network
    would be: loopback, or the namespace of uav-0 (it reaches the mesh and the field)."""
    agents = [a.endpoint for a in sorted(run.agents.values(), key=lambda a: a.index)]
    assert run.pki is not None
    child = run.kids.spawn("outsider", python_module(
        "tests.sim_harness.outsider", "--fleet", run.fleet, "--pki", str(run.pki),
        "--rogue", str(rogue), "--field", run.net.field_endpoint, *agents),
        netns=run.net.ns_of(0), env={"PYTHONPATH": str(REPO)}, cwd=REPO)
    msg = child.wait_ready(120)
    print(f"outsider probe: {msg['seconds']} s")
    results: dict[str, dict[str, bool]] = msg["results"]
    return results


@pytest.mark.integration
@pytest.mark.parametrize("netns", [
    "off", pytest.param("on", marks=[pytest.mark.netns, pytest.mark.skipif(
        not is_root(), reason="network namespaces need root")])])
def test_no_outsider_links_to_a_default_run(netns: str, tmp_path: Path) -> None:
    """A default run (TLS, the harness's own throwaway CA): a plain-tcp client and a client
    with another CA's certificate get no link to any agent or to the field (the ground
    station listens nowhere: it dials the field, so nothing reaches it but through the
    field); the fleet's own observer certificate links from the same place."""
    rogue = tmp_path / "rogue"
    make_fleet(rogue, ["observer"], ca_cn="rogue-ca", days=2,
               san=("DNS:localhost", "IP:127.0.0.1"))
    sc = Scenario(name="outsider", uavs=3, sensors=12, time_scale=TIME_SCALE, netns=netns,
                  recovery_s=0.0)
    run = Run(sc, tmp_path / "run")
    try:
        run.start()
        assert run.net.netns == (netns == "on")
        assert all(a.endpoint.startswith("tls/") for a in run.agents.values())
        assert run.net.field_endpoint.startswith("tls/")
        assert run.wait(time.time() + sc.converge_timeout_s, stop_when_converged=True)
        results = outsider_results(run, rogue)
        history = run.finish()
    finally:
        run.close()
    assert len(results) == sc.uavs + 1
    assert {ep: r["member"] for ep, r in results.items()} == dict.fromkeys(results, True)
    assert {ep: (r["plain"], r["rogue"]) for ep, r in results.items()} == dict.fromkeys(
        results, (False, False))
    checks = {c.name: c for c in check_all(history)}
    assert checks["agreement"].valid is True, checks["agreement"].to_map()
    if netns == "on":
        assert not leftover_namespaces(f"uf{os.getpid()}-")
