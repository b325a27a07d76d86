"""`uav-ctl`, the operator's command line: `core` (pure: tables, checks, commands), `link` (the
zenoh client sessions), `cli` (flags and the commands). See agent/README.md, uav-ctl."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn


def main(argv: Sequence[str] | None = None) -> int:
    """Run one `uav-ctl` command in this process and return its exit code (zenoh is imported
    only when it runs)."""
    from agent.ctl.cli import main as run

    return run(argv)


def console() -> NoReturn:
    """Entry point of the `uav-ctl` console script and of `python -m agent.ctl`: the command,
    then the process ends at once. Its sessions are closed within a deadline already; an
    interpreter exit would then wait for zenoh's callback threads and runtime, which once held
    a Ctrl-C'd `watch` for over 10 s (tests/agent/test_ctl.py)."""
    code = main()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe (`uav-ctl ... | head`)
            stream.flush()
    os._exit(code)
