"""A hostile peer: malformed, oversized, replayed old-epoch and spoofed messages on fleet keys.

It joins the mesh as a zenoh peer (explicit connects to the victims) and, for `--duration`
seconds, cycles through its modes. "replay" fetches the fleet's current plan and re-publishes
it and an older-epoch copy of it; "spoof" sends well-formed messages whose claimed id is not
the id of the key they travel on. None of it may crash an agent or move the fleet's plan.

With `--pki DIR` it is a member whose certificate was stolen (CN `hostile-0`, signed by
the fleet CA): it links over mutual TLS and signs what it sends with that certificate, so
its messages get past the TLS handshake and the ACL and meet the signature check and every
defence behind it: signed junk on its own keys, its signature on the victims' keys, the
fleet's own signed plan replies put again as if new, older-epoch copies re-signed.
"""

from __future__ import annotations

import argparse
import random
import time
from pathlib import Path
from typing import Any

from agent.identity import Opener, Sealer
from agent.zenoh_transport import SessionSpec, TlsSpec, close_within, open_session, payload_bytes
from shared_state.keys import Keys
from shared_state.messages import PlanMsg, Status
from shared_state.wire import DecodeError, decode, encode
from sim_harness.scenario import HOSTILE_MODES

HOSTILE_ID = "hostile-0"


def junk(rng: random.Random, n: int) -> bytes:
    """`n` seeded random bytes."""
    return rng.randbytes(n)


def old_plans(session: Any, fleet: str, opener: Opener | None = None
              ) -> list[tuple[PlanMsg, bytes]]:
    """The plans the fleet holds now (from the plan queryables), each with its payload as
    received (under TLS: the proposer's signed reply)."""
    k = Keys(fleet)
    opener = opener or Opener(k)
    out = []
    for r in session.get(k.any("plan"), timeout=1.0):
        if r.ok is not None:
            raw = payload_bytes(r.ok.payload)
            body = opener.open(str(r.ok.key_expr), raw, reply=True)
            try:
                if body is not None:
                    out.append((decode(body, PlanMsg), raw))
            except DecodeError:
                continue
    return out


def spoofed_status(victim: str, other: str, seq: int) -> Status:
    """A well-formed status for `other` (it will travel on `victim`'s key or our own)."""
    return Status(uav=other, incarnation=1, seq=seq, time_ms=int(time.time() * 1000), x=0.0,
                  y=0.0, fuel=0.0, state="gone", plan=None, state_digest="0" * 32)


def main(argv: list[str] | None = None) -> int:
    """Send hostile traffic for --duration seconds, then close."""
    ap = argparse.ArgumentParser(prog="uav-sim-hostile", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--victims", default="")
    ap.add_argument("--modes", default=",".join(HOSTILE_MODES))
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pki", type=Path, metavar="DIR",
                    help=f"a stolen certificate: DIR/{HOSTILE_ID}.pem/.key of the fleet CA")
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    modes = [m for m in a.modes.split(",") if m in HOSTILE_MODES]
    victims = [v for v in a.victims.split(",") if v] or ["uav-0"]
    k = Keys(a.fleet)
    tls = None
    sealer, opener = Sealer(k), Opener(k)
    if a.pki is not None:
        d = a.pki
        tls = TlsSpec(str(d / "ca.pem"), str(d / f"{HOSTILE_ID}.pem"), str(d / f"{HOSTILE_ID}.key"),
                      a.fleet)
        sealer = Sealer.of(k, tls.cert, tls.key)
        opener = Opener.of(k, tls.ca)
    session = open_session(SessionSpec(connect=tuple(a.connect), tls=tls))

    def put(key: str, body: bytes) -> None:
        session.put(key, sealer.seal(key, body))  # signed with the stolen certificate
    sent = {m: 0 for m in modes}
    try:
        plans = old_plans(session, a.fleet, opener) if "replay" in modes else []
        end = time.time() + a.duration
        seq = 0
        while time.time() < end:
            seq += 1
            victim = victims[seq % len(victims)]
            for mode in modes:
                if mode == "malformed":
                    for part in ("status", "plan", "gossip", "state", "ops"):
                        session.put(k.of(part, victim), junk(rng, rng.randint(0, 300)))
                        put(k.of(part, HOSTILE_ID), junk(rng, rng.randint(0, 300)))
                    put(k.of("plan", victim), b"\x81\xa1v\x01")  # msgpack {"v": 1}
                elif mode == "oversized":
                    if seq % 20 == 1:  # 9 MiB, above every cap, once a second: not a DoS test
                        session.put(k.of("plan", victim), junk(rng, 9 << 20))
                    session.put(k.of("status", victim), junk(rng, 64 << 10))
                elif mode == "replay":
                    for pm, raw in plans:
                        # the payload as the proposer sent it (under TLS its signed reply)
                        session.put(k.of("plan", pm.proposer), raw)
                        if pm.plan.epoch > 0:
                            older = pm.plan.with_epoch(pm.plan.epoch - 1, pm.plan.parent)
                            put(k.of("plan", pm.proposer), encode(PlanMsg(pm.proposer, older)))
                elif mode == "spoof":
                    other = victims[(seq + 1) % len(victims)]
                    put(k.of("status", victim), encode(spoofed_status(victim, other, seq)))
                    put(k.of("status", HOSTILE_ID), encode(spoofed_status(victim, victim, seq)))
                    for pm, _ in plans:
                        put(k.of("plan", HOSTILE_ID), encode(PlanMsg(victim, pm.plan)))
                sent[mode] += 1
            time.sleep(0.05)  # a paced flood: hostile, but it must not starve 2 shared cores
    finally:
        print({"sent": sent}, flush=True)
        close_within([session])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
