"""Networks of the learned last-mile policies: the tanh-squashed Gaussian actor and the observation encoders.

Squashed log-probability. The actor samples u ~ N(mean, std) and acts a = center + half * tanh(u), so by
the change of variables
    log p(a) = log N(u; mean, std) - sum_i [log(1 - tanh(u_i)^2) + log(half_i)],
with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), which stays finite where tanh(u) rounds to +-1.
(Leaving out the log(half) term, or taking log(1 - a^2) of the scaled action, is the mis-scaled
log-probability that made the seed's value curves meaningless.)

Encoders map an observation dict of tensors to one latent vector:
- `StateEncoder`: named float keys (divided by a scale) and discrete keys (one-hot), concatenated, then an
  optional MLP with LayerNorm (F/T, TCP pose and twist, plug type; or the GT port pose of the ablation).
- `VisualEncoder`: a frozen trunk (any module mapping (B, 3, H, W) -> (B, C, h, w), e.g. the tracker's
  ResNet18-GN) shared by the views, then per view a trainable 1x1 conv + GroupNorm + Mish + pooling, the
  views concatenated and projected (Linear + LayerNorm). Takes uint8 images or precomputed trunk features.
- `ObservationEncoder`: concatenates named parts.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, cast

import torch
import torch.nn.functional as F  # noqa: N812  (torch's convention)
from torch import Tensor, nn

LOG2 = math.log(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run a block (module construction) under torch's global RNG seeded with `seed`, then restore the
    global RNG: parameters are a function of the seed and nothing outside the block changes."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        yield


def mlp(
    in_dim: int, hidden: Sequence[int], out_dim: int, layer_norm: bool = False, activation: str = "relu"
) -> nn.Sequential:
    """Linear [-> LayerNorm] -> activation per hidden layer, then a Linear output; xavier init, zero bias."""
    act = {"relu": nn.ReLU, "tanh": nn.Tanh, "mish": nn.Mish}[activation]
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers.append(nn.Linear(d, h))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(act())
        d = h
    layers.append(nn.Linear(d, out_dim))
    for m in layers:
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
    return nn.Sequential(*layers)


# --- the tanh-squashed Gaussian ---------------------------------------------------------------------
def tanh_log_det_jacobian(u: Tensor) -> Tensor:
    """Elementwise log(1 - tanh(u)^2) = log d tanh(u)/du, in the stable form 2 (log 2 - u - softplus(-2u))."""
    return 2.0 * (LOG2 - u - F.softplus(-2.0 * u))


def squashed_log_prob(mean: Tensor, log_std: Tensor, u: Tensor, half_range: Tensor) -> Tensor:
    """log density of a = center + half * tanh(u) for u ~ N(mean, exp(log_std)), summed over the last axis."""
    z = (u - mean) * torch.exp(-log_std)
    normal = -0.5 * z * z - log_std - LOG_SQRT_2PI
    return (normal - tanh_log_det_jacobian(u) - torch.log(half_range)).sum(-1)


def unsquash(a: Tensor, center: Tensor, half_range: Tensor, eps: float = 1e-6) -> Tensor:
    """The u with center + half * tanh(u) = a (actions on the bounds are pulled in by `eps`)."""
    return torch.atanh(((a - center) / half_range).clamp(-1.0 + eps, 1.0 - eps))


class TanhGaussianActor(nn.Module):
    """pi(a | z): an MLP gives mean and log-std (clamped) of u, and a = center + half * tanh(u).

    Bounds `low`/`high` default to [-1, 1] per dimension (the env's action space)."""

    center: Tensor  # buffers (register_buffer)
    half_range: Tensor

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        lo = torch.full((action_dim,), -1.0) if low is None else torch.as_tensor(low, dtype=torch.float32)
        hi = torch.full((action_dim,), 1.0) if high is None else torch.as_tensor(high, dtype=torch.float32)
        if lo.shape != (action_dim,) or hi.shape != (action_dim,) or not bool(torch.all(hi > lo)):
            raise ValueError(
                f"action bounds must be {action_dim} values each with high > low, got {low}, {high}"
            )
        if not log_std_min < log_std_max:
            raise ValueError(f"log_std_min must be < log_std_max, got {log_std_min}, {log_std_max}")
        self.action_dim, self.log_std_min, self.log_std_max = int(action_dim), log_std_min, log_std_max
        self.register_buffer("center", (hi + lo) / 2)
        self.register_buffer("half_range", (hi - lo) / 2)
        self.net = mlp(in_dim, hidden, 2 * action_dim, layer_norm=layer_norm)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = self.net(z).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(self, z: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """A reparameterised action and its log-probability in the (scaled) action space."""
        mean, log_std = self(z)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        u = mean + torch.exp(log_std) * noise
        a = self.center + self.half_range * torch.tanh(u)
        return a, squashed_log_prob(mean, log_std, u, self.half_range)

    def deterministic(self, z: Tensor) -> Tensor:
        return self.squash(self(z)[0])

    def squash(self, u: Tensor) -> Tensor:
        """The action of pre-squash value u (the deterministic action of the mean)."""
        return self.center + self.half_range * torch.tanh(u)

    def log_prob(self, z: Tensor, a: Tensor) -> Tensor:
        """log pi(a | z) of given actions (for density checks and BC-style losses)."""
        mean, log_std = self(z)
        return squashed_log_prob(mean, log_std, unsquash(a, self.center, self.half_range), self.half_range)


# --- encoders -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StateKey:
    """One observation entry of a state encoder: `dim` floats divided by `scale`, or, with `discrete`,
    an integer in [0, dim) one-hot encoded."""

    name: str
    dim: int
    scale: float = 1.0
    discrete: bool = False


class StateEncoder(nn.Module):
    """Concatenates `keys` of the observation; with `out_dim`, an MLP (LayerNorm, tanh) maps them to it."""

    def __init__(
        self, keys: Sequence[StateKey], out_dim: int | None = None, hidden: Sequence[int] = ()
    ) -> None:
        super().__init__()
        if not keys:
            raise ValueError("StateEncoder needs at least one StateKey")
        self.keys = tuple(keys)
        self.in_dim = sum(k.dim for k in self.keys)
        self.out_dim = self.in_dim if out_dim is None else int(out_dim)
        self.net = (
            None
            if out_dim is None
            else nn.Sequential(
                mlp(self.in_dim, hidden, self.out_dim, layer_norm=True, activation="tanh"),
                nn.LayerNorm(self.out_dim),
                nn.Tanh(),
            )
        )

    def forward(self, obs: Mapping[str, Tensor]) -> Tensor:
        parts = []
        for k in self.keys:
            x = obs[k.name]
            if k.discrete:
                parts.append(F.one_hot(x.reshape(-1).long(), k.dim).to(torch.float32))
            else:
                parts.append(x.reshape(x.shape[0], k.dim).to(torch.float32) / k.scale)
        h = torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]
        return h if self.net is None else self.net(h)


def freeze(module: nn.Module) -> nn.Module:
    """No gradients and eval mode (BatchNorm statistics, if any, fixed): a frozen feature trunk."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()


def trunk_output_shape(trunk: nn.Module, image_size: int) -> tuple[int, int, int]:
    """(C, h, w) the trunk produces for one image_size x image_size RGB image."""
    with torch.no_grad():
        out = trunk(torch.zeros(1, 3, image_size, image_size))
    return tuple(int(s) for s in out.shape[1:])  # type: ignore[return-value]


class ViewHead(nn.Module):
    """Trainable per-view head over trunk features: 1x1 conv -> GroupNorm -> Mish -> average pooling."""

    def __init__(self, in_channels: int, channels: int = 32, groups: int = 8, pool: int = 1) -> None:
        super().__init__()
        if channels % groups:
            raise ValueError(
                f"view channels ({channels}) must be a multiple of the GroupNorm groups ({groups})"
            )
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, channels, 1),
            nn.GroupNorm(groups, channels),
            nn.Mish(),
            nn.AdaptiveAvgPool2d(pool),
            nn.Flatten(),
        )
        self.out_dim = channels * pool * pool

    def forward(self, features: Tensor) -> Tensor:
        return self.net(features)


class VisualEncoder(nn.Module):
    """Wrist views -> visual latent through a frozen trunk and trainable per-view heads (module docstring).

    `obs[feature_key]` (B, V, C, h, w), e.g. float16 features stored in a replay buffer, is used when
    present; otherwise `obs[image_key]` (B, V, H, W, 3) uint8 goes through the trunk."""

    mean: Tensor  # buffers (register_buffer)
    std: Tensor

    def __init__(
        self,
        trunk: nn.Module,
        trunk_channels: int,
        n_views: int = 3,
        view_channels: int = 32,
        groups: int = 8,
        pool: int = 1,
        latent_dim: int = 128,
        share_heads: bool = False,
        image_key: str = "images",
        feature_key: str = "features",
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
    ) -> None:
        super().__init__()
        self.trunk = freeze(trunk)
        self.n_views, self.image_key, self.feature_key = int(n_views), image_key, feature_key
        n_heads = 1 if share_heads else self.n_views
        self.heads = nn.ModuleList(
            ViewHead(trunk_channels, view_channels, groups, pool) for _ in range(n_heads)
        )
        self.project = nn.Sequential(
            nn.Linear(cast(ViewHead, self.heads[0]).out_dim * self.n_views, latent_dim),
            nn.LayerNorm(latent_dim),
        )
        self.out_dim = int(latent_dim)
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    def train(self, mode: bool = True) -> VisualEncoder:
        super().train(mode)
        self.trunk.eval()
        return self

    @torch.no_grad()
    def features(self, images: Tensor) -> Tensor:
        """Frozen trunk features (B, V, C, h, w) float32 of uint8 images (B, V, H, W, 3)."""
        B, V = images.shape[:2]
        if V != self.n_views:
            raise ValueError(f"expected {self.n_views} views, got images of shape {tuple(images.shape)}")
        x = images.reshape(B * V, *images.shape[2:]).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        f = self.trunk((x - self.mean) / self.std)
        return f.reshape(B, V, *f.shape[1:])

    def preprocess(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """obs with the trunk features computed once (shared by online and target encoders)."""
        out = dict(obs)
        if self.feature_key not in out:
            out[self.feature_key] = self.features(out.pop(self.image_key))
        return out

    def forward(self, obs: Mapping[str, Tensor]) -> Tensor:
        f = obs[self.feature_key] if self.feature_key in obs else self.features(obs[self.image_key])
        f = f.to(torch.float32)
        views = [self.heads[0 if len(self.heads) == 1 else v](f[:, v]) for v in range(self.n_views)]
        return self.project(torch.cat(views, dim=-1))


class TrunkLevel(nn.Module):
    """One level of a multi-scale trunk (one returning a tuple of feature maps, like the tracker's
    ResNet18-GN), average-pooled to `pool` x `pool`: what `VisualEncoder` stores per view."""

    def __init__(self, trunk: nn.Module, level: int, pool: int | None = None) -> None:
        super().__init__()
        self.trunk, self.level = trunk, int(level)
        self.pool = nn.AdaptiveAvgPool2d(pool) if pool else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        out = self.trunk(x)
        f = out[self.level] if isinstance(out, (tuple, list)) else out
        return self.pool(f)


class ObservationEncoder(nn.Module):
    """Concatenation of named encoder parts, each mapping the obs dict to (B, d): the shared latent."""

    def __init__(self, parts: Mapping[str, nn.Module]) -> None:
        super().__init__()
        if not parts:
            raise ValueError("ObservationEncoder needs at least one part")
        self.parts = nn.ModuleDict(dict(parts))
        self.out_dim = sum(int(cast(Any, p).out_dim) for p in self.parts.values())

    def preprocess(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        out = dict(obs)
        for p in self.parts.values():
            if hasattr(p, "preprocess"):
                out = cast(Any, p).preprocess(out)
        return out

    def forward(self, obs: Mapping[str, Tensor]) -> Tensor:
        return torch.cat([p(obs) for p in self.parts.values()], dim=-1)


class TinyConvTrunk(nn.Module):
    """A small random conv trunk (two stride-2 3x3 convs with GroupNorm) standing in for the tracker's
    ResNet18-GN in tests and benchmarks: (B, 3, H, W) -> (B, channels, H/4, W/4)."""

    def __init__(self, channels: int = 16, seed: int = 0) -> None:
        super().__init__()
        with seeded(seed):
            self.net = nn.Sequential(
                nn.Conv2d(3, channels, 3, stride=2, padding=1),
                nn.GroupNorm(4, channels),
                nn.ReLU(),
                nn.Conv2d(channels, channels, 3, stride=2, padding=1),
                nn.GroupNorm(4, channels),
                nn.ReLU(),
            )
        self.out_channels = channels

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)
