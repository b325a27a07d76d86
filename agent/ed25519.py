"""Ed25519 signatures that keep the GIL: libsodium (PyNaCl's) called through ctypes.PyDLL.

cryptography's Ed25519 sign and verify release the GIL, as a C extension should for long
calls, and PyNaCl's bindings (cffi) do too. An agent verifies every fleet message on zenoh's
callback threads and signs on its loop, beside a planner thread that computes for
milliseconds at a time. A thread that gives up the GIL next to a busy thread waits a whole
switch interval (5 ms) to take it back: one verify beside a busy thread cost 5.2 ms here,
against 72-133 us of work. ctypes.PyDLL calls C without releasing the GIL, so a signature
costs its work and no hand-off (`benchmarks/tls_bench.py --costs`, RESULTS.md "TLS and
signatures against plain").

`SODIUM` is None where the library is missing (PyNaCl not installed, or a build without
the exported symbols): agent.identity then falls back to cryptography. Lengths are checked
here, before any pointer reaches C: a hostile envelope's short signature is a False, never
a read past its end.
"""

from __future__ import annotations

import ctypes

PUBLIC_BYTES, SECRET_BYTES, SEED_BYTES, SIG_BYTES = 32, 64, 32, 64


class Sodium:
    """The three libsodium calls the fleet signs and verifies with."""

    def __init__(self, lib: ctypes.PyDLL) -> None:
        c = ctypes
        if lib.sodium_init() < 0:
            raise OSError("sodium_init failed")
        self._verify = lib.crypto_sign_ed25519_verify_detached
        self._verify.argtypes = [c.c_char_p, c.c_char_p, c.c_ulonglong, c.c_char_p]
        self._verify.restype = c.c_int
        self._sign = lib.crypto_sign_ed25519_detached
        self._sign.argtypes = [c.c_char_p, c.c_void_p, c.c_char_p, c.c_ulonglong, c.c_char_p]
        self._sign.restype = c.c_int
        self._keypair = lib.crypto_sign_ed25519_seed_keypair
        self._keypair.argtypes = [c.c_char_p, c.c_char_p, c.c_char_p]
        self._keypair.restype = c.c_int

    def verify(self, public: bytes, sig: bytes, data: bytes) -> bool:
        """Whether `sig` is `public`'s Ed25519 signature of `data` (False on any length)."""
        if len(public) != PUBLIC_BYTES or len(sig) != SIG_BYTES:
            return False
        return bool(self._verify(sig, data, len(data), public) == 0)

    def secret_key(self, seed: bytes) -> bytes:
        """The 64-byte signing key of a 32-byte Ed25519 seed (a raw private key)."""
        if len(seed) != SEED_BYTES:
            raise ValueError(f"Expected a {SEED_BYTES}-byte Ed25519 seed, got {len(seed)} bytes")
        public, secret = ctypes.create_string_buffer(PUBLIC_BYTES), \
            ctypes.create_string_buffer(SECRET_BYTES)
        if self._keypair(public, secret, seed) != 0:
            raise ValueError("Expected an Ed25519 seed libsodium accepts")
        return secret.raw

    def sign(self, secret: bytes, data: bytes) -> bytes:
        """The Ed25519 signature of `data` with a `secret_key` (RFC 8032: deterministic, the
        same bytes cryptography makes)."""
        if len(secret) != SECRET_BYTES:
            raise ValueError(f"Expected a {SECRET_BYTES}-byte secret key, got {len(secret)}")
        sig = ctypes.create_string_buffer(SIG_BYTES)
        if self._sign(sig, None, data, len(data), secret) != 0:
            raise ValueError("libsodium could not sign")
        return sig.raw


def load() -> Sodium | None:
    """libsodium from PyNaCl's extension (which links it in and exports its symbols), or
    None."""
    try:
        import nacl._sodium as bundled  # type: ignore[import-not-found,unused-ignore]

        path = bundled.__file__
        if path is None:
            return None
        return Sodium(ctypes.PyDLL(path))
    except (ImportError, OSError, AttributeError):
        return None


SODIUM = load()
