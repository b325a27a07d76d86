"""Secure unless told otherwise (issue #24): `uav-agent`, `uav-router` and `uav-ctl` refuse to
start without credentials (one line, exit 2), run plain tcp/ with a WARNING under --insecure,
and refuse --insecure together with credentials."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import build_parser, checked
from agent.cli import main as agent_main
from agent.config import FAST, to_toml
from agent.ctl import main as ctl_main
from agent.insecure import MAKE_PKI, MESH_RISK, TOOL_RISK, warning
from agent.router import main as router_main
from sim_harness.fleet import Fleet
from sim_harness.spawn import Children, free_port, python_module, wait_tcp
from tests.agent.conftest import converged
from tests.conftest import FIELD124, REPO, wait_until

NO_CREDENTIALS = (f"no credentials: make a fleet's with '{MAKE_PKI}' and give --pki DIR, or run "
                  "with --insecure (")


def one_line(capsys: pytest.CaptureFixture[str], prefix: str, *needles: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(prefix), err
    for n in needles:
        assert n in err, err
    return err


def agent_flags(*extra: str) -> list[str]:
    return ["--id", "uav-0", "--fleet", "f", "--sensors", str(FIELD124), *extra]


def test_the_agent_without_credentials_says_how_to_make_them(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert agent_main(agent_flags("--listen", f"tcp/127.0.0.1:{free_port()}")) == 2
    err = one_line(capsys, "uav-agent: error: ", NO_CREDENTIALS)
    assert err == f"uav-agent: error: {NO_CREDENTIALS}{MESH_RISK})\n"


@pytest.mark.parametrize("extra", [
    ["--pki", "nowhere"],
    ["--tls-ca", "ca.pem", "--tls-cert", "c.pem", "--tls-key", "c.key", "--tls-peers", "uav-0"],
    ["--tls-peers", "uav-0"],
])
def test_the_agent_refuses_insecure_with_credentials(
        extra: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    # refused before any file is read: none of these exists
    assert agent_main(agent_flags("--insecure", *extra)) == 2
    one_line(capsys, "uav-agent: error: --insecure with --pki, --tls-* or [tls]", "not both")


def test_insecure_in_the_agent_toml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "agent.toml"
    toml.write_text(to_toml(FAST).replace("[agent]\n", "[agent]\ninsecure = true\n", 1))
    setup = checked(build_parser().parse_args(agent_flags("--config", str(toml))))
    assert setup.session.tls is None and setup.cfg == FAST  # not an AgentConfig field
    toml.write_text('[agent]\ninsecure = true\n[tls]\npki = "pki"\n')
    assert agent_main(agent_flags("--config", str(toml))) == 2
    one_line(capsys, "uav-agent: error: --insecure with", "not both")
    toml.write_text('[agent]\ninsecure = "yes"\n')
    assert agent_main(agent_flags("--config", str(toml))) == 2
    one_line(capsys, "uav-agent: error: Expected [agent] insecure true or false")
    toml.write_text("[agent]\ninsecure = false\n")
    assert agent_main(agent_flags("--config", str(toml))) == 2
    one_line(capsys, "uav-agent: error: no credentials")


@pytest.mark.integration
def test_insecure_agents_join_a_fleet_and_warn_first(tmp_path: Path,
                                                     field124_ids: list[str]) -> None:
    with Fleet(tmp_path / "fleet", FIELD124, timeout_s=90.0, insecure=True) as f:
        f.start(2)
        assert all(ep.startswith("tcp/127.0.0.1:") for ep in f.endpoints())
        with f.observe() as obs:
            converged(obs, ["uav-0", "uav-1"], field124_ids, 30.0)
        for a in f.agents.values():
            first = a.stderr.read_text().splitlines()[0]
            assert first.endswith(f"WARNING agent.cli: {warning()}"), first
        # uav-ctl --insecure talks to them: its warning, then the table
        r = subprocess.run([sys.executable, "-m", "agent.ctl", "status", "--fleet", f.name,
                            "--connect", f.endpoints()[0], "--insecure"], capture_output=True,
                           text=True, timeout=60, check=False)
        assert r.returncode == 0 and r.stderr == f"uav-ctl: WARNING: {warning(TOOL_RISK)}\n", r
        assert r.stdout.split()[:2] == ["UAV", "STATE"]


def test_the_router_without_credentials_or_with_both(capsys: pytest.CaptureFixture[str]) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    assert router_main(["--listen", ep]) == 2
    one_line(capsys, "uav-router: error: ", NO_CREDENTIALS, MESH_RISK)
    assert router_main(["--listen", ep, "--insecure", "--pki", "nowhere", "--fleet", "f"]) == 2
    one_line(capsys, "uav-router: error: --insecure with --pki", "not both")
    assert not wait_tcp(ep, 0.0)


@pytest.mark.integration
def test_an_insecure_router_listens_and_warns(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    kids = Children(tmp_path / "logs", timeout_s=60.0)
    try:
        router = kids.spawn("router", python_module("agent.router", "--listen", ep, "--insecure"),
                            pipe=False, env={"PYTHONPATH": str(REPO)})
        assert wait_tcp(ep, 30.0), router.log_path.read_text()
        wait_until(lambda: "WARNING" in router.log_path.read_text(), 10.0, "the warning")
        assert router.log_path.read_text().splitlines()[0] == f"uav-router router WARNING: {warning()}"
    finally:
        kids.close()


def test_uav_ctl_without_credentials_or_with_both(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--fleet", "f", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    for cmd in (["status"], ["home", "uav-1"], ["view"]):
        assert ctl_main([*cmd, *base]) == 2
        one_line(capsys, "uav-ctl: error: ", NO_CREDENTIALS, TOOL_RISK)
        assert ctl_main([*cmd, *base, "--insecure", "--pki", "nowhere"]) == 2
        one_line(capsys, "uav-ctl: error: --insecure with --pki or --tls-*", "not both")
    # --insecure alone: the warning, then what happened (nobody listens there)
    assert ctl_main(["status", *base, "--insecure"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"uav-ctl: WARNING: {warning(TOOL_RISK)}"
    assert len(err) == 2 and err[1].startswith("uav-ctl: error: no agent reachable")
