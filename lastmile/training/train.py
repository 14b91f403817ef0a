"""Training the learned last-mile policies in the last-mile environment, with the evaluation ladder.

One `Trainer.run()`:

1. builds the policy kind's encoder (state encoder; plus the frozen trunk's view heads for `rlpd` and
   `bc_probe`, or a small port-pose MLP for `gt_pose`) and its learner (the RLPD-configured `SACAgent`,
   or the `GaussianBCPolicy`);
2. loads the prior from a demonstration folder (`lastmile.training.demos`): each transition through the same
   `Featurizer` the deployed actor uses, images replaced by float16 trunk features, rewards labelled
   with the funnel potential from the privileged fields, actions expressed as actor outputs;
3. SAC kinds: online rounds in `insertkit/LastMile-v0`. An episode starts at a fresh handoff
   (`episode_seed(seed, i)`), the stochastic actor acts; with probability `intervene` (annealed to
   `intervene_final`) the privileged expert takes over after `intervene_after` steps (success seeding,
   `lastmile.training.intervention`), or an operator (`operator`, a teleoperation source) may take over
   any step within the curriculum's phase. What a takeover executed goes online and, with
   `intervened_to_prior`, to the prior too; a recovery (`recovery.py`) also to the third buffer. After
   each episode, as many `train_step`s (each `utd_ratio` critic updates on symmetric 50/50 prior/online
   batches, or 4 : 4 : 2 with the Recovery Buffer, the prior share stratified by plug type) as the
   episode had steps. BC: the prior alone, `bc_steps` updates, open-loop validation error on held-out
   demonstration episodes;
4. logs learner health per episode (CSV and TensorBoard; a warning when mean Q peaks and falls),
   checkpoints at episode boundaries (checksummed; a resumed run repeats the uninterrupted one, from the
   newest intact checkpoint, its logs cut back to it), exports the deploy actor (TorchScript) next to
   each checkpoint and, with `select_episodes`, keeps the best on held-out trials in deploy_best/;
5. evaluates the ladder on fresh trials through the exported artifacts: the axial base descent alone
   (`axial_base`), the initial actor, the trained actor, or any plugin by name (`geometric`, `search`);
   writes `ladder.json` and `curves.png`. By default (`eval_handoff="deploy"`) each rung runs in the
   staged pipeline with the deployable estimators (`staged`, handed in: the pipeline is a higher layer);
   `eval_handoff="privileged"` runs them from the env's handoff, simulated from the true port and grasp
   plus noise, and labels every rung so. The held-out selection at checkpoints runs privileged handoffs
   by default (labelled too), or with `select_handoff="deploy"` the staged pipeline, like a rung.

The prior is cached in `prior.npz`, keyed by everything it is built from (`prior.json`: the demonstration
folder's contents or the recording policy and its options, the trunk's weights, the featurizer, the
seed); other inputs rebuild it. A resumed run keeps the replay ring and the intervention anneal its
first `steps` sized (a different `--steps` extends or shortens the run; it does not resize them).

Everything random comes from `config.seed`; nothing global is touched. The settings live in `config.py`,
the ladder in `ladder.py`, the BC run in `bc_run.py`; this file is the SAC loop and what it is built from
(over 400 lines as one idea: the run's parts, start or resume, one episode, learning, checkpoint and
selection, are small methods sharing one run state, `SacRun`).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.atomic import atomic_write_json
from insertkit.lastmile import registry
from insertkit.lastmile.learned import (
    GT_DIM,
    KINDS,
    STAGE_DIM,
    STATE_DIM,
    BCHead,
    Featurizer,
    PolicyKind,
    export_actor,
)
from insertkit.lastmile.rl.bc import GaussianBCPolicy
from insertkit.lastmile.rl.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from insertkit.lastmile.rl.health import QPeakMonitor
from insertkit.lastmile.rl.nets import ObservationEncoder, StateEncoder, StateKey, VisualEncoder, seeded
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.rl.sac import SACAgent, train_step
from insertkit.lastmile.rl.samplers import SamplerConfig, SymmetricSampler
from insertkit.lastmile.training.bc_run import run_bc
from insertkit.lastmile.training.config import (
    BEST_RUNG,
    BUILTIN_RUNGS,
    DAGGER_SEED_OFFSET,
    EPISODES_CSV,
    EVAL_SEED_OFFSET,
    EXPERT_SEED_OFFSET,
    HEALTH_JSON,
    LADDER_PRIVILEGED,
    LEARNER_CSV,
    SELECTION_CSV,
    WARM_START_JSON,
    TrainConfig,
    TrainingError,
    check_prior_inputs,
    check_same_run,
)
from insertkit.lastmile.training.dagger import dagger
from insertkit.lastmile.training.ladder import (
    AXIAL_BASE_DEPLOY,
    StagedRungs,
    check_staged,
    evaluate_ladder,
    plugin_options,
    select_checkpoint,
)
from insertkit.lastmile.training.prior import (
    cached_prior,
    obs_specs,
    prior_from_demos,
    prior_inputs,
    recorded_prior,
    store_transitions,
)
from insertkit.lastmile.training.recovery import copy_recovery
from insertkit.lastmile.training.rollout import EpisodeResult, Rollout, Takeover, ladder_row, plugin_takeover
from insertkit.lastmile.training.runlog import (
    append_csv,
    log_scalars,
    tensorboard_writer,
    truncate,
    truncate_rows,
)
from insertkit.lastmile.training.scenarios import online_start
from insertkit.lastmile.training.teleop import InterventionCurriculum, TeleopSource, TeleopTakeover
from insertkit.lastmile.training.warmstart import warm_start


# --- pieces -------------------------------------------------------------------------------------------
def build_encoder(
    kind: PolicyKind,
    trunk: nn.Module | None,
    trunk_channels: int | None,
    seed: int,
    state_latent: int = 64,
    visual_latent: int = 128,
    stage: bool = False,
) -> ObservationEncoder:
    """The kind's shared encoder: state (+ plug type) MLP; the frozen trunk's view heads; a port MLP;
    with `stage`, an MLP of the global observer's stage embedding (any kind)."""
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
        if stage:
            parts["stage"] = StateEncoder([StateKey("stage", STAGE_DIM)], out_dim=32, hidden=(128,))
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
    image kinds (the CLI passes the tracker's ResNet18-GN); `prior` a demonstration folder; `staged` runs
    a ladder rung through the staged pipeline (`insertkit.episodes.rungs.StagedRungs`: needed for the
    default `eval_handoff="deploy"`)."""

    def __init__(
        self,
        config: TrainConfig,
        logdir: str | os.PathLike[str],
        prior: str | os.PathLike[str] | None = None,
        trunk: nn.Module | None = None,
        trunk_channels: int | None = None,
        progress: Callable[[str, dict[str, Any]], None] | None = None,
        operator: TeleopSource | None = None,
        curriculum: InterventionCurriculum | None = None,
        ask: Callable[[EpisodeResult], bool] | None = None,
        staged: StagedRungs | None = None,
    ) -> None:
        self.config = c = config
        self.staged = staged
        check_staged(c, staged)  # now, not after the run
        # A teleoperation source (keyboard, SpaceMouse): the operator may take over any online episode
        # (the automatic takeover is then off), within the curriculum's phase; `ask`: the operator's y/n
        # of the recovery gate instead of the automatic one.
        self.operator, self.ask = operator, ask
        self.curriculum = curriculum or InterventionCurriculum()
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.progress = progress or (lambda event, data: None)
        self.trunk = trunk
        # The intervention anneal's horizon: this run's steps, or on resume the run's first (`_run_sac`).
        self.anneal_steps = c.steps
        kind = c.kind
        check_same_run(c, self.logdir)
        check_prior_inputs(c, prior is not None)
        plugins = (
            ("prior_policy", [c.prior_policy]),
            ("takeover", [c.takeover]),
            ("ladder_rungs", c.ladder_rungs),
        )
        for option, names in plugins:
            for name in names:  # an unknown plugin fails here, not after an hour of prior episodes
                if name not in (*BUILTIN_RUNGS, BEST_RUNG):
                    try:
                        self._plugin(name)
                    except (registry.UnknownLastMilePolicyError, TypeError) as e:
                        raise TrainingError(f"TrainConfig.{option} ({name!r}): {e}") from None
        self.takeover = self._plugin(c.takeover)  # the online episodes' takeover, made once
        # The global observer (`global_model`): a frozen stage model whose embedding every kind may read.
        self.stage_model = None
        if c.global_model is not None:
            if prior is not None:
                raise TrainingError(
                    "--global-model needs a recorded prior (--expert-prior N): a demonstration folder holds "
                    "no global camera views to embed"
                )
            from insertkit.lastmile.training.classify.stage import StageModel

            self.stage_model = StageModel(c.global_model)
        self.encoder = build_encoder(
            kind, trunk, trunk_channels, c.seed, c.state_latent, c.visual_latent, self.stage_model is not None
        )
        self.feature_shape: tuple[int, ...] | None = None
        if kind.images:
            vision = cast(VisualEncoder, self.encoder.parts["vision"])
            with torch.no_grad():
                f = vision.features(torch.zeros(1, 3, c.image_size, c.image_size, 3, dtype=torch.uint8))
            self.feature_shape = tuple(int(s) for s in f.shape[1:])
        env_config, stage_fn = c.env_config(), None
        if self.stage_model is not None:
            env_config = dataclasses.replace(env_config, global_view=self.stage_model.view)
            stage_fn = self.stage_model.embed
        self.rollout = Rollout(env_config, c.inhand_noise, self._features if kind.images else None, stage_fn)
        if c.reward == "classifier":  # the learned verdict in place of the insertion event (and its done)
            from insertkit.lastmile.training.classify.success import SuccessDetector, SuccessRewardEnv

            assert c.success_model is not None  # TrainConfig checks it goes with reward='classifier'
            # A stand-in with LastMileEnv's interface (classify.success), not a subclass.
            self.rollout.env = SuccessRewardEnv(  # type: ignore[assignment]
                self.rollout.env, SuccessDetector(c.success_model)
            )
        self.prior = self._load_prior(prior)

    # trunk features of one observation's images, float16 like the buffers
    @torch.no_grad()
    def _features(self, images: NDArray[np.uint8]) -> NDArray[np.float16]:
        vision = cast(VisualEncoder, self.encoder.parts["vision"])
        return vision.features(torch.from_numpy(np.asarray(images)[None]))[0].numpy().astype(np.float16)

    def _load_prior(self, prior: str | os.PathLike[str] | None) -> ReplayBuffer | None:
        c = self.config
        if prior is None and c.expert_prior == 0:
            return None
        stage_sha = self.stage_model.sha256() if self.stage_model is not None else None
        inputs = prior_inputs(c, prior, self.feature_shape, self.trunk, stage_sha)
        build = self._expert_prior if prior is None else functools.partial(self._demo_prior, prior)
        return cached_prior(self.logdir, inputs, build, self.progress)

    def _demo_prior(self, demos: str | os.PathLike[str]) -> ReplayBuffer:
        c = self.config
        return prior_from_demos(
            demos,
            c.kind,
            c.base,
            c.is_residual,
            c.env_config().action_scale,
            self._features if c.kind.images else None,
            self.feature_shape,
            c.inhand_noise if c.prior_estimate else None,
            c.seed,
        )

    def _expert_prior(self) -> ReplayBuffer:
        c = self.config
        return recorded_prior(
            self.rollout,
            Featurizer(c.kind, c.base, c.is_residual),
            self._plugin(c.prior_policy),
            c.expert_prior,
            c.seed + EXPERT_SEED_OFFSET,
            self._specs(),
            f"the prior policy {c.prior_policy!r}",
            lambda n, rows: self.progress("expert_prior", {"episodes": n, "transitions": rows}),
        )

    def _specs(self) -> dict[str, Any]:
        return obs_specs(self.config.kind, self.feature_shape, self.stage_model is not None)

    def _plugin(self, name: str) -> Callable[[], Takeover]:
        """The takeover of `name`; the prior's plugin gets the prior's options (on its rung too)."""
        return plugin_takeover(name, plugin_options(self.config, name))

    def _dagger(self, agent: SACAgent) -> Callable[[], list[dict[str, float]]]:
        c = self.config
        assert self.prior is not None
        return lambda: dagger(
            agent,
            self.rollout,
            Featurizer(c.kind, c.base, c.is_residual),
            self._plugin(c.prior_policy),
            cast(ReplayBuffer, self.prior),  # asserted above (read when called, as before)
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

    def _sampler(self, online: ReplayBuffer, recovery: ReplayBuffer | None = None) -> SymmetricSampler:
        """Demo : RL (: Recovery) batches: 1 : 1, or (1 - r)/2 : (1 - r)/2 : r with `recovery_fraction` r."""
        c = self.config
        r = c.recovery_fraction if recovery is not None else 0.0
        fraction = (1.0 - r) / 2 if self.prior is not None else 0.0
        cfg = SamplerConfig(
            batch_size=c.batch_size,
            prior_fraction=fraction,
            stratify_key=self._stratify_key(),
            strata=(0, 1),
            recovery_fraction=r,
        )
        return SymmetricSampler(self.prior, online, cfg, c.seed + 1, recovery)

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
            encoder, head, head_kind = agent.policy_encoder, cast(nn.Module, agent.actor), "sac"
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
            c.env_config().action_scale,
            {"policy": c.policy, "seed": c.seed, **prov},
            stage_embedder=self.stage_model.embedder if self.stage_model is not None else None,
            global_view=self.stage_model.view if self.stage_model is not None else None,
        )

    def run(self) -> dict[str, Any]:
        c = self.config
        earlier = self._earlier_eval_handoff()
        if earlier is not None and earlier != c.eval_handoff:  # free on resume; ladder.json is replaced
            self.progress("eval_handoff", {"was": earlier, "now": c.eval_handoff})
        atomic_write_json(self.logdir / "config.json", c.to_json())
        if c.kind.learner == "bc":
            summary = self._run_bc()
        else:
            summary = self._run_sac()
        summary["ladder"] = self.ladder()
        atomic_write_json(self.logdir / "ladder.json", summary["ladder"])
        from insertkit.lastmile.training.curves import plot_curves, plot_dagger

        plot_curves(self.logdir)
        plot_dagger(self.logdir)
        self.rollout.close()
        return summary

    def _run_sac(self) -> dict[str, Any]:
        c = self.config
        agent = self._agent()
        ckpt_dir = self.logdir / "checkpoints"
        run = self._resume(agent, ckpt_dir) if latest_checkpoint(ckpt_dir) is not None else self._start(agent)
        writer = tensorboard_writer(self.logdir, purge_step=run.env_steps + 1 if run.env_steps else None)
        feat = Featurizer(c.kind, c.base, c.is_residual)
        while run.env_steps < c.steps:
            res = self._episode(agent, feat, run.episode, run.env_steps)
            store_transitions(res, run.online, self.prior, c.intervened_to_prior)
            recovered = (
                copy_recovery(res, run.recovery, c.recovery, self.ask) if run.recovery is not None else 0
            )
            run.env_steps += res.steps
            metrics: dict[str, float] = {}
            if len(run.online) >= c.warmup_steps:
                acc: dict[str, list[float]] = {}
                for _ in range(res.steps):
                    for k, v in train_step(agent, run.sampler).items():
                        acc.setdefault(k, []).append(v)
                metrics = {k: float(np.mean(v)) for k, v in acc.items()}
            run.episode += 1
            row = {**res.row(), "env_steps": run.env_steps, "alpha": agent.alpha}
            if run.recovery is not None:
                row["recovery_rows"] = recovered
            append_csv(self.logdir / EPISODES_CSV, row)
            if metrics:
                append_csv(
                    self.logdir / LEARNER_CSV, {"episode": run.episode, "env_steps": run.env_steps, **metrics}
                )
                self._health(run, metrics["q_mean"])
            log_scalars(writer, run.env_steps, row, metrics)
            self.progress(
                "episode", {**row, **{k: metrics[k] for k in ("q_mean", "target_q_mean") if k in metrics}}
            )
            if run.episode % c.checkpoint_every == 0 or run.env_steps >= c.steps:
                self._checkpoint(agent, run, ckpt_dir)
        if writer is not None:
            writer.close()
        self.agent = agent
        out: dict[str, Any] = {
            "episodes": run.episode,
            "env_steps": run.env_steps,
            "anneal_steps": self.anneal_steps,
        }
        if run.best is not None:
            out["best"] = run.best
        if run.health:
            out["health"] = run.health
        return out

    def _buffers(self) -> tuple[ReplayBuffer, ReplayBuffer | None]:
        """A fresh run's online ring and recovery buffer; the prior grown to take intervened rows."""
        c = self.config
        capacity = c.steps + c.max_episode_steps
        specs = self._specs()
        if c.intervened_to_prior and self.prior is not None:
            self.prior = self.prior.resized(len(self.prior) + capacity)
        recovery = ReplayBuffer(specs, 6, capacity) if c.recovery_fraction > 0 else None
        return ReplayBuffer(specs, 6, capacity), recovery

    def _start(self, agent: SACAgent) -> SacRun:
        c = self.config
        online, recovery = self._buffers()
        for name in (EPISODES_CSV, LEARNER_CSV, SELECTION_CSV, HEALTH_JSON):
            truncate(self.logdir / name)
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
        if c.sac.actor_own_encoder:
            agent.freeze_actor_encoder()  # the critics train the shared encoder; the actor's stays put
        self.export("deploy_initial", agent, stage="initial")
        run = SacRun(online, recovery, self._sampler(online, recovery), monitor=QPeakMonitor(c.health))
        if c.select_episodes:  # the initial actor is the best until a checkpoint beats it on held-out trials
            run.best = self._select("deploy_initial", 0, 0, None)
        return run

    def _resume(self, agent: SACAgent, ckpt_dir: Path) -> SacRun:
        """Restore the newest intact checkpoint and cut the logs back to it (a run killed after logging
        episodes it had not checkpointed repeats them; they must not appear twice)."""
        c = self.config
        ck = load_checkpoint(ckpt_dir, agent)
        for note in ck.notes:
            self.progress("checkpoint", {"note": note})
        if c.intervened_to_prior and "prior" in ck.buffers:
            self.prior = ck.buffers["prior"]
        online, recovery = ck.buffers["online"], ck.buffers.get("recovery")
        run = SacRun(online, recovery, self._sampler(online, recovery), monitor=QPeakMonitor(c.health))
        assert ck.sampler_state is not None  # _checkpoint saves run.sampler
        run.sampler.load_state_dict(ck.sampler_state)
        run.episode, run.env_steps = int(ck.extra["episode"]), int(ck.extra["env_steps"])
        run.best = ck.extra.get("best")
        # The ring and the anneal keep what the run's first --steps sized (checkpoints from before
        # `anneal_steps` was recorded: the ring was sized steps + max_episode_steps).
        self.anneal_steps = int(ck.extra.get("anneal_steps", online.capacity - c.max_episode_steps))
        kept = truncate_rows(self.logdir / EPISODES_CSV, lambda r: int(r["index"]) < run.episode)
        for name in (LEARNER_CSV, SELECTION_CSV):
            truncate_rows(self.logdir / name, lambda r: int(r["episode"]) <= run.episode)
        q_path = self.logdir / LEARNER_CSV
        if q_path.exists():  # the health monitor replays what the restored run had seen, silently
            with q_path.open(newline="") as f:
                for r in csv.DictReader(f):
                    self._health(run, float(r["q_mean"]), quiet=True)
        run.health = [h for h in ck.extra.get("health", [])]
        resume: dict[str, Any] = {
            "episode": run.episode,
            "env_steps": run.env_steps,
            "anneal_steps": self.anneal_steps,
        }
        if self.anneal_steps != c.steps:
            resume["note"] = (
                f"--steps {c.steps} differs from the {self.anneal_steps} this run started with: the "
                f"intervention anneal keeps its {self.anneal_steps}-step horizon and the replay ring its "
                f"{online.capacity} transitions (the oldest are overwritten past it)"
            )
        resume["logged_episodes"] = kept
        self.progress("resume", resume)
        return run

    def _episode(self, agent: SACAgent, feat: Featurizer, episode: int, env_steps: int) -> EpisodeResult:
        """One online episode: the actor, with the automatic takeover drawn per episode, or the operator
        (whose curriculum phase this episode is in) ready to take over at any step."""
        c = self.config
        rng = np.random.default_rng([c.seed, episode, 11])
        intervene = rng.random() < self._intervention_p(env_steps)
        start = online_start(c.failure_starts, c.seed, episode)
        if self.operator is not None:
            phase = self.curriculum.phase(episode)
            take = TeleopTakeover(self.operator, phase, curriculum_gate=self.curriculum.approach_gate)
            return self.rollout.episode(
                episode,
                lambda x: agent.act(x),
                feat,
                c.seed,
                intervene_after=0,
                takeover=lambda: take,
                scenario=start,
            )
        return self.rollout.episode(
            episode,
            lambda x: agent.act(x),
            feat,
            c.seed,
            intervene_after=c.intervene_after if intervene else None,
            takeover=self.takeover,
            scenario=start,
            stall=(c.stall_time, c.stall_distance) if c.intervene_on == "stall" else None,
        )

    def _select(
        self, deploy: str, episode: int, env_steps: int, best: dict[str, Any] | None
    ) -> dict[str, Any]:
        return select_checkpoint(
            self.config,
            self.logdir,
            self.rollout,
            deploy,
            episode,
            env_steps,
            best,
            self.progress,
            self.staged,
        )

    def _health(self, run: SacRun, q_mean: float, quiet: bool = False) -> None:
        peak = run.monitor.update(q_mean)
        if peak is None or quiet:
            return
        entry = {**dataclasses.asdict(peak), "episode": run.episode, "env_steps": run.env_steps}
        run.health.append(entry)
        atomic_write_json(self.logdir / HEALTH_JSON, run.health)
        self.progress("health", {**entry, "message": peak.message("learner row")})

    def _checkpoint(self, agent: SACAgent, run: SacRun, ckpt_dir: Path) -> None:
        c = self.config
        self.export("deploy", agent, stage="trained", episode=run.episode, env_steps=run.env_steps)
        if c.select_episodes:
            run.best = self._select("deploy", run.episode, run.env_steps, run.best)
            if c.anchor_to_best and run.best["episode"] == run.episode:  # kept: the anchor follows it
                agent.set_anchor()
                self.progress("anchor", {"episode": run.episode, "env_steps": run.env_steps})
        extra = {
            "episode": run.episode,
            "env_steps": run.env_steps,
            "anneal_steps": self.anneal_steps,
            "best": run.best,
            "health": run.health,
        }
        buffers = {"online": run.online}
        if run.recovery is not None:
            buffers["recovery"] = run.recovery
        if c.intervened_to_prior and self.prior is not None:
            buffers["prior"] = self.prior
        save_checkpoint(ckpt_dir, agent, buffers, run.sampler, extra)

    # --- BC and the ladder -------------------------------------------------------------------------
    def _run_bc(self) -> dict[str, Any]:
        assert self.prior is not None
        self.bc, summary = run_bc(
            self.config, self.logdir, self.encoder, self.prior, self.export, self.progress
        )
        return summary

    def ladder(self) -> dict[str, Any]:
        """The ladder's rungs on the same fresh trials (`ladder.evaluate_ladder`)."""
        c = self.config
        if c.eval_handoff == "deploy" and c.eval_episodes and "axial_base" in c.ladder_rungs:
            self._export_axial_base()
        return evaluate_ladder(c, self.logdir, self.rollout, self._plugin, self.progress, self.staged)

    def _export_axial_base(self) -> Path:
        """The axial base alone as a deploy artifact: a residual_sac actor whose mean head is zero (the
        action is the base's, exactly), for the staged pipeline's `residual_sac` plugin."""
        c, kind = self.config, KINDS["residual_sac"]
        encoder = build_encoder(kind, None, None, c.seed, c.state_latent, c.visual_latent)
        agent = SACAgent(encoder, 6, c.sac, c.seed)
        start_at_base(agent.actor.net, c.residual_init_log_std)
        return export_actor(
            self.logdir / AXIAL_BASE_DEPLOY,
            agent.encoder,
            agent.actor,
            "sac",
            kind,
            True,
            c.base,
            c.image_size,
            c.env_config().action_scale,
            {"policy": kind.name, "seed": c.seed, "stage": "axial_base"},
        )

    def _earlier_eval_handoff(self) -> str | None:
        """The handoffs of the ladder this folder holds (runs from before the option: privileged)."""
        path = self.logdir / "ladder.json"
        if not path.is_file():
            return None
        return json.loads(path.read_text()).get("eval_handoff", "privileged")


@dataclass
class SacRun:
    """The state of a SAC run between episodes: what a checkpoint holds besides the agent."""

    online: ReplayBuffer
    recovery: ReplayBuffer | None
    sampler: SymmetricSampler
    episode: int = 0
    env_steps: int = 0
    best: dict[str, Any] | None = None  # the held-out selection's best checkpoint so far
    health: list[dict[str, Any]] = field(default_factory=list)  # learner-health warnings
    monitor: QPeakMonitor = field(default_factory=QPeakMonitor)


__all__ = [
    "BUILTIN_RUNGS",
    "EVAL_SEED_OFFSET",
    "EXPERT_SEED_OFFSET",
    "LADDER_PRIVILEGED",
    "EpisodeResult",
    "Rollout",
    "TrainConfig",
    "Trainer",
    "TrainingError",
    "build_encoder",
    "ladder_row",
]
