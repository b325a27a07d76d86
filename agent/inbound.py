"""Inbound payloads as node events: each decoded as its key's kind, bad or spoofed ones counted and dropped."""

from __future__ import annotations

import logging
from typing import TypeVar

from agent import events as ev
from agent.bookkeeping import Counters
from shared_state import wire
from shared_state.links import Beacon, DataAck, FieldReply, OpsCommand
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply, Status

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)


class Decoder:
    """Turns one agent's inbound payloads into node events, counting the bad ones in `counters`."""

    def __init__(self, counters: Counters, max_payload_bytes: int) -> None:
        self.counters = counters
        self.max_payload_bytes = max_payload_bytes

    def decode(self, data: bytes | None, kind: type[M]) -> M | None:
        """`data` as a message of `kind`, or None (counted bad) when missing, too big or invalid."""
        if data is None or len(data) > self.max_payload_bytes:
            self.counters.bad += 1
            return None
        try:
            return wire.decode(data, kind)
        except wire.DecodeError as e:
            self.counters.bad += 1
            log.debug("dropped a bad %s payload: %s", kind.KIND, e)
            return None

    def owned(self, claimed: str, key_id: str) -> bool:
        """Whether a message claiming to be about `claimed` came on that id's own key."""
        # a message about X must come on X's key: spoofed ids are counted as bad
        if claimed != key_id:
            self.counters.bad += 1
            return False
        return True

    def sample_event(self, kind: str, ident: str, payload: bytes) -> ev.Event | None:
        """The event of a put on `<kind>/<ident>` (any kind but "sim"), or None to drop it."""
        if kind == "status":
            st = self.decode(payload, Status)
            if st is not None and self.owned(st.uav, ident):
                return ev.StatusReceived(st.uav, st.incarnation, st.state, st.plan, st.state_digest)
        elif kind == "gossip":
            g = self.decode(payload, Gossip)
            if g is not None and self.owned(g.sender, ident):
                return ev.StateReceived(g.state, g.sender)
        elif kind == "plan":
            pm = self.decode(payload, PlanMsg)
            if pm is not None and self.owned(pm.proposer, ident):
                return ev.PlanReceived(pm.plan, pm.proposer)
        elif kind == "ops":
            op = self.decode(payload, OpsCommand)
            if op is not None:
                return _ops_event(op)
        elif kind == "field":
            b = self.decode(payload, Beacon)
            if b is not None and self.owned(b.sensor, ident):
                return ev.BeaconReceived(b.sensor, b.x, b.y)
        return None

    def reply_event(self, kind: str, target: str, replier: str,
                    payload: bytes | None) -> ev.Event | None:
        """The event of one reply to our `kind` query of `target`, or None to drop it.

        `replier` is the id in the reply's key: a UAV answers for itself only.
        """
        if kind == "plan":
            pm = self.decode(payload, PlanMsg)
            if pm is not None and self.owned(pm.proposer, replier):
                return ev.PlanReceived(pm.plan, pm.proposer)
        elif kind == "state":
            sr = self.decode(payload, StateReply)
            if sr is not None and self.owned(sr.sender, replier):
                return ev.StateReceived(sr.state, sr.sender, sr.digest, sr.witnesses)
        elif kind == "field":
            fr = self.decode(payload, FieldReply)
            if fr is not None and fr.sensor == target:
                return ev.FieldReplied(target, fr.readings)
        elif kind == "data":
            ack = self.decode(payload, DataAck)
            if ack is not None and ack.sensor == target:
                return ev.DataAcked(target, ack.upto)
        return None

    def query_event(self, kind: str, handle: object, payload: bytes | None) -> ev.Event | None:
        """The event of a query reaching our `kind` queryable ("plan" or "state"), or None."""
        if kind == "plan":
            return ev.PlanQueried(handle)
        if kind == "state":
            if not payload:
                return ev.StateQueried(handle, None)
            sq = self.decode(payload, StateQuery)
            return ev.StateQueried(handle, sq.vv) if sq is not None else None
        return None


def _ops_event(op: OpsCommand) -> ev.OpsReceived:
    if op.action == "add_sensors":
        return ev.OpsReceived(op.op, op.time_ms, add=tuple((s.id, s.x, s.y) for s in op.sensors))
    if op.action == "remove_sensors":
        return ev.OpsReceived(op.op, op.time_ms, remove=op.ids)
    return ev.OpsReceived(op.op, op.time_ms, home=(op.uav,) if op.uav else ())
