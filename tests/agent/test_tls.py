"""Mutual TLS and the ACL (DESIGN.md 7): real agent processes on loopback, and the flags and config."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.cli import build_parser, main
from agent.credentials import parse_peers, tls_from
from agent.identity import Identity, Signer
from agent.pki import main as pki_main
from agent.pki import make_ca, make_cert, make_fleet
from agent.zenoh_transport import SessionSpec, TlsSpec, acl_config, make_config, open_session
from shared_state import wire
from shared_state.links import OpsCommand
from shared_state.messages import PlanMsg, Status, view_digest
from sim_harness.fleet import Fleet
from sim_harness.observer import Observer
from tests.agent.conftest import converged
from tests.conftest import FIELD124, now_ms, wait_until

UAVS = ("uav-0", "uav-1", "uav-2")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The fleet's CA and certificates, and a rogue CA's certificate for CN uav-1."""
    fleet_dir = tmp_path_factory.mktemp("pki")
    make_fleet(fleet_dir, [*UAVS, "operator"])
    rogue_dir = tmp_path_factory.mktemp("rogue")
    make_cert(rogue_dir, "uav-1", make_ca(rogue_dir, "rogue-ca"))
    return fleet_dir, rogue_dir


@pytest.fixture(scope="module")
def tls_fleet(pki: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    f = Fleet(tmp_path_factory.mktemp("fleet"), FIELD124, timeout_s=120.0, tls=pki[0],
              tls_peers="uav-{0..15}")
    try:
        f.start(len(UAVS))
        yield f
    finally:
        f.close()


@pytest.fixture(scope="module")
def obs(tls_fleet: Fleet) -> Iterator[Observer]:
    with tls_fleet.observe(tls=tls_fleet.tls_spec()) as o:
        yield o


@pytest.fixture(scope="module")
def sensor_ids() -> list[str]:
    from planner.fileio import read_sensors

    return sorted(read_sensors(FIELD124)[0])


def sealed(d: Path, cn: str, key: str, payload: bytes) -> bytes:
    """`payload` signed for `key` with member `cn`'s certificate in folder `d`."""
    return Signer(Identity.load(d / f"{cn}.pem", d / f"{cn}.key")).seal(key, payload, True)


def outside(f: Fleet, tls: TlsSpec) -> Any:
    """A zenoh session that dials every agent of `f` with the given certificate."""
    return open_session(SessionSpec(connect=tuple(f.endpoints()), tls=tls))


def reported(obs: Observer, key: tuple[int, str], since: float) -> bool:
    """Every agent's own status since `since` names plan `key`: the agents adopted it (a put on
    plan/<uav> by another holder of that UAV's certificate counts for obs.agreed, not here)."""
    return all((st := obs.status_since(u, since)) is not None and st.plan == key for u in UAVS)


def adopted_digests(f: Fleet) -> set[str]:
    return {line["digest"] for a in f.agents.values() for line in a.history_lines()
            if line.get("kind") == "adopt"}


@pytest.mark.integration
def test_three_agents_converge_over_mutual_tls(tls_fleet: Fleet, obs: Observer,
                                               sensor_ids: list[str]) -> None:
    assert all(ep.startswith("tls/127.0.0.1:") for ep in tls_fleet.endpoints())
    plan = converged(obs, UAVS, sensor_ids, 30.0)
    assert {u: p.digest for u, p in obs.plans().items()} == {u: plan.digest for u in UAVS}

    def all_live() -> bool:
        return all((st := obs.status(u)) is not None and st.view == view_digest(UAVS) for u in UAVS)

    # a status is a heartbeat: one sent before its agent saw the last peer can arrive after the plan
    wait_until(all_live, 10.0, f"every status to list {list(UAVS)} as live")


@pytest.mark.integration
def test_peer_with_a_rogue_ca_cert_cannot_connect_or_inject(
        tls_fleet: Fleet, obs: Observer, pki: tuple[Path, Path], sensor_ids: list[str]) -> None:
    plan = converged(obs, UAVS, sensor_ids, 30.0)
    rogue_dir = pki[1]
    # the attacker knows the public fleet CA, but its own certificate is from another CA
    rogue = outside(tls_fleet, tls_fleet.tls_spec("uav-1", rogue_dir))
    # a valid fleet certificate dialling at the same moment: the control that links come up
    honest = outside(tls_fleet, tls_fleet.tls_spec("uav-2"))
    try:
        forged = dataclasses.replace(plan, epoch=plan.epoch + 300, digest="")
        control = dataclasses.replace(plan, epoch=plan.epoch + 100, digest="")
        since = time.monotonic()

        def control_adopted() -> bool:
            # the rogue keeps trying while the honest session's plan propagates
            rogue.put(obs.prefix + "plan/uav-1", wire.encode(PlanMsg("uav-1", forged)))
            if len(list(honest.info.peers_zid())) < len(UAVS):
                return False
            key = obs.prefix + "plan/uav-2"
            honest.put(key, sealed(pki[0], "uav-2", key,
                                   wire.encode(PlanMsg("uav-2", control))))
            return reported(obs, control.key, since)

        wait_until(control_adopted, 20.0, "the honest session's plan adopted", poll_s=0.1)
        assert list(rogue.info.peers_zid()) == []
        wait_until(lambda: control.digest in adopted_digests(tls_fleet), 5.0, "adopt lines")
        assert forged.digest not in adopted_digests(tls_fleet)
    finally:
        rogue.close()
        honest.close()


@pytest.mark.integration
def test_valid_cert_cannot_publish_under_another_uavs_id(
        tls_fleet: Fleet, obs: Observer, pki: tuple[Path, Path], sensor_ids: list[str]) -> None:
    plan = converged(obs, UAVS, sensor_ids, 30.0)
    # a session holding uav-2's genuine certificate speaks for uav-1 and a made-up uav-9
    spoof = outside(tls_fleet, tls_fleet.tls_spec("uav-2"))
    token = None
    try:
        wait_until(lambda: len(list(spoof.info.peers_zid())) == len(UAVS), 10.0,
                   "the uav-2 session linked to every agent")
        st = obs.status("uav-1")
        assert st is not None
        forged_status = dataclasses.replace(st, seq=st.seq + 10**6, state="leaving")
        forged = dataclasses.replace(plan, epoch=plan.epoch + 200, digest="")
        control = dataclasses.replace(plan, epoch=plan.epoch + 100, digest="")
        since = time.monotonic()
        # the ACL admits any member's token and puts on UAV keys: the signature decides
        token = spoof.liveliness().declare_token(obs.prefix + "alive/uav-9")
        for key, body in (("status/uav-1", wire.encode(forged_status)),
                          ("plan/uav-1", wire.encode(PlanMsg("uav-1", forged)))):
            k = obs.prefix + key
            spoof.put(k, body)  # unsigned: not an envelope
            spoof.put(k, sealed(pki[0], "uav-2", k, body))  # uav-2's signature on uav-1's key
        # the same link, after the forgeries: its own key is allowed, and a lower epoch, so
        # its adoption proves the higher forged plan never arrived
        k = obs.prefix + "plan/uav-2"
        spoof.put(k, sealed(pki[0], "uav-2", k, wire.encode(PlanMsg("uav-2", control))))
        wait_until(lambda: reported(obs, control.key, since), 10.0,
                   "uav-2's own plan adopted by every agent")
        assert forged.digest not in adopted_digests(tls_fleet)
        for u in UAVS:
            got = obs.status_since(u, since)
            assert isinstance(got, Status) and got.plan == control.key
            # a leaving status for uav-1 would suppress it; a uav-9 token would add it
            assert got.view == view_digest(UAVS), (u, got.live_n)
        assert all(a.alive() for a in tls_fleet.agents.values())
    finally:
        if token is not None:
            token.undeclare()
        spoof.close()


@pytest.mark.integration
def test_only_the_operator_may_send_ops(tls_fleet: Fleet, obs: Observer, pki: tuple[Path, Path],
                                        sensor_ids: list[str]) -> None:
    plan = converged(obs, UAVS, sensor_ids, 30.0)
    uav0 = outside(tls_fleet, tls_fleet.tls_spec("uav-0"))
    try:
        wait_until(lambda: len(list(uav0.info.peers_zid())) == len(UAVS), 10.0,
                   "the uav-0 session linked to every agent")
        control = dataclasses.replace(plan, epoch=plan.epoch + 100, digest="")
        k = obs.prefix + "ops/op-spoof"
        uav0.put(k, sealed(pki[0], "uav-0", k, wire.encode(
            OpsCommand("op-spoof", "go_home", uav="uav-1", time_ms=now_ms()))))
        k = obs.prefix + "plan/uav-0"
        uav0.put(k, sealed(pki[0], "uav-0", k, wire.encode(PlanMsg("uav-0", control))))
        # uav-1 handles messages of one link in order: the plan's adoption comes after the ops
        wait_until(lambda: any(h.get("digest") == control.digest and h["kind"] == "adopt"
                               for h in tls_fleet.agents["uav-1"].history_lines()),
                   10.0, "uav-1 adopts uav-0's plan")
        assert "leave" not in [h["kind"] for h in tls_fleet.agents["uav-1"].history_lines()]
        assert tls_fleet.agents["uav-1"].alive()
    finally:
        uav0.close()
    # the operator's certificate may: uav-2 goes home and the others cover the field
    t = time.monotonic()
    obs.ops(OpsCommand("op-home", "go_home", uav="uav-2", time_ms=now_ms()))
    converged(obs, ["uav-0", "uav-1"], sensor_ids, 10.0, t)
    wait_until(lambda: not tls_fleet.agents["uav-2"].alive(), 5.0, "uav-2 exits after leaving")
    assert "leave" in [h["kind"] for h in tls_fleet.agents["uav-2"].history_lines()]


# --- flags, config and the generated ACL (no processes) ---

def _args(*flags: str) -> Any:
    return build_parser().parse_args(["--id", "uav-1", "--fleet", "f", "--sensors", "x.csv",
                                      *flags])


@pytest.fixture
def files(pki: tuple[Path, Path]) -> dict[str, str]:
    """uav-1's TLS files (the flags' --id is uav-1)."""
    d = pki[0]
    return {"ca": str(d / "ca.pem"), "cert": str(d / "uav-1.pem"), "key": str(d / "uav-1.key")}


def _tls_flags(f: dict[str, str]) -> list[str]:
    return ["--tls-ca", f["ca"], "--tls-cert", f["cert"], "--tls-key", f["key"]]


def test_parse_peers_ranges_lists_and_errors() -> None:
    assert parse_peers("uav-{0..2}") == ("uav-0", "uav-1", "uav-2")
    assert parse_peers("b, a,a,,x{9..10}y") == ("a", "b", "x10y", "x9y")
    for bad in ("uav-{3..1}", "uav 1", "uav/1", "uav-*"):
        with pytest.raises(ValueError, match="Expected"):
            parse_peers(bad)


@given(st.lists(st.from_regex(r"[A-Za-z0-9_.:-]{1,12}", fullmatch=True), max_size=8))
def test_parse_peers_of_a_list_is_its_sorted_set(ids: list[str]) -> None:
    assert parse_peers(",".join(ids)) == tuple(sorted(set(ids)))


def test_no_tls_flags_means_no_tls() -> None:
    assert tls_from(_args()) is None


def test_tls_flags_give_options_with_own_id(files: dict[str, str]) -> None:
    got = tls_from(_args(*_tls_flags(files), "--tls-peers", "uav-{2..3}"))
    assert got is not None and got.peers == ("uav-1", "uav-2", "uav-3")
    assert (got.ca, got.cert, got.key) == (files["ca"], files["cert"], files["key"])


@pytest.mark.parametrize(("drop", "extra", "message"), [
    ("key", ["--tls-peers", "uav-0"], "go together; missing --tls-key"),
])
def test_tls_flag_errors(files: dict[str, str], drop: str, extra: list[str],
                         message: str) -> None:
    flags = _tls_flags(files)
    if drop:
        i = flags.index(f"--tls-{drop}")
        flags = flags[:i] + flags[i + 2:]
    with pytest.raises(ValueError, match=message):
        tls_from(_args(*flags, *extra))


def test_peers_without_files_and_unreadable_files(files: dict[str, str], tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--tls-peers needs"):
        tls_from(_args("--tls-peers", "uav-0"))
    files["key"] = str(tmp_path / "missing.key")
    with pytest.raises(ValueError, match="cannot read --tls-key"):
        tls_from(_args(*_tls_flags(files), "--tls-peers", "uav-0"))


def test_certificate_cn_must_be_the_id(files: dict[str, str], pki: tuple[Path, Path],
                                       tmp_path: Path) -> None:
    files["cert"] = str(pki[0] / "uav-0.pem")
    with pytest.raises(ValueError, match="CN 'uav-0', expected the --id 'uav-1'"):
        tls_from(_args(*_tls_flags(files), "--tls-peers", "uav-0"))
    (tmp_path / "junk.pem").write_text("not a certificate\n", encoding="ascii")
    files["cert"] = str(tmp_path / "junk.pem")
    with pytest.raises(ValueError, match="not a PEM certificate"):
        tls_from(_args(*_tls_flags(files), "--tls-peers", "uav-0"))


def test_tls_table_in_the_config_file_and_flags_win(files: dict[str, str], tmp_path: Path) -> None:
    toml = tmp_path / "agent.toml"
    toml.write_text(f'[tls]\nca = "{files["ca"]}"\ncert = "{files["cert"]}"\n'
                    f'key = "{files["key"]}"\npeers = ["uav-0", "uav-4"]\n', encoding="utf-8")
    got = tls_from(_args("--config", str(toml)))
    assert got is not None and got.peers == ("uav-0", "uav-1", "uav-4")
    got = tls_from(_args("--config", str(toml), "--tls-peers", "uav-7"))
    assert got is not None and got.peers == ("uav-1", "uav-7")
    toml.write_text('[tls]\ncafile = "x"\n', encoding="utf-8")
    with pytest.raises(ValueError, match="Expected \\[tls\\] keys"):
        tls_from(_args("--config", str(toml)))


def test_main_exits_2_with_one_line(files: dict[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--id", "uav-1", "--fleet", "f", "--sensors", str(FIELD124),
            "--tls-ca", files["ca"], "--tls-cert", files["cert"]]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing --tls-key" in err


def test_session_spec_with_tls_takes_only_tls_endpoints(files: dict[str, str]) -> None:
    tls = TlsSpec(files["ca"], files["cert"], files["key"], "f", ("uav-0",))
    with pytest.raises(ValueError, match="Expected tls/ endpoints"):
        SessionSpec(listen=("tcp/127.0.0.1:7447",), tls=tls)
    SessionSpec(listen=("tls/127.0.0.1:7447",), connect=("tls/127.0.0.1:7448",), tls=tls)
    SessionSpec(listen=("tcp/127.0.0.1:7447",))  # without TLS: as before
    for peers in (("operator",), ("uav*",)):
        with pytest.raises(ValueError, match="Expected"):
            TlsSpec(files["ca"], files["cert"], files["key"], "f", peers)


def test_make_config_with_tls(files: dict[str, str]) -> None:
    tls = TlsSpec(files["ca"], files["cert"], files["key"], "f", ("uav-0", "uav-1"))
    c = make_config(SessionSpec(listen=("tls/127.0.0.1:7447",), tls=tls))
    assert json.loads(c.get_json("transport/link/protocols")) == ["tls"]
    link = json.loads(c.get_json("transport/link/tls"))
    assert link["enable_mtls"] is True and link["root_ca_certificate"] == files["ca"]
    assert link["connect_certificate"] == link["listen_certificate"] == files["cert"]
    acl = json.loads(c.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    plain = make_config(SessionSpec(listen=("tcp/127.0.0.1:7447",)))
    assert json.loads(plain.get_json("access_control"))["enabled"] is False


def test_acl_grants_by_role_not_by_a_list_of_ids() -> None:
    """Any member may write the UAV kinds (its signature decides whose they are); only the
    operator writes ops, only the field field/data, the router relays; nothing names a UAV."""
    acl = acl_config("f", ["uav-1", "uav-0"])
    assert acl == acl_config("f")  # the ids are ignored
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["member"] == {"id": "member", "link_protocols": ["tls"]}
    assert sorted(c for s in acl["subjects"] for c in s.get("cert_common_names", [])) == \
        ["field", "operator", "router"]

    def writes(subject: str) -> set[str]:
        return {k for pol in acl["policies"] if subject in pol["subjects"] for rid in pol["rules"]
                for k in rules[rid]["key_exprs"] if rules[rid]["flows"] == ["ingress"]
                and set(rules[rid]["messages"]) & {"put", "delete", "reply", "liveliness_token",
                                                    "declare_queryable"}}

    assert writes("member") == {f"uavfleet/f/{k}/*" for k in
                                ("status", "gossip", "plan", "state", "alive", "crl", "cert")}
    assert writes("operator") == {"uavfleet/f/ops/**", "uavfleet/f/sim/**"}
    assert writes("field") == {"uavfleet/f/field/**", "uavfleet/f/data/**"}
    assert writes("router") == {"uavfleet/f/**"}


def test_pki_reuses_its_ca_and_refuses_bad_input_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    make_fleet(tmp_path, ["uav-0"])
    ca = (tmp_path / "ca.pem").read_bytes()
    make_fleet(tmp_path, ["uav-1"])
    assert (tmp_path / "ca.pem").read_bytes() == ca
    assert (tmp_path / "uav-1.pem").exists()
    assert oct((tmp_path / "uav-1.key").stat().st_mode & 0o777) == "0o600"
    capsys.readouterr()
    for argv in ([str(tmp_path), "uav 0"], [str(tmp_path), "--revoke", "uav-7"],
                 [str(tmp_path / "other"), "--uavs", "operator"]):
        assert pki_main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("uav-pki: error: ") and err.count("\n") == 1, err


@pytest.mark.integration
def test_routers_with_pki_relay_between_sites_over_mutual_tls(tmp_path: Path,
                                                               sensor_ids: list[str]) -> None:
    """Two sites of one UAV each, joined only by two `uav-router --pki`: the agents' ACL lets
    CN router relay, the routers run the same ACL on their own ingress."""
    from agent.config import FAST
    from sim_harness.spawn import (
        AgentSpec,
        AgentTls,
        Children,
        free_port,
        python_module,
        spawn_agent,
        wait_tcp,
        write_config,
    )

    d = tmp_path / "pki"
    make_fleet(d, ["uav-0", "uav-1", "observer", "router"])
    name = f"r{time.monotonic_ns() % 10**9}"
    routers = [f"tls/127.0.0.1:{free_port()}" for _ in range(2)]
    kids = Children(tmp_path / "logs", timeout_s=120.0)
    try:
        for i, ep in enumerate(routers):
            kids.spawn(f"router-{i}", python_module(
                "agent.router", "--listen", ep, "--pki", str(d), "--fleet", name,
                "--id", f"router-{i}", *(["--connect", routers[0]] if i else [])), pipe=False)
            assert wait_tcp(ep, 20.0), f"router-{i} listening"
        config = write_config(FAST, tmp_path / "agent.toml")
        watch = {}
        for i, router in enumerate(routers):
            uav = f"uav-{i}"
            spec = AgentSpec(uav, i, name, FIELD124, config, f"tls/127.0.0.1:{free_port()}",
                             connect=(router,), history=tmp_path / f"{uav}.jsonl",
                             tls=AgentTls(d / "ca.pem", d / f"{uav}.pem", d / f"{uav}.key", "",
                                          pki=d), extra=("--site",))
            watch[uav] = spawn_agent(kids, spec).endpoint
        obs_tls = TlsSpec(str(d / "ca.pem"), str(d / "observer.pem"), str(d / "observer.key"),
                          name, ("uav-0", "uav-1"))
        with Observer(name, watch, tls=obs_tls) as o:
            plan = converged(o, ("uav-0", "uav-1"), sensor_ids, 45.0,
                             what="two sites over TLS routers")
            assert {p.uav for p in plan.paths} == {"uav-0", "uav-1"}
    finally:
        kids.close()


def test_router_pki_flags_are_checked_with_one_line(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from agent.router import main as router_main

    for argv, needle in ((["--pki", str(tmp_path)], "--pki needs --fleet"),
                         (["--pki", str(tmp_path), "--fleet", "f"], "cannot read ca.pem"),
                         (["--fleet", "f"], "go with --pki")):
        assert router_main(["--listen", "tls/127.0.0.1:7447", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("uav-router: error: ") and err.count("\n") == 1 and needle in err


def test_pki_folder_from_the_flag_or_the_tls_table(pki: tuple[Path, Path], tmp_path: Path) -> None:
    d = pki[0]
    got = tls_from(_args("--pki", str(d)))
    assert got is not None and got.peers == UAVS, "the roster's UAV ids"
    assert (got.ca, got.cert, got.key) == (str(d / "ca.pem"), str(d / "uav-1.pem"),
                                           str(d / "uav-1.key"))
    toml = tmp_path / "agent.toml"
    toml.write_text(f'[tls]\npki = "{d}"\npeers = "uav-{{1..4}}"\n', encoding="utf-8")
    got = tls_from(_args("--config", str(toml)))
    assert got is not None and got.peers == ("uav-1", "uav-2", "uav-3", "uav-4")
    with pytest.raises(ValueError, match="not both"):
        tls_from(_args("--config", str(toml), "--tls-ca", str(d / "ca.pem")))
