"""libsodium's Ed25519 through ctypes (agent.ed25519): cryptography's bytes, and the GIL kept."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import serialization as ser
from cryptography.hazmat.primitives.asymmetric import ed25519
from hypothesis import given
from hypothesis import strategies as st

import agent.identity
from agent.ed25519 import SODIUM, Sodium
from agent.identity import Identity, Signer, Verifier
from agent.pki import make_fleet
from shared_state.keys import Keys


def sodium() -> Sodium:
    assert SODIUM is not None, "PyNaCl is a dependency: its libsodium must load"
    return SODIUM


def raw(key: ed25519.Ed25519PrivateKey) -> tuple[bytes, bytes]:
    seed = key.private_bytes(ser.Encoding.Raw, ser.PrivateFormat.Raw, ser.NoEncryption())
    return seed, key.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)


@given(st.binary(min_size=32, max_size=32), st.binary(max_size=600))
def test_signatures_are_cryptographys_bytes_and_each_verifies_the_other(seed: bytes,
                                                                        data: bytes) -> None:
    key = ed25519.Ed25519PrivateKey.from_private_bytes(seed)
    _, public = raw(key)
    ours = sodium().sign(sodium().secret_key(seed), data)
    assert ours == key.sign(data)
    assert sodium().verify(public, key.sign(data), data)
    key.public_key().verify(ours, data)  # raises if not


@given(st.binary(max_size=200), st.integers(0, 64 * 8 - 1))
def test_any_changed_bit_or_length_is_refused(data: bytes, bit: int) -> None:
    key = ed25519.Ed25519PrivateKey.from_private_bytes(bytes(range(32)))
    _, public = raw(key)
    sig = key.sign(data)
    flipped = bytearray(sig)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert not sodium().verify(public, bytes(flipped), data)
    assert not sodium().verify(public, sig, data + b"\0")
    for bad_sig in (b"", sig[:63], sig + b"\0"):
        assert not sodium().verify(public, bad_sig, data)
    for bad_key in (b"", public[:31], public + b"\0"):
        assert not sodium().verify(bad_key, sig, data)


def test_bad_key_lengths_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="32-byte Ed25519 seed"):
        sodium().secret_key(b"short")
    with pytest.raises(ValueError, match="64-byte secret key"):
        sodium().sign(b"short", b"data")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    make_fleet(d, ["uav-0"])
    return d


def test_envelopes_sealed_either_way_open_either_way(pki: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    k = Keys("f")

    def signer() -> Signer:
        return Signer(Identity.load(pki / "uav-0.pem", pki / "uav-0.key"))

    def verifier() -> Verifier:
        return Verifier.load(pki / "ca.pem", k)

    fast_signer, fast_verifier = signer(), verifier()
    assert fast_signer.identity._secret is not None  # the libsodium path is the one in use
    monkeypatch.setattr(agent.identity, "SODIUM", None)
    slow_signer, slow_verifier = signer(), verifier()
    assert slow_signer.identity._secret is None
    for s, v in ((fast_signer, slow_verifier), (slow_signer, fast_verifier)):
        env = s.seal(k.of("status", "uav-0"), b"body", with_cert=True)
        for check in (v, verifier()):
            opened = check.open(k.of("status", "uav-0"), env, reply=False)
            assert opened is not None and opened.body == b"body"
        assert v.open(k.of("status", "uav-0"), env[:-1] + bytes([env[-1] ^ 1])) is None


def test_a_verify_keeps_the_gil_beside_a_busy_thread() -> None:
    """The point of the module: a thread that verifies does not hand the GIL to a busy one
    (cryptography's verify does, and then waits a switch interval to take it back)."""
    key = ed25519.Ed25519PrivateKey.from_private_bytes(bytes(32))
    _, public = raw(key)
    data = bytes(300)
    sig = key.sign(data)
    spins = [0]
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            spins[0] += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)  # a busy thread keeps the GIL up to 1 s once it has it
    t = threading.Thread(target=spin, daemon=True)
    try:
        t.start()  # we wait for it to start; it then keeps the GIL until the interval ends
        before = spins[0]  # we hold the GIL again, the spinner waits for it
        ok = all(sodium().verify(public, sig, data) for _ in range(20))
        after = spins[0]
    finally:
        stop.set()
        sys.setswitchinterval(old)
        t.join(timeout=10)
    assert ok and after == before, f"the spinner ran {after - before} times during 20 verifies"
