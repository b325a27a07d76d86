"""Strict field validators shared by the model and the wire codec; each raises ValueError."""

from __future__ import annotations

import itertools
import math
from typing import Any

from shared_state.canonical import brief
from shared_state.plan import HEX_RE, ID_RE

MAX_COORD_M = 1e8  # |x|, |y| bound: far beyond any field, small enough that squares stay finite
MAX_TIME_MS = 2**62  # times, HLC walls, incarnations and sequence numbers fit a signed int64
MAX_COUNTER = 2**32  # HLC logical counter


def check_id(v: Any, name: str) -> str:
    """Return `v` if it is an id matching ID_RE (a UAV, sensor, op or writer id)."""
    if not isinstance(v, str) or not ID_RE.match(v):
        raise ValueError(f"Expected {name} an id matching {ID_RE.pattern}, got {brief(v)}")
    return v


def check_hex(v: Any, name: str) -> str:
    """Return `v` if it is a lowercase hex digest of the canonical size."""
    if not isinstance(v, str) or not HEX_RE.match(v):
        raise ValueError(f"Expected {name} a hex digest, got {brief(v)}")
    return v


def check_int(v: Any, name: str, lo: int, hi: int) -> int:
    """Return `v` if it is an int (not a bool) with lo <= v < hi."""
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v < hi:
        raise ValueError(f"Expected {name} an integer in [{lo}, {hi}), got {brief(v)}")
    return v


def check_float(v: Any, name: str, lo: float, hi: float) -> float:
    """Return `v` as a float if it is a finite number (int or float, not bool) in [lo, hi].

    -0.0 becomes 0.0: the two compare equal but encode differently, and equal views must
    have equal digests (a fuzzer found this; tests/data/crashers keeps the inputs).
    """
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"Expected {name} a number, got {brief(v)}")
    if isinstance(v, int) and not -(2**1023) < v < 2**1023:
        raise ValueError(f"Expected {name} a finite number, got an integer of {v.bit_length()} bits")
    f = float(v) + 0.0
    if not math.isfinite(f) or not lo <= f <= hi:
        raise ValueError(f"Expected {name} a finite number in [{lo}, {hi}], got {brief(v)}")
    return f


def check_coord(v: Any, name: str) -> float:
    """Return `v` as a float if it is a finite coordinate with |v| <= MAX_COORD_M."""
    return check_float(v, name, -MAX_COORD_M, MAX_COORD_M)


def check_bool(v: Any, name: str) -> bool:
    """Return `v` if it is a bool."""
    if not isinstance(v, bool):
        raise ValueError(f"Expected {name} a bool, got {brief(v)}")
    return v


def check_choice(v: Any, name: str, choices: tuple[str, ...]) -> str:
    """Return `v` if it is one of `choices`."""
    if not isinstance(v, str) or v not in choices:
        raise ValueError(f"Expected {name} one of {choices}, got {brief(v)}")
    return v


def check_len(v: Any, name: str, hi: int) -> tuple[Any, ...]:
    """Return `v` as a tuple if it is a list or tuple of at most `hi` items."""
    if not isinstance(v, list | tuple):
        raise ValueError(f"Expected {name} a list, got {type(v).__name__}")
    if len(v) > hi:
        raise ValueError(f"Expected {name} at most {hi} items, got {len(v)}")
    return tuple(v)


def check_sorted_ids(v: Any, name: str, hi: int) -> tuple[str, ...]:
    """Return `v` as a tuple if it is a strictly increasing list of ids (sorted, no duplicates)."""
    ids = tuple(check_id(i, name) for i in check_len(v, name, hi))
    if any(a >= b for a, b in itertools.pairwise(ids)):
        raise ValueError(f"Expected {name} sorted without duplicates, got {brief(ids)}")
    return ids
