"""The fleet's zenoh key expressions (DESIGN.md 4): the one place that formats them."""

from __future__ import annotations

from dataclasses import dataclass

from shared_state.canonical import brief
from shared_state.plan import ID_RE

ROOT = "uavfleet"
# Key kinds under uavfleet/<fleet>/, each followed by one id chunk (ops by a sub-path).
# `ack` and `vouch` exist only on the field network under TLS (docs/PROTOCOL.md 10.1);
# `crl/<CRL_ID>` carries the fleet CA's revocation list and `cert/<id>` serves a member's
# certificate under TLS (docs/PROTOCOL.md 10.1).
KINDS = ("alive", "status", "gossip", "plan", "state", "ops", "field", "data", "sim", "ack",
         "vouch", "crl", "cert")
CRL_ID = "current"
UAV_KINDS = ("alive", "status", "gossip", "plan", "state", "sim")  # the id is a UAV's


@dataclass(frozen=True, slots=True)
class Keys:
    """Key expressions of one fleet: `uavfleet/<fleet>/<kind>/<id>`."""

    fleet: str

    def __post_init__(self) -> None:
        if not isinstance(self.fleet, str) or not ID_RE.match(self.fleet):
            raise ValueError(f"Expected a fleet name matching {ID_RE.pattern}, got {brief(self.fleet)}")

    @property
    def prefix(self) -> str:
        """`uavfleet/<fleet>/`: everything of the fleet is under it."""
        return f"{ROOT}/{self.fleet}/"

    @property
    def everything(self) -> str:
        """`uavfleet/<fleet>/**`."""
        return self.prefix + "**"

    def of(self, kind: str, ident: str) -> str:
        """The key of `ident` under `kind`, e.g. of("status", "uav-3")."""
        if kind not in KINDS:
            raise ValueError(f"Expected a key kind in {KINDS}, got {brief(kind)}")
        return f"{self.prefix}{kind}/{ident}"

    def any(self, kind: str) -> str:
        """Every key of `kind` (`*` one chunk; `**` for ops, which may nest)."""
        return self.of(kind, "**" if kind == "ops" else "*")

    def split(self, key: str) -> tuple[str, str]:
        """(kind, id) of a key of this fleet; ("", "") for any other key."""
        if not key.startswith(self.prefix):
            return "", ""
        kind, _, ident = key[len(self.prefix):].partition("/")
        return (kind, ident) if kind in KINDS else ("", "")
