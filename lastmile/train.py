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
5. evaluates the ladder on fresh trials through the exported artifacts: the axial base descent alone
   (`axial_base`), the initial actor, the trained actor, or any plugin by name (`geometric`, `search`);
   writes `ladder.json` and `curves.png`. The ladder's handoffs are simulated from the true port and grasp
   plus noise, so every rung is labelled `privileged` (the deployable figure is the staged pipeline's,
   `insertkit episode --policy NAME --policy-path RUN/deploy`).

The prior is cached in `prior.npz`, keyed by everything it is built from (`prior.json`: the demonstration
folder's contents or the recording policy and its options, the trunk's weights, the featurizer, the
seed); other inputs rebuild it. A resumed run keeps the replay ring and the intervention anneal its
first `steps` sized (a different `--steps` extends or shortens the run; it does not resize them).

Everything random comes from `config.seed`; nothing global is touched.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.atomic import atomic_write_json
from insertkit.errors import InsertkitError
from insertkit.lastmile import registry
from insertkit.lastmile.bc import BCConfig, GaussianBCPolicy, bc_update
from insertkit.lastmile.dagger import DaggerConfig, dagger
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
from insertkit.lastmile.prior import (
    PRIOR_CACHE_VERSION,
    add_transitions,
    demo_identity,
    episode_ids_of,
    load_cached_prior,
    module_sha256,
    obs_specs,
    prior_cache_key,
    prior_from_demos,
    recorded_prior,
    save_cached_prior,
)
from insertkit.lastmile.replay import ReplayBuffer
from insertkit.lastmile.rollout import (
    EpisodeResult,
    ExpertTakeover,
    PluginTakeover,
    Rollout,
    Takeover,
    ladder_row,
)
from insertkit.lastmile.runlog import append_csv, log_scalars, tensorboard_writer, truncate
from insertkit.lastmile.sac import (
    SACAgent,
    SACConfig,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
    train_step,
)
from insertkit.lastmile.samplers import SamplerConfig, SymmetricSampler
from insertkit.lastmile.warmstart import WarmStartConfig, warm_start
from insertkit.sim.env import LastMileConfig

