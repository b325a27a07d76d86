"""zenoh settings passed through to a fleet session: read, normalised and checked.

`uav-agent --zenoh-config FILE`, the agent TOML's `[zenoh]` table and `uav-router
--zenoh-config FILE` give zenoh settings the fleet's own config builder
(`agent.zenoh_transport.make_config`) does not decide. The keys the fleet's safety depends on
are refused, each with the flag that sets it instead (docs/DEPLOY.md, "zenoh settings"):
a mis-set lease or an open multicast scout would not fail loudly, it would make one UAV's
failure detection differ from the others' or let it link to strangers. The tuning keys the
builder sets (buffers, batch sizes, re-dial periods) may be overridden; the caller logs each.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# key path -> what sets it instead. A user's key is refused when it is one of these, lies
# under one, or is an object holding one (DESIGN.md 8, docs/zenoh-notes.md 10).
PROTECTED: dict[str, str] = {
    "mode": "the agent is a zenoh peer and uav-router a router",
    "id": "--index (ids ordered like the fleet index: one link per pair)",
    "listen/endpoints": "--listen",
    "connect/endpoints": "--connect",
    "scouting/multicast/enabled": "--multicast (off by default)",
    "scouting/multicast/autoconnect": "the fleet's link rules",
    "scouting/multicast/autoconnect_strategy": "the fleet's link rules (greater-zid)",
    "scouting/gossip/enabled": "the fleet's link rules",
    "scouting/gossip/autoconnect": "--site",
    "scouting/gossip/autoconnect_strategy": "the fleet's link rules (greater-zid)",
    "transport/link/tx/lease": "--lease-ms ([agent] lease_ms)",
    "transport/link/tx/keep_alive": "[agent] keep_alive (uav-router: --keep-alive)",
    "transport/link/protocols": "the --tls-* flags ([tls])",
    "transport/link/tls": "the --tls-* flags ([tls])",
    "access_control": "the ACL generated from --tls-peers",
}
# Keys the builder sets for the fleet's traffic that a deployment may tune (the user wins,
# logged): shared memory, batch and buffer sizes, the TX queues, the re-dial periods.
TUNED = ("connect/retry", "transport/shared_memory/enabled", "transport/link/tx/batch_size",
         "transport/link/rx/buffer_size", "transport/link/tx/queue/size")
MAX_DEPTH = 16  # a zenoh config is at most ~8 levels deep


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """Checked zenoh settings: a nested document and the builder's keys it overrides."""

    doc: Mapping[str, Any]
    tuned: tuple[str, ...]  # the leaf paths under TUNED the document sets

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): what travels in a SessionSpec."""
        return json.dumps(self.doc, sort_keys=True, separators=(",", ":"))

    def merged(self, other: ZenohSettings) -> ZenohSettings:
        """These settings with `other`'s on top (a later source wins key by key)."""
        doc = _merge(dict(self.doc), other.doc)
        return ZenohSettings(doc, tuple(sorted(set(self.tuned) | set(other.tuned))))


EMPTY = ZenohSettings({}, ())


def settings(doc: Any, source: str) -> ZenohSettings:
    """Check a zenoh settings document (keys may be paths "a/b/c"); ValueError naming `source`."""
    if not isinstance(doc, dict):
        raise ValueError(f"Expected a table of zenoh settings in {source}, got {type(doc).__name__}")
    nested = _nest(doc, source, 0)
    found = leaves(nested)
    for path, v in found:
        _check_value(v, path, source)
    for path, _ in found:
        for key, instead in PROTECTED.items():
            if path == key or path.startswith(key + "/") or key.startswith(path + "/"):
                what = "is the fleet's" if path == key else f"touches the fleet's {key}"
                raise ValueError(f"zenoh key {path} in {source} {what}: set by {instead}")
    tuned = sorted(p for p, _ in found
                   if any(p == t or p.startswith(t + "/") or t.startswith(p + "/") for t in TUNED))
    return ZenohSettings(nested, tuple(tuned))


def leaves(doc: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """(path, value) of every leaf, sorted: a non-empty object is descended, anything else is a leaf."""
    out: list[tuple[str, Any]] = []
    for k in sorted(doc):
        path = f"{prefix}/{k}" if prefix else k
        v = doc[k]
        if isinstance(v, dict) and v:
            out += leaves(v, path)
        else:
            out.append((path, v))
    return out


_KEY_RE = re.compile(r"^[A-Za-z0-9_-]+$")


def _check_value(v: Any, path: str, source: str) -> None:
    """A JSON value (a TOML date or a NaN is not one): ValueError naming the key."""
    if isinstance(v, list):
        for item in v:
            _check_value(item, path, source)
    elif isinstance(v, dict):
        for k, item in v.items():
            _check_value(item, f"{path}/{k}", source)
    elif isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"Expected a finite number for zenoh key {path} in {source}, got {v}")
    elif not (v is None or isinstance(v, str | int | float | bool)):
        raise ValueError(f"Expected a JSON value for zenoh key {path} in {source}, "
                         f"got {type(v).__name__}")


