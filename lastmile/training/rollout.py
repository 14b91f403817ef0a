"""Last-mile episodes for training and evaluation: a fresh handoff in `insertkit/LastMile-v0`, the
handoff the staged pipeline would give (`training_handoff`), an actor driven through a `Featurizer`,
optional takeover by the privileged expert, and the challenge's Tier 3 of the final state.

Privileged state (the true port and grasp) is read here for three things only: the in-hand estimate's
simulated error, the expert, and `port_truth` for the ground-truth-pose ablation. The actor's inputs
come from deploy observations (`tests/test_train.py::test_privileged_state_never_reaches_an_observation`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
from numpy.typing import NDArray

from insertkit.api import Handoff, InvalidActionError, LastMilePolicy, parse_action
from insertkit.lastmile import registry
from insertkit.lastmile.fallback import StallClock
from insertkit.lastmile.learned import Featurizer
from insertkit.lastmile.training.intervention import PrivilegedExpert
from insertkit.lastmile.training.scenarios import scenario_start
from insertkit.scoring import tier3_score
from insertkit.sim.env import LastMileConfig, LastMileEnv
from insertkit.sim.trace import scoring_trace
from insertkit.transforms import Mat4, make_T, so3_exp, translation

if TYPE_CHECKING:
    from insertkit.sim.workcell import Workcell


def episode_seed(seed: int, episode: int, salt: int = 0) -> int:
    return int(np.random.default_rng([seed, episode, salt]).integers(2**31))


def training_handoff(
    env: LastMileEnv, rng: np.random.Generator, inhand_noise: tuple[float, float]
) -> Handoff:
    """What the staged pipeline would hand over at the env's handoff: the commanded TCP target, an in-hand
    estimate (the true grasp with an estimation error of `inhand_noise`) and the port estimate that
    geometry would have believed (the port on that estimate's axis). No ground truth beyond that."""
    cell, cfg = env.cell, env.config
    assert cell is not None
    world_T_tcp, placed_tcp_T_tip = env.commanded_world_T_tcp, env.placed_tcp_T_tip
    assert world_T_tcp is not None and placed_tcp_T_tip is not None  # the env has a cell
    E = cell.entrance_depth()
    # The grasp the arm was placed by: the truth, unless a scenario misoriented the plug unbeknownst
    # to the estimate (S2); the standoff: the config's, or a scenario's start (S1 presses past the face).
    tcp_T_tip, world_T_port, cov = estimated_axis(
        world_T_tcp, placed_tcp_T_tip, env.start_standoff, E, rng, inhand_noise
    )
    return Handoff(
        standoff=env.start_standoff,
        world_T_tcp=world_T_tcp,
        world_T_port=world_T_port,
        port_cov=cov,
        tcp_T_tip=tcp_T_tip,
        entrance_depth=E,
        plug_type=cell.plug_type,
        policy_dt=cfg.policy_dt,
        action_scale=cast(tuple[float, float], tuple(cfg.action_scale)),
        gains=cfg.gains,
    )


def estimated_axis(
    world_T_tcp: Mat4,
    tcp_T_tip_true: Mat4,
    standoff: float,
    entrance_depth: float,
    rng: np.random.Generator,
    inhand_noise: tuple[float, float],
) -> tuple[Mat4, Mat4, NDArray[np.float64]]:
    """(estimated tcp_T_tip, the port geometry would believe, its covariance): the true grasp with an
    in-hand estimation error of `inhand_noise` (m, rad sigma), and the port on that estimate's axis
    `standoff` past the mouth."""
    pos, rot = inhand_noise
    tcp_T_tip = tcp_T_tip_true @ make_T(so3_exp(rng.normal(0.0, rot, 3)), rng.normal(0.0, pos, 3))
    world_T_port = world_T_tcp @ tcp_T_tip @ translation(0.0, 0.0, standoff + entrance_depth)
    return tcp_T_tip, world_T_port, np.diag([pos**2] * 3 + [rot**2] * 3)


def tier3_of(cell: Workcell) -> tuple[float, str]:
    """The challenge's Tier 3 of the cell's current state, as if the policy returned success now."""
    result = tier3_score(scoring_trace(cell, success=True, policy_ok=True, duration=cell.time))
    return result.score, result.kind


@dataclass(frozen=True)
class StepState:
    """The privileged state after one step (training only): the tip's lateral offset from the true
    axis and its depth past the mouth (m), the tared force magnitude (N), off-limit contacts."""

    lateral_m: float
    depth_m: float
    force_n: float
    offlimit_contacts: int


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
    intervention_steps: int = 0  # steps a takeover (expert, plugin or operator) executed
    # Per step: whether the takeover executed it, and the privileged state after it (`StepState`), for
    # the storage rule and the recovery gate; not logged.
    intervened_mask: list[bool] = field(default_factory=list, repr=False)
    trace: list[StepState] = field(default_factory=list, repr=False)

    def row(self) -> dict[str, Any]:
        hidden = ("transitions", "intervened_mask", "trace")
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in hidden}


