"""Sites joined by routers (issue #25): real agents and `uav-router`s in network namespaces.

Two sites of two UAVs each, every site in its own namespace with its own router; the agents
are given only their site's router and the lower-index peers of their own site (`--site`).
The routers are linked over a backhaul bridge. The fleet must agree on one plan, each side
of a cut backhaul must cover its own sensors with its own UAVs, the healed fleet must agree
again, survive a kill -9, and a site whose router dies must go on serving itself. Judged from the agents' histories (an outside observer cannot reach into the
namespaces). Needs root; skipped otherwise.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from agent.config import FAST
from agent.router import build_parser, spec_from
from agent.router import main as router_main
from agent.zenoh_transport import SessionSpec, make_config
from sim_harness.net import SitesNet, is_root, leftover_namespaces
from sim_harness.sites import Sites, start_sites, wait_for
from sim_harness.spawn import AgentProc, Child, Children
from tests.conftest import FIELD124

SITES, PER_SITE = 2, 2
needs_root = pytest.mark.skipif(not is_root(), reason="network namespaces need root")


def test_router_flags_are_checked_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--listen", "tcp/127.0.0.1:7447", "--lease-ms", "5", "--insecure"],
                 ["--listen", "tcp/127.0.0.1:7447", "--id", "bad id", "--insecure"],
                 ["--listen", "127.0.0.1:7447", "--insecure"],  # not an endpoint
                 ["--listen", "tcp/127.0.0.1:7447"],  # no credentials (nor --insecure)
                 ["--listen", "tcp/127.0.0.1:7447", "--insecure", "--pki", "pki"],  # both
                 []):  # --listen is required
        with pytest.raises(SystemExit) as e:
            code = router_main(argv)
            raise SystemExit(code)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("uav-router: error: ") and err.count("\n") == 1, err


def test_a_router_session_has_the_fleet_lease_and_a_site_peer_never_dials_routers() -> None:
    spec = spec_from(build_parser().parse_args(["--listen", "tcp/127.0.0.1:7447", "--insecure"]))
    assert (spec.mode, spec.lease_ms, spec.keep_alive, spec.multicast) == ("router", 1000, 4,
                                                                           False)
    router = json.loads(make_config(spec).get_json("scouting/gossip/autoconnect"))
    assert router["router"] == []
    peer = make_config(SessionSpec(connect=("tcp/127.0.0.1:7447",), site=True))
    assert json.loads(peer.get_json("scouting/gossip/autoconnect"))["peer"] == ["peer"]
    with pytest.raises(ValueError, match="site member in peer mode"):
        SessionSpec(mode="client", site=True)


def test_last_adopted_reads_only_new_complete_lines_of_a_history(tmp_path: Path) -> None:
    """No root: the predicates poll every history every 20 ms, so each poll reads only what
    was appended since (a torn last line waits for its end), and a missing file is no plan."""
    path = tmp_path / "uav-0.jsonl"
    agent = AgentProc("uav-0", 0, "tcp/127.0.0.1:1", cast(Child, None), path)
    sites = Sites(cast(SitesNet, None), cast(Children, None), {"uav-0": agent}, {"uav-0": 0})

    def line(**rec: Any) -> str:
        return json.dumps(rec, sort_keys=True) + "\n"

    assert sites.last_adopted("uav-0") is None  # not written yet
    path.write_text(line(kind="start", t=1.0) +
                    line(kind="adopt", epoch=0, digest="aa", uavs=["uav-0", "uav-1"], t=2.0))
    assert sites.last_adopted("uav-0") == (0, "aa", ("uav-0", "uav-1"))
    torn = line(kind="adopt", epoch=1, digest="bb", uavs=["uav-0"], t=3.0)
    with path.open("a") as fh:
        fh.write(line(kind="uav_lost", peer="uav-1", t=2.5) + torn[:20])
    assert sites.last_adopted("uav-0") == (0, "aa", ("uav-0", "uav-1"))
    with path.open("a") as fh:
        fh.write(torn[20:])
    assert sites.last_adopted("uav-0") == (1, "bb", ("uav-0",))
    assert sites.agreed(["uav-0"], ["uav-0"])


@pytest.fixture
def sites(tmp_path: Path) -> Iterator[Sites]:
    net = SitesNet(SITES)
    children = Children(tmp_path / "logs", timeout_s=150.0)
    try:
        yield start_sites(net, children, tmp_path, PER_SITE, FAST, FIELD124,
                          f"sites{time.monotonic_ns() % 10**9}", insecure=True)
    finally:
        children.close()
        net.close()
        assert leftover_namespaces(net.tag) == []


@pytest.mark.netns
@needs_root
def test_sites_agree_survive_a_cut_backhaul_and_heal(sites: Sites) -> None:
    everyone = sorted(sites.agents)
    first = wait_for(lambda: sites.agreed(everyone, everyone), 60.0)
    assert first is not None, {u: sites.last_adopted(u) for u in everyone}

    # the backhaul of site 1 is cut: each side covers the field with its own UAVs
    sites.net.cut(1)
    split = wait_for(lambda: all(sites.agreed(sites.side(s), sites.side(s))
                                 for s in range(SITES)), 20.0)
    assert split is not None, {u: sites.last_adopted(u) for u in everyone}

    sites.net.heal(1)
    healed = wait_for(lambda: sites.agreed(everyone, everyone), 20.0)
    assert healed is not None, {u: sites.last_adopted(u) for u in everyone}

    # a UAV of site 0 dies: everyone left, on both sites, agrees on a plan without it
    sites.agents["uav-0"].signal(signal.SIGKILL)
    rest = everyone[1:]
    killed = wait_for(lambda: sites.agreed(rest, rest), 20.0)
    assert killed is not None, {u: sites.last_adopted(u) for u in rest}

    # site 1's router dies: site 1 keeps its own mesh and serves itself, site 0 goes on
    sites.children.all["router-1"].signal(signal.SIGKILL)
    alone = wait_for(sites.agreeing(sites.side(0), sites.side(1)), 20.0)
    assert alone is not None, {u: sites.last_adopted(u) for u in rest}
    print(f"sites: first plan {first:.2f} s, cut -> each side {split:.2f} s, "
          f"heal -> one plan {healed:.2f} s, kill -9 -> {killed:.2f} s, "
          f"router killed -> each side {alone:.2f} s")


def test_site_peers_given_only_their_router_keep_their_mesh_when_it_dies() -> None:
    """No root needed: one router and two `--site` peers on loopback, each peer given only the
    router's endpoint. They learn each other through the router's gossip and link directly,
    so once the router is closed a put and a token still go from one to the other."""
    from agent.zenoh_transport import open_session
    from sim_harness.spawn import free_port
    from tests.conftest import wait_until

    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(SessionSpec(listen=(router_ep,), mode="router"))
    a = open_session(SessionSpec(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(router_ep,),
                                 site=True, index=1))
    b = open_session(SessionSpec(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(router_ep,),
                                 site=True, index=2))
    got: list[bytes] = []
    sub = a.declare_subscriber("site/b", lambda s: got.append(bytes(s.payload.to_bytes())))
    token = b.liveliness().declare_token("site/alive/b")
    try:
        wait_until(lambda: str(b.zid()) in {str(z) for z in a.info.peers_zid()}, 20.0,
                   "a direct link between the two site peers (learnt by gossip)")
        router.close()

        def heard() -> bool:
            b.put("site/b", b"after")
            return b"after" in got

        wait_until(heard, 10.0, "a put from b reaching a with the router gone")

        def token_seen() -> bool:  # a first query after a change can miss replies: ask again
            return [str(r.ok.key_expr) for r in a.liveliness().get("site/alive/*", timeout=1.0)
                    if r.ok is not None] == ["site/alive/b"]

        wait_until(token_seen, 10.0, "b's token at a with the router gone")
    finally:
        token.undeclare()
        sub.undeclare()
        for s in (b, a, router):
            if not s.is_closed():
                s.close()
