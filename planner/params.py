"""The planner's parameters as one frozen, validated object (a fast preset for tests included)."""

from __future__ import annotations

import math
from dataclasses import dataclass

MAX_SPLIT = 4  # auto starts share one start's rounds among at most this many starts ...
SPLIT_ROUNDS_PER_SENSOR = 4  # ... while each keeps at least this many rounds per sensor


@dataclass(frozen=True, slots=True)
class PlannerParams:
    """What the planner optimises and how much work it may do (a move budget, never a clock)."""

    exponent: float = 4.0  # the paper's a in C = sum D_k^a; 3..6 work well (paper 2)
    minmax: bool = False  # minimise the longest path instead (the limit of large a)
    depot: tuple[float, float] | None = None  # a base every path starts and ends at
    seed: int = 0  # seeds the choice of the K initial sensors (paper 2.1)
    neighbours: int = 12  # KD-tree neighbours per sensor that every move tests (paper 2.1)
    kmeans_iterations: int = 60  # Lloyd rounds; K-means settles in well under this on fields
    seed_swaps: int = 0  # maximin replacement steps; 0 means 4 K (it stops when it stops growing)
    # Move budget: candidate moves evaluated in one call (per start when starts >= 1; the auto
    # starts share it).
    max_evaluations: int = 20_000_000
    rounds: int = 8  # alternations of inter-path balancing and intra-path search
    # Ruin-and-recreate rounds after local search; -1 means auto: clamp(400000 // N, 100, 1000),
    # 0.3-2.5 s on fields of 50-100 sensors (min-max with a depot is the slowest), ~0.2 s at
    # N = 1000, a few per cent of the time at N = 10000; no-depot min-max gets up to 2500
    # (perturbation_rounds).
    perturbations: int = -1
    # Independent starts: the whole search from seeds seed .. seed + starts - 1, the best plan
    # kept (ties: the lowest seed). S >= 1: each start has its own move budget and rounds, so
    # time grows linearly.
    # -1 means auto: one start's ruin-and-recreate rounds and move budget shared by up to 4
    # starts while each still gets SPLIT_ROUNDS_PER_SENSOR x N rounds (small fields;
    # search_starts).
    starts: int = -1
    # Ruin-and-recreate acceptance: the relative worsening a round may bring at first, falling
    # to 0; -1 means auto: 0.02 under min-max (wide plateaus), 0.01 on sum D^a (smooth).
    acceptance: float = -1.0

    def __post_init__(self) -> None:
        if isinstance(self.exponent, bool) or not isinstance(self.exponent, int | float):
            raise ValueError(f"Expected a number for exponent, got {self.exponent!r}")
        if not (math.isfinite(self.exponent) and 1.0 <= self.exponent <= 64.0):
            raise ValueError(f"Expected exponent in [1, 64], got {self.exponent}")
        object.__setattr__(self, "exponent", float(self.exponent))
        if self.depot is not None:
            if len(self.depot) != 2 or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                and abs(v) <= 1e12
                for v in self.depot
            ):
                raise ValueError(f"Expected depot None or two finite numbers, got {self.depot!r}")
            object.__setattr__(self, "depot", (float(self.depot[0]), float(self.depot[1])))
        for name in ("seed", "neighbours", "kmeans_iterations", "seed_swaps", "max_evaluations",
                     "rounds", "perturbations", "starts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"Expected an integer for {name}, got {v!r}")
        if self.seed < 0:
            raise ValueError(f"Expected seed >= 0, got {self.seed}")
        if self.neighbours < 1:
            raise ValueError(f"Expected neighbours >= 1, got {self.neighbours}")
        for name in ("kmeans_iterations", "seed_swaps", "max_evaluations", "rounds"):
            if getattr(self, name) < 0:
                raise ValueError(f"Expected {name} >= 0, got {getattr(self, name)}")
        if isinstance(self.acceptance, bool) or not isinstance(self.acceptance, int | float):
            raise ValueError(f"Expected a number for acceptance, got {self.acceptance!r}")
        if not (self.acceptance == -1 or 0.0 <= self.acceptance <= 1.0):
            raise ValueError(f"Expected acceptance -1 (auto) or in [0, 1], got {self.acceptance}")
        object.__setattr__(self, "acceptance", float(self.acceptance))
        if not (self.starts == -1 or self.starts >= 1):
            raise ValueError(f"Expected starts -1 (auto) or >= 1, got {self.starts}")
        if self.perturbations < -1:
            raise ValueError(f"Expected perturbations >= -1, got {self.perturbations}")

    def acceptance_threshold(self) -> float:
        """The ruin-and-recreate acceptance threshold at the first round."""
        if self.acceptance >= 0:
            return self.acceptance
        return 0.02 if self.minmax else 0.01

    def perturbation_rounds(self, n: int) -> int:
        """The number of ruin-and-recreate rounds for a field of n sensors."""
        if self.perturbations >= 0:
            return self.perturbations
        n = max(n, 1)
        if self.minmax and self.depot is None:
            # No-depot min-max fields of ~1000 sensors need more rounds to land reliably
            # (benchmarks/RESULTS.md, Planner, the "No depot" item): 1000 up to N = 400,
            # 2500 at N = 1000, then falling as 1/N (250 at N = 10000).
            return max(100, min(2500, max(1000, 5 * n // 2), 2_500_000 // n))
        return min(1000, max(100, 400_000 // n))

    def search_starts(self, n: int) -> tuple[int, int, int]:
        """(starts, ruin-and-recreate rounds per start, move budget per start) for n sensors.

        On small fields one start's search settles into one basin long before its rounds run
        out, so auto shares those rounds, and the move budget, among up to MAX_SPLIT starts
        from seeds seed, seed + 1, ..., each keeping SPLIT_ROUNDS_PER_SENSOR rounds per sensor.
        On six K = 2-3 no-depot min-max cases over seeds 0-5, the best known value was reached
        in 15 of 36 runs with one start and 23 of 36 with the rounds shared, in the same time
        (4 rounds per sensor did better than 3, 5 or 8; benchmarks/RESULTS.md, Planner, "Shared
        starts"). Explicit starts each get the whole budget.
        """
        rounds = self.perturbation_rounds(n)
        if self.starts >= 1:
            return self.starts, rounds, self.max_evaluations
        split = max(1, min(MAX_SPLIT, rounds // (SPLIT_ROUNDS_PER_SENSOR * max(n, 1))))
        return split, rounds // split, self.max_evaluations // split

FAST = PlannerParams(neighbours=8, kmeans_iterations=20, rounds=3, max_evaluations=2_000_000,
                     perturbations=0)
"""A fast preset for tests and the harness: a little worse, several times quicker."""

QUALITY = PlannerParams(perturbations=6000)
"""A quality preset for benchmarks and offline planning: 6000 ruin-and-recreate rounds, about
10-20 s at N = 1000 (within 1.5-3.5 % of the best known min-max depot plans on rat783, pr1002,
pcb1173 with m = 10)."""
