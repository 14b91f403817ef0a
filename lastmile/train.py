"""Training the learned last-mile policies in the last-mile environment, with the evaluation ladder.

One `Trainer.run()`:

1. builds the policy kind's encoder (state encoder; plus the frozen trunk's view heads for `rlpd` and
   `bc_probe`, or a small port-pose MLP for `gt_pose`) and its learner (the RLPD-configured `SACAgent`,
   or the `GaussianBCPolicy`);
2. loads the prior from a demonstration folder (`lastmile.demos`): each transition through the same
   `Featurizer` the deployed actor uses, images replaced by float16 trunk features, rewards labelled
   with the funnel potential from the privileged fields, actions expressed as actor outputs;
3. SAC kinds: online rounds in `insertkit/LastMile-v0`. An episode starts at a fresh handoff
   (`episode_seed(seed, i)`), the stochastic actor acts; with probability `intervene` (annealed to
   `intervene_final`) the privileged expert takes over after `intervene_after` steps (success seeding,
   `lastmile.intervention`). After each episode, as many `train_step`s (each `utd_ratio` critic updates
   on symmetric 50/50 prior/online batches, stratified by plug type) as the episode had steps. BC: the
   prior alone, `bc_steps` updates, open-loop validation error on held-out demonstration episodes;
4. logs learner health per episode (CSV and TensorBoard), checkpoints at episode boundaries (a resumed
   run repeats the uninterrupted one), exports the deploy actor (TorchScript) next to each checkpoint;
5. evaluates the ladder on fresh trials through the exported artifacts: the geometric base alone, the
   initial actor, the trained actor; writes `ladder.json` and `curves.png`.

Everything random comes from `config.seed`; nothing global is touched.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.atomic import atomic_write_json
from insertkit.errors import InsertkitError
from insertkit.lastmile.bc import BCConfig, GaussianBCPolicy, bc_update
from insertkit.lastmile.demos import DemoSet
from insertkit.lastmile.interface import Handoff
from insertkit.lastmile.intervention import PrivilegedExpert
from insertkit.lastmile.learned import (
    GT_DIM,
    KINDS,
    STATE_DIM,
    BaseConfig,
    BCHead,
    Featurizer,
    LearnedLastMile,
    PolicyKind,
    export_actor,
)
from insertkit.lastmile.nets import ObservationEncoder, StateEncoder, StateKey, VisualEncoder, seeded
from insertkit.lastmile.replay import FieldSpec, ReplayBuffer
from insertkit.lastmile.rewards import label_transitions
from insertkit.lastmile.sac import (
    SACAgent,
    SACConfig,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
    train_step,
)
from insertkit.lastmile.samplers import SamplerConfig, SymmetricSampler
from insertkit.sim.env import LastMileConfig, LastMileEnv
from insertkit.sim.scoring import FULL_INSERTION_SCORE, WRONG_PORT_SCORE, partial_insertion, proximity_score
from insertkit.transforms import Mat4, make_T, so3_exp, translation

EPISODES_CSV = "episodes.csv"
LEARNER_CSV = "learner.csv"
EVAL_SEED_OFFSET = 1_000_003  # evaluation trials never coincide with training ones


class TrainingError(InsertkitError, ValueError):
    """A training run cannot start as configured (names the field and the fix)."""


@dataclass(frozen=True)
class TrainConfig:
    policy: str = "rlpd"
    handoff: float = 0.04  # m
    steps: int = 3000  # online env steps (SAC) or gradient steps (BC)
    seed: int = 0
    image_size: int = 64
    max_episode_steps: int = 260  # 13 s: an SFP descent from 4 cm plus the 1 s touch event
    residual: bool | None = None  # None: the kind's default (residual_sac only)
    base: BaseConfig = BaseConfig()
    sac: SACConfig = SACConfig()
    batch_size: int = 256
    warmup_steps: int = 200  # online transitions before the first update
    intervene: float = 0.5  # probability of a privileged takeover per online episode (0: the research's RLPD)
    intervene_final: float = 0.1  # ... annealed linearly to this over the run
    intervene_after: int = 30  # actor steps before the takeover
    inhand_noise: tuple[float, float] = (0.0003, 0.005)  # m, rad: sigma of the in-hand estimate's error
    handoff_noise: float = 0.0005  # m: sigma of the lateral handoff error (LastMileConfig.handoff_noise)
    checkpoint_every: int = 10  # episodes
    eval_episodes: int = 50
    round_episodes: int = 5  # episodes per "round" of the seats-per-round curve
    bc: BCConfig = BCConfig()
    bc_validation_fraction: float = 0.1
    state_latent: int = 64
    visual_latent: int = 128
    # Residual kinds start as the base: the actor's mean head at zero and a small exploration noise
    # (std exp(-1.5) = 0.22, i.e. 0.13 mm per step), so the first episodes seat as often as geometric.
    residual_init_log_std: float = -1.5
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.policy not in KINDS:
            raise TrainingError(
                f"TrainConfig.policy {self.policy!r} is not known; use one of {sorted(KINDS)}"
            )
        if not 0.0 <= self.handoff <= 0.1:
            raise TrainingError(f"TrainConfig.handoff {self.handoff}: use a standoff in [0, 0.1] m")
        for name in ("steps", "max_episode_steps", "batch_size", "checkpoint_every", "round_episodes"):
            if int(getattr(self, name)) < 1:
                raise TrainingError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_episodes < 0 or self.warmup_steps < 0:
            raise TrainingError("TrainConfig.eval_episodes and warmup_steps must be >= 0")
        for name in ("intervene", "intervene_final"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise TrainingError(f"TrainConfig.{name} must be a probability in [0, 1]")

    @property
    def kind(self) -> PolicyKind:
        return KINDS[self.policy]

    @property
    def is_residual(self) -> bool:
        return self.kind.residual if self.residual is None else bool(self.residual)

    def env_config(self) -> LastMileConfig:
        return LastMileConfig(
            image_size=self.image_size,
            handoff=self.handoff,
            max_steps=self.max_episode_steps,
            handoff_noise=self.handoff_noise,
        )

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


# --- pieces -------------------------------------------------------------------------------------------
def episode_seed(seed: int, episode: int, salt: int = 0) -> int:
    return int(np.random.default_rng([seed, episode, salt]).integers(2**31))


def build_encoder(
    kind: PolicyKind,
    trunk: nn.Module | None,
    trunk_channels: int | None,
    seed: int,
    state_latent: int = 64,
    visual_latent: int = 128,
) -> ObservationEncoder:
    """The kind's shared encoder: state (+ plug type) MLP; the frozen trunk's view heads; a port MLP."""
    with seeded(seed):
        parts: dict[str, nn.Module] = {
            "state": StateEncoder(
                [StateKey("state", STATE_DIM), StateKey("plug_type", 2, discrete=True)],
                out_dim=state_latent,
                hidden=(128,),
            )
        }
        if kind.images:
            if trunk is None or trunk_channels is None:
                raise TrainingError(
                    f"policy {kind.name!r} reads images: pass the frozen trunk and its channels"
                )
            parts["vision"] = VisualEncoder(trunk, int(trunk_channels), latent_dim=visual_latent)
        if kind.gt_pose:
            parts["gt"] = StateEncoder([StateKey("gt", GT_DIM)], out_dim=32, hidden=(64,))
    return ObservationEncoder(parts)


def obs_specs(kind: PolicyKind, feature_shape: tuple[int, ...] | None) -> dict[str, FieldSpec]:
    specs = {"state": FieldSpec((STATE_DIM,), "float32"), "plug_type": FieldSpec((), "int64")}
    if kind.images:
        assert feature_shape is not None
        specs["features"] = FieldSpec(tuple(feature_shape), "float16")
    if kind.gt_pose:
        specs["gt"] = FieldSpec((GT_DIM,), "float32")
    return specs


def training_handoff(
    env: LastMileEnv, rng: np.random.Generator, inhand_noise: tuple[float, float]
) -> Handoff:
    """What the staged pipeline would hand over at the env's handoff: the commanded TCP target, an in-hand
    estimate (the true grasp with an estimation error of `inhand_noise`) and the port estimate that
    geometry would have believed (the port on that estimate's axis). No ground truth beyond that."""
    cell, cfg = env.cell, env.config
    assert cell is not None
    pos, rot = inhand_noise
    tcp_T_tip = cell.tcp_T_tip_true @ make_T(so3_exp(rng.normal(0.0, rot, 3)), rng.normal(0.0, pos, 3))
    world_T_tcp = env.commanded_world_T_tcp
    E = cell.entrance_depth()
    world_T_port = world_T_tcp @ tcp_T_tip @ translation(0.0, 0.0, cfg.handoff + E)
    cov = np.diag([pos**2] * 3 + [rot**2] * 3)
    return Handoff(
        standoff=cfg.handoff,
        world_T_tcp=world_T_tcp,
        world_T_port=world_T_port,
        port_cov=cov,
        tcp_T_tip=tcp_T_tip,
        entrance_depth=E,
        plug_type=cell.plug_type,
        policy_dt=cfg.policy_dt,
        action_scale=tuple(cfg.action_scale),
        gains=cfg.gains,
    )


def tier3_of(cell) -> tuple[float, str]:
    """The challenge's Tier 3 of the cell's current state, as if the policy returned now."""
    event = cell.event
    if event is not None:
        task = cell.task
        right = (event.module, event.port) == (task.target_module_name, task.port_name)
        return (FULL_INSERTION_SCORE, "full") if right else (WRONG_PORT_SCORE, "wrong_port")
    port = cell.port().world_T_port
    E = cell.entrance_depth()
    entrance = (port @ translation(0, 0, -E))[:3, 3]
    tip = cell.world_T_tip()[:3, 3]
    partial = partial_insertion(tip, port[:3, 3], entrance, E)
    if partial is not None:
        return partial.score, "partial"
    d0 = float(np.linalg.norm(cell.world_T_tip_start[:3, 3] - port[:3, 3]))
    return proximity_score(float(np.linalg.norm(tip - port[:3, 3])), d0, E), "proximity"


@dataclass
class EpisodeResult:
    index: int
    plug_type: str
    insertion: str
    tier3: float
    tier3_kind: str
    ret: float
    steps: int
    intervened: bool
    lateral_mm: float
    depth_mm: float
    transitions: list[tuple] = field(default_factory=list, repr=False)

    def row(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "transitions"}


# --- the online episode ----------------------------------------------------------------------------
class Rollout:
    """Runs last-mile episodes in the env with a Featurizer and an actor function (module docstring)."""

    def __init__(self, config: TrainConfig, features_fn: Callable[[NDArray[np.uint8]], Any] | None) -> None:
        self.config = config
        self.env = LastMileEnv(config.env_config())
        self.features_fn = features_fn

    def close(self) -> None:
        self.env.close()

    def _inputs(self, feat: Featurizer, obs, truth: Mat4, use_features: bool) -> dict[str, Any]:
        features = None
        if use_features and feat.kind.images and self.features_fn is not None:
            features = self.features_fn(obs["images"])
        return feat.inputs(obs, world_T_port=truth, features=features)

    def episode(
        self,
        index: int,
        actor: Callable[[Mapping[str, Any]], NDArray[np.float64]],
        featurizer: Featurizer,
        seed: int,
        intervene_after: int | None = None,
        record: bool = True,
        port_truth: bool = True,
        use_features: bool = True,
    ) -> EpisodeResult:
        """One episode from a fresh handoff. `actor(inputs) -> actor action`; with `intervene_after`, the
        privileged expert acts from that step on. `port_truth`: gt_pose reads the true port pose.
        `use_features`: image kinds get trunk features (the learner); False: raw images (a deployed actor)."""
        rng = np.random.default_rng([seed, index, 7])
        obs, info = self.env.reset(seed=episode_seed(seed, index))
        cell = self.env.cell
        handoff = training_handoff(self.env, rng, self.config.inhand_noise)
        featurizer.reset(handoff)
        truth = cell.port().world_T_port if port_truth else handoff.world_T_port
        x = self._inputs(featurizer, obs, truth, use_features)
        expert: PrivilegedExpert | None = None
        transitions: list[tuple] = []
        ret = 0.0
        while True:
            if intervene_after is not None and expert is None and featurizer.k >= intervene_after:
                expert = PrivilegedExpert()
                expert.start(cell, self.env.config.policy_dt)
            if expert is not None:
                a_env = expert.act(cell, self.env.commanded_world_T_tcp, self.env.config.action_scale)
                a_actor = featurizer.to_actor_action(a_env)
            else:
                a_actor = np.asarray(actor(x), np.float32)
                a_env = featurizer.compose(a_actor)
            obs, reward, terminated, truncated, info = self.env.step(a_env)
            featurizer.advance()
            ret += reward
            x2 = self._inputs(featurizer, obs, truth, use_features)
            if record:
                transitions.append((x, a_actor, reward, x2, terminated, truncated))
            x = x2
            if terminated or truncated:
                break
        tier3, kind = tier3_of(cell)
        return EpisodeResult(
            index,
            cell.plug_type,
            info["insertion"],
            float(tier3),
            kind,
            float(ret),
            featurizer.k,
            expert is not None,
            info["lateral_error_m"] * 1e3,
            info["depth_m"] * 1e3,
            transitions,
        )


@torch.no_grad()
def start_at_base(actor_mlp: nn.Module, log_std: float) -> None:
    """Zero the mean rows of the actor's last layer and set its log-std bias: a residual policy that
    starts as its base (mean 0) with small exploration noise."""
    last = [m for m in actor_mlp.modules() if isinstance(m, nn.Linear)][-1]
    half = last.out_features // 2
    last.weight[:half].zero_()
    last.bias[:half].zero_()
    last.weight[half:].mul_(0.01)
    last.bias[half:].fill_(float(log_std))


def add_transitions(buffer: ReplayBuffer, transitions: list[tuple]) -> None:
    for x, a, r, x2, term, trunc in transitions:
        buffer.add(x, a, r, x2, term, trunc)


# --- the prior from demonstrations ----------------------------------------------------------------
def prior_from_demos(
    path: str | os.PathLike[str],
    config: TrainConfig,
    features_fn: Callable[[NDArray[np.uint8]], Any] | None,
    feature_shape: tuple[int, ...] | None,
) -> ReplayBuffer:
    """Every demonstration transition as the policy would have seen and done it (module docstring)."""
    demos = DemoSet(path)
    if tuple(demos.action_scale) != tuple(config.env_config().action_scale):
        raise TrainingError(
            f"{path}: demonstrations use action scale {demos.action_scale}, training uses "
            f"{config.env_config().action_scale}; record them with the same scale"
        )
    kind = config.kind
    rows: list[tuple] = []
    for shard in demos.shards():
        rewards = label_transitions(
            shard["priv_tip_in_port"][shard["obs_index"]],
            shard["priv_tip_in_port"][shard["next_obs_index"]],
            shard["obs_plug_type"][shard["obs_index"]],
            [("none", "correct", "wrong")[int(v)] for v in shard["priv_insertion"]],
            shard["terminated"],
        )
        ep_of_row = {int(e): k for k, e in enumerate(shard["episode_index"])}
        for ep in np.unique(shard["episode"]):
            sel = np.flatnonzero(shard["episode"] == ep)
            sel = sel[np.argsort(shard["obs_step"][shard["obs_index"][sel]])]
            rows += _demo_episode_rows(
                shard, sel, ep_of_row[int(ep)], rewards, config, features_fn, demos.action_scale
            )
    if not rows:
        raise TrainingError(f"{path}: the demonstration folder holds no transitions")
    buffer = ReplayBuffer(obs_specs(kind, feature_shape), 6, len(rows))
    add_transitions(buffer, rows)
    return buffer


DEMO_OBS = ("images", "ft", "tcp_pose", "tcp_vel", "plug_type")


def _demo_episode_rows(
    shard: Mapping[str, NDArray],
    sel: NDArray[np.int64],
    k: int,
    rewards: NDArray[np.float32],
    config: TrainConfig,
    features_fn: Callable[[NDArray[np.uint8]], Any] | None,
    action_scale: tuple[float, float],
) -> list[tuple]:
    """One demonstration episode's transitions (rows `sel`, in order) through a fresh Featurizer."""
    kind = config.kind
    first = shard["obs_index"][sel[0]]
    world_T_port = shard["episode_world_T_port"][k]
    handoff = Handoff(
        standoff=float(max(shard["priv_standoff"][first], 0.0)),
        world_T_tcp=shard["cmd_world_T_tcp"][first],
        world_T_port=world_T_port,
        port_cov=np.eye(6),
        tcp_T_tip=shard["episode_tcp_T_tip"][k],
        entrance_depth=float(shard["episode_entrance_depth"][k]),
        plug_type=("sfp", "sc")[int(shard["obs_plug_type"][first])],
        action_scale=action_scale,
    )
    feat = Featurizer(kind, config.base, config.is_residual)
    feat.reset(handoff)

    def inputs(i: int) -> dict[str, Any]:
        o = {f: shard[f"obs_{f}"][i] for f in DEMO_OBS}
        feats = features_fn(o["images"]) if kind.images and features_fn is not None else None
        return feat.inputs(o, world_T_port=world_T_port, features=feats)

    rows = []
    x = inputs(first)
    for r in sel:
        a = feat.to_actor_action(shard["action"][r])
        feat.advance()
        x2 = inputs(shard["next_obs_index"][r])
        rows.append((x, a, float(rewards[r]), x2, bool(shard["terminated"][r]), bool(shard["truncated"][r])))
        x = x2
    return rows


def episode_ids_of(buffer: ReplayBuffer) -> NDArray[np.int64]:
    """Episode index per prior row, from the start-relative pose resetting to zero (rows are in order)."""
    rel = buffer.column("obs/state")[:, 6:12]
    starts = np.flatnonzero(np.all(np.abs(rel) < 1e-6, axis=1))
    ids = np.zeros(len(buffer), np.int64)
    ids[starts] = 1
    return np.cumsum(ids)


# --- the trainer -----------------------------------------------------------------------------------
class Trainer:
    """See the module docstring. `trunk` is the frozen image trunk (B, 3, H, W) -> (B, C, h, w) for the
    image kinds (the CLI passes the tracker's ResNet18-GN); `prior` a demonstration folder."""

    def __init__(
        self,
        config: TrainConfig,
        logdir: str | os.PathLike[str],
        prior: str | os.PathLike[str] | None = None,
        trunk: nn.Module | None = None,
        trunk_channels: int | None = None,
        progress: Callable[[str, dict[str, Any]], None] | None = None,
    ) -> None:
        self.config = c = config
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.progress = progress or (lambda event, data: None)
        if c.threads:
            torch.set_num_threads(int(c.threads))
        kind = c.kind
        if kind.learner == "bc" and prior is None:
            raise TrainingError(
                "--policy bc_probe clones demonstrations: pass --prior DIR (insertkit demos record)"
            )
        self.encoder = build_encoder(kind, trunk, trunk_channels, c.seed, c.state_latent, c.visual_latent)
        self.feature_shape: tuple[int, ...] | None = None
        if kind.images:
            vision = self.encoder.parts["vision"]
            with torch.no_grad():
                f = vision.features(torch.zeros(1, 3, c.image_size, c.image_size, 3, dtype=torch.uint8))
            self.feature_shape = tuple(int(s) for s in f.shape[1:])
        self.prior = self._load_prior(prior)
        self.rollout = Rollout(c, self._features if kind.images else None)

    # trunk features of one observation's images, float16 like the buffers
    @torch.no_grad()
    def _features(self, images: NDArray[np.uint8]) -> NDArray[np.float16]:
        vision = self.encoder.parts["vision"]
        return vision.features(torch.from_numpy(np.asarray(images)[None]))[0].numpy().astype(np.float16)

    def _load_prior(self, prior: str | os.PathLike[str] | None) -> ReplayBuffer | None:
        if prior is None:
            return None
        cached = self.logdir / "prior.npz"
        if cached.is_file():
            return ReplayBuffer.load(cached)
        t0 = time.perf_counter()
        buf = prior_from_demos(
            prior, self.config, self._features if self.config.kind.images else None, self.feature_shape
        )
        buf.save(cached)
        self.progress("prior", {"transitions": len(buf), "seconds": time.perf_counter() - t0})
        return buf

    # --- SAC -----------------------------------------------------------------------------------------
    def _agent(self) -> SACAgent:
        agent = SACAgent(self.encoder, 6, self.config.sac, self.config.seed)
        if self.config.is_residual:
            start_at_base(agent.actor.net, self.config.residual_init_log_std)
        return agent

    def _sampler(self, online: ReplayBuffer) -> SymmetricSampler:
        c = self.config
        fraction = 0.5 if self.prior is not None else 0.0
        strata = (0, 1)
        stratify: str | None = "plug_type"
        if self.prior is not None:
            present = set(np.unique(self.prior.column("obs/plug_type")).tolist())
            if present != {0, 1}:
                stratify = None  # one plug type only: nothing to balance
        cfg = SamplerConfig(
            batch_size=c.batch_size, prior_fraction=fraction, stratify_key=stratify, strata=strata
        )
        return SymmetricSampler(self.prior, online, cfg, c.seed + 1)

    def _intervention_p(self, env_steps: int) -> float:
        c = self.config
        frac = min(1.0, env_steps / max(1, c.steps))
        return c.intervene + (c.intervene_final - c.intervene) * frac

    def export(
        self, name: str, agent: SACAgent | None = None, bc: GaussianBCPolicy | None = None, **prov: Any
    ) -> Path:
        c = self.config
        if agent is not None:
            encoder, head, head_kind = agent.encoder, agent.actor, "sac"
        else:
            assert bc is not None
            encoder, head, head_kind = bc.encoder, BCHead(bc.head), "bc"
        return export_actor(
            self.logdir / name,
            encoder,
            head,
            head_kind,
            c.kind,
            c.is_residual,
            c.base,
            c.image_size,
            tuple(c.env_config().action_scale),
            {"policy": c.policy, "seed": c.seed, **prov},
        )

    def run(self) -> dict[str, Any]:
        c = self.config
        atomic_write_json(self.logdir / "config.json", c.to_json())
        if c.kind.learner == "bc":
            summary = self._run_bc()
        else:
            summary = self._run_sac()
        summary["ladder"] = self.ladder()
        atomic_write_json(self.logdir / "ladder.json", summary["ladder"])
        from insertkit.lastmile.curves import plot_curves

        plot_curves(self.logdir)
        self.rollout.close()
        return summary

    def _run_sac(self) -> dict[str, Any]:
        c = self.config
        agent = self._agent()
        online = ReplayBuffer(obs_specs(c.kind, self.feature_shape), 6, c.steps + c.max_episode_steps)
        sampler = self._sampler(online)
        ckpt_dir = self.logdir / "checkpoints"
        episode, env_steps = 0, 0
        if latest_checkpoint(ckpt_dir) is not None:
            ck = load_checkpoint(ckpt_dir, agent)
            online = ck.buffers["online"]
            sampler = self._sampler(online)
            sampler.load_state_dict(ck.sampler_state)
            episode, env_steps = int(ck.extra["episode"]), int(ck.extra["env_steps"])
            self.progress("resume", {"episode": episode, "env_steps": env_steps})
        else:
            _truncate(self.logdir / EPISODES_CSV)
            _truncate(self.logdir / LEARNER_CSV)
            self.export("deploy_initial", agent, stage="initial")
        writer = _tensorboard(self.logdir)
        feat = Featurizer(c.kind, c.base, c.is_residual)
        while env_steps < c.steps:
            rng = np.random.default_rng([c.seed, episode, 11])
            intervene = rng.random() < self._intervention_p(env_steps)
            res = self.rollout.episode(
                episode,
                lambda x: agent.act(x),
                feat,
                c.seed,
                intervene_after=c.intervene_after if intervene else None,
            )
            add_transitions(online, res.transitions)
            env_steps += res.steps
            metrics: dict[str, float] = {}
            if len(online) >= c.warmup_steps:
                acc: dict[str, list[float]] = {}
                for _ in range(res.steps):
                    for k, v in train_step(agent, sampler).items():
                        acc.setdefault(k, []).append(v)
                metrics = {k: float(np.mean(v)) for k, v in acc.items()}
            episode += 1
            row = {**res.row(), "env_steps": env_steps, "alpha": agent.alpha}
            _append_csv(self.logdir / EPISODES_CSV, row)
            if metrics:
                _append_csv(
                    self.logdir / LEARNER_CSV, {"episode": episode, "env_steps": env_steps, **metrics}
                )
            _log_tb(writer, env_steps, row, metrics)
            self.progress(
                "episode", {**row, **{k: metrics[k] for k in ("q_mean", "target_q_mean") if k in metrics}}
            )
            if episode % c.checkpoint_every == 0 or env_steps >= c.steps:
                extra = {"episode": episode, "env_steps": env_steps}
                save_checkpoint(ckpt_dir, agent, {"online": online}, sampler, extra)
                self.export("deploy", agent, stage="trained", episode=episode, env_steps=env_steps)
        if writer is not None:
            writer.close()
        self.agent = agent
        return {"episodes": episode, "env_steps": env_steps}

    # --- BC --------------------------------------------------------------------------------------------
    def _run_bc(self) -> dict[str, Any]:
        c = self.config
        assert self.prior is not None
        with seeded(c.seed):
            policy = GaussianBCPolicy(self.encoder, 6, c.bc)
        self.export("deploy_initial", bc=policy, stage="initial")
        ids = episode_ids_of(self.prior)
        rng = np.random.default_rng(c.seed)
        episodes = np.unique(ids)
        n_val = max(1, round(len(episodes) * c.bc_validation_fraction)) if len(episodes) > 1 else 0
        val_eps = set(rng.choice(episodes, n_val, replace=False).tolist()) if n_val else set()
        val = np.flatnonzero(np.isin(ids, list(val_eps)))
        train = np.flatnonzero(~np.isin(ids, list(val_eps)))
        params = [p for p in policy.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=c.bc.lr)
        _truncate(self.logdir / LEARNER_CSV)
        writer = _tensorboard(self.logdir)
        lin, rot = c.env_config().action_scale
        unit = np.array([lin] * 3 + [rot] * 3, np.float32)
        for step in range(1, c.steps + 1):
            idx = train[rng.integers(0, len(train), c.batch_size)]
            b = self.prior.gather(idx)
            m = bc_update(policy, opt, b)
            if step % 50 == 0 or step == c.steps:
                if len(val):
                    m.update(_bc_validation(policy, self.prior.gather(val), unit))
                _append_csv(self.logdir / LEARNER_CSV, {"step": step, **m})
                _log_tb(writer, step, {}, m)
                self.progress("bc", {"step": step, **m})
        if writer is not None:
            writer.close()
        self.export("deploy", bc=policy, stage="trained", steps=c.steps)
        self.bc = policy
        return {"steps": c.steps, "validation_episodes": len(val_eps)}

    # --- the ladder -------------------------------------------------------------------------------------
    def ladder(self) -> dict[str, Any]:
        """Geometric base alone vs the initial actor vs the trained actor, on the same fresh trials."""
        c = self.config
        out: dict[str, Any] = {"episodes": c.eval_episodes, "handoff_m": c.handoff, "seed": c.seed}
        if c.eval_episodes == 0:
            return out
        rungs = {
            "geometric": (lambda x: np.zeros(6), Featurizer(KINDS["residual_sac"], c.base, residual=True)),
        }
        for name in ("initial", "trained"):
            deployed = LearnedLastMile(self.logdir / ("deploy_initial" if name == "initial" else "deploy"))
            rungs[name] = (deployed.actor_action, deployed.featurizer)
        for name, (actor, feat) in rungs.items():
            results = [
                self.rollout.episode(
                    i, actor, feat, c.seed + EVAL_SEED_OFFSET, record=False, use_features=False
                )
                for i in range(c.eval_episodes)
            ]
            out[name] = ladder_row(results)
            self.progress("eval", {"rung": name, **out[name]})
        return out


def ladder_row(results: list[EpisodeResult]) -> dict[str, Any]:
    full = sum(r.tier3_kind == "full" for r in results)
    partial = sum(r.tier3_kind == "partial" for r in results)
    by_plug = {}
    for plug in ("sfp", "sc"):
        sel = [r for r in results if r.plug_type == plug]
        if sel:
            by_plug[plug] = {
                "n": len(sel),
                "full": sum(r.tier3_kind == "full" for r in sel),
                "mean_tier3": float(np.mean([r.tier3 for r in sel])),
            }
    return {
        "n": len(results),
        "full": full,
        "partial": partial,
        "wrong_port": sum(r.tier3_kind == "wrong_port" for r in results),
        "mean_tier3": float(np.mean([r.tier3 for r in results])),
        "by_plug": by_plug,
    }


@torch.no_grad()
def _bc_validation(
    policy: GaussianBCPolicy, batch: Mapping[str, Any], unit: NDArray[np.float32]
) -> dict[str, float]:
    obs = {k: torch.as_tensor(v) for k, v in batch["obs"].items()}
    mean, _ = policy(obs)
    err = (mean.numpy() - batch["action"]) * unit
    return {
        "val_mse_m2": float(np.mean(err[:, :3] ** 2)),
        "val_rms_mm": float(np.sqrt(np.mean(err[:, :3] ** 2)) * 1e3),
    }


# --- logging --------------------------------------------------------------------------------------
def _truncate(path: Path) -> None:
    if path.exists():
        path.unlink()


def _append_csv(path: Path, row: Mapping[str, Any]) -> None:
    new = not path.exists()
    if not new:
        with path.open() as f:
            header = next(csv.reader(f))
        if header != list(row):
            raise TrainingError(f"{path}: its columns differ from this run's; use a fresh --logdir")
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


def _tensorboard(logdir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency; a broken install only loses the TB logs
        return None
    return SummaryWriter(str(logdir / "tb"))


def _log_tb(writer, step: int, row: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
    if writer is None:
        return
    for k in ("tier3", "ret", "steps"):
        if k in row:
            writer.add_scalar(f"episode/{k}", float(row[k]), step)
    if "insertion" in row:
        writer.add_scalar("episode/seated", float(row["insertion"] == "correct"), step)
    for k, v in metrics.items():
        writer.add_scalar(f"learner/{k}", v, step)


__all__ = [
    "EpisodeResult",
    "Rollout",
    "TrainConfig",
    "Trainer",
    "TrainingError",
    "build_encoder",
    "ladder_row",
    "prior_from_demos",
    "tier3_of",
    "training_handoff",
]
