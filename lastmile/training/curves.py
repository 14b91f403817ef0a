"""Learning-curve figure of a training run (`logdir/curves.png`) from its CSV logs.

Panels: the success rate over env steps (online episodes, and the held-out checkpoint evaluations of
`selection.csv` with one binomial standard error), Tier 3 per episode with a rolling mean (intervened
episodes marked), seats per round, the intervention steps per episode (what a takeover executed), the
critic's mean Q and bootstrapped target Q (the seed's diagnostic: a target that climbs toward the seated
value and then decays says no online episode reaches the seat), and the temperature. A BC run
shows its training loss and the open-loop validation error instead. A run with DAgger rounds also gets
`dagger.png`: the clone's full seats per round and the cloning loss on the aggregate.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def read_csv(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        return {}
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([float(v) for v in vals])
        except ValueError:
            out[k] = np.array(vals)
    return out


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out: Path) -> Path:
    plt = _pyplot()
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_curves(logdir: str | os.PathLike[str], round_episodes: int = 5) -> Path | None:
    """Write `logdir/curves.png`; returns its path, or None when there is nothing to plot yet."""
    root = Path(logdir)
    ep = read_csv(root / "episodes.csv")
    lr = read_csv(root / "learner.csv")
    if not ep and not lr:
        return None
    fig = curves_figure(ep, lr, read_csv(root / "selection.csv"), round_episodes)
    return _save(fig, root / "curves.png")


def curves_figure(
    ep: dict[str, np.ndarray],
    lr: dict[str, np.ndarray],
    selection: dict[str, np.ndarray] | None = None,
    round_episodes: int = 5,
) -> Any:
    """The figure of `plot_curves` from the run's parsed CSVs (`read_csv`): an online run's six panels, or
    a BC run's two."""
    plt = _pyplot()
    if not ep:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        axes[0].plot(lr["step"], lr["bc_loss"])
        axes[0].set(xlabel="step", title="BC loss (NLL + MSE)")
        if "val_rms_mm" in lr:
            axes[1].plot(lr["step"], lr["val_rms_mm"])
        axes[1].set(xlabel="step", ylabel="mm", title="open-loop validation error (translation RMS)")
        return fig
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    x = ep["env_steps"]
    seated = ep["insertion"] == "correct"
    inter = ep["intervened"] == "True"
    w = min(10, len(x))
    _success_panel(axes[0, 0], x, seated, inter, selection or {}, w)
    ax = axes[0, 1]
    ax.scatter(x[~inter], ep["tier3"][~inter], s=8, label="actor only")
    ax.scatter(x[inter], ep["tier3"][inter], s=8, marker="x", label="a takeover acted")
    ax.plot(x, rolling_mean(ep["tier3"], w), color="k", lw=1, label=f"mean of the last {w}")
    ax.set(xlabel="env steps", ylabel="Tier 3", title="episode Tier 3")
    ax.legend(fontsize=7)
    ax = axes[0, 2]
    n = len(seated) // round_episodes
    if n:
        r = np.arange(n)
        actor = (seated & ~inter)[: n * round_episodes].reshape(n, round_episodes).sum(1)
        helped = (seated & inter)[: n * round_episodes].reshape(n, round_episodes).sum(1)
        ax.bar(r, actor, label="seated by the actor")
        ax.bar(r, helped, bottom=actor, label="seated after a takeover")
        ax.legend(fontsize=7)
    ax.set(xlabel=f"round ({round_episodes} episodes)", ylabel="seats", title="seats per round")
    ax = axes[1, 0]
    steps = ep.get("intervention_steps", np.zeros_like(x))
    ax.bar(x, steps, width=max(float(np.ptp(x)) / max(len(x), 1) * 0.6, 1.0), color="tab:orange")
    if not steps.any():
        ax.text(0.5, 0.5, "no takeover in this run", ha="center", va="center", transform=ax.transAxes)
        ax.set_ylim(0, 1)
    ax.set(
        xlabel="env steps", ylabel="steps executed by the takeover", title="intervention steps per episode"
    )
    ax = axes[1, 1]
    if lr:
        ax.plot(lr["env_steps"], lr["q_mean"], label="mean Q")
        ax.plot(lr["env_steps"], lr["target_q_mean"], label="mean target Q")
        ax.legend(fontsize=7)
    ax.set(xlabel="env steps", title="critic value")
    ax = axes[1, 2]
    ax.plot(x, ep["alpha"])
    ax.set(xlabel="env steps", ylabel="alpha", title="temperature", yscale="log")
    return fig


def rolling_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean of the last `window` values at each point, over as many as exist so far (a centred,
    zero-padded convolution would halve the first and last points of a short run)."""
    v = np.asarray(values, float)
    c = np.r_[0.0, np.cumsum(v)]
    i = np.arange(1, v.size + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def _success_panel(
    ax: Any, x: np.ndarray, seated: np.ndarray, inter: np.ndarray, selection: dict[str, np.ndarray], w: int
) -> None:
    """Success rate over env steps: the online episodes' rolling share (the actor's own, and all), and the
    held-out checkpoint evaluations with one binomial standard error."""
    own = np.flatnonzero(~inter)
    if own.size:
        k = min(w, own.size)
        ax.plot(x[own], rolling_mean(seated[own], k), label=f"actor's episodes (last {k})")
    ax.plot(x, rolling_mean(seated, w), color="0.6", lw=1, label=f"all episodes (last {w})")
    if selection:
        p = selection["full"] / selection["n"]
        se = np.sqrt(p * (1 - p) / selection["n"])
        label = "held-out checkpoint (+- 1 SE)"
        ax.errorbar(selection["env_steps"], p, yerr=se, fmt="o", color="k", capsize=3, label=label)
    ax.set(xlabel="env steps", ylabel="full insertions", title="success rate", ylim=(-0.05, 1.05))
    ax.legend(fontsize=7)


def plot_dagger(logdir: str | os.PathLike[str]) -> Path | None:
    """Write `logdir/dagger.png` from warm_start.json's DAgger rounds; None when the run had none."""
    root = Path(logdir)
    path = root / "warm_start.json"
    rows = json.loads(path.read_text()).get("dagger", []) if path.is_file() else []
    if not rows:
        return None
    plt = _pyplot()

    r = np.array([row["round"] for row in rows])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(r, [row["full"] / row["episodes"] for row in rows], marker="o")
    axes[0].set(
        xlabel="round", ylabel="full seats", title="the clone driving (fresh trials each round)", ylim=(0, 1)
    )
    axes[1].plot(r, [row["bc_mse"] for row in rows], marker="o")
    axes[1].set(xlabel="round", ylabel="MSE (actor units)", title="cloning loss on prior + labels")
    return _save(fig, root / "dagger.png")
