"""Process tuning of a long-running agent: -OO, BLAS threads, malloc arenas, trim and the GC.

Each measure was taken for the idle budget of an agent (<= 2 % of a core, <= 80 MB): a fleet
of 16-32 Python processes shares two cores, so every resident page and wake-up counts.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Callable

M_ARENA_MAX = -8  # glibc mallopt parameter (malloc.h)


def reexec_optimized() -> None:
    """Become `python -OO <the same command line>` (same pid), unless already or opted out.

    Measured 5 MB less resident memory per running agent (numpy's and scipy's docstrings
    and what they pin), and nothing here reads a docstring; the asserts -OO drops are type
    narrowing only. The second interpreter start costs ~50 ms once the -OO bytecode is
    cached (under PYTHONDONTWRITEBYTECODE compile it once: agent/README.md).
    UAV_AGENT_OPTIMIZE=0 keeps the interpreter as launched (for debugging with asserts).
    """
    if sys.flags.optimize >= 2 or os.environ.get("UAV_AGENT_OPTIMIZE", "1") == "0":
        return
    orig = list(getattr(sys, "orig_argv", ()))
    if not orig or not os.path.isabs(sys.executable):
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-OO", *orig[1:]])


def before_numpy() -> None:
    """Settings that must precede the first numpy import (the sensors reader loads it)."""
    # the planner's arrays are tiny, so BLAS worker threads (numpy's and scipy's each) only
    # cost memory and wake-ups
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _libc() -> ctypes.CDLL | None:
    """glibc, for its malloc tuning (None elsewhere: the agent runs without the tuning)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        libc.mallopt, libc.malloc_trim  # noqa: B018 - both exist in glibc only
    except (OSError, AttributeError):
        return None
    return libc


def limit_arenas() -> Callable[[], object] | None:
    """Two malloc arenas instead of up to 8 per core; returns malloc_trim (None without glibc).

    zenoh's ~20 threads would each get a glibc arena, each keeping its own freed pages
    resident; two serve an agent's few allocations. The trim hands freed heap back to the
    OS, which the runtime does a while after each adopted plan (the planner's temporaries).
    """
    libc = _libc()
    if libc is None:
        return None
    libc.mallopt(M_ARENA_MAX, 2)
    return lambda: libc.malloc_trim(0)


def freeze_heap() -> None:
    """Keep the cyclic GC from rescanning the imports and the initial state of an idle agent."""
    gc.collect()
    gc.freeze()
