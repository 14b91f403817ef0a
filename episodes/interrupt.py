"""SIGINT and SIGTERM during a batch: stop launching trials and hand back what finished.

`interruptible()` turns either signal into `Interrupted` (a BaseException, so no per-trial `except
Exception` swallows it); the batch attaches the finished results and re-raises, the CLI writes them and
exits 128 + the signal number (130, 143), as a shell reports a process the signal killed.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
        self.results: list[Any] = []  # the finished trials, in trial order (the batch fills it)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name


def _raise(signum: int, frame: Any) -> None:
    for s in SIGNALS:  # a second Ctrl-C must not interrupt the flush of the first
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


@contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT / SIGTERM raise `Interrupted` inside the block (main thread only); the old handlers come back
    after it."""
    if threading.current_thread() is not threading.main_thread():  # Python delivers signals there only
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def worker_signals() -> None:
    """Pool workers leave the signals to the parent: a terminal's Ctrl-C reaches the whole process group,
    and the parent stops the workers itself (a forked worker would otherwise inherit `_raise`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
