"""A fleet member that lies (a stolen certificate): real messages, on its own keys, crafted.

`Liar` joins the mesh as a zenoh peer under a UAV id, holds that id's liveliness token and
sends heartbeats like any UAV, so it is a member: it gets a path and its plans are
considered. The crafting functions make the attacks of docs/SECURITY.md; tests and the
harness put them on the wire and check that nothing they do kills, freezes or steers the
fleet.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Sequence

from agent.credentials import parse_peers
from agent.identity import Opener, Sealer
from agent.verify import path_length
from agent.zenoh_transport import SessionSpec, TlsSpec, close_within, open_session
from shared_state import wire
from shared_state.keys import Keys
from shared_state.messages import Gossip, Message, PlanMsg, Status, view_digest
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord
from shared_state.sync import state_digest

EMPTY_DIGEST = state_digest(FleetState())


class Liar:
    """A member of `fleet` called `uav` whose every message is the attacker's choice."""

    def __init__(self, fleet: str, connect: Sequence[str], uav: str = "uav-9",
                 tls: TlsSpec | None = None, heartbeat: bool = True) -> None:
        self.uav, self.keys = uav, Keys(fleet)
        self.incarnation = int(time.time() * 1000)
        self.session = open_session(SessionSpec(connect=tuple(connect), tls=tls))
        # a member signs with its (stolen) certificate: what it sends passes the signature
        # check and meets the fleet's other defences
        self.sealer = Sealer.of(self.keys, tls.cert if tls else None, tls.key if tls else None)
        self.opener = Opener.of(self.keys, tls.ca if tls else None)
        self._token = self.session.liveliness().declare_token(self.keys.of("alive", uav))
        self.plan: tuple[int, str] | None = None  # what its heartbeats say it adopted
        self.digest = EMPTY_DIGEST
        self.sent = 0
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, daemon=True)
        if heartbeat:
            self._beat.start()

    def _heartbeat(self) -> None:
        seq = 0
        while not self._stop.wait(0.5):
            seq += 1
            with contextlib.suppress(Exception):  # a closing session: the thread just ends
                self.put("status", Status(self.uav, self.incarnation, seq,
                                          int(time.time() * 1000), 0.0, 0.0, 1.0, "active",
                                          self.plan, self.digest, 0, 1,
                                          view_digest((self.uav,))))

    def put(self, kind: str, msg: Message) -> None:
        """Put `msg` on our own key of `kind` (the only keys an ACL lets us write)."""
        self.put_raw(self.keys.of(kind, self.uav), wire.encode(msg))

    def put_raw(self, key: str, payload: bytes) -> None:
        self.sent += 1
        self.session.put(key, self.sealer.seal(key, payload))

    def plans(self) -> list[PlanRecord]:
        """The plans the fleet's UAVs hold now (their plan queryables)."""
        out = []
        for r in self.session.get(self.keys.any("plan"), timeout=1.0):
            if r.ok is not None:
                body = self.opener.open(str(r.ok.key_expr), bytes(r.ok.payload.to_bytes()),
                                        reply=True)
                with contextlib.suppress(wire.DecodeError):
                    if body is not None:
                        out.append(wire.decode(body, PlanMsg).plan)
        return out

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(Exception):
            self._token.undeclare()
        close_within([self.session], 2.0)

    def __enter__(self) -> Liar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def skewed(plan: PlanRecord, coords: dict[str, tuple[float, float]], onto: str) -> PlanRecord:
    """A well-formed child of `plan` with every sensor on UAV `onto`: lengths and cost are
    true, the digest is right, only the assignment is a lie."""
    ids = tuple(s for p in plan.paths for s in p.sensors)
    paths = tuple(PathRecord(p.uav, ids if p.uav == onto else (),
                             path_length(ids, coords) if p.uav == onto else 0.0)
                  for p in plan.paths)
    cost = sum(p.length ** plan.exponent for p in paths)
    return PlanRecord(plan.epoch + 1, plan.exponent, paths, cost, origin=plan.origin,
                      parent=plan.digest)


def forged_row(victim: str, status: str = "gone") -> UavRecord:
    """Another UAV's row at the largest incarnation: relayed, it would beat its owner's."""
    return UavRecord(victim, status, 0.0, 0.0, 0.0, 2**62 - 1, 2**62 - 1, 0)


def tombstones(ids: Sequence[str], writer: str, reporter: str | None = None) -> FleetState:
    """Removals of `ids`, stamped now by `writer` (reporter: the writer, or "ops")."""
    stamp = Hlc(int(time.time() * 1000), 0, writer)
    return FleetState.of([SensorRecord(s, 0.0, 0.0, False, stamp, reporter or writer)
                          for s in sorted(ids)])


def new_sensors(n: int, writer: str, at: tuple[float, float] = (5000.0, 5000.0),
                prefix: str = "fake") -> FleetState:
    """`n` sensors no one has seen, stamped now by `writer`, near `at`."""
    stamp = Hlc(int(time.time() * 1000), 0, writer)
    return FleetState.of([SensorRecord(f"{prefix}{i:05d}", at[0] + i % 100, at[1] + i // 100,
                                       True, stamp, writer) for i in range(n)])


def gossip(sender: str, state: FleetState) -> Gossip:
    return Gossip(sender, state)


def fake_uavs(n: int) -> FleetState:
    """`n` UAV rows of UAVs that do not exist."""
    return FleetState.of([], [UavRecord(f"ghost-{i}", "active", 0.0, 0.0, 1.0, 1, 0)
                              for i in range(n)])


def flood(liar: Liar, plans: int, gossips: int, rate_hz: float = 0.0) -> dict[str, float]:
    """`plans` valid plans (the fleet's own paths at ever higher epochs) and `gossips`
    one-sensor gossips on the liar's own keys, `rate_hz` messages a second (0: flat out)."""
    held = max(liar.plans(), key=lambda p: p.key, default=None)
    t = time.monotonic()
    for i in range(max(plans, gossips)):
        if held is not None and i < plans:
            liar.put("plan", PlanMsg(liar.uav, held.with_epoch(held.epoch + 1 + i, held.digest)))
        if i < gossips:
            liar.put("gossip", gossip(liar.uav, new_sensors(1, liar.uav, prefix=f"flood{i:05d}-")))
        if rate_hz > 0:
            ahead = t + liar.sent / rate_hz - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)  # pacing the attack, not waiting for a result
    return {"sent": liar.sent, "seconds": round(time.monotonic() - t, 3)}


def main(argv: Sequence[str] | None = None) -> int:
    """Flood a fleet from a member's keys in a process of its own (so the flood does not slow
    whoever measures the fleet), then print what was sent as one JSON line."""
    import argparse
    import json
    import sys

    ap = argparse.ArgumentParser(prog="python -m sim_harness.attacks", description=__doc__)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--uav", default="uav-9")
    ap.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"))
    ap.add_argument("--tls-peers", default="uav-{0..31}", help="the UAV ids of the fleet's ACL")
    ap.add_argument("--plans", type=int, default=5000)
    ap.add_argument("--gossips", type=int, default=5000)
    ap.add_argument("--rate", type=float, default=0.0, help="messages a second (0: flat out)")
    a = ap.parse_args(argv)
    tls = (TlsSpec(a.tls[0], a.tls[1], a.tls[2], a.fleet, parse_peers(a.tls_peers))
           if a.tls else None)
    with Liar(a.fleet, a.connect, a.uav, tls, heartbeat=False) as liar:
        sys.stdout.write(json.dumps(flood(liar, a.plans, a.gossips, a.rate)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
