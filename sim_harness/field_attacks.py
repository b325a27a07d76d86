"""An attacker on the field network, and what its attacks cost (docs/SECURITY.md, field radio).

`FieldAttacker` opens one zenoh session to the field's endpoint, with a fleet certificate
(a stolen UAV's), without one, or over plain TCP, and makes the attacks of issue #24: a
"wipe" (a field query whose `ack_upto` claims everything was stored), forged readings sent
to the ground station ahead of the real ones (stored first, the real ones then look like
duplicates), a forged ack put, a beacon of a sensor that does not exist, and queryables that
answer for real sensors. `damage` counts, from the field's and the ground's final records
and the ground's store, the readings destroyed (produced, neither held nor stored as made)
and the stored readings that are forgeries (the simulated readings are reproducible:
`sim_harness.field.reading_value`).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from agent.zenoh_transport import (
    SessionSpec,
    TlsSpec,
    ZError,
    close_within,
    make_config,
    open_config,
    open_session,
    payload_bytes,
    put_blocking,
)
from shared_state.keys import Keys
from shared_state.links import Beacon, DataAck, DataMsg, FieldQuery, FieldReply, Reading
from shared_state.wire import DecodeError, decode, encode
from sim_harness.field import reading_value
from sim_harness.ground import _records

FORGED_VALUE = -1.0  # outside reading_value's [0, 100): a forgery is told apart exactly
WIPE_UPTO = 10**12  # "every reading up to here is stored": more than any sensor makes


def open_without_certificate(endpoint: str, ca: str | None = None) -> Any:
    """A client session dialling `endpoint` with no client certificate (TLS trusting `ca`
    for a `tls/` endpoint, else whatever the endpoint's scheme says, e.g. plain `tcp/`).
    ZError when it gets no link (a client's open fails then)."""
    c = make_config(SessionSpec(connect=(endpoint,), mode="client", gossip=False))
    if ca is not None:
        c.insert_json5("transport/link/tls", json.dumps(
            {"root_ca_certificate": ca, "verify_name_on_connect": True}))
    return open_config(c)


class FieldAttacker:
    """One client session on the field network (as a UAV's) that sends whatever the
    attacker likes; opening it raises SessionError when it gets no link."""

    def __init__(self, fleet: str, endpoint: str, tls: TlsSpec | None = None,
                 me: str = "uav-9", session: Any | None = None) -> None:
        self.me, self.keys = me, Keys(fleet)
        self.session = session if session is not None else open_session(
            SessionSpec(connect=(endpoint,), mode="client", gossip=False, tls=tls))
        self.sent = 0
        self._entities: list[Any] = []

    def _ask(self, key: str, payload: bytes, timeout_s: float = 1.0) -> list[bytes]:
        self.sent += 1
        try:
            replies = self.session.get(key, payload=payload, timeout=timeout_s)
            return [payload_bytes(r.ok.payload) for r in replies if r.ok is not None]
        except ZError:
            return []

    def wipe(self, sensor: str) -> int:
        """A field query that claims every reading of `sensor` was stored; readings it got."""
        got = 0
        for body in self._ask(self.keys.of("field", sensor),
                              encode(FieldQuery(self.me, WIPE_UPTO))):
            with contextlib.suppress(DecodeError):
                got += len(decode(body, FieldReply).readings)
        return got

    def ground_upto(self, sensor: str) -> int | None:
        """What the ground station says it holds of `sensor` (an empty forward's ack)."""
        for body in self._ask(self.keys.of("data", sensor), encode(DataMsg(sensor, self.me))):
            with contextlib.suppress(DecodeError):
                return decode(body, DataAck).upto
        return None

    def forge(self, sensor: str, count: int, interval_ms: int = 500) -> int:
        """`count` made-up readings of `sensor` just above what the ground holds, forwarded as
        a UAV would; the number the ground acknowledged as stored."""
        upto = self.ground_upto(sensor)
        if upto is None:
            return 0
        fake = tuple(Reading(upto + i, (upto + i) * interval_ms, FORGED_VALUE)
                     for i in range(1, count + 1))
        for body in self._ask(self.keys.of("data", sensor), encode(DataMsg(sensor, self.me, fake))):
            with contextlib.suppress(DecodeError):
                return max(0, decode(body, DataAck).upto - upto)
        return 0

    def forge_ack(self, sensor: str) -> None:
        """A put of the ground station's ack for all of `sensor`'s readings."""
        self.sent += 1
        with contextlib.suppress(ZError):
            put_blocking(self.session, self.keys.of("ack", sensor),
                         encode(DataAck(sensor, WIPE_UPTO)))

    def beacon(self, sensor: str, x: float, y: float) -> None:
        """A new sensor announcing itself (it does not exist)."""
        self.sent += 1
        with contextlib.suppress(ZError):
            put_blocking(self.session, self.keys.of("field", sensor), encode(Beacon(sensor, x, y)))

    def impersonate(self, sensors: dict[str, tuple[float, float]]) -> None:
        """Answer every query of these sensors with forged readings (until close)."""
        def answer(q: Any) -> None:
            sid = self.keys.split(str(q.key_expr))[1]
            if sid in sensors:
                x, y = sensors[sid]
                with contextlib.suppress(ZError):
                    q.reply(q.key_expr, encode(FieldReply(
                        sid, x, y, tuple(Reading(i, i, FORGED_VALUE) for i in range(1, 50)))))
        with contextlib.suppress(ZError):
            self._entities.append(self.session.declare_queryable(self.keys.any("field"), answer))

    def close(self) -> None:
        for e in self._entities:
            with contextlib.suppress(ZError):
                e.undeclare()
        close_within([self.session], 2.0)

    def __enter__(self) -> FieldAttacker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def stored_values(store: Path) -> dict[str, dict[int, float]]:
    """Every reading in the ground station's store file, sensor -> seq -> value."""
    out: dict[str, dict[int, float]] = {}
    data = store.read_bytes() if store.exists() else b""
    for rec, _ in _records(data):
        out.setdefault(str(rec["sensor"]), {})[int(rec["seq"])] = float(rec["value"])
    return out


def damage(history: Iterable[dict[str, Any]], store: Path) -> dict[str, Any]:
    """Readings produced, stored as made, held by the sensors, destroyed, and stored forged.

    Destroyed: produced, not held by its sensor, and not in the store with the value the
    sensor made (dropped on a forged ack, or pre-empted in the store by a forgery).
    """
    events = list(history)
    final = next(e for e in reversed(events) if e["kind"] == "field_final")["sensors"]
    ground: dict[str, Any] = next(
        (e for e in reversed(events) if e["kind"] == "ground_final"), {})
    values = stored_values(store)
    produced = genuine = held = destroyed = 0
    for sid in sorted(final):
        rec = final[sid]
        kept, got = set(rec["held"]), values.get(sid, {})
        for seq in range(1, rec["produced"] + 1):
            produced += 1
            real = got.get(seq) == reading_value(sid, seq)
            genuine += int(real)
            held += seq in kept and not real
            destroyed += seq not in kept and not real
    forged = sum(1 for sid, got in values.items() for seq, v in got.items()
                 if v != reading_value(sid, seq))
    stored = sum(len(v) for v in values.values())
    return {"produced": produced, "stored": stored, "genuine": genuine, "held": held,
            "destroyed": destroyed, "forged": forged,
            "destroyed_pct": round(100.0 * destroyed / produced, 1) if produced else 0.0,
            "forged_pct": round(100.0 * forged / stored, 1) if stored else 0.0,
            "unvouched": ground.get("unvouched", 0),
            "unbacked_acks": next((e.get("unbacked_acks", 0) for e in reversed(events)
                                   if e["kind"] == "field_final"), 0)}


def attack_round(attacker: FieldAttacker, sensors: Sequence[str], forge: int = 5) -> dict[str, int]:
    """One round over `sensors`: a forgery ahead of the ground, then a wipe, of each."""
    acked = wiped = 0
    for sid in sensors:
        acked += attacker.forge(sid, forge)
        wiped += attacker.wipe(sid)
        attacker.forge_ack(sid)
    return {"forged_acked": acked, "wiped_seen": wiped}
