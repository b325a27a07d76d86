"""Token buckets per peer: how much work any one peer may cause us (pure; time comes in)."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field


@dataclass(slots=True)
class Bucket:
    """Up to `burst` at once, refilled at `rate` per second."""

    rate: float
    burst: float
    tokens: float
    at: float

    def take(self, now: float, n: float = 1.0) -> bool:
        """Spend `n` tokens if there are that many (after refilling up to `now`)."""
        self.tokens = min(self.burst, self.tokens + max(0.0, now - self.at) * self.rate)
        self.at = max(self.at, now)
        if self.tokens < n:
            return False
        self.tokens -= n
        return True


@dataclass
class Budgets:
    """One bucket per key (a peer id), at most `max_keys` of them (the least recent go)."""

    rate: float
    burst: float
    max_keys: int = 4096
    buckets: OrderedDict[str, Bucket] = field(default_factory=OrderedDict)
    refused: int = 0  # takes that found the bucket empty

    def __post_init__(self) -> None:
        if not (self.rate >= 0 and self.burst >= 1 and self.max_keys >= 1):
            raise ValueError(f"Expected rate >= 0, burst >= 1, max_keys >= 1, got "
                             f"{self.rate}, {self.burst}, {self.max_keys}")

    def take(self, key: str, now: float, n: float = 1.0) -> bool:
        """Spend `n` of `key`'s tokens; False (and counted) when it has run out."""
        b = self.buckets.get(key)
        if b is None:
            b = self.buckets[key] = Bucket(self.rate, self.burst, self.burst, now)
            while len(self.buckets) > self.max_keys:
                self.buckets.popitem(last=False)
        else:
            self.buckets.move_to_end(key)
        if b.take(now, n):
            return True
        self.refused += 1
        return False