# --- who takes over -------------------------------------------------------------------------------
class Takeover(Protocol):
    """Acts in place of the actor from some step on: the privileged expert (success seeding, the expert
    prior) or any last-mile plugin (a prior of the classical `search`, its rung of the ladder).
    `actor_bounded`: its actions go through the actor's composition (clipped to what an actor output
    can reach, the box), so a clone can reproduce exactly what was executed."""

    actor_bounded: bool

    def start(self, env: LastMileEnv, handoff: Handoff) -> None: ...

    def act(self, env: LastMileEnv, obs: Mapping[str, Any]) -> NDArray[np.float64] | None:
        """The env action of this step, or None to let the actor act it (an operator's released
        deadman; the expert and plugins always act)."""

    def sync(self, world_T_cmd: Mat4) -> None:
        """Someone else executed `world_T_cmd` (a teacher in shadow labels the learner's states)."""


class ExpertTakeover:
    """The privileged expert of `lastmile.training.intervention` (reads the truth: training only)."""

    actor_bounded = False

    def start(self, env: LastMileEnv, handoff: Handoff) -> None:
        self.expert = PrivilegedExpert()
        assert env.cell is not None  # after reset()
        self.expert.start(env.cell, env.config.policy_dt)

    def act(self, env: LastMileEnv, obs: Mapping[str, Any]) -> NDArray[np.float64]:
        world_T_cmd = env.commanded_world_T_tcp
        assert env.cell is not None and world_T_cmd is not None  # after reset()
        return self.expert.act(env.cell, world_T_cmd, env.config.action_scale)

    def sync(self, world_T_cmd: Mat4) -> None:
        pass  # it reads the env's command every step


class PluginTakeover:
    """A last-mile plugin acting on deploy observations from the handoff it is given. Requested gains
    must be the env's (the actor cannot change them, so a clone of other gains would not reproduce)."""

    actor_bounded = True

    def __init__(self, policy: LastMilePolicy) -> None:
        self.policy = policy

    def start(self, env: LastMileEnv, handoff: Handoff) -> None:
        assert env.cell is not None
        self.policy.reset(env.cell.task, handoff)

    def act(self, env: LastMileEnv, obs: Mapping[str, Any]) -> NDArray[np.float64]:
        delta, gains = parse_action(self.policy.act(obs))
        if gains is not None and gains != env.config.gains:
            raise InvalidActionError(
                f"policy {getattr(self.policy, 'name', self.policy)!r} asks for gains {gains} but the "
                f"last-mile env runs {env.config.gains}; a prior or rung needs the env's gains"
            )
        return delta

    def sync(self, world_T_cmd: Mat4) -> None:
        sync = getattr(self.policy, "sync_command", None)
        if sync is None:
            raise TypeError(
                f"policy {getattr(self.policy, 'name', self.policy)!r} cannot label another policy's "
                "states: it needs sync_command(world_T_cmd) (see lastmile/search.py)"
            )
        sync(world_T_cmd)


