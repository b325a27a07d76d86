"""An outsider's probe of a running fleet, for tests: dial each endpoint three ways, say which
linked, as the one JSON `ready` line the harness's children speak (sim_harness.proc).

    python -m tests.sim_harness.outsider --fleet F --pki DIR --rogue DIR [--field EP] EP ...

- plain: a client session over plain `tcp/` at the endpoint's address, no TLS at all;
- rogue: a TLS client whose certificate is another CA's (it trusts the fleet's CA, so only
  the server's check of the client's certificate can refuse it);
- member: a TLS client with the fleet's observer certificate, the control that links do come
  up from where the probe runs (a namespace of the run, or loopback).

A client's open fails when it gets no link (zenoh), so "linked" needs no waiting: the open
either returns a session or raises. It runs as its own process so that it can be started
inside a network namespace of the run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from agent.zenoh_transport import SessionSpec, TlsSpec, ZError, close_within, open_session
from sim_harness.field_attacks import open_without_certificate


def linked(open_it: object) -> bool:
    """True if the session opened (and then close it), False if zenoh refused it."""
    try:
        session = open_it()  # type: ignore[operator]
    except (ZError, RuntimeError):  # SessionError is a RuntimeError
        return False
    close_within([session])
    return True


def probe(endpoint: str, tls: TlsSpec, rogue: TlsSpec) -> dict[str, bool]:
    def client(spec: TlsSpec) -> object:
        return lambda: open_session(SessionSpec(connect=(endpoint,), mode="client",
                                                gossip=False, tls=spec))
    return {"plain": linked(lambda: open_without_certificate(endpoint.replace("tls/", "tcp/"))),
            "rogue": linked(client(rogue)), "member": linked(client(tls))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="outsider", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--pki", type=Path, required=True, help="the fleet's uav-pki folder")
    ap.add_argument("--rogue", type=Path, required=True,
                    help="another CA's folder with an observer certificate")
    ap.add_argument("--field", help="the field network's endpoint")
    ap.add_argument("mesh", nargs="*", help="agents' endpoints")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    ca, cert, key = (str(a.pki / n) for n in ("ca.pem", "observer.pem", "observer.key"))
    rogue = (str(a.rogue / "observer.pem"), str(a.rogue / "observer.key"))
    results = {ep: probe(ep, TlsSpec(ca, cert, key, a.fleet), TlsSpec(ca, *rogue, a.fleet))
               for ep in a.mesh}
    if a.field is not None:
        results[a.field] = probe(a.field, TlsSpec(ca, cert, key, a.fleet, network="field"),
                                 TlsSpec(ca, *rogue, a.fleet, network="field"))
    print(json.dumps({"ready": True, "results": results,
                      "seconds": round(time.monotonic() - t0, 2)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
