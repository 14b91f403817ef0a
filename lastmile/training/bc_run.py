"""The BC probe's run: `bc_steps` updates on the prior alone, open-loop validation error on held-out
demonstration episodes, logged like the SAC learner."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.lastmile.rl.bc import GaussianBCPolicy, bc_update
from insertkit.lastmile.rl.nets import seeded
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.training.config import LEARNER_CSV, TrainConfig
from insertkit.lastmile.training.prior import episode_ids_of
from insertkit.lastmile.training.runlog import append_csv, log_scalars, tensorboard_writer, truncate


def validation_split(ids: NDArray[Any], fraction: float, rng: np.random.Generator) -> set[int]:
    """Whole demonstration episodes held out (at least one when there are two or more)."""
    episodes = np.unique(ids)
    n_val = max(1, round(len(episodes) * fraction)) if len(episodes) > 1 else 0
    return set(rng.choice(episodes, n_val, replace=False).tolist()) if n_val else set()


def run_bc(
    config: TrainConfig,
    logdir: Path,
    encoder: nn.Module,
    prior: ReplayBuffer,
    export: Callable[..., Path],
    progress: Callable[[str, dict[str, Any]], None],
) -> tuple[GaussianBCPolicy, dict[str, Any]]:
    """Train the BC policy on `prior`; `export(name, bc=policy, **provenance)` writes its deploy folders."""
    c = config
    with seeded(c.seed):
        policy = GaussianBCPolicy(encoder, 6, c.bc)
    export("deploy_initial", bc=policy, stage="initial")
    ids = episode_ids_of(prior)
    rng = np.random.default_rng(c.seed)
    val_eps = validation_split(ids, c.bc_validation_fraction, rng)
    val = np.flatnonzero(np.isin(ids, list(val_eps)))
    train = np.flatnonzero(~np.isin(ids, list(val_eps)))
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=c.bc.lr)
    truncate(logdir / LEARNER_CSV)
    writer = tensorboard_writer(logdir)
    lin, rot = c.env_config().action_scale
    unit = np.array([lin] * 3 + [rot] * 3, np.float32)
    for step in range(1, c.steps + 1):
        idx = train[rng.integers(0, len(train), c.batch_size)]
        m = bc_update(policy, opt, prior.gather(idx))
        if step % 50 == 0 or step == c.steps:
            if len(val):
                m.update(bc_validation(policy, prior.gather(val), unit))
            append_csv(logdir / LEARNER_CSV, {"step": step, **m})
            log_scalars(writer, step, {}, m)
            progress("bc", {"step": step, **m})
    if writer is not None:
        writer.close()
    export("deploy", bc=policy, stage="trained", steps=c.steps)
    return policy, {"steps": c.steps, "validation_episodes": len(val_eps)}


@torch.no_grad()
def bc_validation(
    policy: GaussianBCPolicy, batch: Mapping[str, Any], unit: NDArray[np.float32]
) -> dict[str, float]:
    """Open-loop error of the policy's mean on held-out rows, in m (position part of the delta)."""
    obs = {k: torch.as_tensor(v) for k, v in batch["obs"].items()}
    mean, _ = policy(obs)
    err = (mean.numpy() - batch["action"]) * unit
    return {
        "val_mse_m2": float(np.mean(err[:, :3] ** 2)),
        "val_rms_mm": float(np.sqrt(np.mean(err[:, :3] ** 2)) * 1e3),
    }