# --- the online episode ----------------------------------------------------------------------------
class Rollout:
    """Runs last-mile episodes in the env with a Featurizer and an actor function (module docstring)."""

    def __init__(
        self,
        env_config: LastMileConfig,
        inhand_noise: tuple[float, float],
        features_fn: Callable[[NDArray[np.uint8]], Any] | None = None,
        stage_fn: Callable[[NDArray[np.uint8]], Any] | None = None,
    ) -> None:
        """`stage_fn`: the global view -> the stage embedding (`StageModel.embed`); the env must render
        the view (`env_config.global_view`). Every kind then reads `stage` (learner) or `global` (a
        deployed actor, which embeds it itself)."""
        if stage_fn is not None and env_config.global_view is None:
            raise ValueError("Rollout: a stage_fn needs env_config.global_view (the view it embeds)")
        self.env = LastMileEnv(env_config)
        self.inhand_noise = inhand_noise
        self.features_fn = features_fn
        self.stage_fn = stage_fn

    def close(self) -> None:
        self.env.close()

    def _inputs(
        self, feat: Featurizer, obs: Mapping[str, Any], truth: Mat4, use_features: bool
    ) -> dict[str, Any]:
        features = None
        if use_features and feat.kind.images and self.features_fn is not None:
            features = self.features_fn(obs["images"])
        x = feat.inputs(obs, world_T_port=truth, features=features)
        if self.stage_fn is not None:
            if use_features:
                x["stage"] = np.asarray(self.stage_fn(obs["global"]), np.float16)
            else:
                x["global"] = obs["global"]
        return x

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
        takeover: Callable[[], Takeover] = ExpertTakeover,
        shadow: Callable[[], Takeover] | None = None,
        scenario: str | None = None,
        stall: tuple[float, float] | None = None,
    ) -> EpisodeResult:
        """One episode from a fresh handoff. `actor(inputs) -> actor action`; with `intervene_after`, a
        `takeover()` (the privileged expert by default) acts from that step on. `port_truth`: gt_pose reads
        the true port pose. `use_features`: image kinds get trunk features (the learner); False: raw
        images (a deployed actor). `shadow()`: a teacher that sees every step from the handoff, told the
        executed command, and whose action (as an actor output) is recorded instead of the actor's: DAgger's
        labels of the learner's own states (not what was executed: for cloning, not for a critic).
        `scenario`: a failure start ("s1", "s2": `scenarios.py`) instead of the nominal handoff.
        `stall` (seconds, metres): the takeover waits, past `intervene_after`, until the measured tip has
        not advanced that far along the estimated axis for that long (the `fallback` policy's rule, deploy
        inputs only), and starts from the command the env holds, not the handoff's."""
        rng = np.random.default_rng([seed, index, 7])
        options = None
        if scenario is not None:  # its own stream: the nominal draws of the episode are unchanged
            options = {"start": scenario_start(scenario, np.random.default_rng([seed, index, 13]))}
        obs, info = self.env.reset(seed=episode_seed(seed, index), options=options)
        cell = self.env.cell
        assert cell is not None  # after reset()
        handoff = training_handoff(self.env, rng, self.inhand_noise)
        featurizer.reset(handoff)
        truth = cell.port().world_T_port if port_truth else handoff.world_T_port
        x = self._inputs(featurizer, obs, truth, use_features)
        expert: Takeover | None = None
        teacher = shadow() if shadow is not None else None
        if teacher is not None:
            teacher.start(self.env, handoff)
        transitions: list[tuple] = []
        mask: list[bool] = []
        trace: list[StepState] = []
        clock = None if stall is None else StallClock(handoff, *stall)
        ret = 0.0
        while True:
            stalled = clock is None or clock.update(obs, featurizer.k * self.env.config.policy_dt)
            if intervene_after is not None and expert is None and featurizer.k >= intervene_after and stalled:
                expert = takeover()
                start = handoff if clock is None else clock.handoff_from(self.env.commanded_world_T_tcp)
                expert.start(self.env, start)
            # A takeover may decline a step (an operator without the deadman): the actor acts then.
            a_env = expert.act(self.env, obs) if expert is not None else None
            took = a_env is not None
            if took:
                a_actor = featurizer.to_actor_action(a_env)
                assert expert is not None  # it acted
                if expert.actor_bounded:
                    a_env = featurizer.compose(a_actor)
            else:
                a_actor = np.asarray(actor(x), np.float32)
                a_env = featurizer.compose(a_actor)
            mask.append(took)
            if teacher is not None:
                world_T_cmd = self.env.commanded_world_T_tcp
                assert world_T_cmd is not None  # after reset()
                teacher.sync(world_T_cmd)
                a_actor = featurizer.to_actor_action(teacher.act(self.env, obs))
            assert a_env is not None  # the takeover's or the actor's
            obs, reward, terminated, truncated, info = self.env.step(a_env)
            featurizer.advance(a_env)
            ret += reward
            force = float(np.linalg.norm(np.nan_to_num(np.asarray(obs["ft"], float)[:3])))
            trace.append(
                StepState(info["lateral_error_m"], info["depth_m"], force, int(info["offlimit_contacts"]))
            )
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
            any(mask),
            info["lateral_error_m"] * 1e3,
            info["depth_m"] * 1e3,
            transitions,
            int(sum(mask)),
            mask,
            trace,
        )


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


__all__ = [
    "EpisodeResult",
    "ExpertTakeover",
    "PluginTakeover",
    "Rollout",
    "StepState",
    "Takeover",
    "episode_seed",
    "estimated_axis",
    "ladder_row",
    "plugin_takeover",
    "tier3_of",
    "training_handoff",
]


def plugin_takeover(policy: str, options: tuple[tuple[str, Any], ...] = ()) -> Callable[[], Takeover]:
    """The privileged expert for "expert"; otherwise the installed last-mile plugin of that name, made
    with `options`. One is made here, so an unknown name or option fails now, not after an hour."""
    if policy == "expert":
        return ExpertTakeover
    kwargs = dict(options)
    registry.create(policy, **kwargs)
    return lambda: PluginTakeover(registry.create(policy, **kwargs))
