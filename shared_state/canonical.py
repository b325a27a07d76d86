"""Canonical msgpack bytes and BLAKE2b digests, so every process on every machine agrees."""

from __future__ import annotations

import hashlib
import math
import reprlib
from collections.abc import Mapping, Sequence
from typing import Any

import msgpack

DIGEST_SIZE = 16  # bytes; 128 bits is plenty against accidental collisions between plans


_BRIEF = reprlib.Repr()
# Every error text quotes what it rejects through this: a hostile payload can nest a list
# ~1000 deep in 1 KB, and a plain repr of it raises RecursionError (not ValueError).
for _name in ("maxlevel", "maxtuple", "maxlist", "maxarray", "maxdict", "maxset"):
    setattr(_BRIEF, _name, 3 if _name == "maxlevel" else 6)
_BRIEF.maxstring = _BRIEF.maxother = 60
_BRIEF.maxlong = 40


def brief(value: Any) -> str:
    """A repr of `value` bounded in length and depth, for error texts (never raises)."""
    try:
        return _BRIEF.repr(value)
    except (ValueError, RecursionError, TypeError):  # an int beyond str() digits, odd types
        return f"<{type(value).__name__}>"


_SCALARS = frozenset({str, int, bool, bytes, type(None)})


def _normalise(value: Any) -> Any:
    """Return `value` with maps key-sorted and tuples as lists; reject what has no canonical form."""
    t = type(value)
    # Exact-type fast paths first (a state is thousands of small rows); subclasses and
    # other mappings and sequences take the general path below, with the same result.
    if t in _SCALARS:
        return value
    if t is float:
        if not math.isfinite(value):
            raise ValueError(f"Expected a finite float, got {brief(value)}")
        return value
    if t is list or t is tuple:
        return [v if type(v) in _SCALARS else _normalise(v) for v in value]
    if value is None or isinstance(value, bool | int | str | bytes):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"Expected a finite float, got {brief(value)}")
        return value
    if isinstance(value, Mapping):
        keys = list(value)
        if not all(isinstance(k, str) for k in keys):
            raise ValueError(f"Expected string map keys, got {brief(keys)}")
        return {k: _normalise(value[k]) for k in sorted(keys)}
    if isinstance(value, Sequence):
        return [_normalise(v) for v in value]
    raise ValueError(f"Expected a msgpack-encodable value, got {type(value).__name__}")


def canonical_bytes(value: Any) -> bytes:
    """Encode `value` as msgpack with sorted map keys, floats always as float64."""
    return msgpack.packb(_normalise(value), use_bin_type=True, use_single_float=False)  # type: ignore[no-any-return]


def digest(value: Any) -> str:
    """BLAKE2b-128 of the canonical encoding, as hex."""
    return hashlib.blake2b(canonical_bytes(value), digest_size=DIGEST_SIZE).hexdigest()


def plan_digest(plan: Mapping[str, Any]) -> str:
    """Digest of a plan map (the plan contract of DESIGN.md 3) over every field but `digest`.

    The proposer and any transport envelope are not part of the plan, so two agents that
    compute the same plan from the same view produce the same digest.
    """
    return digest({k: v for k, v in plan.items() if k != "digest"})
