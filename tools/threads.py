"""The `--threads` option: how many torch threads a command's networks use, set in one place."""

from __future__ import annotations

import os
import sys

from insertkit.errors import UsageError


def default_threads() -> int:
    """The CPUs this process may use (its affinity, not the machine's count), at most 4: beyond that a
    batch-of-six 96 px forward gains little."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # macOS and Windows have no affinity call
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def set_torch_threads(n: int) -> None:
    """The one place the process's torch thread count is set. Before torch is imported it goes through
    OMP_NUM_THREADS (torch reads it at import, and so do spawned batch workers), so a verb that never
    runs a network does not pay torch's import."""
    if n < 1:
        raise UsageError(f"--threads {n}: use 1 or more")
    os.environ["OMP_NUM_THREADS"] = str(n)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def share_threads(workers: int) -> None:
    """With worker processes, each gets its share of the threads (at least one), so they do not
    oversubscribe the cores."""
    if workers > 1:
        set_torch_threads(max(1, int(os.environ.get("OMP_NUM_THREADS", "1")) // workers))


__all__ = ["default_threads", "set_torch_threads", "share_threads"]