EPISODES_CSV = "episodes.csv"
LEARNER_CSV = "learner.csv"
WARM_START_JSON = "warm_start.json"
EVAL_SEED_OFFSET = 1_000_003  # evaluation trials never coincide with training ones
EXPERT_SEED_OFFSET = 2_000_003  # nor do the expert prior's
DAGGER_SEED_OFFSET = 3_000_003  # nor the DAgger rounds' episodes
# Rungs that are not plugins: the axial base descent alone (a residual's base, not the `geometric`
# plugin, which a rung of that name runs), the exported initial and trained actors.
BUILTIN_RUNGS = ("axial_base", "initial", "trained")
# The ladder runs in the last-mile env, whose handoff is simulated from the true port and grasp plus noise
# (`rollout.training_handoff`): privileged inputs (labels of `episodes.privileged`) for every rung.
LADDER_PRIVILEGED = ("port truth", "plug truth")
LADDER_HANDOFF = (
    "simulated from the true port and grasp plus noise (insertkit/LastMile-v0); the deployable figure is "
    "`insertkit episode --policy NAME --policy-path RUN/deploy`"
)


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
    # Initial temperature 0.01 (HIL-SERL's robot setting) instead of RLPD's 1.0 for state tasks: the dense
    # rewards here are ~0.1 per step, and at alpha = 1 the entropy bonus dominated them; the residual
    # actor's log-std ran to its maximum and the plug random-walked 30+ mm off the axis.
    sac: SACConfig = SACConfig(init_temperature=0.01)
    warm_start: WarmStartConfig = WarmStartConfig()  # offline BC of the actor + critic warm-up (prior)
    # DAgger rounds between the cloning and the critic warm-up, labelled by `prior_policy` in shadow.
    dagger: DaggerConfig = DaggerConfig()
    # The prior's demonstrations start from a simulated handoff estimate (`inhand_noise`), as online
    # episodes do; False: from the truth (the research's prior).
    prior_estimate: bool = True
    # Without --prior: this many episodes of the privileged expert (`lastmile.intervention`) from fresh
    # handoffs of the training env as the prior. Its descent is the base's on the true axis, so a residual
    # target is the correction of the handoff's error and nothing else (teacher demonstrations also hold
    # the teacher's own approach and speed).
    expert_prior: int = 0
    # Who records that prior: "expert" (the privileged expert above) or the name of any installed
    # last-mile plugin, e.g. "search" (the classical force-guided finish, deploy inputs only: a prior an
    # F/T-only policy can in principle reproduce, unlike the expert's corrections from the truth).
    prior_policy: str = "expert"
    prior_options: tuple[tuple[str, Any], ...] = ()  # keyword arguments of that plugin (and of its rung)
    # The evaluation ladder's rungs, in order: "axial_base", "initial", "trained" or any plugin name (it
    # runs from the handoff in the same env, on the same trials; "geometric" is the plugin).
    ladder_rungs: tuple[str, ...] = BUILTIN_RUNGS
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
        if self.eval_episodes < 0 or self.warmup_steps < 0 or self.expert_prior < 0:
            raise TrainingError("TrainConfig.eval_episodes, warmup_steps and expert_prior must be >= 0")
        if not self.ladder_rungs:
            raise TrainingError("TrainConfig.ladder_rungs is empty; name at least one rung (e.g. axial_base)")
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
        self.trunk = trunk
        # The intervention anneal's horizon: this run's steps, or on resume the run's first (`_run_sac`).
        self.anneal_steps = c.steps
        kind = c.kind
        self._check_same_run()
        has_prior = prior is not None or c.expert_prior > 0
        if c.warm_start.enabled and (kind.learner == "bc" or not has_prior):
            raise TrainingError(
                "a warm start (--pretrain-actor/--critic-warmup) needs a SAC policy and a prior to learn from: "
                "--prior DIR or --expert-prior N"
            )
        if c.dagger.rounds and (kind.learner == "bc" or not has_prior):
            raise TrainingError(
                "DAgger rounds (--dagger-rounds) need a SAC policy and a prior to start from: --expert-prior N"
            )
        if prior is not None and c.expert_prior > 0:
            raise TrainingError("pass --prior DIR or --expert-prior N, not both")
        if kind.learner == "bc" and not has_prior:
            raise TrainingError(
                "--policy bc_probe clones demonstrations: pass --prior DIR (insertkit demos record)"
            )
        for field, names in (("prior_policy", [c.prior_policy]), ("ladder_rungs", c.ladder_rungs)):
            for name in names:  # an unknown plugin fails here, not after an hour of prior episodes
                if name not in BUILTIN_RUNGS:
                    try:
                        self._plugin(name)
                    except (registry.UnknownLastMilePolicyError, TypeError) as e:
                        raise TrainingError(f"TrainConfig.{field} ({name!r}): {e}") from None
        self.encoder = build_encoder(kind, trunk, trunk_channels, c.seed, c.state_latent, c.visual_latent)
        self.feature_shape: tuple[int, ...] | None = None
        if kind.images:
            vision = self.encoder.parts["vision"]
            with torch.no_grad():
                f = vision.features(torch.zeros(1, 3, c.image_size, c.image_size, 3, dtype=torch.uint8))
            self.feature_shape = tuple(int(s) for s in f.shape[1:])
        self.rollout = Rollout(c.env_config(), c.inhand_noise, self._features if kind.images else None)
        self.prior = self._load_prior(prior)

    def _check_same_run(self) -> None:
        """A run folder resumes only the run that made it: the settings that shape the learning must match."""
        path = self.logdir / "config.json"
        if not path.is_file():
            return
        mine, theirs = self.config.to_json(), json.loads(path.read_text())
        # Free: what does not shape the learning (steps: a resume keeps the ring and anneal it started with).
        free = {"steps", "eval_episodes", "threads", "checkpoint_every", "ladder_rungs"}
        diff = sorted(k for k in set(mine) | set(theirs) if k not in free and mine.get(k) != theirs.get(k))
        if diff:
            raise TrainingError(
                f"{self.logdir} holds a run with other settings ({', '.join(diff)}); resume it with the same "
                "options or use a fresh --logdir"
            )

    # trunk features of one observation's images, float16 like the buffers
    @torch.no_grad()
    def _features(self, images: NDArray[np.uint8]) -> NDArray[np.float16]:
        vision = self.encoder.parts["vision"]
        return vision.features(torch.from_numpy(np.asarray(images)[None]))[0].numpy().astype(np.float16)

    def _prior_inputs(self, prior: str | os.PathLike[str] | None) -> dict[str, Any]:
        """Everything the prior is built from: its cache key (`prior.json`)."""
        c = self.config
        common: dict[str, Any] = {
            "version": PRIOR_CACHE_VERSION,
            "policy": c.policy,
            "residual": c.is_residual,
            "base": dataclasses.asdict(c.base),
            "action_scale": list(c.env_config().action_scale),
            "image_size": c.image_size,
            "feature_shape": list(self.feature_shape) if self.feature_shape else None,
            "trunk_sha256": module_sha256(self.trunk) if c.kind.images and self.trunk is not None else None,
            "seed": c.seed,
        }
        if prior is not None:
            noise = list(c.inhand_noise) if c.prior_estimate else None
            return {**common, "source": "demos", "demos": demo_identity(prior), "inhand_noise": noise}
        return {
            **common,
            "source": "recorded",
            "prior_policy": c.prior_policy,
            "prior_options": dict(c.prior_options),
            "episodes": c.expert_prior,
            "env": dataclasses.asdict(c.env_config()),
            "inhand_noise": list(c.inhand_noise),
        }

    def _load_prior(self, prior: str | os.PathLike[str] | None) -> ReplayBuffer | None:
        c = self.config
        if prior is None and c.expert_prior == 0:
            return None
        inputs = self._prior_inputs(prior)
        cached, changed = load_cached_prior(self.logdir, inputs)
        if cached is not None:
            return cached
        if changed and latest_checkpoint(self.logdir / "checkpoints") is not None:
            raise TrainingError(
                f"{self.logdir} holds a run trained on another prior ({', '.join(changed)} differ); resume it "
                "with the same --prior/--expert-prior inputs and trunk, or use a fresh --logdir"
            )
        if changed:  # a stale cache from other inputs: rebuilt, never reused
            self.progress("prior_stale", {"changed": changed, "key": prior_cache_key(inputs)})
        t0 = time.perf_counter()
        if prior is None:
            buf = self._expert_prior()
        else:
            buf = prior_from_demos(
                prior,
                c.kind,
                c.base,
                c.is_residual,
                tuple(c.env_config().action_scale),
                self._features if c.kind.images else None,
                self.feature_shape,
                c.inhand_noise if c.prior_estimate else None,
                c.seed,
            )
        save_cached_prior(self.logdir, buf, inputs)
        self.progress("prior", {"transitions": len(buf), "seconds": time.perf_counter() - t0})
        return buf

    def _expert_prior(self) -> ReplayBuffer:
        c = self.config
        return recorded_prior(
            self.rollout,
            Featurizer(c.kind, c.base, c.is_residual),
            self._plugin(c.prior_policy),
            c.expert_prior,
            c.seed + EXPERT_SEED_OFFSET,
            obs_specs(c.kind, self.feature_shape),
            f"the prior policy {c.prior_policy!r}",
            lambda n, rows: self.progress("expert_prior", {"episodes": n, "transitions": rows}),
        )

    def _plugin(self, name: str) -> Callable[[], Takeover]:
        """The takeover of `name`; the prior's plugin gets the prior's options (on its rung too)."""
        c = self.config
        return _takeover(name, c.prior_options if name == c.prior_policy else ())

    def _dagger(self, agent: SACAgent) -> Callable[[], list[dict[str, float]]]:
        c = self.config
        assert self.prior is not None
        return lambda: dagger(
            agent,
            self.rollout,
            Featurizer(c.kind, c.base, c.is_residual),
            self._plugin(c.prior_policy),
            self.prior,
            c.dagger,
            c.warm_start,
            c.batch_size,
            self._stratify_key(),
            c.seed + DAGGER_SEED_OFFSET,
            self.progress,
        )

    # --- SAC -----------------------------------------------------------------------------------------
    def _agent(self) -> SACAgent:
        agent = SACAgent(self.encoder, 6, self.config.sac, self.config.seed)
        if self.config.is_residual:
            start_at_base(agent.actor.net, self.config.residual_init_log_std)
        return agent

    def _stratify_key(self) -> str | None:
        if self.prior is not None:
            present = set(np.unique(self.prior.column("obs/plug_type")).tolist())
            if present != {0, 1}:
                return None  # one plug type only: nothing to balance
        return "plug_type"

    def _sampler(self, online: ReplayBuffer) -> SymmetricSampler:
        c = self.config
        fraction = 0.5 if self.prior is not None else 0.0
        cfg = SamplerConfig(
            batch_size=c.batch_size, prior_fraction=fraction, stratify_key=self._stratify_key(), strata=(0, 1)
        )
        return SymmetricSampler(self.prior, online, cfg, c.seed + 1)

    def _intervention_p(self, env_steps: int) -> float:
        c = self.config
        frac = min(1.0, env_steps / max(1, self.anneal_steps))
        final = min(c.intervene_final, c.intervene)  # annealed down, never up: --intervene 0 is none at all
        return c.intervene + (final - c.intervene) * frac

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
        from insertkit.lastmile.curves import plot_curves, plot_dagger

        plot_curves(self.logdir)
        plot_dagger(self.logdir)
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
            # The ring and the anneal keep what the run's first --steps sized (checkpoints from before
            # `anneal_steps` was recorded: the ring was sized steps + max_episode_steps).
            self.anneal_steps = int(ck.extra.get("anneal_steps", online.capacity - c.max_episode_steps))
            resume = {"episode": episode, "env_steps": env_steps, "anneal_steps": self.anneal_steps}
            if self.anneal_steps != c.steps:
                resume["note"] = (
                    f"--steps {c.steps} differs from the {self.anneal_steps} this run started with: the "
                    f"intervention anneal keeps its {self.anneal_steps}-step horizon and the replay ring its "
                    f"{online.capacity} transitions (the oldest are overwritten past it)"
                )
            self.progress("resume", resume)
        else:
            truncate(self.logdir / EPISODES_CSV)
            truncate(self.logdir / LEARNER_CSV)
            if c.warm_start.enabled or c.dagger.rounds:
                log = warm_start(
                    agent,
                    self.prior,
                    c.warm_start,
                    c.batch_size,
                    self._stratify_key(),
                    c.seed + 2,
                    self._dagger(agent) if c.dagger.rounds else None,
                )
                atomic_write_json(self.logdir / WARM_START_JSON, log)
                self.progress("warm_start", {k: v[-1] for k, v in log.items() if v})
            if c.sac.anchor_weight > 0:
                agent.set_anchor()  # the initial (warm-started) actor
            self.export("deploy_initial", agent, stage="initial")
        writer = tensorboard_writer(self.logdir)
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
            append_csv(self.logdir / EPISODES_CSV, row)
            if metrics:
                append_csv(self.logdir / LEARNER_CSV, {"episode": episode, "env_steps": env_steps, **metrics})
            log_scalars(writer, env_steps, row, metrics)
            self.progress(
                "episode", {**row, **{k: metrics[k] for k in ("q_mean", "target_q_mean") if k in metrics}}
            )
            if episode % c.checkpoint_every == 0 or env_steps >= c.steps:
                extra = {"episode": episode, "env_steps": env_steps, "anneal_steps": self.anneal_steps}
                save_checkpoint(ckpt_dir, agent, {"online": online}, sampler, extra)
                self.export("deploy", agent, stage="trained", episode=episode, env_steps=env_steps)
        if writer is not None:
            writer.close()
        self.agent = agent
        return {"episodes": episode, "env_steps": env_steps, "anneal_steps": self.anneal_steps}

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
        truncate(self.logdir / LEARNER_CSV)
        writer = tensorboard_writer(self.logdir)
        lin, rot = c.env_config().action_scale
        unit = np.array([lin] * 3 + [rot] * 3, np.float32)
        for step in range(1, c.steps + 1):
            idx = train[rng.integers(0, len(train), c.batch_size)]
            b = self.prior.gather(idx)
            m = bc_update(policy, opt, b)
            if step % 50 == 0 or step == c.steps:
                if len(val):
                    m.update(_bc_validation(policy, self.prior.gather(val), unit))
                append_csv(self.logdir / LEARNER_CSV, {"step": step, **m})
                log_scalars(writer, step, {}, m)
                self.progress("bc", {"step": step, **m})
        if writer is not None:
            writer.close()
        self.export("deploy", bc=policy, stage="trained", steps=c.steps)
        self.bc = policy
        return {"steps": c.steps, "validation_episodes": len(val_eps)}

    # --- the ladder -------------------------------------------------------------------------------------
    def ladder(self) -> dict[str, Any]:
        """The axial base alone vs the initial actor vs the trained actor (and plugin rungs), on the same
        fresh trials, each labelled with the ground truth its simulated handoff reads."""
        c = self.config
        out: dict[str, Any] = {
            "episodes": c.eval_episodes,
            "handoff_m": c.handoff,
            "seed": c.seed,
            "privileged": list(LADDER_PRIVILEGED),
            "handoff": LADDER_HANDOFF,
        }
        if c.eval_episodes == 0:
            return out
        for name in c.ladder_rungs:
            takeover, after = ExpertTakeover, None
            if name in ("initial", "trained"):
                deployed = LearnedLastMile(
                    self.logdir / ("deploy_initial" if name == "initial" else "deploy")
                )
                actor, feat = deployed.actor_action, deployed.featurizer
            else:  # the base alone, or a plugin from the handoff through the base's featurizer
                actor, feat = (
                    (lambda x: np.zeros(6)),
                    Featurizer(KINDS["residual_sac"], c.base, residual=True),
                )
                if name != "axial_base":
                    takeover, after = self._plugin(name), 0
            results = [
                self.rollout.episode(
                    i,
                    actor,
                    feat,
                    c.seed + EVAL_SEED_OFFSET,
                    intervene_after=after,
                    record=False,
                    use_features=False,
                    takeover=takeover,
                )
                for i in range(c.eval_episodes)
            ]
            out[name] = {**ladder_row(results), "privileged": list(LADDER_PRIVILEGED)}
            self.progress("eval", {"rung": name, **out[name]})
        return out


def _takeover(policy: str, options: tuple[tuple[str, Any], ...] = ()) -> Callable[[], Takeover]:
    """The privileged expert for "expert"; otherwise the installed last-mile plugin of that name, made
    with `options`. One is made here, so an unknown name or option fails now, not after an hour."""
    if policy == "expert":
        return ExpertTakeover
    kwargs = dict(options)
    registry.create(policy, **kwargs)
    return lambda: PluginTakeover(registry.create(policy, **kwargs))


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


__all__ = [
    "BUILTIN_RUNGS",
    "LADDER_PRIVILEGED",
    "EpisodeResult",
    "Rollout",
    "TrainConfig",
    "Trainer",
    "TrainingError",
    "build_encoder",
    "ladder_row",
]
