"""Who is in the fleet, as one UAV sees it: liveliness tokens, heartbeats and plan decisions.

Membership is not a CRDT (DESIGN.md 4): a liveliness DELETE or a lease expiry reaches peers
at different moments. The rules here keep the fleet from flapping between two plans while
observers disagree: a UAV that an adopted plan dropped re-enters only on evidence newer
than that plan, and a UAV that an adopted plan added stays in the view for a grace period
until its own token arrives. Pure: time comes in as `now` (seconds).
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
    evidence: dict[str, float] = field(default_factory=dict)  # last token PUT or status
    suppressed: dict[str, float] = field(default_factory=dict)  # re-enters on evidence after
    left_at: dict[str, float] = field(default_factory=dict)  # its status said "leaving"
    # peers an adopted plan added while we hold no token of theirs yet: someone saw them alive
    # after our previous plan, so they stay in the view for a grace period instead of being
    # planned out again (a rejoining UAV reaches its peers one link at a time)
    vouched: dict[str, float] = field(default_factory=dict)

    def token_appeared(self, uav: str, now: float) -> bool:
        """A token of `uav` appeared; True when it was not held before."""
        if uav == self.me:
            return False
        fresh = uav not in self.tokens
        self.tokens.add(uav)
        self.evidence[uav] = now
        self.vouched.pop(uav, None)
        return fresh

    def token_vanished(self, uav: str) -> bool:
        """The token of `uav` vanished; True when it was held."""
        self.vouched.pop(uav, None)
        if uav not in self.tokens:
            return False
        self.tokens.discard(uav)
        return True

    def heard(self, uav: str, leaving: bool, now: float) -> None:
        """A heartbeat of `uav`: fresh evidence, or (leaving) an announced departure."""
        if uav == self.me:
            return
        if leaving:
            self.left_at[uav] = now
            self.suppressed[uav] = now
        else:
            self.evidence[uav] = now

    def departed(self, uav: str, now: float) -> None:
        """A newly learnt "leaving" or "gone" row of `uav`: only later evidence brings it back."""
        if uav != self.me:
            self.left_at[uav] = max(self.left_at.get(uav, 0.0), now)

    def planned(self, uavs: Iterable[str], before: Iterable[str], now: float) -> None:
        """An adopted plan for `uavs` replaced one for `before` (empty: our first plan)."""
        planned = set(uavs)
        for u in sorted(self.tokens - planned):
            self.suppressed[u] = now  # DESIGN.md 4: no flapping back to the older view
        # a starting agent has seen nobody lost yet: its first plan vouches for every member
        for u in sorted(planned - set(before) - self.tokens - {self.me}):
            self.vouched[u] = now
        for u in sorted(set(self.vouched) - planned):
            del self.vouched[u]

    def live(self, rows: Mapping[str, UavRecord], leaving: bool, now: float) -> tuple[str, ...]:
        """Live UAVs: us (unless leaving), peers with a token, not left, not suppressed, not
        silent for status_timeout_s, and peers vouched for within that time."""
        live = set() if leaving else {self.me}
        for u in sorted(self.tokens):
            seen = self.evidence.get(u, float("-inf"))
            if u in self.suppressed and seen <= self.suppressed[u]:
                continue  # dropped by an adopted plan: needs evidence newer than that plan
            rec = rows.get(u)
            if rec is not None and rec.status != "active" and seen <= self.left_at.get(u, 0.0):
                continue
            if now - seen > self.status_timeout_s:
                continue  # the second signal: a token without heartbeats for a long time
            live.add(u)
        for u, since in sorted(self.vouched.items()):
            if u not in self.tokens and now - since < self.status_timeout_s:
                live.add(u)
        return tuple(sorted(live))
