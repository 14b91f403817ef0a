"""A wall-clock watchdog per trial (`--trial-timeout SECONDS`): a trial that has not finished after that
many seconds of wall time is ended with the recorded reason "trial timeout" and the batch goes on.

`--time-cap` counts simulated time, which a blocked plugin (a sleep, a deadlock, a C call that never
returns) never advances, and a blocked Python call cannot be interrupted from another thread. So each
trial runs in a spawned worker process (spawned for the reason `runner.worker_pool` gives) that the parent
kills at the deadline and replaces with a fresh one. A worker that dies on its own (a segfault in a
native library, the OOM killer) ends its trial the same way, with its exit code as the reason.

The deadline starts when a ready worker takes the trial, so the worker's start-up (its imports) is not
counted against the first trial.
"""

from __future__ import annotations

import multiprocessing
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from insertkit.episodes.interrupt import worker_signals

READY = "ready"


@dataclass
class _Worker:
    proc: Any  # multiprocessing's spawned Process
    conn: Connection
    ready: bool = False
    index: int | None = None  # the trial it is running
    deadline: float = float("inf")  # time.monotonic() by which that trial must have finished
    gone: bool = False  # stopped (killed or died) and joined


def _serve(conn: Connection, run_one: Callable[[Any], Any]) -> None:
    """A worker's loop: say it is ready, then run each (index, job) it is sent until it is sent None."""
    worker_signals()
    conn.send(READY)
    while (msg := conn.recv()) is not None:
        index, job = msg
        conn.send((index, run_one(job)))


def _start(ctx: Any, run_one: Callable[[Any], Any]) -> _Worker:
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(child, run_one), daemon=True)
    proc.start()
    child.close()  # the parent keeps only its end, so a dead worker reads as EOF
    return _Worker(proc, parent)


def _stop(worker: _Worker) -> None:
    if worker.proc.is_alive():
        worker.proc.kill()
    worker.proc.join()
    worker.conn.close()
    worker.gone = True


def run_watched(
    jobs: Sequence[Any],
    todo: Sequence[int],
    workers: int,
    timeout_s: float,
    run_one: Callable[[Any], Any],
    finish: Callable[[int, Any], None],
    lost: Callable[[Any, str], Any],
) -> None:
    """Run `run_one(jobs[i])` for each i in `todo` in up to `workers` spawned processes, calling
    `finish(i, result)` in the parent as each finishes. A trial past `timeout_s` seconds of wall time, or
    whose worker died, gets `finish(i, lost(jobs[i], reason))` instead, and a fresh worker takes the next
    trial. `run_one` must be a module-level function (it is pickled by name). Whatever stops this (an
    `Interrupted`, an error) kills the workers before it propagates."""
    ctx = multiprocessing.get_context("spawn")
    queue = deque(todo)
    pool = [_start(ctx, run_one) for _ in range(min(workers, len(queue)))]
    try:
        while queue or any(w.index is not None for w in pool):
            for w in pool:
                if w.ready and w.index is None and queue:
                    w.index, w.deadline = queue.popleft(), time.monotonic() + timeout_s
                    w.conn.send((w.index, jobs[w.index]))
            first = min(w.deadline for w in pool)
            left = None if first == float("inf") else max(0.0, first - time.monotonic())
            ready = wait([w.conn for w in pool], timeout=left)
            steps = [_step(w, w.conn in ready, jobs, timeout_s, finish, lost) for w in pool]
            # A lost trial's worker is gone: a fresh one takes its place while trials are left.
            pool = [_start(ctx, run_one) if w.gone else w for w in steps if queue or not w.gone]
    finally:
        for w in pool:
            if not w.gone:
                _stop(w)


def _step(
    w: _Worker,
    readable: bool,
    jobs: Sequence[Any],
    timeout_s: float,
    finish: Callable[[int, Any], None],
    lost: Callable[[Any, str], Any],
) -> _Worker:
    """One worker after a wait: its message handled, or it stopped and its trial recorded as lost."""
    if readable:
        try:
            msg = w.conn.recv()
        except (EOFError, OSError):
            w.proc.join(timeout=5)
            reason = f"worker process died (exit code {w.proc.exitcode}) during the trial"
            return _lose(w, reason, jobs, finish, lost)
        if msg == READY:
            w.ready = True
        else:
            index, result = msg
            w.index, w.deadline = None, float("inf")
            finish(index, result)
        return w
    if w.index is not None and time.monotonic() >= w.deadline:
        reason = f"trial timeout: not finished after {timeout_s:g} s of wall time (--trial-timeout)"
        return _lose(w, reason, jobs, finish, lost)
    return w


def _lose(
    w: _Worker,
    reason: str,
    jobs: Sequence[Any],
    finish: Callable[[int, Any], None],
    lost: Callable[[Any, str], Any],
) -> _Worker:
    if w.index is None:  # died before it took a trial (at start-up): nothing to record, nothing to retry
        raise RuntimeError(f"a batch worker could not start: {reason}")
    _stop(w)
    index, w.index = w.index, None
    finish(index, lost(jobs[index], reason))
    return w
