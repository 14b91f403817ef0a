"""The behaviour-cloning probe: Gaussian NLL + MSE on the 6-D Cartesian delta, in a relative frame.

Relative frame (the seed's Experiment 5, SERL's `RelativeFrame`):
- TCP pose relative to the pose at the start of the last mile: start_T_tcp as (xyz, rotation vector);
- TCP twist in the body (TCP) frame: R^T v, R^T w of the world twist;
- actions as end-effector-frame deltas of the commanded target, in env units (what
  `geometry_ctrl.actions.action_from_targets` computes and `lastmile.training.demos` records): the inverse of
  `LastMileEnv.step`, which applies target <- target @ (so3_exp(rot a[3:]), lin a[:3]).

`GaussianBCPolicy` maps an encoder's latent to mean and log-std of the delta; `bc_loss` is
nll_weight * NLL + mse_weight * MSE(mean, target), and `bc_update` one optimiser step returning metrics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor, nn

from insertkit.lastmile.rl.nets import mlp
from insertkit.transforms import inv, pose7_to_T, so3_log

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


# --- relative frame -------------------------------------------------------------------------------
def relative_pose(start_pose: ArrayLike, tcp_pose: ArrayLike) -> NDArray[np.float64]:
    """start_T_tcp as (x, y, z, rotation vector) from two env `tcp_pose` values."""
    T = inv(pose7_to_T(start_pose)) @ pose7_to_T(tcp_pose)
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


def body_twist(tcp_pose: ArrayLike, tcp_vel: ArrayLike) -> NDArray[np.float64]:
    """The env's world-frame TCP twist (linear, angular) expressed in the TCP frame."""
    R = pose7_to_T(tcp_pose)[:3, :3]
    v = np.asarray(tcp_vel, dtype=float).reshape(6)
    return np.concatenate([R.T @ v[:3], R.T @ v[3:]])


def relative_features(start_pose: ArrayLike, tcp_pose: ArrayLike, tcp_vel: ArrayLike) -> NDArray[np.float32]:
    """(12,) start-relative pose (6) and body-frame twist (6) of one observation."""
    return np.concatenate([relative_pose(start_pose, tcp_pose), body_twist(tcp_pose, tcp_vel)]).astype(
        np.float32
    )


# --- loss and policy ------------------------------------------------------------------------------
@dataclass(frozen=True)
class BCConfig:
    nll_weight: float = 1.0
    mse_weight: float = 1.0
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    grad_clip_norm: float | None = 10.0


def gaussian_nll(mean: Tensor, log_std: Tensor, target: Tensor) -> Tensor:
    """-log N(target; mean, exp(log_std)), summed over the last axis: (B,)."""
    z = (target - mean) * torch.exp(-log_std)
    return (0.5 * z * z + log_std + LOG_SQRT_2PI).sum(-1)


def bc_loss(
    mean: Tensor, log_std: Tensor, target: Tensor, config: BCConfig | None = None
) -> tuple[Tensor, dict[str, Tensor]]:
    """nll_weight * mean NLL + mse_weight * mean squared error of the mean (per dimension)."""
    cfg = config or BCConfig()
    nll = gaussian_nll(mean, log_std, target).mean()
    mse = (mean - target).square().mean()
    loss = cfg.nll_weight * nll + cfg.mse_weight * mse
    return loss, {
        "bc_loss": loss.detach(),
        "nll": nll.detach(),
        "mse": mse.detach(),
        "std_mean": log_std.detach().exp().mean(),
    }


class GaussianBCPolicy(nn.Module):
    """encoder latent -> (mean, log-std) of the 6-D delta (unsquashed; `act` clips to [-1, 1])."""

    def __init__(self, encoder: nn.Module, action_dim: int = 6, config: BCConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or BCConfig()
        self.encoder = encoder
        self.head = mlp(int(cast(Any, encoder).out_dim), cfg.hidden, 2 * action_dim)

    def forward(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        pre = getattr(self.encoder, "preprocess", None)
        z = self.encoder(pre(obs) if pre is not None else obs)
        mean, log_std = self.head(z).chunk(2, dim=-1)
        return mean, log_std.clamp(self.config.log_std_min, self.config.log_std_max)

    @torch.no_grad()
    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The mean action, clipped to [-1, 1], for one (unbatched) observation dict."""
        mean, _ = self({k: torch.as_tensor(np.asarray(v)[None]) for k, v in obs.items()})
        return mean[0].clamp(-1.0, 1.0).numpy()


def bc_update(
    policy: GaussianBCPolicy, optimizer: torch.optim.Optimizer, batch: Mapping[str, Any]
) -> dict[str, float]:
    """One optimiser step on a (B, ...) batch {"obs": {...}, "action": (B, 6)}; returns float metrics."""
    obs = {k: torch.as_tensor(v) for k, v in batch["obs"].items()}
    target = torch.as_tensor(batch["action"], dtype=torch.float32)
    mean, log_std = policy(obs)
    loss, metrics = bc_loss(mean, log_std, target, policy.config)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if policy.config.grad_clip_norm is not None:
        nn.utils.clip_grad_norm_(policy.parameters(), policy.config.grad_clip_norm)
    optimizer.step()
    return {k: float(v) for k, v in metrics.items()}
