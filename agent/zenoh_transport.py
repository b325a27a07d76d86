"""Every zenoh session of the project: its config (docs/zenoh-notes.md 10), the Transport, bounded close.

The agents, the harness's processes (field, ground station, observer, hostile peer) and the
tests open their sessions here, so one builder decides endpoints, scouting, lease and buffers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from agent.transport import Deliver, QueryIn, ReplyIn, SampleIn, TokenIn
from shared_state.keys import Keys
from shared_state.plan import ID_RE

# More receive workers than peers that can vanish at once (docs/zenoh-notes.md 3.2): each dead
# TCP link parks one worker for zenoh's 10 s SO_LINGER. Must be set before zenoh is imported.
os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 16))")

import zenoh

log = logging.getLogger(__name__)
ZError = zenoh.ZError

# Certificate common names of the non-UAV principals the ACL knows (agent/README.md, Security)
OPERATOR_CN = "operator"  # may put on ops/** and sim/**, and read everything
OBSERVER_CN = "observer"  # may read everything (uav-ctl status, watch, view; the harness)
FIELD_CN = "field"  # the sensor field: field/** (and data/** on the mesh)
GROUND_CN = "ground"  # the ground station: data/** replies and ack/** on the field network
ROUTER_CN = "router"  # a site's uav-router: relays everything (it checks its own ingress)
RESERVED_CNS = (OPERATOR_CN, OBSERVER_CN, FIELD_CN, GROUND_CN, ROUTER_CN)  # agent.pki.ROLES
NETWORKS = ("mesh", "field")  # the fleet's mesh, the --field-connect radio network
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True, slots=True)
class TlsSpec:
    """Mutual TLS with a fleet CA and the zenoh ACL of DESIGN.md 7 (docs/zenoh-notes.md 9).

    Admission is by certificate: any member the fleet CA signed links, and the ACL grants by
    role (`acl_config`); `peers` (UAV ids) is kept for older callers and unused. `network`
    "field" is the field network's ACL instead (`field_acl_config`): every fleet certificate
    may query there, and only roles write.
    """

    ca: str
    cert: str
    key: str
    fleet: str
    peers: tuple[str, ...] = ()
    network: str = "mesh"

    def __post_init__(self) -> None:
        for name in ("ca", "cert", "key", "fleet"):
            if not getattr(self, name):
                raise ValueError(f"Expected a non-empty TLS {name}, got {getattr(self, name)!r}")
        if self.network not in NETWORKS:
            raise ValueError(f"Expected a TLS network in {NETWORKS}, got {self.network!r}")
        # the UAV id syntax: no key-expression wildcard can slip into a rule
        bad = sorted(p for p in self.peers if not ID_RE.match(p))
        if bad:
            raise ValueError(f"Expected TLS peer ids like uav-3, got {', '.join(bad)}")
        reserved = sorted(set(RESERVED_CNS) & set(self.peers))
        if reserved:
            raise ValueError(f"Expected UAV ids other than {', '.join(reserved)}, got them")


def acl_config(fleet: str, peers: Sequence[str] = ()) -> dict[str, Any]:
    """The zenoh `access_control` block of the mesh: default deny; rights by role.

    zenoh admits only certificates the fleet CA signed (mutual TLS), and its ACL can key only
    on CNs fixed when the session opens. So the ACL grants by role, and who speaks for which
    UAV is checked per message by its signature (agent.identity): any member may put on the
    UAV kinds (`status/`, `gossip/`, `plan/`, `state/`), hold an `alive/` token, serve
    `plan/` and `state/`, and put a CRL (signed by the CA, so anyone may relay it); everyone
    may subscribe and query under `uavfleet/<fleet>/`; only CN operator may put on ops/** and
    sim/**, only CN field on field/** and data/**; CN router relays everything. A UAV
    enrolled after the fleet started needs no new ACL. `peers` is accepted and ignored (the
    UAV ids of older configurations).
    """
    del peers
    k = Keys(fleet)
    uav_kinds = ("status", "gossip", "plan", "state")
    rules: list[dict[str, Any]] = [
        {"id": "fleet-read", "flows": ["ingress"], "permission": "allow",
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query",
                      "query"],
         "key_exprs": [k.everything]},
        {"id": "fleet-egress", "flows": ["egress"], "permission": "allow",
         "messages": list(ACL_MESSAGES), "key_exprs": [k.everything]},
        {"id": "member-put", "flows": ["ingress"], "permission": "allow",
         "messages": ["put", "delete"],
         "key_exprs": [*(k.any(kind) for kind in uav_kinds), k.any("crl")]},
        {"id": "member-token", "flows": ["ingress"], "permission": "allow",
         "messages": ["liveliness_token"], "key_exprs": [k.any("alive")]},
        {"id": "member-serve", "flows": ["ingress"], "permission": "allow",
         "messages": ["declare_queryable", "reply"],
         "key_exprs": [k.any("plan"), k.any("state"), k.any("cert")]},
        {"id": "operator-input", "flows": ["ingress"], "permission": "allow",
         "messages": ["put", "delete"], "key_exprs": [k.of("ops", "**"), k.of("sim", "**")]},
        {"id": "field-input", "flows": ["ingress"], "permission": "allow",
         "messages": ["put", "delete", "reply", "declare_queryable"],
         "key_exprs": [k.of("field", "**"), k.of("data", "**")]},
        # a router forwards what other members sent: it runs this same ACL on its own
        # ingress, and what it relays is signed by its real sender
        {"id": "router-relay", "flows": ["ingress"], "permission": "allow",
         "messages": list(ACL_MESSAGES), "key_exprs": [k.everything]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "member", "link_protocols": ["tls"]},
        {"id": "operator", "cert_common_names": [OPERATOR_CN]},
        {"id": "field", "cert_common_names": [FIELD_CN]},
        {"id": "router", "cert_common_names": [ROUTER_CN]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["fleet-read", "fleet-egress", "member-put", "member-token", "member-serve"],
         "subjects": ["member"]},
        {"rules": ["operator-input"], "subjects": ["operator"]},
        {"rules": ["field-input"], "subjects": ["field"]},
        {"rules": ["router-relay"], "subjects": ["router"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def field_acl_config(fleet: str) -> dict[str, Any]:
    """The `access_control` block of the field network (the field, the ground station, the
    agents' --field-connect sessions): default deny, and the roles' rights by CN.

    - every fleet certificate (any link: TLS admits only those the fleet CA signed) may
      subscribe and query: a UAV asks a sensor (`field/<sensor>`) and forwards readings to
      the ground station (`data/<sensor>`);
    - `ground` alone may serve and reply on `data/**` (acks) and put on `ack/**`: the
      acknowledgements the field believes before a sensor drops a reading;
    - `field` alone may serve, reply and put on `field/**` (readings, beacons) and `vouch/**`
      (the readings it handed out, which the ground station stores only if vouched for).
      The field process is the network's hub (everyone dials it), so at the ground and the
      agents it also relays the ground's queryables and replies on `data/**`: there the
      field's own ingress check, on the link of the real sender, is the one that counts.
    """
    k = Keys(fleet)
    relayed = [k.of("data", "**")]
    rules: list[dict[str, Any]] = [
        {"id": "field-read", "flows": ["ingress"], "permission": "allow",
         "messages": ["declare_subscriber", "query"], "key_exprs": [k.everything]},
        {"id": "field-egress", "flows": ["egress"], "permission": "allow",
         "messages": list(ACL_MESSAGES), "key_exprs": [k.everything]},
        {"id": "sensor-output", "flows": ["ingress"], "permission": "allow",
         "messages": ["put", "delete", "declare_queryable", "reply"],
         "key_exprs": [k.of("field", "**"), k.of("vouch", "**")]},
        {"id": "hub-relay", "flows": ["ingress"], "permission": "allow",
         "messages": ["declare_queryable", "reply"], "key_exprs": relayed},
        {"id": "ground-output", "flows": ["ingress"], "permission": "allow",
         "messages": ["declare_queryable", "reply", "put"],
         "key_exprs": [k.of("data", "**"), k.of("ack", "**")]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "member", "link_protocols": ["tls"]},
        {"id": "field", "cert_common_names": [FIELD_CN]},
        {"id": "ground", "cert_common_names": [GROUND_CN]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["field-read", "field-egress"], "subjects": ["member"]},
        {"rules": ["sensor-output", "hub-relay"], "subjects": ["field"]},
        {"rules": ["ground-output"], "subjects": ["ground"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True, slots=True)
class SessionSpec:
    """How to open one zenoh session; the defaults are the fleet's rules of DESIGN.md 8."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    index: int | None = None  # fleet index -> fixed zenoh id ordered like the fleet
    salt: int = 0  # fleet_salt(fleet): keeps fleets sharing a host apart (0: bare 0x10 + index)
    lease_ms: int = 1000
    keep_alive: int = 4
    multicast: bool = False
    # False: never learn of other nodes through the linked one. An outside observer's client
    # follows only the UAV it dials, so it can never route between (bridge) two partitions.
    gossip: bool = True
    tls: TlsSpec | None = None  # None: plain tcp/ as before; else tls/ endpoints only, mTLS, ACL
    # a peer of a site (agent/README.md, "Sites"): it meshes with the peers of its own site
    # and reaches the others only through its router (`connect`), never by dialling another
    # site's router or peers that gossip names to it
    site: bool = False
    # zenoh settings passed through (agent.zenoh_config.ZenohSettings.to_json(): checked,
    # canonical JSON), applied last, key by key (docs/DEPLOY.md, "zenoh settings")
    zenoh: str = ""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"Expected mode peer, client or router, got {self.mode!r}")
        if self.site and self.mode != "peer":
            raise ValueError("Expected a site member in peer mode")
        if self.index is not None and not 0 <= self.index < 2**32:
            raise ValueError(f"Expected index in [0, 2**32), got {self.index}")
        for ep in (*self.listen, *self.connect):
            if "/" not in ep:
                raise ValueError(f"Expected an endpoint like tcp/127.0.0.1:7447, got {ep!r}")
            if self.tls is not None and not ep.startswith("tls/"):
                raise ValueError(f"Expected tls/ endpoints with TLS on, got {ep!r}")


def zid_for_index(index: int, salt: int = 0) -> str:
    """A fixed zenoh id ordered like the fleet index (docs/zenoh-notes.md 3.1: no duplicate links).

    With a salt (from the fleet name) the index sits in the low 32 bits under a fleet
    prefix: still ordered like the index inside the fleet, but two fleets on one host never
    share an id, even when one fleet's agent re-dials a port another fleet now listens on.
    """
    return f"{0x10 + index:x}" if salt == 0 else f"{salt:x}{0x10 + index:08x}"


def fleet_salt(fleet: str) -> int:
    """A 24-bit, never-zero prefix for the zenoh ids of `fleet` (stable across processes)."""
    h = int.from_bytes(hashlib.blake2b(fleet.encode(), digest_size=3).digest(), "big")
    return h | 0x100000  # a leading nibble >= 1 keeps every id the same length


def make_config(spec: SessionSpec, zid: str | None = None) -> Any:
    """The zenoh Config of any fleet session: explicit endpoints, no multicast, short lease."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(spec.mode))
    if zid is not None:
        c.insert_json5("id", json.dumps(zid))
    elif spec.index is not None:
        c.insert_json5("id", json.dumps(zid_for_index(spec.index, spec.salt)))
    c.insert_json5("listen/endpoints", json.dumps(list(spec.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(spec.connect)))
    # a UAV that comes back is re-dialled by its higher-index peers (and re-joined by a client
    # that watched it) within 0.5 s
    c.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 2}))
    if spec.mode == "peer":
        strategy = json.dumps({"peer": {"to_router": "always", "to_peer": "greater-zid"}})
        c.insert_json5("scouting/multicast/autoconnect_strategy", strategy)
        c.insert_json5("scouting/gossip/autoconnect_strategy", strategy)
    if spec.site:
        c.insert_json5("scouting/gossip/autoconnect", json.dumps({"peer": ["peer"]}))
    if spec.mode == "router":  # routers link only where told (the backhaul is configured)
        c.insert_json5("scouting/gossip/autoconnect", json.dumps({"router": []}))
    c.insert_json5("scouting/multicast/enabled", json.dumps(spec.multicast))
    c.insert_json5("scouting/gossip/enabled", json.dumps(spec.gossip))
    c.insert_json5("transport/link/tx/lease", str(spec.lease_ms))
    c.insert_json5("transport/link/tx/keep_alive", str(spec.keep_alive))
    # fleet messages are a few KB: shared memory buys nothing, and every peer's mapped pool
    # counted ~18 MB of resident memory per neighbour (283 MB in a 16-agent mesh)
    c.insert_json5("transport/shared_memory/enabled", "false")
    # 16 priorities x 2 batches x 64 KB of TX queue per link, and a 64 KB RX buffer, add up
    # over N-1 links; fleet messages fit 16 KB batches (bigger ones are fragmented)
    c.insert_json5("transport/link/tx/batch_size", "16384")
    c.insert_json5("transport/link/rx/buffer_size", "16384")
    c.insert_json5("transport/link/tx/queue/size", json.dumps(
        {"control": 1, "real_time": 1, "interactive_high": 1, "interactive_low": 1,
         "data_high": 1, "data": 2, "data_low": 1, "background": 1}))
    if spec.tls is not None:
        t = spec.tls
        c.insert_json5("transport/link/protocols", json.dumps(["tls"]))  # refuse plain tcp
        # one key pair for both directions: every UAV is both server and client
        c.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": t.ca,
            "listen_private_key": t.key, "listen_certificate": t.cert,
            "connect_private_key": t.key, "connect_certificate": t.cert,
            "enable_mtls": True, "verify_name_on_connect": True}))
        acl = acl_config(t.fleet, t.peers) if t.network == "mesh" else field_acl_config(t.fleet)
        c.insert_json5("access_control", json.dumps(acl))
    if spec.zenoh:
        apply_settings(c, json.loads(spec.zenoh))
    return c


def apply_settings(c: Any, doc: dict[str, Any]) -> None:
    """Insert zenoh settings into the Config `c` key by key (ValueError: a bad key or value).

    Every leaf goes in with `insert_json5`, so the builder's other keys stay. Where zenoh takes
    only a whole object (free-form `metadata`, mode-dependent values, `connect/retry`), the
    object is inserted whole, merged over the value the config holds.
    """
    try:
        _apply(c, doc, "")
    except _UnknownKey as e:
        raise ValueError(f"unknown zenoh key {e.path}") from None


class _UnknownKey(Exception):
    """zenoh knows no key at this path (the parent may take the object whole)."""

    def __init__(self, path: str) -> None:
        super().__init__(path)
        self.path = path


def _apply(c: Any, doc: dict[str, Any], path: str) -> None:
    for k in sorted(doc):
        sub, v = f"{path}/{k}" if path else k, doc[k]
        if isinstance(v, dict) and v:
            try:
                _apply(c, v, sub)
            except _UnknownKey:
                try:
                    current = json.loads(c.get_json(sub))
                except zenoh.ZError:
                    raise _UnknownKey(sub) from None
                _insert(c, sub, _merged(current, v), shown=None)
        else:
            _insert(c, sub, v, shown=json.dumps(v))


def _insert(c: Any, path: str, value: Any, shown: str | None) -> None:
    try:
        c.insert_json5(path, json.dumps(value))
    except zenoh.ZError as e:
        if "unknown key" in str(e):
            raise _UnknownKey(path) from None
        what = f"{path} = {shown}" if shown is not None else path
        raise ValueError(f"bad zenoh setting {what}: {_reason(e)}") from None


def _merged(current: Any, v: Any) -> Any:
    if isinstance(current, dict) and isinstance(v, dict):
        return {**current, **{k: _merged(current.get(k), x) for k, x in v.items()}}
    return v


def _reason(e: Exception) -> str:
    # zenoh's message wraps the parser's in Rust debug syntax and ends with a source location
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    m = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    return m.group(1) if m else re.sub(r" at /\S+:\d+\.?$", "", text)


def in_order(fn: Callable[[Any], None]) -> Any:
    """A zenoh handler running `fn` on the receiving thread (it must only enqueue): items of
    one link reach `fn` in their order, where a plain callable gets a thread per handler
    and two handlers' items can swap (a voucher behind the forward it vouches for)."""
    return zenoh.handlers.Callback(fn, indirect=False)


def put_blocking(session: Any, key: str, payload: bytes) -> None:
    """A put that waits for room in a full TX queue rather than drop (acks, vouchers)."""
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def payload_bytes(z: Any) -> bytes:
    """The bytes of a zenoh payload (b"" when absent)."""
    return bytes(z.to_bytes()) if z is not None else b""


class ZenohTransport:
    """A Transport on one open zenoh session (or two: `field` routes field/data keys apart)."""

    def __init__(self, session: Any, deliver: Deliver, field: Any | None = None,
                 field_prefixes: Sequence[str] = ()) -> None:
        self.session, self.deliver = session, deliver
        self.field, self.field_prefixes = field, tuple(field_prefixes)
        self._entities: list[Any] = []
        self._token: Any | None = None
        self._lock = threading.Lock()

    def _for(self, key: str) -> Any:
        if self.field is not None and key.startswith(self.field_prefixes):
            return self.field
        return self.session

    # callbacks: only enqueue (docs/zenoh-notes.md 5); never call zenoh here
    def _on_sample(self, sample: Any) -> None:
        self.deliver(SampleIn(str(sample.key_expr), payload_bytes(sample.payload)))

    def _on_token(self, sample: Any) -> None:
        self.deliver(TokenIn(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_query(self, query: Any) -> None:
        body = payload_bytes(query.payload) if query.payload is not None else None
        self.deliver(QueryIn(str(query.key_expr), body, str(query.parameters), query))

    # indirect=False: the callback runs on the zenoh thread that received the item (it only
    # enqueues), instead of one extra Python thread per subscriber and a second hand-off
    # (docs/zenoh-notes.md 5: lower latency at fleet rates, fewer wake-ups when idle)
    def subscribe(self, keyexpr: str) -> None:
        self._entities.append(self._for(keyexpr).declare_subscriber(
            keyexpr, zenoh.handlers.Callback(self._on_sample, indirect=False)))

    def subscribe_tokens(self, keyexpr: str) -> None:
        self._entities.append(self.session.liveliness().declare_subscriber(
            keyexpr, zenoh.handlers.Callback(self._on_token, indirect=False), history=True))

    def declare_queryable(self, keyexpr: str) -> None:
        self._entities.append(self._for(keyexpr).declare_queryable(
            keyexpr, zenoh.handlers.Callback(self._on_query, indirect=False)))

    def declare_token(self, key: str) -> None:
        self._token = self.session.liveliness().declare_token(key)

    def undeclare_token(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def put(self, key: str, payload: bytes, *, block: bool = False, urgent: bool = False) -> None:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if urgent:  # its own priority queue, sent at once (no batching behind bulk traffic)
            self._for(key).put(key, payload, congestion_control=cc,
                               priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        else:
            self._for(key).put(key, payload, congestion_control=cc)

    def query(self, selector: str, payload: bytes | None, tag: int, timeout_s: float) -> None:
        deliver = self.deliver

        def on_reply(reply: Any) -> None:
            ok = reply.ok
            if ok is not None:
                deliver(ReplyIn(tag, str(ok.key_expr), payload_bytes(ok.payload)))

        def on_done() -> None:
            deliver(ReplyIn(tag, selector, None, done=True))

        self._for(selector).get(
            selector, zenoh.handlers.Callback(on_reply, on_done), payload=payload,
            timeout=timeout_s, target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE)

    def reply(self, handle: object, key: str, payload: bytes | None) -> None:
        q: Any = handle
        try:
            if payload is not None:
                q.reply(key, payload)
        finally:
            q.drop()

    def close(self) -> None:
        # undeclare first: closing with live entities is where hangs were reported
        # (docs/zenoh-notes.md 4, zenoh-python#624); close() itself is bounded by the
        # runtime's deadline
        self.undeclare_token()
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare failed: %s", exc)
        self._entities.clear()
        for s in (self.field, self.session):
            if s is not None:
                s.close()


class SessionError(RuntimeError):
    """zenoh refused to open the session (an endpoint in use or malformed)."""


def open_session(spec: SessionSpec, zid: str | None = None) -> Any:
    """Open a zenoh session for `spec` (zenoh logs only at error level); SessionError if not."""
    zenoh.init_log_from_env_or("error")
    try:
        return zenoh.open(make_config(spec, zid))
    except zenoh.ZError as e:
        raise SessionError(str(e).splitlines()[0] if str(e) else "zenoh.open failed") from None


def open_config(c: Any) -> Any:
    """Open a session on a config `make_config` built and the caller amended (the harness's
    attackers); zenoh.ZError (ZError here) when zenoh refuses, e.g. no link for a client."""
    zenoh.init_log_from_env_or("error")
    return zenoh.open(c)


class Closeable(Protocol):
    """A zenoh session, or a Transport that closes its sessions."""

    def close(self) -> None: ...


def close_within(things: Iterable[Closeable], deadline_s: float = 2.0) -> bool:
    """Close `things` in order in a daemon thread; give up after `deadline_s` (True: all closed).

    A session just cut off from its peers can block 10-18 s in close() and then raise
    ZError('close operation timed out!') (field notes 1.7, zenoh#2675): the caller exits anyway.
    """
    items = list(things)

    def run() -> None:
        for item in items:
            try:
                item.close()
            except ZError as e:
                log.warning("close failed: %s", e)

    t = threading.Thread(target=run, name="close", daemon=True)
    t.start()
    t.join(deadline_s)
    return not t.is_alive()
