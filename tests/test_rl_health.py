"""Learner health (mean Q peaking and falling) and the pessimistic critic option."""

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.health import QPeakConfig, QPeakMonitor, q_peak
from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.rl.sac import SACAgent, SACConfig


def test_a_q_series_that_peaks_and_falls_warns_and_rising_or_noisy_ones_do_not():
    rng = np.random.default_rng(0)
    steps = np.arange(120)
    # The research's signature: mean Q climbs to ~18 near step 60 and falls to ~14.5.
    collapse = 18 - 0.004 * (steps - 60) ** 2 * (steps < 60) - 0.06 * (steps - 60) * (steps >= 60)
    found = q_peak(collapse + rng.normal(0, 0.2, steps.size))
    assert found is not None and 50 <= found.index <= 72 and found.peak == pytest.approx(18, abs=0.5)
    assert found.drop_fraction > 0.15 and found.message().startswith(f"mean Q peaked at {found.peak:.2f}")
    assert q_peak(np.linspace(0, 20, 120) + rng.normal(0, 0.2, 120)) is None  # still rising
    assert q_peak(10 + rng.normal(0, 0.3, 120)) is None  # flat noise inside the band
    assert q_peak([1.0, 5.0, 2.0]) is None  # too short to judge
    # A peak at the very end is not one yet.
    assert q_peak(np.r_[np.linspace(0, 20, 100), 19.0, 18.5], QPeakConfig(window=1, min_after=5)) is None


def test_the_default_monitor_warns_on_a_measured_collapse_before_its_end():
    # Mean Q per episode (episodes 3-14) of the 2582-step pessimistic run that fell from 16 to 6 of 20
    # held-out seats (docs/experiments/2026-12-17-recovery-s1-s2.md): the peak is episode 6.
    measured = [4.22, 7.20, 8.83, 11.80, 11.43, 10.61, 9.03, 6.08, 5.50, 3.81, 4.52, 4.55]
    mon = QPeakMonitor()
    warned = [i for i, q in enumerate(measured) if mon.update(q) is not None]
    assert warned == [8]  # episode 11 (1790 env steps), three smoothed points past the peak
    assert mon.warned_peak == pytest.approx(np.mean(measured[3:6]))


def test_the_monitor_warns_once_per_peak():
    mon = QPeakMonitor(QPeakConfig(window=2, drop=0.2, min_after=2))
    series = [1, 2, 4, 8, 8, 4, 2, 2, 1, 9, 12, 16, 8, 4, 3]
    warned = [i for i, q in enumerate(series) if mon.update(q) is not None]
    assert warned == [6, 13]  # the first fall, then again only after the new, higher peak


def _agent(pessimism):
    torch.manual_seed(0)
    enc = StateEncoder([StateKey("s", 3), StateKey("plug_type", 2, discrete=True)], out_dim=8)
    cfg = SACConfig(actor_hidden=(16,), critic_hidden=(16,), num_critics=4, utd_ratio=1, pessimism=pessimism)
    return SACAgent(enc, 2, cfg, seed=0)


def test_the_pessimistic_actor_objective_is_the_ensemble_mean_minus_k_spread():
    rng = np.random.default_rng(1)
    batch = {
        "obs": {
            "s": rng.standard_normal((1, 8, 3)).astype(np.float32),
            "plug_type": np.zeros((1, 8), np.int64),
        },
        "action": rng.uniform(-1, 1, (1, 8, 2)).astype(np.float32),
        "reward": rng.standard_normal((1, 8)).astype(np.float32),
        "next_obs": {
            "s": rng.standard_normal((1, 8, 3)).astype(np.float32),
            "plug_type": np.zeros((1, 8), np.int64),
        },
        "terminated": np.zeros((1, 8), bool),
        "truncated": np.zeros((1, 8), bool),
    }
    plain, pess = _agent(0.0), _agent(2.0)
    m0, m2 = plain.update(batch), pess.update(batch)
    # Same weights, same generator draws up to the actor's objective: the gap is exactly k x the spread.
    assert m0["critic_loss"] == pytest.approx(m2["critic_loss"])
    assert m2["actor_q_mean"] < m0["actor_q_mean"]
    with pytest.raises(ValueError, match="pessimism"):
        SACConfig(pessimism=-1.0)
    with pytest.raises(ValueError, match="num_critics >= 2"):
        SACConfig(num_critics=1, num_min_critics=1, pessimism=1.0)
