"""The msgpack wire codec: canonical encoding, and a decoder that validates everything."""

from __future__ import annotations

from typing import Any, TypeVar, overload

import msgpack

from shared_state.canonical import brief, canonical_bytes
from shared_state.links import (
    Beacon,
    DataAck,
    DataMsg,
    FieldQuery,
    FieldReply,
    OpsCommand,
    SimControl,
)
from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply, Status

# The kinds the decoder accepts, by their "k": every message of messages.py and links.py.
MESSAGE_TYPES: tuple[type[Message], ...] = (
    Status, Gossip, PlanMsg, StateQuery, StateReply, OpsCommand, FieldQuery, FieldReply,
    Beacon, DataMsg, DataAck, SimControl)
KINDS: dict[str, type[Message]] = {t.KIND: t for t in MESSAGE_TYPES}

# Each kind has one schema version ("v"): append-only, a changed field set gets a new one and
# the old is never changed in place. A payload of another version is a DecodeError.
VERSIONS: dict[str, int] = {t.KIND: t.VERSION for t in MESSAGE_TYPES}
MAX_PAYLOAD = max(t.MAX_BYTES for t in KINDS.values())
# Containers nest at most 5 deep in any valid payload (a plan message > its plan > paths >
# a path > its sensor ids); deeper input is refused before any validator walks it.
MAX_DEPTH = 8

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected kind (count it and drop it)."""


def encode(msg: Message) -> bytes:
    """The canonical msgpack bytes of `msg`: a map with "v", "k" and its fields, keys sorted."""
    if not isinstance(msg, Message):
        raise ValueError(f"Expected a wire message, got {type(msg).__name__}")
    body = msg.to_map()
    body["v"] = msg.VERSION
    body["k"] = msg.KIND
    data = canonical_bytes(body)
    if len(data) > msg.MAX_BYTES:
        raise ValueError(f"Expected a {msg.KIND} payload <= {msg.MAX_BYTES} bytes, got {len(data)}")
    return data


def _pairs_to_map(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        raise ValueError("Expected map keys without duplicates")
    return out


def _unpack(data: Any, limit: int) -> Any:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DecodeError(f"Expected bytes, got {type(data).__name__}")
    if len(data) > limit:  # before unpacking: an oversized payload costs nothing
        raise DecodeError(f"Expected a payload <= {limit} bytes, got {len(data)}")
    try:
        obj = msgpack.unpackb(
            data, raw=False, strict_map_key=True, use_list=True, max_ext_len=0,
            object_pairs_hook=_pairs_to_map)
    except (ValueError, TypeError, OverflowError, RecursionError, msgpack.UnpackException) as e:
        raise DecodeError(f"Expected msgpack, got {type(e).__name__}: {e}") from None
    _check_depth(obj, MAX_DEPTH)
    return obj


def _check_depth(obj: Any, limit: int) -> None:
    """Refuse containers nested deeper than `limit` (iteratively: no recursion to exhaust)."""
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        o, depth = stack.pop()
        if isinstance(o, dict):
            items: Any = o.values()  # keys are strings (strict_map_key)
        elif isinstance(o, list):
            items = o
        else:
            continue
        if depth > limit:
            raise DecodeError(f"Expected containers nested at most {limit} deep")
        stack.extend((v, depth + 1) for v in items if isinstance(v, dict | list))


def _build(obj: Any, expected: type[Message] | None, size: int) -> Message:
    if not isinstance(obj, dict):
        raise DecodeError(f"Expected a msgpack map, got {type(obj).__name__}")
    v, k = obj.get("v"), obj.get("k")
    cls = KINDS.get(k) if isinstance(k, str) else None
    if cls is None:
        raise DecodeError(f"Expected a known kind, got {brief(k)}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"Expected kind {expected.KIND!r}, got {brief(k)}")
    if isinstance(v, bool) or not isinstance(v, int) or v != cls.VERSION:
        raise DecodeError(f"Expected {k} version {cls.VERSION}, got {brief(v)}")
    if size > cls.MAX_BYTES:
        raise DecodeError(f"Expected a {k} payload <= {cls.MAX_BYTES} bytes, got {size}")
    fields = {key: val for key, val in obj.items() if key not in ("v", "k")}
    if not set(cls.FIELDS) <= set(fields) <= set(cls.FIELDS) | set(cls.OPTIONAL):
        missing = sorted(set(cls.FIELDS) - set(fields))
        extra = sorted(str(x) for x in set(fields) - set(cls.FIELDS) - set(cls.OPTIONAL))
        raise DecodeError(f"Expected {k} fields {list(cls.FIELDS)}, missing {missing}, extra {brief(extra)}")
    try:
        return cls.from_map(fields)
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError) as e:
        raise DecodeError(f"Invalid {k}: {e}") from None


@overload
def decode(data: bytes, kind: type[M]) -> M: ...
@overload
def decode(data: bytes, kind: str) -> Message: ...


def decode(data: bytes, kind: type[M] | str) -> M | Message:
    """Validate `data` as a message of `kind` (a class or its "k"); raise only DecodeError."""
    if isinstance(kind, str):
        if kind not in KINDS:
            raise ValueError(f"Expected a kind in {sorted(KINDS)}, got {brief(kind)}")  # caller's bug
        cls: type[Message] = KINDS[kind]
    else:
        cls = kind
    msg = _build(_unpack(data, cls.MAX_BYTES), cls, len(data))
    if not isinstance(msg, cls):  # unreachable: _build checked the kind
        raise DecodeError(f"Expected kind {cls.KIND!r}")
    return msg


def decode_any(data: bytes) -> Message:
    """Validate `data` as a message of any known kind (its "k" decides); DecodeError otherwise."""
    return _build(_unpack(data, MAX_PAYLOAD), None, len(data))


def peek_kind(data: bytes) -> str:
    """The kind string of a valid payload of any kind (for observers); DecodeError otherwise."""
    return decode_any(data).KIND
