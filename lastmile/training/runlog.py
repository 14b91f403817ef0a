"""Run logs of a training run: CSV rows (one header per file, refused if a resumed run's columns
differ) and TensorBoard scalars."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from insertkit.atomic import atomic_write
from insertkit.errors import InsertkitError

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter


class RunLogError(InsertkitError, ValueError):
    """A log file of a run folder does not match this run."""


def truncate(path: Path) -> None:
    if path.exists():
        path.unlink()


def truncate_rows(path: Path, keep: Callable[[Mapping[str, str]], bool]) -> int:
    """Rewrite the CSV `path` with the leading rows `keep` accepts (up to the first it refuses, and a
    torn last line dropped): a resumed run's log ends where its checkpoint does. Returns rows kept."""
    if not path.exists():
        return 0
    text = path.read_text()
    if text and not text.endswith("\n"):  # a kill mid-row: every row append_csv writes ends its line
        text = text[: text.rfind("\n") + 1]
    with io.StringIO(text, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        rows = []
        for row in reader:
            if None in row or any(v is None for v in row.values()) or not keep(row):  # short: torn too
                break
            rows.append(row)
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=header, lineterminator="\r\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, lambda f: f.write(out.getvalue().encode()))
    return len(rows)


def append_csv(path: Path, row: Mapping[str, Any]) -> None:
    new = not path.exists()
    if not new:
        with path.open() as f:
            header = next(csv.reader(f))
        if header != list(row):
            raise RunLogError(f"{path}: its columns differ from this run's; use a fresh --logdir")
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


def tensorboard_writer(logdir: Path, purge_step: int | None = None) -> SummaryWriter | None:
    """TensorBoard's writer; `purge_step`: a resumed run drops the events it logged at or after that step."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency; a broken install only loses the TB logs
        return None
    return SummaryWriter(str(logdir / "tb"), purge_step=purge_step)


def log_scalars(
    writer: SummaryWriter | None, step: int, row: Mapping[str, Any], metrics: Mapping[str, float]
) -> None:
    if writer is None:
        return
    for k in ("tier3", "ret", "steps"):
        if k in row:
            writer.add_scalar(f"episode/{k}", float(row[k]), step)
    if "insertion" in row:
        writer.add_scalar("episode/seated", float(row["insertion"] == "correct"), step)
    for k, v in metrics.items():
        writer.add_scalar(f"learner/{k}", v, step)


__all__ = ["RunLogError", "append_csv", "log_scalars", "tensorboard_writer", "truncate", "truncate_rows"]
