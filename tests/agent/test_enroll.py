"""Admission by certificate (issue #24): a UAV enrolled after the fleet started joins the next
plan with nothing restarted, and a revoked one is out of the plan within lease + 1 s, its
later messages dropped. Real agent processes over mutual TLS on loopback."""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import time
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from agent.config import FAST
from agent.ctl.cli import main as ctl_main
from agent.identity import Identity, Signer
from agent.pki import make_fleet, revoke
from agent.zenoh_transport import SessionSpec, open_session
from shared_state import wire
from shared_state.messages import view_digest
from sim_harness.fleet import Fleet
from tests.agent.conftest import converged
from tests.conftest import FIELD124, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def _copy_member(admin: Path, agents: Path, cn: str) -> None:
    for ext in ("pem", "key"):
        shutil.copy2(admin / f"{cn}.{ext}", agents / f"{cn}.{ext}")


def test_enrolled_uav_joins_and_revoked_uavs_leave_the_plan(tmp_path: Path) -> None:
    from planner.fileio import read_sensors

    sensors = sorted(read_sensors(FIELD124)[0])
    # the CA's folder stays with the operator; the agents get certificates, never ca.key
    admin = tmp_path / "ca"
    make_fleet(admin, ["uav-0", "uav-1", "uav-2", "operator", "observer"])
    agents = tmp_path / "pki"
    shutil.copytree(admin, agents, ignore=shutil.ignore_patterns("ca.key"))
    f = Fleet(tmp_path / "fleet", FIELD124, timeout_s=170.0, tls=agents, pki=True)
    try:
        f.start(3)
        with f.observe(tls=f.tls_spec("observer")) as obs:
            converged(obs, ["uav-0", "uav-1", "uav-2"], sensors, 40.0)

            # enrolled now: a certificate from the same CA, nothing else changes or restarts
            make_fleet(admin, ["uav-3"])
            _copy_member(admin, agents, "uav-3")
            t = time.monotonic()
            a3 = f.spawn(3)
            assert obs.watch("uav-3", a3.endpoint)
            four = ["uav-0", "uav-1", "uav-2", "uav-3"]
            converged(obs, four, sensors, 40.0, t, "the enrolled uav-3 in the plan")

            # revoked through the fleet: uav-ctl revoke makes the CRL in the CA's folder and
            # puts it on crl/current; every agent applies it and relays it
            out = io.StringIO()
            with redirect_stdout(out):
                code = ctl_main(["revoke", "uav-1", "--fleet", f.name, "--pki", str(admin),
                                 "--json", "--timeout", "10",
                                 *[x for ep in f.endpoints() for x in ("--connect", ep)]])
            assert code == 0, out.getvalue()
            got = json.loads(out.getvalue())
            print("revoke", got)  # the measured time, for the record (pytest -s)
            assert got["revoked"] == ["uav-1"] and got["crl"] == 1
            assert got["seconds"] <= FAST.lease_ms / 1000 + 1.0, got
            rest = ["uav-0", "uav-2", "uav-3"]
            converged(obs, rest, sensors, 5.0, t, "a plan without the revoked uav-1")
            # the revoked agent learnt it too and left
            wait_until(lambda: not f.agents["uav-1"].alive(), 10.0, "uav-1 leaves")
            assert any(h["kind"] == "leave" and "revoked" in h.get("reason", "")
                       for h in f.agents["uav-1"].history_lines())
            for u in rest:
                crl = [h for h in f.agents[u].history_lines() if h["kind"] == "crl"]
                assert crl and crl[0]["revoked"] == ["uav-1"], (u, crl)

            # a stolen uav-1 certificate: its signed statuses and token are dropped
            stolen = open_session(SessionSpec(connect=tuple(f.endpoints()[:1]),
                                              tls=f.tls_spec("uav-1", directory=agents)))
            token = None
            try:
                signer = Signer(Identity.load(agents / "uav-1.pem", agents / "uav-1.key"))
                token = stolen.liveliness().declare_token(obs.prefix + "alive/uav-1")
                st = obs.status("uav-0")
                assert st is not None
                key = obs.prefix + "status/uav-1"
                since = time.monotonic()
                for i in range(10):  # a burst within the status gate (20)
                    fake = dataclasses.replace(st, uav="uav-1", seq=st.seq + 1000 + i)
                    stolen.put(key, signer.seal(key, wire.encode(fake), True))
                wait_until(lambda: all(obs.status_since(u, since) is not None for u in rest),
                           10.0, "fresh statuses of the survivors")
                for u in rest:
                    s = obs.status_since(u, since)
                    assert s is not None and s.view == view_digest(rest), (u, s)
            finally:
                if token is not None:
                    token.undeclare()
                stolen.close()

            # revoked through the agents' own folder: an operator updates DIR/crl.pem there
            t = time.monotonic()
            shutil.copy2(revoke(admin, ["uav-2"]), agents / "crl.pem")
            converged(obs, ["uav-0", "uav-3"], sensors, 2.0 + FAST.lease_ms / 1000, t,
                      "a plan without uav-2 after the folder's CRL changed")
    finally:
        f.close()
