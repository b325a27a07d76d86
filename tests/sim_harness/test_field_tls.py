"""The field network over mutual TLS with its ACL (issue #24), and `uav-pki` / `--pki`.

Real processes on loopback: the field, the ground station and agents, each with a certificate
from one `uav-pki` folder, and attackers with no certificate, another CA's, or a stolen UAV's.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from agent.cli import main as agent_main
from agent.config import FAST
from agent.ctl import main as ctl_main
from agent.pki import ROLES, cert_cn, check_member, make_fleet, read_roster
from agent.pki import main as pki_main
from agent.zenoh_transport import (
    SessionError,
    SessionSpec,
    TlsSpec,
    ZError,
    field_acl_config,
    open_session,
)
from planner.fileio import read_sensors
from shared_state.links import DataAck, DataMsg, FieldQuery, FieldReply
from shared_state.wire import decode, encode
from sim_harness.checkers import check_nothing_lost
from sim_harness.field import reading_value
from sim_harness.field_attacks import (
    FieldAttacker,
    attack_round,
    damage,
    open_without_certificate,
    stored_values,
)
from sim_harness.fleet import Fleet
from sim_harness.proc import read_jsonl
from sim_harness.spawn import Child, Children, free_port, python_module
from tests.conftest import FIELD124, wait_until

FLEET = "t"
openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
pytestmark = openssl


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One fleet's folder, made by the console script's main."""
    d = tmp_path_factory.mktemp("pki")
    assert pki_main([str(d), "--uavs", "uav-{0..2}", "--uavs", "uav-9", "--operator",
                     "--observer", "--field", "--ground", "--router", "--days", "2"]) == 0
    return d


