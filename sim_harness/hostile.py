"""A hostile peer: malformed, oversized, replayed old-epoch and spoofed messages on fleet keys.

It joins the mesh as a zenoh peer (explicit connects to the victims) and, for `--duration`
seconds, cycles through its modes. "replay" fetches the fleet's current plan and re-publishes
it and an older-epoch copy of it; "spoof" sends well-formed messages whose claimed id is not
the id of the key they travel on. None of it may crash an agent or move the fleet's plan.
"""

from __future__ import annotations

import argparse
import random
import time
from typing import Any

from agent.zenoh_transport import SessionSpec, close_within, open_session, payload_bytes
from shared_state.keys import Keys
from shared_state.messages import PlanMsg, Status
from shared_state.wire import DecodeError, decode, encode
from sim_harness.scenario import HOSTILE_MODES

HOSTILE_ID = "hostile-0"


def junk(rng: random.Random, n: int) -> bytes:
    """`n` seeded random bytes."""
    return rng.randbytes(n)


def old_plans(session: Any, fleet: str) -> list[PlanMsg]:
    """The plans the fleet holds now (from the plan queryables)."""
    out = []
    for r in session.get(Keys(fleet).any("plan"), timeout=1.0):
        if r.ok is not None:
            try:
                out.append(decode(payload_bytes(r.ok.payload), PlanMsg))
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
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    modes = [m for m in a.modes.split(",") if m in HOSTILE_MODES]
    victims = [v for v in a.victims.split(",") if v] or ["uav-0"]
    k = Keys(a.fleet)
    session = open_session(SessionSpec(connect=tuple(a.connect)))
    sent = {m: 0 for m in modes}
    try:
        plans = old_plans(session, a.fleet) if "replay" in modes else []
        end = time.time() + a.duration
        seq = 0
        while time.time() < end:
            seq += 1
            victim = victims[seq % len(victims)]
            for mode in modes:
                if mode == "malformed":
                    for part in ("status", "plan", "gossip", "state", "ops"):
                        session.put(k.of(part, victim), junk(rng, rng.randint(0, 300)))
                    session.put(k.of("plan", victim), b"\x81\xa1v\x01")  # msgpack {"v": 1}
                elif mode == "oversized":
                    if seq % 20 == 1:  # 9 MiB, above every cap, once a second: not a DoS test
                        session.put(k.of("plan", victim), junk(rng, 9 << 20))
                    session.put(k.of("status", victim), junk(rng, 64 << 10))
                elif mode == "replay":
                    for pm in plans:
                        session.put(k.of("plan", pm.proposer), encode(pm))
                        if pm.plan.epoch > 0:
                            older = pm.plan.with_epoch(pm.plan.epoch - 1, pm.plan.parent)
                            session.put(k.of("plan", pm.proposer), encode(PlanMsg(pm.proposer, older)))
                elif mode == "spoof":
                    other = victims[(seq + 1) % len(victims)]
                    session.put(k.of("status", victim), encode(spoofed_status(victim, other, seq)))
                    session.put(k.of("status", HOSTILE_ID), encode(spoofed_status(victim, victim, seq)))
                    for pm in plans:
                        session.put(k.of("plan", HOSTILE_ID), encode(PlanMsg(victim, pm.plan)))
                sent[mode] += 1
            time.sleep(0.05)  # a paced flood: hostile, but it must not starve 2 shared cores
    finally:
        print({"sent": sent}, flush=True)
        close_within([session])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
