"""A critic ensemble computed as one batched module, and the random subset-min target of RLPD/REDQ.

`CriticEnsemble` holds the weights of `n` MLP critics stacked on a leading member axis, so one forward
is a handful of batched matrix products (`torch.matmul` for the first layer on a shared input, then
`torch.baddbmm`), not a Python loop over critics. Each hidden layer is Linear -> LayerNorm (per-member
scale and bias) -> activation, as RLPD's critic; weights are xavier-uniform and biases zero.

`mean_minus_spread(q, k)` is the ensemble's lower confidence bound, the pessimistic alternative to the
subset-min in the TD target (`SACConfig.target_pessimism`) and in the actor's objective (`.pessimism`).

`member(i)` builds an ordinary `nn.Sequential` critic carrying member i's weights (a copy): tests use it to
show the batched module equals a loop over independent critics.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F  # noqa: N812  (torch's convention)
from torch import Tensor, nn

# In-place activations: each follows an op whose output no backward needs (matmul or LayerNorm affine).
ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "relu": torch.relu_,
    "tanh": torch.tanh_,
    "mish": lambda x: F.mish(x, inplace=True),
}


def _activation_module(name: str) -> nn.Module:
    return {"relu": nn.ReLU, "tanh": nn.Tanh, "mish": nn.Mish}[name]()


class CriticEnsemble(nn.Module):
    """`n` critics Q_i(x) as one module. `x` is (B, D) shared by all members or (n, B, D) per member.

    `forward(x, members=idx, detach=True)` evaluates only the members in `idx` (a LongTensor: the
    target's random subset) and, with `detach`, uses the weights as constants (the actor's loss needs
    dQ/da, not dQ/dw, so no weight gradients are computed). Returns (len(members), B)."""

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int] = (256, 256),
        n: int = 10,
        layer_norm: bool = True,
        activation: str = "relu",
        ln_eps: float = 1e-6,
    ) -> None:
        super().__init__()
        if n < 1 or in_dim < 1 or any(h < 1 for h in hidden):
            raise ValueError(
                f"CriticEnsemble needs n >= 1, in_dim >= 1 and hidden >= 1, got {n}, {in_dim}, {hidden}"
            )
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        self.n, self.in_dim, self.hidden = int(n), int(in_dim), tuple(int(h) for h in hidden)
        self.layer_norm, self.activation, self.ln_eps = bool(layer_norm), activation, float(ln_eps)
        dims = (self.in_dim, *self.hidden, 1)
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(n, a, b)) for a, b in itertools.pairwise(dims)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(n, 1, b)) for b in dims[1:])
        self.ln_scales = nn.ParameterList(
            nn.Parameter(torch.ones(n, 1, h)) for h in self.hidden if layer_norm
        )
        self.ln_biases = nn.ParameterList(
            nn.Parameter(torch.zeros(n, 1, h)) for h in self.hidden if layer_norm
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier-uniform per member (fan in/out of one member's layer), zero biases, unit LN scales."""
        with torch.no_grad():
            for w in self.weights:
                bound = (6.0 / (w.shape[1] + w.shape[2])) ** 0.5
                w.uniform_(-bound, bound)
            for p in self.biases:
                p.zero_()
            for p in self.ln_scales:
                p.fill_(1.0)
            for p in self.ln_biases:
                p.zero_()

    def forward(self, x: Tensor, members: Tensor | None = None, detach: bool = False) -> Tensor:
        def take(p: Tensor) -> Tensor:
            p = p if members is None else p.index_select(0, members)
            return p.detach() if detach else p

        act = ACTIVATIONS[self.activation]
        n_layers = len(self.weights)
        h = x
        for i in range(n_layers):
            w, b = take(self.weights[i]), take(self.biases[i])
            if h.dim() == 2:  # shared input: one broadcast matmul (B, D) x (m, D, H) -> (m, B, H)
                h = torch.matmul(h, w) + b
            else:
                h = torch.baddbmm(b, h, w)
            if i < n_layers - 1:
                if self.layer_norm:
                    h = F.layer_norm(h, h.shape[-1:], eps=self.ln_eps)
                    h = torch.addcmul(take(self.ln_biases[i]), h, take(self.ln_scales[i]))
                h = act(h)
        return h.squeeze(-1)

    @torch.no_grad()
    def member(self, i: int) -> nn.Sequential:
        """An independent `nn.Sequential` critic with a copy of member i's weights."""
        layers: list[nn.Module] = []
        dims = (self.in_dim, *self.hidden, 1)
        for k, (a, b) in enumerate(itertools.pairwise(dims)):
            lin = nn.Linear(a, b)
            lin.weight.copy_(self.weights[k][i].T)
            lin.bias.copy_(self.biases[k][i, 0])
            layers.append(lin)
            if k < len(self.hidden):
                if self.layer_norm:
                    ln = nn.LayerNorm(b, eps=self.ln_eps)
                    ln.weight.copy_(self.ln_scales[k][i, 0])
                    ln.bias.copy_(self.ln_biases[k][i, 0])
                    layers.append(ln)
                layers.append(_activation_module(self.activation))
        return nn.Sequential(*layers)


def sample_subset(n: int, k: int, generator: torch.Generator) -> Tensor:
    """k distinct member indices out of n, uniformly at random (sorted, so gathers stay in order)."""
    if not 1 <= k <= n:
        raise ValueError(f"subset size must be in [1, {n}] (the number of critics), got {k}")
    return torch.randperm(n, generator=generator)[:k].sort().values


def subset_min(q: Tensor, members: Tensor) -> Tensor:
    """min over the chosen members of a (n, B) ensemble output; with one member, that member's Q."""
    return q.index_select(0, members).min(dim=0).values


def mean_minus_spread(q: Tensor, k: float) -> Tensor:
    """The ensemble's lower confidence bound over a (n, B) output: mean - k x the (unbiased) standard
    deviation across its members. Needs n >= 2 (one member has no spread)."""
    return q.mean(0) - k * q.std(0)


@torch.no_grad()
def ema_update(target: Sequence[Tensor], online: Sequence[Tensor], tau: float) -> None:
    """target <- (1 - tau) target + tau online, in place, for paired parameter lists."""
    if len(target) != len(online):
        raise ValueError(f"EMA needs paired parameter lists, got {len(target)} and {len(online)}")
    if target:
        torch._foreach_lerp_(list(target), list(online), float(tau))
