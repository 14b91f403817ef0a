"""The verbs' consoles, made in one place.

Messages never wrap: piped to a file or a CI log, a line keeps a long path and its figure together (a
wrapped "validation accuracy" cannot be found by grep). Tables off a terminal get a fixed 110 columns
instead of rich's 80, which squeezes the score table's columns into two-line cells.
"""

from __future__ import annotations

from rich.console import Console

TABLE_WIDTH = 110  # columns of a table printed off a terminal


def cli_console() -> Console:
    """A verb module's console: stdout, messages not wrapped."""
    return Console(soft_wrap=True)


def table_console(console: Console) -> Console:
    """Where a table goes: `console` on a terminal, a `TABLE_WIDTH`-column console off one."""
    return console if console.is_terminal else Console(width=TABLE_WIDTH)
