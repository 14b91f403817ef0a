"""A short RLPD run (prior + online, UTD > 1, 10 critics, subset-2 targets) measurably improves a small task."""

import numpy as np
import pytest

from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer
from insertkit.lastmile.rl.sac import SACAgent, SACConfig, train_step
from insertkit.lastmile.rl.samplers import SamplerConfig, SymmetricSampler

HORIZON, STEP = 10, 0.25
SPECS = {"s": FieldSpec((4,), "float32"), "plug_type": FieldSpec((), "int64")}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class PointReach:
    """2-D point mass: obs (position, goal), action a 2-D velocity command, reward -|p' - goal|.
    `plug_type` stands in for a category (goal on the left or the right) to stratify the prior on."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self, start=None, goal=None):
        self.p = self.rng.uniform(-1, 1, 2) if start is None else np.asarray(start, float)
        self.g = self.rng.uniform(-1, 1, 2) if goal is None else np.asarray(goal, float)
        self.t = 0
        return self.obs()

    def obs(self):
        return {"s": np.r_[self.p, self.g].astype(np.float32), "plug_type": np.int64(self.g[0] > 0)}

    def step(self, a):
        self.p = np.clip(self.p + STEP * np.clip(a, -1, 1), -1, 1)
        self.t += 1
        return self.obs(), -float(np.linalg.norm(self.p - self.g)), self.t >= HORIZON


def evaluate(agent: SACAgent, episodes: int = 30) -> float:
    env, total = PointReach(np.random.default_rng(1234)), 0.0
    for _ in range(episodes):
        obs, done = env.reset(), False
        while not done:
            obs, r, done = env.step(agent.act(obs, deterministic=True))
            total += r
    return total / episodes


def demonstrations(rng: np.random.Generator, n_episodes: int) -> ReplayBuffer:
    """A noisy scripted reacher, skewed 3:1 toward goals on the left."""
    prior, env = ReplayBuffer(SPECS, 2, n_episodes * HORIZON), PointReach(rng)
    for i in range(n_episodes):
        goal = rng.uniform(-1, 1, 2)
        goal[0] = abs(goal[0]) * (1 if i % 4 == 0 else -1)
        obs, done = env.reset(goal=goal), False
        while not done:
            a = np.clip((env.g - env.p) / STEP + 0.3 * rng.standard_normal(2), -1, 1)
            nxt, r, done = env.step(a)
            prior.add(obs, a, r, nxt, terminated=False, truncated=done)  # time cap: bootstrapped
            obs = nxt
    return prior


def test_short_rlpd_run_improves_point_reaching():
    rng = np.random.default_rng(0)
    cfg = SACConfig(
        actor_hidden=(64, 64),
        critic_hidden=(64, 64),
        num_critics=10,
        num_min_critics=2,
        utd_ratio=2,
        gamma=0.9,
        init_temperature=0.1,
    )
    agent = SACAgent(StateEncoder([StateKey("s", 4)]), 2, cfg, seed=0)
    prior, online = demonstrations(rng, 40), ReplayBuffer(SPECS, 2, 5000)
    sampler = SymmetricSampler(prior, online, SamplerConfig(batch_size=64), seed=0)
    before = evaluate(agent)

    env, obs = PointReach(np.random.default_rng(7)), None
    metrics = {}
    for step in range(800):
        if obs is None:
            obs = env.reset()
        a = agent.act(obs)
        nxt, r, done = env.step(a)
        online.add(obs, a, r, nxt, terminated=False, truncated=done)
        obs = None if done else nxt
        if step >= 64:
            metrics = train_step(agent, sampler)
    after = evaluate(agent)

    assert all(np.isfinite(v) for v in metrics.values())
    assert metrics["online_size"] == 800 and metrics["prior_size"] == 400
    # Seeds 0-2: the initial actor scores about -11 per episode, -2.5 to -2.7 after 800 steps; the
    # noiseless scripted reacher scores -1.9.
    assert after > before + 5.0, (before, after)
    assert after > -3.5, (before, after)
