"""`uav-ctl`, the operator's command line: `core` (pure: tables, checks, commands), `link` (the
zenoh client sessions), `cli` (flags and the commands). See agent/README.md, uav-ctl."""

from __future__ import annotations

from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `uav-ctl` console script (zenoh is imported only when it runs)."""
    from agent.ctl.cli import main as run

    return run(argv)
