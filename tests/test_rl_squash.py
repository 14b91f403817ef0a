"""The tanh-squashed Gaussian's log-probability is a density in the (scaled) action space."""

import math

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.nets import TanhGaussianActor, squashed_log_prob, tanh_log_det_jacobian, unsquash


def test_stable_log_det_matches_direct_form_and_stays_finite():
    u = torch.linspace(-5, 5, 101, dtype=torch.float64)
    assert torch.allclose(tanh_log_det_jacobian(u), torch.log(1 - torch.tanh(u) ** 2), atol=1e-10)
    big = torch.tensor([-60.0, -30.0, 30.0, 60.0])
    out = tanh_log_det_jacobian(big)
    assert torch.all(torch.isfinite(out))  # log(1 - tanh^2) gives -inf here in float32
    assert torch.allclose(out, 2 * math.log(2) - 2 * big.abs(), atol=1e-4)


@pytest.mark.parametrize(("low", "high"), [(-1.0, 1.0), (-0.5, 2.0)])
def test_1d_density_matches_sample_histogram_and_integrates_to_one(low, high):
    mean, log_std = torch.tensor([[0.4]]), torch.tensor([[math.log(0.8)]])
    half = torch.tensor([(high - low) / 2])
    center = torch.tensor([(high + low) / 2])
    g = torch.Generator().manual_seed(0)
    u = mean + log_std.exp() * torch.randn(400_000, 1, generator=g)
    a = (center + half * torch.tanh(u)).numpy().ravel()

    edges = np.linspace(low, high, 41)
    hist, _ = np.histogram(a, bins=edges, density=True)
    mids = torch.tensor((edges[:-1] + edges[1:]) / 2, dtype=torch.float32).reshape(-1, 1)
    dens = squashed_log_prob(mean, log_std, unsquash(mids, center, half), half).exp().numpy()
    inner = slice(2, -2)  # the end bins hold the density's steep rise to the bounds
    assert np.allclose(hist[inner], dens[inner], rtol=0.05, atol=0.01 / (high - low))

    grid = torch.linspace(low, high, 200_001, dtype=torch.float64)[1:-1].reshape(-1, 1)
    p = squashed_log_prob(
        mean.double(), log_std.double(), unsquash(grid, center.double(), half.double()), half.double()
    ).exp()
    integral = torch.trapezoid(p, grid.ravel()).item()
    assert integral == pytest.approx(1.0, abs=2e-3)
    # The mis-scaled form (no log(half) term) is off by the factor `half`: it fails unless half == 1.
    mis = (squashed_log_prob(mean, log_std, unsquash(mids, center, half), torch.ones(1))).exp().numpy()
    if high - low != 2.0:
        assert not np.allclose(hist[inner], mis[inner], rtol=0.05)


def test_6d_log_prob_is_gaussian_minus_log_abs_det_of_the_squash_jacobian():
    torch.manual_seed(0)
    low = torch.tensor([-1.0, -2.0, -0.5, 0.0, -1.0, -3.0], dtype=torch.float64)
    high = torch.tensor([1.0, 0.0, 0.5, 4.0, 2.0, 3.0], dtype=torch.float64)
    center, half = (high + low) / 2, (high - low) / 2
    mean, log_std = torch.randn(6, dtype=torch.float64), 0.3 * torch.randn(6, dtype=torch.float64)
    for _ in range(5):
        u = mean + log_std.exp() * torch.randn(6, dtype=torch.float64)
        J = torch.autograd.functional.jacobian(lambda x: center + half * torch.tanh(x), u)
        assert torch.allclose(J, torch.diag(torch.diag(J)))  # per-dimension squash
        normal = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum()
        expected = normal - torch.linalg.slogdet(J).logabsdet
        assert torch.allclose(squashed_log_prob(mean, log_std, u, half), expected, atol=1e-9)
        a = center + half * torch.tanh(u)
        assert torch.allclose(unsquash(a, center, half, eps=1e-12), u, atol=1e-6)


def test_actor_sample_log_prob_equals_log_prob_of_the_sampled_action():
    torch.manual_seed(1)
    actor = TanhGaussianActor(5, 6, (32, 32), low=[-2.0] * 6, high=[1.0] * 6)
    z = torch.randn(64, 5)
    a, logp = actor.sample(z, torch.Generator().manual_seed(3))
    assert a.shape == (64, 6) and logp.shape == (64,)
    assert torch.all(a > -2.0) and torch.all(a < 1.0)
    assert torch.allclose(actor.log_prob(z, a), logp, atol=1e-3)
    # Same generator state, same action.
    a2, _ = actor.sample(z, torch.Generator().manual_seed(3))
    assert torch.equal(a, a2)
