"""Batch summaries of episode records, split by plug type, as a dict and as rich tables."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rich import box
from rich.table import Table

from insertkit.episodes.privileged import describe, ordered
from insertkit.episodes.record import EpisodeRecord

# The staged pipeline's stages in order; others sort after.
STAGE_ORDER = ("estimate", "look", "approach", "descend", "retrack", "lastmile")


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, dict[str, Any]]:
    groups: dict[str, list[EpisodeRecord]] = {"all": list(records)}
    for r in records:
        groups.setdefault(r.plug_type, []).append(r)
    return {name: _summary(rs) for name, rs in groups.items()}


def stage_durations(record: EpisodeRecord) -> dict[str, float]:
    """Seconds (sim time) spent in each marked stage: from its start to the next stage's start, the last
    one to the end of the episode."""
    starts = sorted(record.stage_times_s.items(), key=lambda kv: kv[1])
    out: dict[str, float] = {}
    for i, (name, t) in enumerate(starts):
        end = starts[i + 1][1] if i + 1 < len(starts) else record.duration_s
        out[name] = max(0.0, float(end - t))
    return out


def _summary(rs: Sequence[EpisodeRecord]) -> dict[str, Any]:
    scored: list[Any] = [r for r in rs if r.score]  # records with a score dict
    kinds = [r.score["tier3_kind"] for r in scored]

    def mean(key: str) -> float:
        return float(np.mean([r.score[key] for r in scored])) if scored else 0.0

    stages: dict[str, list[float]] = {}
    for r in rs:
        for name, d in stage_durations(r).items():
            stages.setdefault(name, []).append(d)
    order = {n: i for i, n in enumerate(STAGE_ORDER)}
    return {
        "trials": len(rs),
        "aborted": sum(r.status != "ok" for r in rs),
        "full": kinds.count("full"),
        "partial": kinds.count("partial"),
        "wrong_port": sum(bool(r.insertion_event) and not r.insertion_correct for r in rs),
        "offlimit": sum(bool(r.offlimit_contacts) for r in rs),
        "force_penalties": sum(r.score["force_penalty"] < 0 for r in scored),
        "contact_penalties": sum(r.score["contact_penalty"] < 0 for r in scored),
        "mean_tier3": mean("tier3"),
        "mean_tier2": mean("tier2"),
        "mean_total": mean("total"),
        "mean_force_penalty": mean("force_penalty"),
        "mean_contact_penalty": mean("contact_penalty"),
        "mean_duration_s": float(np.mean([r.duration_s for r in rs])) if rs else 0.0,
        "mean_wall_s": float(np.mean([r.wall_time_s for r in rs])) if rs else 0.0,
        # The ground truth any of these trials read ([]: deployable inputs only).
        "privileged": ordered(lab for r in rs for lab in r.privileged),
        # Mean over the trials that reached the stage (sim seconds).
        "stage_s": {
            name: float(np.mean(v)) for name, v in sorted(stages.items(), key=lambda kv: order.get(kv[0], 99))
        },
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
    """Counts per plug type (n, full, partial, wrong port, off-limit contact = contact penalty, force
    penalty, void) and means; captioned `privileged: ...` when the trials read ground truth."""
    caption = describe(summary.get("all", {}).get("privileged", ())) or None
    table = Table(
        title=title,
        caption=caption,
        caption_justify="left",
        box=box.SIMPLE_HEAD,
        padding=(0, 1),
        pad_edge=False,
    )
    table.add_column("plug", min_width=4, no_wrap=True)
    for header in COLUMNS.values():
        table.add_column(header, justify="right", min_width=len(header), no_wrap=True)
    for name, s in summary.items():
        table.add_row(name, *(f"{s[k]:.1f}" if isinstance(s[k], float) else str(s[k]) for k in COLUMNS))
    return table


def stage_table(summary: dict[str, dict[str, Any]], title: str = "time per stage (sim s)") -> Table:
    """Mean seconds per stage and plug type, plus the mean force and contact penalties."""
    names: list[str] = []
    for s in summary.values():
        names += [n for n in s.get("stage_s", {}) if n not in names]
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
    table.add_column("plug", min_width=4, no_wrap=True)
    for n in names:
        table.add_column(n, justify="right", no_wrap=True)
    table.add_column("F pen", justify="right", no_wrap=True)
    table.add_column("C pen", justify="right", no_wrap=True)
    for plug, s in summary.items():
        st = s.get("stage_s", {})
        table.add_row(
            plug,
            *(f"{st[n]:.2f}" if n in st else "-" for n in names),
            f"{s.get('mean_force_penalty', 0.0):.2f}",
            f"{s.get('mean_contact_penalty', 0.0):.2f}",
        )
    return table


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    """The summary as a Markdown table (reports, issue notes)."""
    keys = [*COLUMNS, "mean_force_penalty", "mean_contact_penalty"]
    heads = [*COLUMNS.values(), "F pen", "C pen"]
    lines = ["| plug | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    for name, s in summary.items():
        cells = [f"{s[k]:.1f}" if isinstance(s[k], float) else str(s[k]) for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