@pytest.fixture(scope="module")
def rogue(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another CA's certificates with the fleet's names."""
    d = tmp_path_factory.mktemp("rogue")
    make_fleet(d, ["uav-0", "uav-9", "field"], ca_cn="rogue-ca")
    return d


def field_tls(d: Path, cn: str, fleet: str = FLEET) -> TlsSpec:
    return TlsSpec(str(d / "ca.pem"), str(d / f"{cn}.pem"), str(d / f"{cn}.key"), fleet, (),
                   network="field")


def one_line(capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for n in needles:
        assert n in err, err


# --- uav-pki and --pki -------------------------------------------------------------------

def test_uav_pki_writes_each_role_in_the_subject_and_a_roster(pki: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    roster = read_roster(pki)
    assert roster == {"uav-0": "uav", "uav-1": "uav", "uav-2": "uav", "uav-9": "uav",
                      **{r: r for r in ROLES}}
    for cn, role in roster.items():
        assert cert_cn(pki / f"{cn}.pem") == cn
        subject = subprocess.run(["openssl", "x509", "-noout", "-subject", "-nameopt", "RFC2253",
                                  "-in", str(pki / f"{cn}.pem")], capture_output=True, text=True,
                                 check=True, timeout=30).stdout
        assert f"OU={role}" in subject
        check_member(pki / "ca.pem", pki / f"{cn}.pem", pki / f"{cn}.key", cn)
    # a member added later: the CA is reused and the roster keeps the others
    ca = (pki / "ca.pem").read_bytes()
    d = tmp_path / "more"
    shutil.copytree(pki, d)
    assert pki_main([str(d), "--uavs", "uav-5"]) == 0
    assert (d / "ca.pem").read_bytes() == ca and read_roster(d)["uav-5"] == "uav"
    assert len(read_roster(d)) == len(roster) + 1
    capsys.readouterr()
    assert pki_main([str(d)]) == 2
    one_line(capsys, "Expected members to certify")
    with pytest.raises(SystemExit) as e:
        pki_main([str(d), "--bogus"])
    assert e.value.code == 2
    one_line(capsys, "uav-pki: error")
    assert pki_main([str(d), "--uavs", "field"]) == 2
    one_line(capsys, "other than the roles field")


def _mixed(tmp_path: Path, name: str, ca: Path, cert: Path, key: Path, as_cn: str) -> Path:
    d = tmp_path / name
    d.mkdir()
    shutil.copy(ca, d / "ca.pem")
    shutil.copy(cert, d / f"{as_cn}.pem")
    shutil.copy(key, d / f"{as_cn}.key")
    return d


def test_pki_flag_refuses_missing_and_mismatched_files_in_one_line(
        pki: Path, rogue: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--id", "uav-0", "--fleet", FLEET, "--sensors", str(FIELD124)]
    other_ca = _mixed(tmp_path, "other-ca", pki / "ca.pem", rogue / "uav-0.pem",
                      rogue / "uav-0.key", "uav-0")
    wrong_cn = _mixed(tmp_path, "wrong-cn", pki / "ca.pem", pki / "uav-1.pem",
                      pki / "uav-1.key", "uav-0")
    wrong_key = _mixed(tmp_path, "wrong-key", pki / "ca.pem", pki / "uav-0.pem",
                       pki / "uav-1.key", "uav-0")
    (tmp_path / "empty").mkdir()
    cases = [
        (tmp_path / "empty", "cannot read ca.pem"),
        (wrong_cn, "has CN 'uav-1', expected 'uav-0'"),
        (other_ca, "is not signed by"),
        (wrong_key, "is not the key of"),
    ]
    for d, needle in cases:
        assert agent_main([*base, "--pki", str(d), "--tls-peers", "uav-0"]) == 2
        one_line(capsys, "uav-agent: error:", needle)
    assert agent_main([*base, "--pki", str(pki), "--tls-ca", str(pki / "ca.pem")]) == 2
    one_line(capsys, "not both")
    assert agent_main([*base, "--pki", str(pki), "--field-connect", "tcp/127.0.0.1:9"]) == 2
    one_line(capsys, "--field-connect must be a tls/ endpoint")
    for module, prog, extra in (("field", "uav-sim-field", ["--sensors", str(FIELD124),
                                                             "--listen", "tls/127.0.0.1:9"]),
                                ("ground", "uav-sim-ground", ["--connect", "tls/127.0.0.1:9",
                                                              "--store", str(tmp_path / "s")])):
        main = __import__(f"sim_harness.{module}", fromlist=["main"]).main
        for d, needle in ((tmp_path / "empty", "cannot read ca.pem"),
                          (other_ca, f"cannot read {module}.pem")):
            assert main(["--fleet", FLEET, *extra, "--history", str(tmp_path / "h"),
                         "--pki", str(d)]) == 2
            one_line(capsys, f"{prog}: --pki", needle)
    assert ctl_main(["status", "--fleet", FLEET, "--connect", "tls/127.0.0.1:9",
                     "--pki", str(tmp_path / "empty")]) == 2
    one_line(capsys, "uav-ctl: error:", "cannot read ca.pem")
    assert not (tmp_path / "s").exists(), "nothing started: no store was created"


def test_field_acl_gives_writes_to_roles_and_queries_to_every_member() -> None:
    acl = field_acl_config("f")
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["member"] == {"id": "member", "link_protocols": ["tls"]}
    writes: dict[str, set[str]] = {}
    for pol in acl["policies"]:
        (subject,) = pol["subjects"]
        writes[subject] = {f"{m} {k}" for rid in pol["rules"] for m in rules[rid]["messages"]
                           for k in rules[rid]["key_exprs"] if rules[rid]["flows"] == ["ingress"]
                           and m in ("put", "delete", "reply", "declare_queryable")}
    assert writes["member"] == set()
    assert "put uavfleet/f/ack/**" in writes["ground"]
    assert "put uavfleet/f/ack/**" not in writes["field"]
    assert {"put uavfleet/f/field/**", "reply uavfleet/f/field/**",
            "put uavfleet/f/vouch/**"} <= writes["field"]
    assert not any("field/**" in w or "vouch" in w for w in writes["ground"])
    with pytest.raises(ValueError, match="network"):
        TlsSpec("a", "b", "c", "f", (), network="radio")


# --- the field network: real field and ground station ------------------------------------

def spawn_field(kids: Children, tmp: Path, ep: str, sensors: Path, pki: Path | None,
                interval_s: float, only: int = 0, fleet: str = FLEET) -> tuple[Child, Child]:
    tls = ["--pki", str(pki)] if pki is not None else ["--insecure"]
    field = kids.spawn("field", python_module(
        "sim_harness.field", "--fleet", fleet, "--sensors", str(sensors), "--only", str(only),
        "--listen", ep, "--interval", str(interval_s), "--history", str(tmp / "field.jsonl"),
        *tls))
    field.wait_ready(30)
    ground = kids.spawn("ground", python_module(
        "sim_harness.ground", "--fleet", fleet, "--connect", ep, "--store",
        str(tmp / "store.log"), "--history", str(tmp / "ground.jsonl"), *tls))
    ground.wait_ready(30)
    return field, ground


def ask(session: Any, key: str, payload: bytes) -> list[bytes]:
    return [bytes(r.ok.payload.to_bytes()) for r in
            session.get(key, payload=payload, timeout=2.0) if r.ok is not None]


@pytest.mark.integration
def test_field_network_admits_fleet_certificates_and_believes_only_the_ground(
        pki: Path, rogue: Path, tmp_path: Path) -> None:
    ep = f"tls/127.0.0.1:{free_port()}"
    kids = Children(tmp_path / "logs", timeout_s=120.0)
    beacons: list[str] = []
    try:
        field, _ = spawn_field(kids, tmp_path, ep, FIELD124, pki, 0.05, only=3)
        uav = open_session(SessionSpec(connect=(ep,), mode="client", gossip=False,
                                       tls=field_tls(pki, "uav-0")))
        sub = uav.declare_subscriber("uavfleet/t/field/*",
                                     lambda s: beacons.append(str(s.key_expr).rsplit("/", 1)[1]))

        def visit(sensor: str, ack: int) -> FieldReply:
            got: list[FieldReply] = []

            def one() -> bool:
                got[:] = [decode(b, FieldReply) for b in ask(
                    uav, f"uavfleet/t/field/{sensor}", encode(FieldQuery("uav-0", ack)))]
                return bool(got) and bool(got[0].readings)
            wait_until(one, 15, f"a reply with readings from {sensor} over mutual TLS")
            assert len(got) == 1, "one answer: nobody else may answer for a sensor"
            return got[0]

        acks: list[DataAck] = []

        def forwarded() -> bool:
            # a visit right after start-up may come before the ground's subscription to the
            # field's vouchers reached the field: that forward is refused, the next is stored
            got = visit("s000", -1)
            acks[:] = [decode(b, DataAck) for b in ask(
                uav, "uavfleet/t/data/s000", encode(DataMsg("s000", "uav-0", got.readings)))]
            return acks == [DataAck("s000", got.readings[-1].seq)]
        wait_until(forwarded, 15, "the vouched readings stored and acknowledged")
        upto = acks[0].upto
        assert visit("s000", upto).readings[0].seq == upto + 1

        # outsiders: plain tcp, TLS without a client certificate, another CA's certificate:
        # a client's open fails when it gets no link
        with pytest.raises(ZError):
            open_without_certificate(ep.replace("tls/", "tcp/"))
        with pytest.raises(ZError):
            open_without_certificate(ep, str(pki / "ca.pem"))
        with pytest.raises(SessionError):
            FieldAttacker(FLEET, ep, tls=field_tls(rogue, "uav-9"))
        stolen = FieldAttacker(FLEET, ep, tls=field_tls(pki, "uav-9"))
        try:
            # a stolen UAV certificate links and may ask, but cannot wipe, forge or announce
            assert stolen.ground_upto("s000") == upto
            assert stolen.forge("s000", 5) == 0, "made-up readings are not stored"
            assert stolen.wipe("s000") > 0, "a member may read a sensor"
            stolen.forge_ack("s000")
            stolen.beacon("evil-member", 100.0, 100.0)
            stolen.impersonate({"s001": (0.0, 0.0)})
            for _ in range(5):  # the impersonating queryable never answers for s001
                reply = visit("s001", -1)
                assert all(r.value == reading_value("s001", r.seq) for r in reply.readings)
            assert visit("s000", -1).readings[0].seq == upto + 1, "nothing dropped past the ack"
            # a new sensor's beacon does arrive: only the attackers' never did
            field.send({"cmd": "add", "sensors": [["s900", 5000.0, 5000.0]]})
            wait_until(lambda: "s900" in beacons, 10, "the field's own beacon")
            assert not [b for b in beacons if b.startswith("evil")]
        finally:
            stolen.close()
            sub.undeclare()
            uav.close()
    finally:
        kids.close()
    history = read_jsonl(tmp_path / "field.jsonl") + read_jsonl(tmp_path / "ground.jsonl")
    ground = next(e for e in history if e["kind"] == "ground_final")
    assert ground["unvouched"] >= 5  # the attacker's 5 (and any refused start-up forward)
    assert next(e for e in history if e["kind"] == "field_final")["unbacked_acks"] >= 1
    assert damage(history, tmp_path / "store.log")["forged"] == 0
    assert check_nothing_lost(history).valid is True


# --- a fleet servicing the field while it is attacked: readings lost and forged -----------

ATTACK_S = 10.0


def central_sensors(tmp: Path, n: int) -> Path:
    """The `n` sensors of field124 nearest its centre, as a CSV (a short lap per UAV)."""
    sensors = read_sensors(FIELD124)[0]
    near = sorted(sensors, key=lambda s: (math.hypot(sensors[s][0] - 5000, sensors[s][1] - 5000), s))
    path = tmp / "central.csv"
    path.write_text("id,x,y\n" + "".join(f"{s},{sensors[s][0]},{sensors[s][1]}\n"
                                         for s in sorted(near[:n])), encoding="ascii")
    return path


@pytest.mark.integration
@pytest.mark.parametrize("mode", ["plain", "tls"])
def test_readings_lost_and_forged_under_field_attacks(mode: str, pki: Path,
                                                      tmp_path: Path) -> None:
    tls = mode == "tls"
    csv = central_sensors(tmp_path, 12)
    ids = sorted(read_sensors(csv)[0])
    ep = f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_port()}"
    fleet = Fleet(tmp_path / "fleet", csv, cfg=FAST.with_values(speed_mps=100.0),
                  timeout_s=150.0, service=True, tls=pki if tls else None,
                  tls_peers="uav-{0..15}", pki=True, insecure=not tls)
    name = fleet.name
    attackers: list[FieldAttacker] = []
    rounds = refused = 0
    try:
        field, ground = spawn_field(fleet.children, tmp_path, ep, csv, pki if tls else None, 0.25,
                                    fleet=name)
        fleet.start(3, extra=["--field-connect", ep])
        store = tmp_path / "store.log"

        def genuine() -> int:
            return sum(v == reading_value(s, q) for s, got in stored_values(store).items()
                       for q, v in got.items())
        wait_until(lambda: genuine() >= 20, 60, "the fleet delivering readings to the ground")
        outsiders = [(ep.replace("tls/", "tcp/"), None)] + ([(ep, str(pki / "ca.pem"))] if tls else [])
        for where, ca in outsiders:  # no certificate: plain tcp, and TLS without a client one
            try:
                attackers.append(FieldAttacker(name, ep,
                                               session=open_without_certificate(where, ca)))
            except ZError:
                refused += 1  # no link: nothing it could send
        if tls:
            attackers.append(FieldAttacker(name, ep, tls=field_tls(pki, "uav-9", name)))
        with fleet.observe(tls=fleet.tls_spec("observer") if tls else None) as obs:
            end = time.monotonic() + ATTACK_S
            while time.monotonic() < end:  # the attack's length, not a wait for a result
                for a in attackers:
                    attack_round(a, ids)
                    a.beacon(f"evil{rounds}", 5000.0, 5000.0)
                rounds += 1
            planned = {s for p in obs.plans().values() for s in p.assignment()}
        ground.stop(10.0)
        field.stop(10.0)
    finally:
        for a in attackers:
            a.close()
        fleet.close()
    history = read_jsonl(tmp_path / "field.jsonl") + read_jsonl(tmp_path / "ground.jsonl")
    d = damage(history, tmp_path / "store.log")
    d.update(mode=mode, rounds=rounds, attackers=len(attackers), refused_links=refused,
             attack_s=ATTACK_S,
             evil_planned=sum(s.startswith("evil") for s in planned))
    (tmp_path / "measures.json").write_text(json.dumps(d, indent=1), encoding="utf-8")
    print(json.dumps(d))
    assert d["genuine"] >= 20
    if tls:
        assert refused == 2, "neither session without a certificate got a link"
        assert d["destroyed"] == 0 and d["forged"] == 0, d
        assert d["evil_planned"] == 0, "a beacon from no sensor added nothing"
        assert d["unvouched"] > 0 and d["unbacked_acks"] > 0, "the stolen certificate tried"
    else:  # the same attacks without TLS, measured in the same run: they do work there
        assert d["destroyed"] > 0 and d["forged"] > 0, d
