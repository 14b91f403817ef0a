"""`insertkit datasets`: list the packaged validation sets and trial configs, which other verbs take by name."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from insertkit.resources import Resource, package_root, packaged
from insertkit.tools.console import cli_console, table_console

app = typer.Typer(
    help="List the packaged data (validation sets, trial configs) that other verbs take by name.",
    invoke_without_command=True,
)
console = cli_console()

# kind -> the option that takes it by name (what the listing tells a user to type)
USE = {
    "validation-set": "insertkit track diagnose --set {name}",
    "trial-config": "insertkit episode --config {name}",
}


@dataclass(frozen=True)
class Entry:
    """One listed item: the index's fields, what loading it found, and how to use it."""

    name: str
    kind: str
    description: str
    path: str
    contents: str
    use: str


def contents(res: Resource) -> str:
    """What the item holds, read with the same loaders the verbs use (so the listing proves it loads)."""
    if res.kind == "validation-set":
        from insertkit.tracker.validation import load_set

        vs = load_set(res.path)
        return f"{vs.n} configurations (seed {vs.seed}, plug {vs.plug}), {vs.frames} frames each"
    from insertkit.board.config import load_trials

    trials = load_trials(res.path).trials
    plugs = [t.task.plug_type for t in trials]
    return f"{len(trials)} trials ({', '.join(f'{plugs.count(p)} {p}' for p in sorted(set(plugs)))})"


def entries() -> list[Entry]:
    return [
        Entry(r.name, r.kind, r.description, str(r.path), contents(r), USE[r.kind].format(name=r.name))
        for r in packaged()
    ]


@app.callback()
def datasets(
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write the listing (name, kind, description, path).")
    ] = None,
) -> None:
    """List the packaged data: name, kind, a one-line description, what it holds and the path it resolves to."""
    from insertkit.atomic import atomic_write_json

    items = entries()
    # Piped output (a log file) gets a width that fits the table instead of rich's 80 columns.
    out = table_console(console)
    table = Table(title=f"packaged data ({package_root()})")
    for col in ("name", "kind", "description", "contents"):
        table.add_column(col)
    for e in items:
        table.add_row(e.name, e.kind, e.description, e.contents)
    out.print(table)
    for e in items:
        out.print(f"  {e.name}: {e.use}  ->  {e.path}", soft_wrap=True)
    out.print("A path works wherever a name does; an existing path wins over a packaged name.")
    if json_path is not None:
        atomic_write_json(json_path, {"root": str(package_root()), "resources": [asdict(e) for e in items]})
        console.print(f"wrote {json_path}")
