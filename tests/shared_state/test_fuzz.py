"""Decoder fuzzing: random and mutated payloads raise DecodeError and nothing else."""

from __future__ import annotations

import hashlib
import math
import random
import sys
from pathlib import Path
from typing import Any

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared_state.messages import Gossip, Message, PlanMsg, StateQuery, StateReply
from shared_state.model import FleetState, Hlc, SensorRecord, UavRecord
from shared_state.plan import PathRecord, PlanRecord
from shared_state.sync import state_digest, version_vector
from shared_state.wire import KINDS, DecodeError, decode, decode_any, encode
from tests.shared_state.strategies import RELAXED
from tests.shared_state.test_wire import golden_messages

CRASHERS = Path(__file__).resolve().parent.parent / "data" / "crashers"
NASTY: list[Any] = [
    None, True, False, 0, -1, 2**63 - 1, -(2**63), 2**64 - 1, 1.5, -0.0, math.nan, math.inf,
    -math.inf, 1e308, "", "x", "uav-0", "a b", "\u00e9" * 70, b"", b"\x00\xff", [], [1], {},
    {"v": 1}, [[[]]], msgpack.ExtType(1, b"x"), "0" * 32, [None] * 9, 10**10,
]


def _nest(rng: random.Random, depth: int) -> Any:
    """Lists and maps nested `depth` deep (a repr of ~1000 levels raised RecursionError)."""
    obj: Any = rng.choice(NASTY[:4])
    for _ in range(depth):
        obj = [obj] if rng.random() < 0.5 else {rng.choice(["v", "uav", "x"]): obj}
    return obj


def _mutate_value(rng: random.Random, obj: Any, depth: int = 0) -> Any:
    """Replace one random node of a decoded message with a nasty value (structure-aware)."""
    if rng.random() < 0.02:
        return _nest(rng, rng.choice([7, 9, 60, 500, 1010]))
    if isinstance(obj, dict) and obj and depth < 6 and (depth == 0 or rng.random() < 0.9):
        key = rng.choice(sorted(obj, key=repr))
        out = dict(obj)
        roll = rng.random()
        if roll < 0.05:
            del out[key]
        elif roll < 0.1:
            out[rng.choice(["extra", "v", "k", key + "_"])] = rng.choice(NASTY)
        else:
            out[key] = _mutate_value(rng, obj[key], depth + 1)
        return out
    if isinstance(obj, list) and obj and depth < 6 and rng.random() < 0.9:
        out_l = list(obj)
        i = rng.randrange(len(out_l))
        roll = rng.random()
        if roll < 0.1:
            del out_l[i]
        elif roll < 0.2:
            out_l.insert(i, rng.choice([*NASTY, out_l[i]]))
        elif roll < 0.25:
            out_l.reverse()
        else:
            out_l[i] = _mutate_value(rng, out_l[i], depth + 1)
        return out_l
    return rng.choice(NASTY)


def _mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        roll = rng.random()
        if not b or roll < 0.15:
            b[rng.randint(0, len(b)):rng.randint(0, len(b))] = rng.randbytes(rng.randint(1, 8))
        elif roll < 0.5:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif roll < 0.7:
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif roll < 0.85:
            del b[rng.randrange(len(b)):][: rng.randint(1, 16)]
        else:
            i = rng.randrange(len(b))
            b[i:i] = b[i:i + rng.randint(1, 32)]  # duplicate a run
    return bytes(b)


def _bigger_messages() -> list[Message]:
    """Seeds with many rows, so mutations also land deep inside states and plans."""
    h = [Hlc(1000 + i, i % 3, f"uav-{i % 4}") for i in range(20)]
    view = FleetState.of(
        [SensorRecord(f"s{i:02d}", i * 1.5, -i * 2.0, i % 5 != 0, h[i], h[i].node)
         for i in range(20)],
        [UavRecord(f"uav-{i}", "active", i, i, 0.5, 7, 100 + i, 5000) for i in range(4)])
    ids = sorted(view.sensors)
    plan = PlanRecord(epoch=3, exponent=4.0, cost=5.5e9, depot=(1.0, 2.0),
                      paths=tuple(PathRecord(f"uav-{k}", tuple(ids[k::4]), 100.0 * k)
                                  for k in range(4)))
    return [Gossip("uav-1", view), StateReply("uav-2", view, False, state_digest(view)),
            PlanMsg("uav-3", plan), StateQuery("uav-0", version_vector(view))]


