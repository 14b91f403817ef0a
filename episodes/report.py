"""Plots and a Markdown summary of a batch of episodes (matplotlib, Agg backend: no display needed).

`write_report(records, out_dir, title, diagnostics)` writes

- `score_distribution.png`: total score per trial (histogram by plug type) and the Tier 3 outcome counts;
- `tip_offsets.png`: the final plug-tip position in the port frame (lateral x/y, and depth left to the
  seat against the lateral offset), by plug type and outcome, in millimetres;
- `handoff_offsets.png` (staged runs): the true tip offset from the port axis at the handoff, the error
  the geometry hands to the last-mile policy;
- `summary.md`: the summary tables.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from insertkit.atomic import atomic_write, atomic_write_text
from insertkit.episodes.privileged import describe
from insertkit.episodes.record import EpisodeRecord
from insertkit.episodes.summary import markdown_table, summarize

KIND_MARKERS = {"full": "o", "partial": "s", "proximity": "^", "wrong_port": "x", "no_task_end": "v"}
PLUG_COLORS = {"sfp": "tab:blue", "sc": "tab:orange"}


def _pyplot():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    def write(f: Any) -> None:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")

    atomic_write(path, write)
    return path


def _kind(r: EpisodeRecord) -> str:
    return r.score["tier3_kind"] if r.score else r.status


def write_report(
    records: Sequence[EpisodeRecord],
    out_dir: str | os.PathLike[str],
    title: str = "insertion episodes",
    diagnostics: Sequence[dict[str, Any]] | None = None,
    command: str | None = None,
) -> list[Path]:
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    plugs = [p for p in PLUG_COLORS if any(r.plug_type == p for r in records)]

    # --- score distribution
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    bins = np.linspace(-40, 100, 36)
    for p in plugs:
        totals = [r.total for r in records if r.plug_type == p and r.score]
        ax1.hist(totals, bins=bins, alpha=0.6, color=PLUG_COLORS[p], label=f"{p} (n={len(totals)})")
    ax1.set_xlabel("total score per trial")
    ax1.set_ylabel("trials")
    ax1.legend()
    kinds = [k for k in KIND_MARKERS if any(_kind(r) == k for r in records)] + sorted(
        {_kind(r) for r in records} - set(KIND_MARKERS)
    )
    x = np.arange(len(kinds))
    width = 0.8 / max(1, len(plugs))
    for i, p in enumerate(plugs):
        counts = [sum(_kind(r) == k and r.plug_type == p for r in records) for k in kinds]
        ax2.bar(x + i * width, counts, width, color=PLUG_COLORS[p], label=p)
    ax2.set_xticks(x + width * (len(plugs) - 1) / 2, kinds)
    ax2.set_ylabel("trials")
    ax2.set_title("Tier 3 outcome")
    ax2.legend()
    fig.suptitle(title)
    written.append(_save(fig, out / "score_distribution.png"))
    plt.close(fig)

    # --- final tip offsets in the port frame
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    for p in plugs:
        for k, marker in KIND_MARKERS.items():
            pts = [
                np.array(r.tip_in_port_final["xyz"]) * 1e3
                for r in records
                if r.plug_type == p and _kind(r) == k and r.tip_in_port_final
            ]
            if not pts:
                continue
            a = np.array(pts)
            ax1.scatter(a[:, 0], a[:, 1], marker=marker, color=PLUG_COLORS[p], label=f"{p} {k}", alpha=0.7)
            ax2.scatter(np.hypot(a[:, 0], a[:, 1]), -a[:, 2], marker=marker, color=PLUG_COLORS[p], alpha=0.7)
    ax1.set_xlabel("tip x in port frame (mm)")
    ax1.set_ylabel("tip y in port frame (mm)")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.axhline(0, color="0.8", lw=0.5)
    ax1.axvline(0, color="0.8", lw=0.5)
    ax1.legend(fontsize=7)
    ax2.set_xlabel("lateral offset (mm)")
    ax2.set_ylabel("depth left to the seat (mm)")
    ax2.set_yscale("symlog", linthresh=1.0)
    ax2.set_ylim(-0.2, 60.0)
    ticks = [0, 0.5, 1, 2, 5, 10, 20, 50]
    ax2.set_yticks(ticks, [f"{t:g}" for t in ticks])
    fig.suptitle(f"{title}: final plug tip")
    written.append(_save(fig, out / "tip_offsets.png"))
    plt.close(fig)

    # --- handoff offsets (staged runs)
    if diagnostics and any("handoff_true" in d for d in diagnostics):
        fig, ax = plt.subplots(figsize=(5, 4.2))
        for p in plugs:
            pts = [
                (d["handoff_true"]["lateral_x_mm"], d["handoff_true"]["lateral_y_mm"])
                for r, d in zip(records, diagnostics, strict=True)
                if r.plug_type == p and "handoff_true" in d
            ]
            if pts:
                a = np.array(pts)
                ax.scatter(a[:, 0], a[:, 1], color=PLUG_COLORS[p], alpha=0.7, label=p)
        ax.set_xlabel("true tip x off the port axis at handoff (mm)")
        ax.set_ylabel("true tip y off the port axis at handoff (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
        ax.set_title(f"{title}: handoff error")
        written.append(_save(fig, out / "handoff_offsets.png"))
        plt.close(fig)

    text = [f"# {title}", ""]
    if command:
        text += ["```console", command, "```", ""]
    summary = summarize(records)
    text += [markdown_table(summary), ""]
    if summary["all"]["privileged"]:
        text += [f"**{describe(summary['all']['privileged'])}**", ""]
    if diagnostics:
        text += [handoff_markdown(records, diagnostics), ""]
    written.append(atomic_write_text(out / "summary.md", "\n".join(text)))
    return written


def handoff_stats(records: Sequence[EpisodeRecord], diagnostics: Sequence[dict[str, Any]]) -> dict:
    """Per plug type: median and 90th percentile of the true handoff lateral offset and axis angle, and
    of the port and plug estimate errors."""
    out: dict[str, dict[str, float]] = {}
    for p in ["all", *PLUG_COLORS]:
        # Trials whose pipeline stopped early (an estimator raised) have no estimates to count.
        ds = [
            d
            for r, d in zip(records, diagnostics, strict=True)
            if p in ("all", r.plug_type) and "handoff_true" in d and "port_estimate" in d
        ]
        if not ds:
            continue
        cols = {
            "handoff_lateral_mm": [d["handoff_true"]["lateral_mm"] for d in ds],
            "handoff_angle_deg": [d["handoff_true"]["axis_angle_deg"] for d in ds],
            "port_err_mm": [d["port_estimate"]["pos_err_mm"] for d in ds],
            "port_err_deg": [d["port_estimate"]["rot_err_deg"] for d in ds],
            "plug_err_mm": [d["plug_estimate"]["pos_err_mm"] for d in ds],
            "plug_err_deg": [d["plug_estimate"]["rot_err_deg"] for d in ds],
        }
        out[p] = {"trials": len(ds)}
        for k, v in cols.items():
            out[p][f"{k}_median"] = float(np.median(v))
            out[p][f"{k}_p90"] = float(np.percentile(v, 90))
    return out


def handoff_markdown(records: Sequence[EpisodeRecord], diagnostics: Sequence[dict[str, Any]]) -> str:
    stats = handoff_stats(records, diagnostics)
    if not stats:
        return ""
    keys = [
        "handoff_lateral_mm",
        "handoff_angle_deg",
        "port_err_mm",
        "port_err_deg",
        "plug_err_mm",
        "plug_err_deg",
    ]
    lines = [
        "| plug | " + " | ".join(f"{k} (median / p90)" for k in keys) + " |",
        "|---" * (len(keys) + 1) + "|",
    ]
    for p, s in stats.items():
        lines.append(
            f"| {p} | " + " | ".join(f"{s[k + '_median']:.2f} / {s[k + '_p90']:.2f}" for k in keys) + " |"
        )
    return "\n".join(lines)
