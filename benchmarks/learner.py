"""Critic-ensemble learner throughput against Stable-Baselines3's SAC, measured in the same run.

    python benchmarks/learner.py [--threads 2] [--rounds 5] [--seconds 2] [--critics 10] [--utd 8]
                                 [--batch 256] [--obs-dim 64] [--json PATH]

Both learners see state-only inputs (obs `--obs-dim` floats, 6-D action), 256x256 MLPs for actor and
critics, batch 256, and `torch.set_num_threads(--threads)`. Buffers are filled with random transitions
first; only updates are timed, sampling from the buffers included.
- ours: `insertkit.lastmile.rl.sac.train_step` (symmetric 50/50 sampler, plug-type strata) with `--critics`
  LayerNorm critics as one batched module, subset-2 targets, and `--utd` critic updates per actor update
  (the recipe's default, 8), and again with one critic update per actor update (SB3's cadence).
- peer: `stable_baselines3.SAC("MlpPolicy")`, 2 critics (no LayerNorm), `net_arch=[256, 256]`,
  `model.train(gradient_steps=N, batch_size=256)`: one critic, actor and temperature update per step.
Rounds alternate ours and the peer; medians are reported. The result is the per-critic throughput ratio
(critic updates x critics per second, ours / SB3). Goal: >= 3x at the recipe's UTD.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer
from insertkit.lastmile.rl.sac import SACAgent, SACConfig, train_step
from insertkit.lastmile.rl.samplers import SamplerConfig, SymmetricSampler

GOAL_RATIO = 3.0
ACTION_DIM = 6
HIDDEN = (256, 256)
FILL = 20_000


def random_transitions(rng: np.random.Generator, n: int, obs_dim: int) -> dict:
    obs = rng.standard_normal((n, obs_dim)).astype(np.float32)
    next_obs = rng.standard_normal((n, obs_dim)).astype(np.float32)
    return {
        "obs": obs,
        "next_obs": next_obs,
        "action": rng.uniform(-1, 1, (n, ACTION_DIM)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "terminated": rng.random(n) < 0.02,
        "plug_type": rng.integers(0, 2, n),
    }


def build_ours(
    obs_dim: int, critics: int, utd: int, batch: int, seed: int
) -> tuple[SACAgent, SymmetricSampler]:
    rng = np.random.default_rng(seed)
    specs = {"state": FieldSpec((obs_dim,), "float32"), "plug_type": FieldSpec((), "int64")}
    buffers = []
    for _ in range(2):
        t = random_transitions(rng, FILL, obs_dim)
        b = ReplayBuffer(specs, ACTION_DIM, FILL)
        b.add_batch(
            {"state": t["obs"], "plug_type": t["plug_type"]},
            t["action"],
            t["reward"],
            {"state": t["next_obs"], "plug_type": t["plug_type"]},
            t["terminated"],
        )
        buffers.append(b)
    cfg = SACConfig(
        actor_hidden=HIDDEN, critic_hidden=HIDDEN, num_critics=critics, num_min_critics=2, utd_ratio=utd
    )
    agent = SACAgent(StateEncoder([StateKey("state", obs_dim)]), ACTION_DIM, cfg, seed=seed)
    sampler = SymmetricSampler(buffers[0], buffers[1], SamplerConfig(batch_size=batch), seed=seed)
    return agent, sampler


class _StateEnv(gym.Env):
    def __init__(self, obs_dim: int) -> None:
        self.observation_space = gym.spaces.Box(-10, 10, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (ACTION_DIM,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def build_sb3(obs_dim: int, batch: int, seed: int):
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    model = SAC(
        "MlpPolicy",
        _StateEnv(obs_dim),
        batch_size=batch,
        buffer_size=FILL,
        learning_starts=0,
        policy_kwargs={"net_arch": list(HIDDEN), "n_critics": 2},
        device="cpu",
        seed=seed,
        verbose=0,
    )
    model.set_logger(configure(None, []))
    t = random_transitions(np.random.default_rng(seed), FILL, obs_dim)
    buf = model.replay_buffer
    buf.observations[:FILL, 0] = t["obs"]
    buf.next_observations[:FILL, 0] = t["next_obs"]
    buf.actions[:FILL, 0] = t["action"]
    buf.rewards[:FILL, 0] = t["reward"]
    buf.dones[:FILL, 0] = t["terminated"]
    buf.pos, buf.full = 0, True
    return model


def rate(fn: Callable[[], None], units: float, seconds: float) -> tuple[float, float]:
    """(units per wall second, units per CPU second of this process) of `fn`, repeated until `seconds`
    of wall time have passed (at least twice). CPU time is robust to other load on a shared machine."""
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while n < 2 or time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n * units / (time.perf_counter() - t0), n * units / (time.process_time() - c0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0, help="per measurement per round")
    ap.add_argument("--critics", type=int, default=10)
    ap.add_argument("--utd", type=int, default=8)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--obs-dim", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=str, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import stable_baselines3

    ours, ours_sampler = build_ours(args.obs_dim, args.critics, args.utd, args.batch, args.seed)
    ours1, ours1_sampler = build_ours(args.obs_dim, args.critics, 1, args.batch, args.seed)
    sb3 = build_sb3(args.obs_dim, args.batch, args.seed)
    sb3_steps = 8
    runs: dict[str, tuple[Callable[[], None], float]] = {
        f"ours_utd{args.utd}": (lambda: train_step(ours, ours_sampler), args.utd),
        "ours_utd1": (lambda: train_step(ours1, ours1_sampler), 1),
        "sb3": (lambda: sb3.train(gradient_steps=sb3_steps, batch_size=args.batch), sb3_steps),
    }
    for fn, _ in runs.values():  # warm-up
        for _ in range(3):
            fn()
    load_before = os.getloadavg()[0]
    samples: dict[str, dict[str, list[float]]] = {k: {"wall": [], "cpu": []} for k in runs}
    for _ in range(args.rounds):
        for k, (fn, units) in runs.items():
            wall, cpu = rate(fn, units, args.seconds)
            samples[k]["wall"].append(wall)
            samples[k]["cpu"].append(cpu)
    load_after = os.getloadavg()[0]
    n_critics = {f"ours_utd{args.utd}": args.critics, "ours_utd1": args.critics, "sb3": 2}
    med = {clock: {k: statistics.median(v[clock]) for k, v in samples.items()} for clock in ("wall", "cpu")}
    per_critic = {clock: {k: med[clock][k] * n_critics[k] for k in runs} for clock in med}
    ratio = {clock: per_critic[clock][f"ours_utd{args.utd}"] / per_critic[clock]["sb3"] for clock in med}
    ratio1 = {clock: per_critic[clock]["ours_utd1"] / per_critic[clock]["sb3"] for clock in med}

    print(
        f"learner throughput | torch {torch.__version__}, stable-baselines3 {stable_baselines3.__version__}, "
        f"{args.threads} threads, {os.cpu_count()} CPUs, load average {load_before:.1f} -> {load_after:.1f}, "
        f"python {sys.version.split()[0]}"
    )
    print(
        f"obs {args.obs_dim}-D, action {ACTION_DIM}-D, MLPs {HIDDEN}, batch {args.batch}, "
        f"{args.rounds} rounds x {args.seconds:g} s interleaved, medians"
    )
    print(
        f"{'learner':<40}{'critic updates/s':>18}{'x critics':>11}{'critic-updates/s':>18}{'per CPU-s':>12}"
    )
    rows = [
        (f"ours, {args.critics} LN critics, UTD {args.utd}", f"ours_utd{args.utd}"),
        (f"ours, {args.critics} LN critics, UTD 1", "ours_utd1"),
        ("SB3 SAC, 2 critics (1 actor step each)", "sb3"),
    ]
    for label, key in rows:
        print(
            f"{label:<40}{med['wall'][key]:>18.1f}{n_critics[key]:>11d}{per_critic['wall'][key]:>18.1f}"
            f"{per_critic['cpu'][key]:>12.1f}"
        )
    print(
        f"per-critic throughput ratio, ours UTD {args.utd} / SB3: {ratio['wall']:.2f}x wall, "
        f"{ratio['cpu']:.2f}x CPU time (goal >= {GOAL_RATIO:g}x)"
    )
    print(
        f"per-critic throughput ratio, ours UTD 1 / SB3 (same actor cadence): {ratio1['wall']:.2f}x wall, "
        f"{ratio1['cpu']:.2f}x CPU time"
    )
    print(f"goal {'met' if ratio['wall'] >= GOAL_RATIO else 'NOT met'} (wall clock)")
    if load_before > os.cpu_count() * 0.5:
        print(
            f"note: load average {load_before:.1f} on {os.cpu_count()} CPUs; wall-clock rates are unreliable"
        )
    if args.json:
        from insertkit.atomic import atomic_write_json

        atomic_write_json(
            args.json,
            {
                "args": vars(args),
                "samples": samples,
                "median": med,
                "per_critic": per_critic,
                "ratio": ratio,
                "ratio_utd1": ratio1,
                "load_average": [load_before, load_after],
                "torch": torch.__version__,
                "sb3": stable_baselines3.__version__,
            },
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
