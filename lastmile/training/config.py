"""The trainer's settings (`TrainConfig`), its error and the seed offsets that keep its episode streams apart.

Apart from the loop (`train.py`) so the ladder, the BC run and the CLI read the settings without the
trainer.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from insertkit.errors import InsertkitError
from insertkit.lastmile.learned import KINDS, BaseConfig, PolicyKind
from insertkit.lastmile.rl.bc import BCConfig
from insertkit.lastmile.rl.health import QPeakConfig
from insertkit.lastmile.rl.sac import SACConfig
from insertkit.lastmile.training.dagger import DaggerConfig
from insertkit.lastmile.training.recovery import RecoveryGate
from insertkit.lastmile.training.warmstart import WarmStartConfig
from insertkit.sim.env import LastMileConfig

EPISODES_CSV = "episodes.csv"
LEARNER_CSV = "learner.csv"
WARM_START_JSON = "warm_start.json"
EVAL_SEED_OFFSET = 1_000_003  # evaluation trials never coincide with training ones
EXPERT_SEED_OFFSET = 2_000_003  # nor do the expert prior's
DAGGER_SEED_OFFSET = 3_000_003  # nor the DAgger rounds' episodes
SELECT_SEED_OFFSET = 4_000_003  # nor the held-out checkpoint selection's (nor the ladder's)
SELECTION_CSV = "selection.csv"
HEALTH_JSON = "health.json"
# Rungs that are not plugins: the axial base descent alone (a residual's base, not the `geometric`
# plugin, which a rung of that name runs), the exported initial and trained actors.
BUILTIN_RUNGS = ("axial_base", "initial", "trained")
# A rung beside them: the checkpoint the held-out evaluation selected (`select_episodes` > 0).
BEST_RUNG = "best"
# The ladder runs in the last-mile env, whose handoff is simulated from the true port and grasp plus noise
# (`rollout.training_handoff`): privileged inputs (labels of `episodes.privileged`) for every rung.
LADDER_PRIVILEGED = ("port truth", "plug truth")
LADDER_HANDOFF = (
    "simulated from the true port and grasp plus noise (insertkit/LastMile-v0); the deployable figure is "
    "`insertkit episode --policy NAME --policy-path RUN/deploy`"
)
# Where the ladder's episodes start (`TrainConfig.eval_handoff`): "deploy", the staged pipeline with the
# deployable estimators (what `insertkit episode --policy NAME` runs); "privileged", the last-mile env's
# simulated handoff above (fast, but it reads the truth). The held-out selection at every checkpoint has
# its own choice (`TrainConfig.select_handoff`), privileged by default: a staged episode costs more.
EVAL_HANDOFFS = ("deploy", "privileged")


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
    # Without --prior: this many episodes of the privileged expert (`lastmile.training.intervention`) from fresh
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
    eval_handoff: str = "deploy"  # the ladder's handoffs: EVAL_HANDOFFS
    batch_size: int = 256
    warmup_steps: int = 200  # online transitions before the first update
    intervene: float = 0.5  # probability of a privileged takeover per online episode (0: the research's RLPD)
    intervene_final: float = 0.1  # ... annealed linearly to this over the run
    intervene_after: int = 30  # actor steps before the takeover
    # Who takes over an online episode: "expert" (the privileged expert) or an installed last-mile plugin
    # (e.g. "search", with the prior's options when it is the prior's policy): deploy inputs only.
    takeover: str = "expert"
    # When: "steps", after `intervene_after` actor steps; "stall", once past them the measured tip has not
    # advanced `stall_distance` along the estimated axis for `stall_time` s (the `fallback` policy's rule:
    # training hands over where the deployed chain would, and the learner sees the finish that follows).
    intervene_on: str = "steps"
    stall_time: float = 2.0  # s
    stall_distance: float = 0.0005  # m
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
    # HIL-SERL's storage rule: the transitions a takeover executed (the expert, a plugin, an operator)
    # go to the prior too, not only to the online buffer. False: online only (the runs of docs/train.md).
    intervened_to_prior: bool = False
    # The Recovery Buffer's share of each batch; > 0 makes it Demo : RL : Recovery = (1 - r)/2 : (1 - r)/2 : r
    # (0.2: 4 : 4 : 2), episodes gated by `recovery` (`lastmile.training.recovery`). 0: no third buffer.
    recovery_fraction: float = 0.0
    recovery: RecoveryGate = RecoveryGate()
    # The share of online episodes that begin from a failure start instead of the nominal handoff, S1 or
    # S2 alike (`scenarios.online_start`): the error states the Recovery Buffer needs. 0: none.
    failure_starts: float = 0.0
    # Checkpoint selection by a held-out evaluation: at every checkpoint the deterministic actor runs this
    # many fresh trials (their own seeds) and the best so far is kept in deploy_best/ (0: none, the last
    # checkpoint's deploy/ is the result).
    select_episodes: int = 0
    # Where the selection's trials start (EVAL_HANDOFFS): "privileged", the env's simulated handoff; or
    # "deploy", the staged pipeline with the deployable estimators, so the checkpoint kept is the one that
    # seats from the handoffs it will be deployed from (a privileged pick need not be: the tracker's errors
    # are not the simulated noise).
    select_handoff: str = "privileged"
    # A tie on seats goes to the challenger only when its paired gain in the tie-break (the mean total
    # staged, Tier 3 privileged) over the same trials exceeds `select_margin` standard errors of the
    # per-trial differences. 0: any gain (on 20 trials that picks by noise: a +0.004 winner measured
    # -0.32 on 100, docs/experiments/2026-12-25-deploy-selection-anchor-sweep.md).
    select_margin: float = 0.0
    # A ratchet on the anchor (`SACConfig.anchor_weight`): each time the held-out selection keeps a
    # checkpoint, the anchor moves to that actor, so online updates search near the best actor measured
    # so far instead of near the warm start forever. False: the anchor stays the initial actor.
    anchor_to_best: bool = False
    health: QPeakConfig = QPeakConfig()  # the learner-health warning on mean Q peaking and falling
    # The insertion term of the training reward: "sim", the simulator's insertion event; "classifier", the
    # verdict of a learned success classifier (`success_model`, a folder of `insertkit classify success`),
    # which also ends the episode, as on a real cell without ground truth (`classify/success.py`).
    reward: str = "sim"
    success_model: str | None = None
    # The stage-aware global observer: a stage model folder (`insertkit classify stages`) whose frozen
    # 256-d embedding of the global camera's view is an input of the actor and critics (any kind); the
    # deployed actor holds the model and reads the view. None: no global input (the seed's Baseline).
    global_model: str | None = None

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
        if min(self.eval_episodes, self.warmup_steps, self.expert_prior, self.select_episodes) < 0:
            raise TrainingError(
                "TrainConfig.eval_episodes, warmup_steps, expert_prior and select_episodes must be >= 0"
            )
        if not 0.0 <= self.failure_starts <= 1.0:
            raise TrainingError(
                f"TrainConfig.failure_starts must be a share in [0, 1], got {self.failure_starts}"
            )
        if not 0.0 <= self.recovery_fraction < 1.0:
            raise TrainingError(
                f"TrainConfig.recovery_fraction must be in [0, 1), got {self.recovery_fraction}"
            )
        if self.eval_handoff not in EVAL_HANDOFFS:
            raise TrainingError(
                f"TrainConfig.eval_handoff {self.eval_handoff!r} is not known; use one of {', '.join(EVAL_HANDOFFS)}"
            )
        if self.select_handoff not in EVAL_HANDOFFS:
            raise TrainingError(
                f"TrainConfig.select_handoff {self.select_handoff!r} is not known; use one of "
                f"{', '.join(EVAL_HANDOFFS)}"
            )
        if self.intervene_on not in ("steps", "stall"):
            raise TrainingError(
                f"TrainConfig.intervene_on {self.intervene_on!r} is not known; use steps or stall"
            )
        if not (self.stall_time > 0 and self.stall_distance > 0):
            raise TrainingError("TrainConfig.stall_time and stall_distance must be > 0 (s, m)")
        if not (math.isfinite(self.select_margin) and self.select_margin >= 0):
            raise TrainingError(
                f"TrainConfig.select_margin {self.select_margin!r}: use a number of standard errors >= 0 "
                "(--select-margin 1)"
            )
        noise = (*self.inhand_noise, self.handoff_noise)
        if len(self.inhand_noise) != 2 or not all(math.isfinite(v) and v >= 0 for v in noise):
            raise TrainingError(
                f"TrainConfig.inhand_noise {self.inhand_noise!r} and handoff_noise {self.handoff_noise!r}: "
                "use finite sigmas >= 0, (m, rad) and m (--inhand-noise 0.0003,0.005 --handoff-noise 0.0005)"
            )
        if self.reward not in ("sim", "classifier"):
            raise TrainingError(f"TrainConfig.reward {self.reward!r} is not known; use sim or classifier")
        if (self.reward == "classifier") != (self.success_model is not None):
            raise TrainingError(
                "TrainConfig.success_model goes with reward='classifier' (--reward classifier "
                "--success-model DIR, a folder of `insertkit classify success`), and only with it"
            )
        if self.anchor_to_best and not (self.select_episodes > 0 and self.sac.anchor_weight > 0):
            raise TrainingError(
                "TrainConfig.anchor_to_best moves the anchor to the held-out selection's best actor: it needs "
                "select_episodes > 0 and sac.anchor_weight > 0 (--select-episodes N --anchor-weight W)"
            )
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


def check_prior_inputs(config: TrainConfig, demos_given: bool) -> None:
    """What needs a prior has one, and only one source of it (`--prior DIR` or `--expert-prior N`)."""
    c, kind = config, config.kind
    has_prior = demos_given or c.expert_prior > 0
    if c.warm_start.enabled and (kind.learner == "bc" or not has_prior):
        raise TrainingError(
            "a warm start (--pretrain-actor/--critic-warmup) needs a SAC policy and a prior to learn from: "
            "--prior DIR or --expert-prior N"
        )
    if c.dagger.rounds and (kind.learner == "bc" or not has_prior):
        raise TrainingError(
            "DAgger rounds (--dagger-rounds) need a SAC policy and a prior to start from: --expert-prior N"
        )
    if demos_given and c.expert_prior > 0:
        raise TrainingError("pass --prior DIR or --expert-prior N, not both")
    if kind.learner == "bc" and not has_prior:
        raise TrainingError(
            "--policy bc_probe clones demonstrations: pass --prior DIR (insertkit demos record)"
        )


def check_same_run(config: TrainConfig, logdir: Path) -> None:
    """A run folder resumes only the run that made it: the settings that shape the learning must match."""
    path = logdir / "config.json"
    if not path.is_file():
        return
    mine, theirs = config.to_json(), json.loads(path.read_text())
    # Settings added since that run was made read as their defaults (which is what it ran).
    theirs = _with_defaults(theirs, TrainConfig(policy=config.policy).to_json())
    # Free: what does not shape the learning (steps: a resume keeps the ring and anneal it started with).
    # eval_handoff: the final ladder only (the selection's handoffs do not follow it); ladder.json says which ran.
    free = {"steps", "eval_episodes", "threads", "checkpoint_every", "ladder_rungs", "eval_handoff"}
    diff = sorted(k for k in set(mine) | set(theirs) if k not in free and mine.get(k) != theirs.get(k))
    if diff:
        raise TrainingError(
            f"{logdir} holds a run with other settings ({', '.join(diff)}); resume it with the same "
            "options or use a fresh --logdir"
        )


def _with_defaults(theirs: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """`theirs` with the keys it lacks taken from `defaults` (nested dicts too)."""
    out = dict(theirs)
    for k, v in defaults.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, dict) and isinstance(out[k], dict):
            out[k] = _with_defaults(out[k], v)
    return out