def fuzz_inputs(seed: int, n: int) -> list[tuple[bytes, type[Message], Message | None]]:
    """`n` seeded inputs: random bytes, byte-level and structure-level mutations of real messages."""
    rng = random.Random(seed)  # a local, seeded generator: never the global RNG
    seeds: list[tuple[bytes, type[Message], Message | None]] = [
        (encode(m), type(m), m) for m in [*golden_messages().values(), *_bigger_messages()]]
    kinds = list(KINDS.values())
    out: list[tuple[bytes, type[Message], Message | None]] = []
    for _ in range(n):
        roll = rng.random()
        data, kind, twin = rng.choice(seeds)
        if roll < 0.15:
            data = rng.randbytes(rng.randint(0, 64))
            kind, twin = rng.choice(kinds), None
        elif roll < 0.55:
            data = _mutate_bytes(rng, data)
        else:
            obj = msgpack.unpackb(data)
            for _ in range(rng.randint(1, 3)):
                obj = _mutate_value(rng, obj)
            data = msgpack.packb(obj, use_bin_type=True)
        out.append((data, kind, twin))
    return out


def _negative_zero(obj: Any) -> bool:
    if isinstance(obj, float):
        return obj == 0.0 and math.copysign(1.0, obj) < 0
    if isinstance(obj, dict):
        return any(_negative_zero(v) for v in obj.values())
    if isinstance(obj, list):
        return any(_negative_zero(v) for v in obj)
    return False


def check_one(data: bytes, kind: type[Message], twin: Message | None = None) -> str | None:
    """None if both decoders accept `data` soundly or raise DecodeError; the problem otherwise.

    Sound means: the message round-trips, and equal messages have equal bytes (else two
    replicas holding "equal" views would disagree on their digests forever). `twin` is the
    message the input was mutated from, if any.
    """
    for use_any in (False, True):
        try:
            msg = decode_any(data) if use_any else decode(data, kind)
        except DecodeError:
            continue
        except Exception as e:  # the fuzzer's job: record whatever else escapes
            return f"{type(e).__name__}: {e}"
        out = encode(msg)
        if decode(out, type(msg)) != msg:
            return "accepted input does not round-trip"
        if _negative_zero(msgpack.unpackb(out)):
            return "accepted -0.0: equal to 0.0 but different bytes"
        if twin is not None and msg == twin and out != encode(twin):
            return "equal to its source message but encodes differently"
    return None


def save_crasher(data: bytes, kind: type[Message]) -> Path:
    """Keep a breaking input forever: tests/data/crashers/<kind>-<sha>.bin."""
    CRASHERS.mkdir(parents=True, exist_ok=True)
    path = CRASHERS / f"{kind.KIND}-{hashlib.sha256(data).hexdigest()[:16]}.bin"
    path.write_bytes(data)
    return path


def run(seed: int, n: int) -> list[str]:
    failures = []
    for data, kind, twin in fuzz_inputs(seed, n):
        err = check_one(data, kind, twin)
        if err is not None:
            failures.append(f"{save_crasher(data, kind).name}: {err}")
    return failures


def test_crasher_corpus_replays() -> None:
    corpus = sorted(CRASHERS.glob("*.bin"))
    assert corpus, "the crasher corpus must not be empty"
    bad = []
    for path in corpus:
        kind = KINDS[path.name.split("-")[0]]
        err = check_one(path.read_bytes(), kind)
        if err is not None:
            bad.append(f"{path.name}: {err}")
    assert not bad, "\n".join(bad)


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=8) | st.sampled_from(["v", "k", "status", "uav-0", "0" * 32]),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(
        st.sampled_from(["v", "k", "uav", "sensor", "x", "y", "state", "plan", "sensors", "uavs"])
        | st.text(max_size=4), inner, max_size=6),
    max_leaves=30)


@RELAXED
@given(st.binary(max_size=200), st.sampled_from(sorted(KINDS)))
def test_random_bytes_only_raise_decode_error(data: bytes, kind: str) -> None:
    assert check_one(data, KINDS[kind]) is None


@RELAXED
@given(msgpack_values, st.sampled_from(sorted(KINDS)), st.integers(0, 1))
def test_random_msgpack_values_only_raise_decode_error(obj: Any, kind: str, v: int) -> None:
    if isinstance(obj, dict):
        obj = {**obj, "v": v, "k": kind}  # get past the envelope checks half of the time
    assert check_one(msgpack.packb(obj, use_bin_type=True), KINDS[kind]) is None


def test_fuzz_smoke() -> None:
    assert not run(seed=1, n=2000)


@pytest.mark.slow
def test_fuzz_200k() -> None:
    failures = run(seed=20011, n=200_000)
    assert not failures, f"{len(failures)} inputs escaped DecodeError (saved):\n" + "\n".join(
        failures[:20])


if __name__ == "__main__":  # more cases by hand: python -m tests.shared_state.test_fuzz SEED N
    found = run(int(sys.argv[1]), int(sys.argv[2]))
    sys.stdout.write("\n".join(found) + f"\n{len(found)} failures\n")
