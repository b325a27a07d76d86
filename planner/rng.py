"""Random draws that are the same on every NumPy version: PCG64's raw 64-bit words, mapped here.

NumPy keeps the stream of a bit generator seeded through SeedSequence stable across versions,
but not the algorithms of Generator methods (integers, random, choice, permutation: NEP 19),
so the planner takes only raw words from PCG64 and does the mapping itself.
"""

from __future__ import annotations

from numpy.random import PCG64

_TWO64 = 1 << 64
_UNIT = 1.1102230246251565e-16  # 2**-53: a 53-bit float in [0, 1) from the top bits of a word


class Stream:
    """Uniform integers, floats, samples and shuffles from one seeded PCG64."""

    def __init__(self, seed: int | list[int]) -> None:
        self._bits = PCG64(seed)

    def word(self) -> int:
        """The next raw 64-bit word."""
        return int(self._bits.random_raw())

    def below(self, n: int) -> int:
        """A uniform integer in [0, n), by rejection (no modulo bias)."""
        if n < 1:
            raise ValueError(f"Expected n >= 1, got {n}")
        limit = _TWO64 - _TWO64 % n
        while True:
            w = self.word()
            if w < limit:
                return w % n

    def between(self, lo: int, hi: int) -> int:
        """A uniform integer in [lo, hi)."""
        return lo + self.below(hi - lo)

    def random(self) -> float:
        """A uniform float in [0, 1) with 53 random bits."""
        return (self.word() >> 11) * _UNIT

    def sample(self, n: int, k: int) -> list[int]:
        """k distinct integers of [0, n), sorted (Floyd's algorithm: O(k) draws and memory)."""
        if not 0 <= k <= n:
            raise ValueError(f"Expected 0 <= k <= {n}, got {k}")
        chosen: set[int] = set()
        for j in range(n - k, n):
            t = self.below(j + 1)
            chosen.add(j if t in chosen else t)
        return sorted(chosen)

    def permutation(self, n: int) -> list[int]:
        """0 .. n-1 in a uniform random order (Fisher-Yates)."""
        out = list(range(n))
        for i in range(n - 1, 0, -1):
            j = self.below(i + 1)
            out[i], out[j] = out[j], out[i]
        return out
