"""Learning-curve figure of a training run (`logdir/curves.png`) from its CSV logs.

Panels: Tier 3 per episode with a rolling mean (intervened episodes marked), seats per round, the
critic's mean Q and bootstrapped target Q (the seed's diagnostic: a target that climbs toward the
seated value and then decays says no online episode reaches the seat), and the temperature. A BC run
shows its training loss and the open-loop validation error instead.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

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


def plot_curves(logdir: str | os.PathLike[str], round_episodes: int = 5) -> Path | None:
    """Write `logdir/curves.png`; returns its path, or None when there is nothing to plot yet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(logdir)
    ep = read_csv(root / "episodes.csv")
    lr = read_csv(root / "learner.csv")
    if not ep and not lr:
        return None
    if ep:
        fig, axes = plt.subplots(2, 2, figsize=(11, 7))
        ax = axes[0, 0]
        x = ep["env_steps"]
        seated = ep["insertion"] == "correct"
        inter = ep["intervened"] == "True"
        ax.scatter(x[~inter], ep["tier3"][~inter], s=8, label="actor only")
        ax.scatter(x[inter], ep["tier3"][inter], s=8, marker="x", label="expert took over")
        w = min(10, len(x))
        ax.plot(
            x, np.convolve(ep["tier3"], np.ones(w) / w, mode="same"), color="k", lw=1, label=f"mean of {w}"
        )
        ax.set(xlabel="env steps", ylabel="Tier 3", title="episode Tier 3")
        ax.legend(fontsize=7)
        ax = axes[0, 1]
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
        if lr:
            ax.plot(lr["env_steps"], lr["q_mean"], label="mean Q")
            ax.plot(lr["env_steps"], lr["target_q_mean"], label="mean target Q")
            ax.legend(fontsize=7)
        ax.set(xlabel="env steps", title="critic value")
        ax = axes[1, 1]
        ax.plot(x, ep["alpha"])
        ax.set(xlabel="env steps", ylabel="alpha", title="temperature", yscale="log")
    else:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        axes[0].plot(lr["step"], lr["bc_loss"])
        axes[0].set(xlabel="step", title="BC loss (NLL + MSE)")
        if "val_rms_mm" in lr:
            axes[1].plot(lr["step"], lr["val_rms_mm"])
        axes[1].set(xlabel="step", ylabel="mm", title="open-loop validation error (translation RMS)")
    fig.tight_layout()
    out = root / "curves.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