def _nest(doc: Mapping[str, Any], source: str, depth: int) -> dict[str, Any]:
    if depth > MAX_DEPTH:
        raise ValueError(f"Expected zenoh settings at most {MAX_DEPTH} levels deep in {source}")
    out: dict[str, Any] = {}
    for raw in sorted(doc):
        parts = str(raw).split("/")
        if not all(_KEY_RE.match(p) for p in parts):
            raise ValueError(f"Expected zenoh keys like transport/link/tx/batch_size in {source}, "
                             f"got {raw!r}")
        v = doc[raw]
        value = _nest(v, source, depth + 1) if isinstance(v, dict) else v
        for p in reversed(parts[1:]):
            value = {p: value}
        _merge(out, {parts[0]: value})
    return out


def _merge(into: dict[str, Any], other: Mapping[str, Any]) -> dict[str, Any]:
    """`other` deep-merged into `into` (objects key by key; anything else replaced)."""
    for k, v in other.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            into[k] = _merge(dict(into[k]), v)
        else:
            into[k] = v
    return into


# ---- JSON5, the subset zenoh's own config files use ----------------------------------------

_IDENT_RE = re.compile(r"[A-Za-z_$][A-Za-z0-9_$]*")
_NUMBER_RE = re.compile(r"[+-]?(0[xX][0-9a-fA-F]+|(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)")
_ESCAPES = {"n": "\n", "t": "\t", "r": "\r", "b": "\b", "f": "\f", "0": "\0", "/": "/",
            "\\": "\\", "'": "'", '"': '"', "\n": ""}


def parse_json5(text: str, source: str) -> Any:
    """The value of a JSON5 document (comments, unquoted keys, single quotes, trailing commas,
    hex numbers; JSON is JSON5); ValueError with the line of the first error."""
    out: list[str] = []
    i, n = 0, len(text)

    def fail(what: str, at: int) -> ValueError:
        line = text.count("\n", 0, at) + 1
        return ValueError(f"Expected JSON5 in {source}: {what} at line {line}")

    while i < n:
        c = text[i]
        if c in " \t\r\n\ufeff":
            i += 1
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            if j < 0:
                raise fail("an unclosed comment", i)
            i = j + 2
        elif c in "\"'":
            s, i = _string(text, i, fail)
            out.append(json.dumps(s))
        elif c in "{}[]:,":
            if c in "}]" and out and out[-1] == ",":
                out.pop()  # a trailing comma
            out.append(c)
            i += 1
        elif (m := _NUMBER_RE.match(text, i)) is not None and (c.isdigit() or c in "+-."):
            tok = m.group(0)
            sign = "-" if tok.startswith("-") else ""
            body = tok.lstrip("+-")
            if body[:2].lower() == "0x":
                out.append(sign + str(int(body, 16)))
            else:
                body = ("0" + body) if body.startswith(".") else body
                body = (body + "0") if body.endswith(".") else body
                out.append(sign + body)
            i = m.end()
        elif (m := _IDENT_RE.match(text, i)) is not None:
            word = m.group(0)
            if word in ("true", "false", "null"):
                out.append(word)
            elif word in ("Infinity", "NaN"):
                raise fail(f"{word} (not a zenoh setting)", i)
            else:
                out.append(json.dumps(word))  # an unquoted key
            i = m.end()
        else:
            raise fail(f"unexpected {c!r}", i)
    try:
        return json.loads(" ".join(out))
    except json.JSONDecodeError as e:
        raise ValueError(f"Expected JSON5 in {source}: {e.msg}") from None


def _string(text: str, i: int, fail: Callable[[str, int], ValueError]) -> tuple[str, int]:
    quote, j = text[i], i + 1
    chars: list[str] = []
    while j < len(text):
        c = text[j]
        if c == quote:
            return "".join(chars), j + 1
        if c == "\n":
            break
        if c == "\\" and j + 1 < len(text):
            e = text[j + 1]
            if e == "u" and re.fullmatch(r"[0-9a-fA-F]{4}", text[j + 2:j + 6]):
                chars.append(chr(int(text[j + 2:j + 6], 16)))
                j += 6
                continue
            if e not in _ESCAPES:
                raise fail(f"an unknown escape \\{e}", j)
            chars.append(_ESCAPES[e])
            j += 2
            continue
        chars.append(c)
        j += 1
    raise fail("an unterminated string", i)


def load(path: Path) -> ZenohSettings:
    """The checked settings of a JSON5 (or JSON) file (ValueError: unreadable, bad, protected)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read --zenoh-config {path}: {getattr(e, 'strerror', None) or e}"
                         ) from None
    return settings(parse_json5(text, str(path)), str(path))
