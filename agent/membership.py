"""Who is in the fleet, as one UAV sees it: liveliness tokens, heartbeats and plan decisions.

Membership is not a CRDT (DESIGN.md 4): a liveliness DELETE or a lease expiry reaches peers
at different moments. The rules here keep the fleet from flapping between two plans while
observers disagree: the node adopts only plans of its own view (agent/verify.py), so a plan
made by a peer a moment ahead waits for this view to catch up, and a UAV that an adopted plan
dropped re-enters only on evidence newer than that plan. A token alone makes nobody a
member: the UAV's own heartbeats must come too (a token held for a dead or invented UAV
adds nobody), and a heartbeat of an older life (incarnation) than one already heard is
ignored. Pure: time comes in as `now` (seconds).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from shared_state.model import UavRecord


@dataclass
class Membership:
    """The evidence one UAV holds about its peers, and the live set derived from it."""

    me: str
    status_timeout_s: float
    tokens: set[str] = field(default_factory=set)  # peers whose liveliness token is present
    evidence: dict[str, float] = field(default_factory=dict)  # its last status (not leaving)
    lives: dict[str, int] = field(default_factory=dict)  # the newest incarnation heard of
    suppressed: dict[str, float] = field(default_factory=dict)  # re-enters on evidence after
    left_at: dict[str, float] = field(default_factory=dict)  # its status said "leaving"

    def token_appeared(self, uav: str, now: float) -> bool:
        """A token of `uav` appeared; True when it was not held before."""
        if uav == self.me:
            return False
        fresh = uav not in self.tokens
        self.tokens.add(uav)
        return fresh

    def token_vanished(self, uav: str) -> bool:
        """The token of `uav` vanished; True when it was held. Its heartbeats so far are void:
        back, it needs a token and a heartbeat after this."""
        if uav not in self.tokens:
            return False
        self.tokens.discard(uav)
        self.evidence.pop(uav, None)
        return True

    def heard(self, uav: str, incarnation: int, leaving: bool, now: float) -> bool:
        """A heartbeat of `uav`'s life `incarnation`: fresh evidence, or (leaving) an announced
        departure. False, and nothing changes, for a heartbeat of an older life."""
        if uav == self.me or incarnation < self.lives.get(uav, 0):
            return False
        self.lives[uav] = incarnation
        if leaving:
            self.left_at[uav] = now
            self.suppressed[uav] = now
        else:
            self.evidence[uav] = now
        return True

    def departed(self, uav: str, now: float) -> None:
        """A newly learnt "leaving" or "gone" row of `uav`: only later evidence brings it back."""
        if uav != self.me:
            self.left_at[uav] = max(self.left_at.get(uav, 0.0), now)

    def planned(self, uavs: Iterable[str], now: float) -> None:
        """An adopted plan for `uavs`: a token holder it leaves out needs fresh evidence."""
        for u in sorted(self.tokens - set(uavs)):
            self.suppressed[u] = now  # DESIGN.md 4: no flapping back to the older view

    def live(self, rows: Mapping[str, UavRecord], leaving: bool, now: float) -> tuple[str, ...]:
        """Live UAVs: us (unless leaving), peers with a token and a heartbeat within
        status_timeout_s, not left, not suppressed."""
        live = set() if leaving else {self.me}
        for u in sorted(self.tokens):
            seen = self.evidence.get(u)
            if seen is None or now - seen > self.status_timeout_s:
                continue  # no heartbeat (yet), or none for a long time: the second signal
            if u in self.suppressed and seen <= self.suppressed[u]:
                continue  # dropped by an adopted plan: needs evidence newer than that plan
            rec = rows.get(u)
            if rec is not None and rec.status != "active" and seen <= self.left_at.get(u, 0.0):
                continue
            live.add(u)
        return tuple(sorted(live))
