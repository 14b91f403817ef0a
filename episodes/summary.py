"""Batch summaries of episode records, split by plug type, as a dict and as a rich table."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rich import box
from rich.table import Table

from insertkit.episodes.record import EpisodeRecord


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, dict[str, Any]]:
    groups: dict[str, list[EpisodeRecord]] = {"all": list(records)}
    for r in records:
        groups.setdefault(r.plug_type, []).append(r)
    return {name: _summary(rs) for name, rs in groups.items()}


def _summary(rs: Sequence[EpisodeRecord]) -> dict[str, Any]:
    scored = [r for r in rs if r.score]
    kinds = [r.score["tier3_kind"] for r in scored]

    def mean(key: str) -> float:
        return float(np.mean([r.score[key] for r in scored])) if scored else 0.0

    return {
        "trials": len(rs),
        "aborted": sum(r.status != "ok" for r in rs),
        "full": kinds.count("full"),
        "partial": kinds.count("partial"),
        "wrong_port": sum(bool(r.insertion_event) and not r.insertion_correct for r in rs),
        "offlimit": sum(bool(r.offlimit_contacts) for r in rs),
        "force_penalties": sum(r.score["force_penalty"] < 0 for r in scored),
        "mean_tier3": mean("tier3"),
        "mean_tier2": mean("tier2"),
        "mean_total": mean("total"),
        "mean_duration_s": float(np.mean([r.duration_s for r in rs])) if rs else 0.0,
        "mean_wall_s": float(np.mean([r.wall_time_s for r in rs])) if rs else 0.0,
    }


COLUMNS = {  # summary key -> short header, so the table fits an 80-column terminal
    "trials": "n",
    "full": "full",
    "partial": "partial",
    "wrong_port": "wrong",
    "offlimit": "offlim",
    "force_penalties": "force",
    "aborted": "void",
    "mean_tier3": "tier3",
    "mean_total": "total",
    "mean_duration_s": "dur s",
}


def summary_table(summary: dict[str, dict[str, Any]], title: str = "insertion episodes") -> Table:
    """Counts per plug type (n, full, partial, wrong port, off-limit, force penalty, void) and means."""
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
    table.add_column("plug", min_width=4, no_wrap=True)
    for header in COLUMNS.values():
        table.add_column(header, justify="right", min_width=len(header), no_wrap=True)
    for name, s in summary.items():
        table.add_row(name, *(f"{s[k]:.1f}" if isinstance(s[k], float) else str(s[k]) for k in COLUMNS))
    return table
