"""Signed envelopes, certificates and CRLs (agent.identity, shared_state.envelope): no processes."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.identity import Identity, IdentityError, Opener, Sealer, Signer, Verifier, kid_of
from agent.pki import make_ca, make_cert, make_fleet, revoke
from agent.signed import CERT_EVERY, CERT_FIRST, SignedTransport
from agent.transport import Inbound, MemoryNetwork, ReplyIn, SampleIn, TokenIn
from shared_state import envelope
from shared_state.envelope import Envelope
from shared_state.keys import Keys
from shared_state.wire import DecodeError

K = Keys("f")


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    make_fleet(d, ["uav-0", "uav-1", "operator", "observer"])
    return d


def signer(d: Path, cn: str) -> Signer:
    return Signer(Identity.load(d / f"{cn}.pem", d / f"{cn}.key"))


def verifier(d: Path, clock: float | None = None) -> Verifier:
    return Verifier.load(d / "ca.pem", K, (lambda: clock) if clock is not None else time.time)


def test_a_uav_signs_its_own_keys_and_nobody_elses(pki: Path) -> None:
    v, s0 = verifier(pki), signer(pki, "uav-0")
    key = K.of("status", "uav-0")
    opened = v.open(key, s0.seal(key, b"hello", with_cert=True))
    assert opened is not None and opened.body == b"hello" and opened.signer.cn == "uav-0"
    # the certificate is learnt once: later envelopes need only the key id
    assert v.open(key, s0.seal(key, b"again")) is not None
    for other in (K.of("status", "uav-1"), K.of("plan", "uav-1"), K.of("ops", "op-1")):
        assert v.open(other, s0.seal(other, b"x", True)) is None
    assert v.refused.not_allowed == 3
    op = signer(pki, "operator")
    assert v.open(K.of("ops", "op-1"), op.seal(K.of("ops", "op-1"), b"go", True)) is not None
    assert v.open(K.of("status", "uav-0"), op.seal(K.of("status", "uav-0"), b"x", True)) is None
    obs = signer(pki, "observer")
    assert v.open(K.of("ops", "op-2"), obs.seal(K.of("ops", "op-2"), b"x", True)) is None


def test_an_envelope_is_bound_to_its_key_its_body_and_its_sequence(pki: Path) -> None:
    v, s0 = verifier(pki), signer(pki, "uav-0")
    key = K.of("plan", "uav-0")
    data = s0.seal(key, b"plan", True)
    env = envelope.decode(data)
    # moved to another key of the same UAV, or another fleet: the signature fails
    assert v.open(K.of("gossip", "uav-0"), data) is None
    assert Verifier.load(pki / "ca.pem", Keys("g")).open(Keys("g").of("plan", "uav-0"), data) \
        is None
    tampered = envelope.encode(Envelope(b"plan!", env.kid, env.seq, env.sig, env.cert))
    assert v.open(key, tampered) is None
    assert v.refused.bad_signature == 2  # (the other fleet's verifier counted its own)
    assert v.open(key, data) is not None
    assert v.open(key, data) is None and v.refused.replayed == 1  # the same one again
    older = s0.seal(key, b"older")
    newer = s0.seal(key, b"newer")
    assert v.open(key, newer) is not None and v.open(key, older) is None
    # a certificate that is not the key id's is refused before anything is parsed
    other = signer(pki, "uav-1").identity.der
    swapped = envelope.encode(Envelope(env.body, env.kid, env.seq + 10, env.sig, other))
    assert v.open(key, swapped) is None and v.refused.bad_cert == 1


def test_a_reply_is_never_taken_for_a_put_nor_a_put_for_a_reply(pki: Path) -> None:
    v, s0 = verifier(pki), signer(pki, "uav-0")
    key = K.of("plan", "uav-0")
    reply = s0.seal(key, b"plan", True, reply=True)
    put = s0.seal(key, b"plan", True)
    assert v.open(key, reply) is None and v.open(key, put, reply=True) is None
    assert v.refused.bad_signature == 2
    assert v.open(key, reply, reply=True) is not None and v.open(key, put) is not None
    # replies may come in any order with the sender's puts: no sequence check
    assert v.open(key, reply, reply=True) is not None


def test_unknown_signers_other_cas_and_junk_are_counted_not_raised(pki: Path,
                                                                  tmp_path: Path) -> None:
    v = verifier(pki)
    key = K.of("status", "uav-0")
    assert v.open(key, signer(pki, "uav-0").seal(key, b"x")) is None  # no cert carried yet
    assert v.refused.unknown_signer == 1
    rogue = make_cert(tmp_path, "uav-0", make_ca(tmp_path, "rogue-ca"))
    r = Signer(Identity.load(rogue.cert, rogue.key))
    assert v.open(key, r.seal(key, b"x", True)) is None and v.refused.bad_cert == 1
    for junk in (b"", b"\x93\x01\x02\x03", b"\xc1", b"x" * 100, b"\x96" + b"\xc0" * 6):
        assert v.open(key, junk) is None
    assert v.refused.malformed == 5


def test_expired_certificates_are_refused(pki: Path) -> None:
    key = K.of("status", "uav-0")
    data = signer(pki, "uav-0").seal(key, b"x", True)
    assert verifier(pki, clock=time.time() + 40 * 86400).open(key, data) is None
    later = verifier(pki, clock=time.time() + 40 * 86400)
    later.open(key, data)
    assert later.refused.expired == 1


def test_a_crl_revokes_at_run_time_and_only_a_newer_one_is_taken(tmp_path: Path) -> None:
    make_fleet(tmp_path, ["uav-0", "uav-1", "uav-2"])
    v = verifier(tmp_path)
    s1 = signer(tmp_path, "uav-1")
    key = K.of("status", "uav-1")
    assert v.open(key, s1.seal(key, b"x", True)) is not None
    first = revoke(tmp_path, ["uav-1"]).read_bytes()
    assert v.apply_crl(first) == ["uav-1"]
    assert v.apply_crl(first) is None  # the same number again
    assert v.open(key, s1.seal(key, b"y", True)) is None and v.refused.revoked == 1
    second = revoke(tmp_path, ["uav-2"]).read_bytes()  # uav-2 never heard from: no id yet
    assert v.apply_crl(second) == []
    s2 = signer(tmp_path, "uav-2")
    assert v.open(K.of("status", "uav-2"), s2.seal(K.of("status", "uav-2"), b"z", True)) is None
    assert v.apply_crl(first) is None  # an older list never undoes a newer one
    assert v.crl_number == 2


def test_a_crl_not_signed_by_the_fleet_ca_or_expired_is_an_error(tmp_path: Path) -> None:
    make_fleet(tmp_path / "a", ["uav-0"])
    make_fleet(tmp_path / "b", ["uav-0"])
    v = verifier(tmp_path / "a")
    with pytest.raises(IdentityError, match="signed by the fleet CA"):
        v.apply_crl(revoke(tmp_path / "b", ["uav-0"]).read_bytes())
    crl = revoke(tmp_path / "a", ["uav-0"], days=1).read_bytes()
    with pytest.raises(IdentityError, match="expired"):
        verifier(tmp_path / "a", clock=time.time() + 3 * 86400).apply_crl(crl)
    with pytest.raises(IdentityError, match="Expected a CRL"):
        v.apply_crl(b"not a crl")
    assert v.crl_number == -1


def test_tools_open_and_seal_only_under_tls(pki: Path) -> None:
    key = K.of("ops", "op-1")
    assert Sealer(K).seal(key, b"x") == b"x" and Opener(K).open(key, b"x") == b"x"
    sealer = Sealer.of(K, str(pki / "operator.pem"), str(pki / "operator.key"))
    assert sealer.seal(K.of("field", "s1"), b"b") == b"b"  # field keys are the ACL's
    opener = Opener.of(K, str(pki / "ca.pem"))
    assert opener.open(key, sealer.seal(key, b"x")) == b"x"
    assert opener.open(key, b"x") is None


def test_signed_transport_signs_out_checks_in_and_carries_the_cert_sometimes(pki: Path) -> None:
    net = MemoryNetwork()
    got: list[object] = []
    a = SignedTransport(signer(pki, "uav-0"), verifier(pki), K)
    b = SignedTransport(signer(pki, "uav-1"), verifier(pki), K)
    a.bind(net.connect("a", lambda item: None))

    def deliver(item: Inbound) -> None:  # what the runtime does: check, then take
        out = b.check(item)
        if out is not None:
            got.append(out)

    b.bind(net.connect("b", deliver))
    b.subscribe(K.any("status"))
    b.subscribe_tokens(K.any("alive"))
    for i in range(CERT_FIRST + 2 * CERT_EVERY):
        a.put(K.of("status", "uav-0"), f"s{i}".encode(), urgent=True)
    samples = [g for g in got if isinstance(g, SampleIn)]
    assert [s.payload for s in samples] == [f"s{i}".encode() for i in range(len(samples))]
    assert len(samples) == CERT_FIRST + 2 * CERT_EVERY
    # a forgery on uav-0's key by uav-1 never reaches the receiver
    b.put(K.of("status", "uav-0"), b"forged")
    assert b"forged" not in [s.payload for s in got if isinstance(s, SampleIn)]
    # revoked: its token is dropped from then on
    b.revoke_ids(["uav-0"])
    assert b.check(TokenIn(K.of("alive", "uav-0"), True)) is None
    assert b.check(TokenIn(K.of("alive", "uav-1"), True)) is not None
    done = ReplyIn(1, K.of("plan", "uav-0"), None, done=True)
    assert b.check(done) == done


def _cert_counts(pki: Path, n: int) -> list[bool]:
    t = SignedTransport(signer(pki, "uav-0"), verifier(pki), K)
    sent: list[bytes] = []

    class Sink:
        def put(self, key: str, payload: bytes, *, block: bool = False,
                urgent: bool = False) -> None:
            sent.append(payload)

    t.bind(Sink())  # type: ignore[arg-type]
    for _ in range(n):
        t.put(K.of("status", "uav-0"), b"s", urgent=True)
    return [envelope.decode(p).cert is not None for p in sent]


def test_statuses_carry_the_certificate_first_then_now_and_then(pki: Path) -> None:
    with_cert = _cert_counts(pki, CERT_FIRST + 3 * CERT_EVERY)
    assert all(with_cert[:CERT_FIRST])
    rest = with_cert[CERT_FIRST:]
    assert sum(rest) == 3 and len(rest) == 3 * CERT_EVERY


@settings(max_examples=200, deadline=None)
@given(body=st.binary(max_size=2048), seq=st.integers(0, envelope.MAX_SEQ),
       sig=st.binary(min_size=1, max_size=envelope.MAX_SIG),
       cert=st.none() | st.binary(min_size=1, max_size=600),
       kid=st.binary(min_size=8, max_size=8))
def test_envelope_round_trip(body: bytes, seq: int, sig: bytes, cert: bytes | None,
                             kid: bytes) -> None:
    env = Envelope(body, kid, seq, sig, cert)
    assert envelope.decode(envelope.encode(env)) == env


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=600))
def test_envelope_decoder_raises_only_decode_error(data: bytes) -> None:
    # any other exception fails the test; a valid envelope must survive re-encoding
    with contextlib.suppress(DecodeError):
        env = envelope.decode(data)
        assert envelope.decode(envelope.encode(env)) == env


def test_kid_is_the_certificates_digest(pki: Path) -> None:
    ident = Identity.load(pki / "uav-0.pem", pki / "uav-0.key")
    assert ident.member.kid == kid_of(ident.der) and len(ident.member.kid) == 8
    assert ident.member.role == "uav" and ident.member.cn == "uav-0"


def test_a_gossip_is_a_witness_anyone_may_pass_on_and_nobody_may_forge(pki: Path) -> None:
    # uav-0 gossips its row; uav-1 keeps the proof; a joiner that never heard uav-0 (nor
    # its certificate, which gossips do not carry) checks it when uav-1 passes it on
    s0 = signer(pki, "uav-0")
    heard = SignedTransport(signer(pki, "uav-1"), verifier(pki), K)
    # uav-1 learnt uav-0's certificate from a status that carried it
    assert heard.verifier.open(K.of("status", "uav-0"),
                               s0.seal(K.of("status", "uav-0"), b"s", True)) is not None
    key = K.of("gossip", "uav-0")
    got = heard.check(SampleIn(key, s0.seal(key, b"row")))
    assert isinstance(got, SampleIn) and got.payload == b"row" and got.proof is not None
    joiner = SignedTransport(signer(pki, "uav-1"), verifier(pki), K)
    assert joiner.open_witness("uav-0", got.proof) == b"row"
    assert joiner.open_witness("uav-0", got.proof) == b"row"  # outside the put sequence
    # for another UAV, tampered, or a put of another kind: refused and counted
    assert joiner.open_witness("uav-1", got.proof) is None
    env = envelope.decode(got.proof)
    forged = envelope.encode(Envelope(b"other row", env.kid, env.seq, env.sig, env.cert))
    assert joiner.open_witness("uav-0", forged) is None
    status = s0.seal(K.of("status", "uav-0"), b"row", True)
    assert joiner.open_witness("uav-0", status) is None
    assert joiner.verifier.refused.not_allowed == 1
    assert joiner.verifier.refused.bad_signature == 2
    # a status carries no proof: only gossips (a UAV's own row) are witnesses
    s = heard.check(SampleIn(K.of("status", "uav-0"), s0.seal(K.of("status", "uav-0"), b"x")))
    assert isinstance(s, SampleIn) and s.proof is None
