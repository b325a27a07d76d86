"""zenoh settings passed through (issue #25 part 1): `--zenoh-config FILE`, `[zenoh]` in the agent
TOML, `uav-router --zenoh-config`; the fleet's own keys refused; bad input one line, exit 2.

The end-to-end check is a real agent process whose zenoh session serves what it was given:
its admin space (turned on by the TOML table) answers a query with the metadata of the file.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path
from typing import Any

import pytest

from agent.cli import main as agent_main
from agent.config import FAST
from agent.router import build_parser as router_parser
from agent.router import main as router_main
from agent.router import spec_from as router_spec
from agent.zenoh_config import PROTECTED, parse_json5, settings
from agent.zenoh_transport import SessionSpec, make_config, open_session
from sim_harness.spawn import AgentSpec, Children, free_port, spawn_agent, wait_tcp, write_config
from tests.conftest import FIELD124, REPO, wait_until

# the style of zenoh's DEFAULT_CONFIG.json5: comments, bare keys, single quotes, trailing commas
ZENOH_STYLE = """{
  // a companion computer on a 1 Mbit/s radio: smaller batches
  metadata: { name: 'uav-0', site: "north", },
  transport: {
    link: { tx: { batch_size: 0x2000, /* 8192 */ }, },
    unicast: { open_timeout: 5000, },
  },
}
"""


def test_json5_as_zenoh_writes_it_reads_like_the_json_it_means() -> None:
    assert parse_json5(ZENOH_STYLE, "z.json5") == {
        "metadata": {"name": "uav-0", "site": "north"},
        "transport": {"link": {"tx": {"batch_size": 8192}}, "unicast": {"open_timeout": 5000}}}
    assert parse_json5('{"a": [1, 2.5, -3, .5, +4], "b": "x\\"y", "c": null}', "j") == {
        "a": [1, 2.5, -3, 0.5, 4], "b": 'x"y', "c": None}
    for bad, what in (("{a: 'x}", "unterminated string at line 1"), ("{\n a: #}", "'#' at line 2"),
                      ("{a: NaN}", "NaN"), ("{a: 1", "Expected JSON5 in f.json5"),
                      ("/* open", "unclosed comment")):
        with pytest.raises(ValueError, match=what) as e:
            parse_json5(bad, "f.json5")
        assert "\n" not in str(e.value)


@pytest.mark.parametrize("doc", [
    {"mode": "client"},
    {"id": "aa"},
    {"listen": {"endpoints": ["tcp/0.0.0.0:7447"]}},
    {"connect/endpoints": {"peer": ["tcp/10.0.0.1:7447"]}},  # a mode-dependent value too
    {"scouting": {"multicast": {"enabled": True}}},
    {"scouting": {"gossip": {"autoconnect": {"peer": ["router", "peer"]}}}},
    {"transport": {"link": {"tx": {"lease": 10000, "batch_size": 8192}}}},
    {"transport": {"link": {"tx": {"keep_alive": 2}}}},
    {"transport": {"link": {"tx": {}}}},  # an empty object would reset the lease to 10 s
    {"transport": {"link": {"protocols": ["tcp", "tls"]}}},
    {"transport/link/tls/enable_mtls": False},
    {"access_control": {"enabled": False}},
])
def test_the_fleets_own_keys_are_refused_naming_what_sets_them(doc: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"in z\.json5 (is|touches) the fleet's.*: set by ") as e:
        settings(doc, "z.json5")
    assert any(k in str(e.value) for k in PROTECTED)


def test_settings_nest_paths_and_name_the_builders_keys_they_replace() -> None:
    a = settings({"transport/link/tx/batch_size": 8192, "metadata": {"name": "u"}}, "a")
    b = settings({"transport": {"link": {"tx": {"batch_size": 8192}}}, "metadata/name": "u"}, "b")
    assert a.doc == b.doc and a.to_json() == b.to_json()
    assert a.tuned == ("transport/link/tx/batch_size",)
    merged = a.merged(settings({"metadata": {"site": "s"}, "connect/retry/period_max_ms": 900}, "c"))
    assert merged.doc["metadata"] == {"name": "u", "site": "s"}
    assert merged.tuned == ("connect/retry/period_max_ms", "transport/link/tx/batch_size")
    with pytest.raises(ValueError, match="Expected zenoh keys like"):
        settings({"transport//link": 1}, "d")
    with pytest.raises(ValueError, match="Expected a table of zenoh settings"):
        settings([1], "e")
    with pytest.raises(ValueError, match="Expected a JSON value for zenoh key metadata/at"):
        settings({"metadata": {"at": datetime.date(2026, 1, 1)}}, "f")  # a TOML date
    with pytest.raises(ValueError, match="Expected a finite number for zenoh key qos/x"):
        settings({"qos": {"x": [1.0, float("nan")]}}, "g")


def _config(doc: dict[str, Any], **spec: Any) -> Any:
    return make_config(SessionSpec(zenoh=settings(doc, "t").to_json(), **spec))


def test_settings_go_in_key_by_key_and_the_builders_others_stay() -> None:
    c = _config({"transport": {"link": {"tx": {"batch_size": 8192}},
                               "unicast": {"max_sessions": 3}},
                 "metadata": {"name": "uav-0"},  # free-form: inserted whole
                 "timestamping": {"enabled": {"peer": True}},  # mode-dependent: whole, merged
                 "connect": {"retry": {"period_init_ms": 100}}},  # a struct zenoh takes whole
                index=3, salt=0)
    got = {k: json.loads(c.get_json(k)) for k in (
        "transport/link/tx/batch_size", "transport/unicast/max_sessions", "metadata",
        "transport/link/tx/lease", "transport/link/tx/keep_alive", "id", "connect/retry",
        "scouting/multicast/enabled", "transport/link/rx/buffer_size")}
    assert got["transport/link/tx/batch_size"] == 8192
    assert got["transport/unicast/max_sessions"] == 3 and got["metadata"] == {"name": "uav-0"}
    assert json.loads(c.get_json("timestamping/enabled"))["peer"] is True
    # the fleet's keys and the builder's other tuning keep their values
    assert (got["transport/link/tx/lease"], got["transport/link/tx/keep_alive"]) == (1000, 4)
    assert got["id"] == "13" and got["scouting/multicast/enabled"] is False
    assert got["connect/retry"]["period_init_ms"] == 100
    assert got["connect/retry"]["period_max_ms"] == 500  # the builder's, merged under it
    assert got["transport/link/rx/buffer_size"] == 16384


@pytest.mark.parametrize("doc,what", [
    ({"nosuch": {"key": 1}}, "unknown zenoh key nosuch"),
    ({"transport": {"unicast": {"bogus": 1}}}, "unknown field `bogus`"),
    ({"transport/link/tx/batch_size": "big"}, 'batch_size = "big": '),
])
def test_a_key_or_value_zenoh_refuses_is_one_line(doc: dict[str, Any], what: str) -> None:
    with pytest.raises(ValueError, match=what) as e:
        _config(doc)
    assert "\n" not in str(e.value) and " at /" not in str(e.value)


def _agent_argv(tmp_path: Path, port: int, *extra: str) -> list[str]:
    return ["--id", "uav-0", "--fleet", "zc", "--sensors", str(FIELD124), "--no-service",
            "--listen", f"tcp/127.0.0.1:{port}", "--insecure", *extra]


def test_bad_zenoh_settings_exit_2_with_one_line_and_nothing_started(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    toml = tmp_path / "agent.toml"
    cases: list[tuple[list[str], str]] = []
    for i, (text, what) in enumerate([
            ("{metadata: {name: 'x'}", "Expected JSON5 in "),
            ("{transport: {link: {tx: {lease: 500}}}}", "transport/link/tx/lease in "),
            ("{nosuch: 1}", "unknown zenoh key nosuch"),
            ("{transport: {link: {tx: {batch_size: 'big'}}}}", "bad zenoh setting")]):
        f = tmp_path / f"z{i}.json5"
        f.write_text(text)
        cases.append((["--zenoh-config", str(f)], what))
    cases.append((["--zenoh-config", str(tmp_path / "missing.json5")], "cannot read --zenoh-config"))
    toml.write_text('[zenoh]\nmode = "client"\n')
    cases.append((["--config", str(toml)], "zenoh key mode in the [zenoh] table of"))
    for extra, what in cases:
        assert agent_main(_agent_argv(tmp_path, port, *extra)) == 2
        err = capsys.readouterr().err
        assert err.startswith("uav-agent: error: ") and err.count("\n") == 1, err
        assert what in err, err
        assert not wait_tcp(f"tcp/127.0.0.1:{port}", 0.0)  # no session was opened
    for text, what in (("{scouting: {multicast: {enabled: true}}}", "scouting/multicast/enabled"),
                       ("{transport: {unicast: {bogus: 1}}}", "unknown field `bogus`")):
        f = tmp_path / "r.json5"
        f.write_text(text)
        assert router_main(["--listen", f"tcp/127.0.0.1:{port}", "--zenoh-config", str(f),
                            "--insecure"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("uav-router: error: ") and err.count("\n") == 1 and what in err, err
        assert not wait_tcp(f"tcp/127.0.0.1:{port}", 0.0)


def _admin(endpoint: str, timeout_s: float, mode: str = "peer") -> dict[str, Any]:
    """The `@/<zid>/<mode>` admin-space record of the session at `endpoint`, asked by a client."""
    found: dict[str, Any] = {}
    client = open_session(SessionSpec(connect=(endpoint,), mode="client", gossip=False))
    try:
        def answered() -> bool:
            for reply in client.get(f"@/*/{mode}", timeout=1.0):
                if reply.ok is not None:
                    found.update(json.loads(bytes(reply.ok.payload.to_bytes())))
            return bool(found)

        wait_until(answered, timeout_s, f"the admin space of {endpoint}")
    finally:
        client.close()
    return found


def test_a_router_session_serves_the_settings_of_its_file(tmp_path: Path) -> None:
    f = tmp_path / "router.json5"
    f.write_text("{metadata: {name: 'router-a'}, "
                 "adminspace: {enabled: true, permissions: {read: true}}}")
    ep = f"tcp/127.0.0.1:{free_port()}"
    spec = router_spec(router_parser().parse_args(["--listen", ep, "--zenoh-config", str(f),
                                                  "--insecure"]))
    assert (spec.mode, spec.lease_ms) == ("router", 1000)
    router = open_session(spec)
    try:
        assert _admin(ep, 20.0, "router")["metadata"] == {"name": "router-a"}
    finally:
        router.close()


@pytest.mark.integration
def test_a_real_agent_runs_with_its_file_and_toml_zenoh_settings(tmp_path: Path) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    config = write_config(FAST, tmp_path / "agent.toml")
    with config.open("a") as fh:  # the TOML's [zenoh] table opens the admin space
        fh.write("\n[zenoh.adminspace]\nenabled = true\npermissions = { read = true }\n")
    zfile = tmp_path / "zenoh.json5"
    zfile.write_text(ZENOH_STYLE)
    children = Children(tmp_path / "logs", timeout_s=90.0)
    try:
        agent = spawn_agent(children, AgentSpec(
            "uav-0", 0, "zc", FIELD124, config, ep, service=False, insecure=True,
            extra=("--zenoh-config", str(zfile))))
        assert wait_tcp(ep, 30.0), agent.stderr.read_text()
        record = _admin(ep, 30.0)
        assert record["metadata"] == {"name": "uav-0", "site": "north"}
        assert record["zid"].endswith("10")  # --index 0 still fixes the id
        wait_until(lambda: "zenoh settings passed through" in agent.stderr.read_text(), 10.0,
                   "the agent's log line naming the settings")
        line = next(t for t in agent.stderr.read_text().splitlines() if "passed through" in t)
        assert "transport/link/tx/batch_size=8192" in line and "replacing the agent's own" in line
        assert agent.alive()
        assert agent.child.stop(10.0) == 0
    finally:
        children.close()


def _blocks(text: str, lang: str) -> list[str]:
    parts = text.split("```" + lang + "\n")[1:]
    return [p.split("```", 1)[0] for p in parts]


def test_the_deploy_guides_examples_are_what_the_agent_takes(tmp_path: Path) -> None:
    import shlex
    import tomllib

    from agent.cli import build_parser

    guide = (REPO / "docs" / "DEPLOY.md").read_text()
    toml = next(b for b in _blocks(guide, "toml") if "[zenoh" in b)
    zs = settings(tomllib.loads(toml)["zenoh"], "DEPLOY.md")
    assert zs.tuned == ("transport/link/tx/batch_size",)
    make_config(SessionSpec(zenoh=zs.to_json()))
    json5 = next(b for b in _blocks(guide, "json5"))
    make_config(SessionSpec(zenoh=settings(parse_json5(json5, "DEPLOY.md"), "DEPLOY.md").to_json()))
    env = next(ln for ln in guide.splitlines() if ln.startswith("UAV_ARGS="))
    args = build_parser().parse_args(["--config", "agent.toml", *shlex.split(env[9:])])
    assert (args.id, args.index, args.vehicle, args.mavlink) == (
        "uav-3", 3, "mavlink", "udpin:127.0.0.1:14600")
    assert args.pki == "/etc/uavfleet/pki" and not args.insecure  # the guide runs over TLS
    unit = (REPO / "deploy" / "uav-agent.service").read_text()
    assert "$UAV_ARGS" in unit and "EnvironmentFile=/etc/uavfleet/agent.env" in unit
