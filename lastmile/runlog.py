"""Run logs of a training run: CSV rows (one header per file, refused if a resumed run's columns
differ) and TensorBoard scalars."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from insertkit.errors import InsertkitError


class RunLogError(InsertkitError, ValueError):
    """A log file of a run folder does not match this run."""


def truncate(path: Path) -> None:
    if path.exists():
        path.unlink()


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


def tensorboard_writer(logdir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency; a broken install only loses the TB logs
        return None
    return SummaryWriter(str(logdir / "tb"))


def log_scalars(writer, step: int, row: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
    if writer is None:
        return
    for k in ("tier3", "ret", "steps"):
        if k in row:
            writer.add_scalar(f"episode/{k}", float(row[k]), step)
    if "insertion" in row:
        writer.add_scalar("episode/seated", float(row["insertion"] == "correct"), step)
    for k, v in metrics.items():
        writer.add_scalar(f"learner/{k}", v, step)


__all__ = ["RunLogError", "append_csv", "log_scalars", "tensorboard_writer", "truncate"]
