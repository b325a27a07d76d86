"""docs/PROTOCOL.md agrees with the code, and digests agree across processes."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from shared_state.canonical import canonical_bytes
from shared_state.links import MAX_READINGS, DataAck
from shared_state.model import MAX_SENSORS, MAX_UAVS, FleetState
from shared_state.sync import state_digest
from shared_state.wire import KINDS, VERSIONS, decode, encode
from tests.conftest import REPO
from tests.shared_state.test_wire import golden_messages

PROTOCOL = REPO / "docs" / "PROTOCOL.md"
UNITS = {"KiB": 1024, "MiB": 1024 * 1024}


def test_documented_size_caps_are_the_codes() -> None:
    text = PROTOCOL.read_text()
    caps = {k: int(n) * UNITS[u]
            for k, n, u in re.findall(r"`([a-z_]+)` \| (\d+) (KiB|MiB) \|", text)}
    assert caps == {k: t.MAX_BYTES for k, t in KINDS.items()}


def test_documented_kinds_fields_and_limits_are_the_codes() -> None:
    text = PROTOCOL.read_text()
    for kind, cls in KINDS.items():
        assert f"`{kind}`" in text, f"kind {kind} undocumented"
        for f in cls.FIELDS:
            assert re.search(rf"\b{f}\b", text), f"field {kind}.{f} undocumented"
    for kind, v in VERSIONS.items():
        assert f"| `{kind}` | {v} |" in text, f"version of {kind} undocumented"
    for limit in (MAX_SENSORS, MAX_UAVS, MAX_READINGS):
        assert f"{limit:,}".replace(",", " ") in text


def test_the_worked_examples_in_the_document_are_right() -> None:
    text = PROTOCOL.read_text()
    block = text.split("30 bytes:\n\n```\n", 1)[1].split("```", 1)[0]
    hex_bytes = "".join(line.split("  ")[0].replace(" ", "") for line in block.splitlines())
    assert bytes.fromhex(hex_bytes) == encode(DataAck("s", 3))
    assert len(encode(DataAck("s", 3))) == 30
    assert canonical_bytes(FleetState().to_map()).hex(" ") in text
    assert state_digest(FleetState()) in text


def test_decode_takes_a_kind_string_too() -> None:
    m = golden_messages()["beacon"]
    assert decode(encode(m), "beacon") == m


CHILD = """
import sys
sys.path.insert(0, {repo!r})
from tests.shared_state.test_wire import golden_messages
from shared_state.wire import encode
from shared_state.sync import state_digest
g = golden_messages()
print(state_digest(g["state"].state), g["plan"].plan.digest,
      *(encode(m).hex() for _, m in sorted(g.items())))
"""


def test_two_processes_with_different_hash_seeds_agree_byte_for_byte() -> None:
    outs = []
    for seed in ("0", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        p = subprocess.run([sys.executable, "-c", CHILD.format(repo=str(REPO))], env=env,
                           capture_output=True, text=True, timeout=60, check=True)
        outs.append(p.stdout)
    assert outs[0] == outs[1]
    g = golden_messages()
    assert outs[0].split()[2:] == [encode(m).hex() for _, m in sorted(g.items())]
