"""`insertkit train`: train a learned last-mile policy, export its deploy actor, run the ladder
(see docs/train.md)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console
from insertkit.tools.options import parse_floats, parse_key_values

if TYPE_CHECKING:
    from insertkit.lastmile.rl.nets import TrunkLevel

app = typer.Typer(
    help="Train a learned last-mile policy (residual_sac, rlpd, gt_pose, bc_probe).",
    invoke_without_command=True,
)
console = cli_console()
TRUNK_LEVEL = 2  # the ResNet18-GN's stride-16 map (256 channels): 4 x 4 at 64 px
TRUNK_POOL = 2


def tracker_trunk() -> tuple[TrunkLevel, int]:
    """The tracker's frozen ResNet18-GN trunk (its committed weights), as (B, 3, H, W) -> (B, 256, 2, 2)."""
    from insertkit.lastmile.rl.nets import TrunkLevel
    from insertkit.tracker.learned import TRUNK_FILE, WEIGHTS_DIR
    from insertkit.tracker.nets import ResNet18GN, load_trunk

    trunk = load_trunk(WEIGHTS_DIR / TRUNK_FILE)
    return TrunkLevel(trunk, TRUNK_LEVEL, TRUNK_POOL), ResNet18GN.channels[TRUNK_LEVEL]


@app.callback()
def train(
    policy: Annotated[str, typer.Option(help="residual_sac, rlpd, gt_pose or bc_probe.")] = "rlpd",
    handoff: Annotated[float, typer.Option(help="Standoff before the port mouth at the start, m.")] = 0.04,
    handoff_noise: Annotated[
        float,
        typer.Option(
            help="Sigma of the online handoff's lateral error per port-frame axis, m (the tracker's error: "
            "`insertkit episode --json` reports it as handoff_stats)."
        ),
    ] = 0.0005,
    inhand_noise: Annotated[
        str,
        typer.Option(
            help="Sigma of the online in-hand estimate's error, 'METRES,RADIANS' (the wrist-image plug pose's "
            "error: plug_err in handoff_stats)."
        ),
    ] = "0.0003,0.005",
    steps: Annotated[
        int, typer.Option(help="Online env steps (SAC kinds) or gradient steps (bc_probe).")
    ] = 3000,
    seed: Annotated[int, typer.Option(help="Seed of everything random in the run.")] = 0,
    prior: Annotated[
        Path | None, typer.Option(help="Demonstration folder (insertkit demos record) for the prior buffer.")
    ] = None,
    logdir: Annotated[
        Path | None, typer.Option(help="Run folder (default runs/train/POLICY); an existing run resumes.")
    ] = None,
    eval_episodes: Annotated[int, typer.Option(help="Fresh trials per rung of the evaluation ladder.")] = 50,
    intervene: Annotated[
        float, typer.Option(help="Probability of a privileged takeover per online episode (0: none).")
    ] = 0.5,
    intervene_final: Annotated[
        float, typer.Option(help="... annealed linearly down to this (never above --intervene).")
    ] = 0.1,
    intervene_after: Annotated[int, typer.Option(help="Actor steps before the takeover.")] = 30,
    takeover: Annotated[
        str,
        typer.Option(
            help="Who takes over: expert (privileged) or a last-mile plugin (search: deploy inputs only, "
            "with --prior-option when it is --prior-policy)."
        ),
    ] = "expert",
    intervene_on: Annotated[
        str,
        typer.Option(
            help="When the takeover starts: steps (after --intervene-after) or stall (past them, once the "
            "measured tip has not advanced 0.5 mm in 2 s: the fallback policy's rule)."
        ),
    ] = "steps",
    residual: Annotated[
        bool | None,
        typer.Option(
            "--residual/--no-residual", help="Add the actor to the axial base descent (default: the kind's)."
        ),
    ] = None,
    utd: Annotated[int, typer.Option(help="Critic updates per env step.")] = 8,
    critics: Annotated[int, typer.Option(help="Critics in the ensemble.")] = 10,
    batch: Annotated[int, typer.Option(help="Batch size (half prior, half online with a prior).")] = 256,
    image_size: Annotated[int, typer.Option(help="Wrist image size, px (image kinds).")] = 64,
    max_episode_steps: Annotated[
        int, typer.Option(help="Steps before an episode is cut (50 ms each).")
    ] = 260,
    init_temperature: Annotated[float, typer.Option(help="SAC's initial temperature alpha.")] = 0.01,
    anchor_weight: Annotated[
        float,
        typer.Option(help="Pull the actor toward its initial (warm-started) self on every row (0: none)."),
    ] = 0.0,
    anchor_log_std: Annotated[
        float,
        typer.Option(help="With --anchor-weight: also hold the log-std, this x its MSE (0: the mean only)."),
    ] = 0.0,
    target_entropy: Annotated[
        float | None,
        typer.Option(help="Entropy the temperature tunes to (default -|A|/2 = -3; lower explores less)."),
    ] = None,
    actor_bc_weight: Annotated[
        float,
        typer.Option(
            help="Pull the actor toward the prior's actions (TD3+BC style; 0.4 ~ its alpha 2.5; 0: RLPD)."
        ),
    ] = 0.0,
    expert_prior: Annotated[
        int,
        typer.Option(help="Without --prior: N seated episodes of the privileged expert as the prior."),
    ] = 0,
    prior_policy: Annotated[
        str,
        typer.Option(
            help="Who records the --expert-prior episodes: expert (privileged) or a last-mile plugin (search)."
        ),
    ] = "expert",
    prior_option: Annotated[
        list[str] | None,
        typer.Option(help="KEY=VALUE for the --prior-policy plugin (and its rung), repeatable."),
    ] = None,
    rungs: Annotated[
        str,
        typer.Option(
            help="Ladder rungs, comma-separated: axial_base (the residual's base descent alone), initial, "
            "trained or a plugin name (geometric, search, ...)."
        ),
    ] = "axial_base,initial,trained",
    eval_handoff: Annotated[
        str,
        typer.Option(
            help="Ladder handoffs: deploy (the staged pipeline with the tracker and the wrist-image plug "
            "pose, as `insertkit episode` runs) or privileged (the env's, simulated from the true port and "
            "grasp; fast)."
        ),
    ] = "deploy",
    residual_scale: Annotated[
        float, typer.Option(help="Env action units of a residual at |a| = 1 (1 = 2 mm / 0.02 rad per step).")
    ] = 0.3,
    pretrain_actor: Annotated[
        int, typer.Option(help="Warm start: BC updates of the SAC actor on the prior before going online.")
    ] = 0,
    critic_warmup: Annotated[
        int, typer.Option(help="Warm start: critic-only updates on the prior after the actor's BC.")
    ] = 0,
    dagger_rounds: Annotated[
        int,
        typer.Option(help="Warm start: DAgger rounds (the clone drives, --prior-policy labels in shadow)."),
    ] = 0,
    dagger_episodes: Annotated[int, typer.Option(help="Clone episodes per DAgger round.")] = 20,
    dagger_updates: Annotated[int, typer.Option(help="Cloning updates after each DAgger round.")] = 1000,
    threads: Annotated[
        int | None, typer.Option(help="torch threads (default: insertkit --threads, the CLI's default).")
    ] = None,
    pessimism: Annotated[
        float, typer.Option(help="Actor objective: the critics' mean Q minus this x their spread (0: mean).")
    ] = 0.0,
    actor_own_encoder: Annotated[
        bool,
        typer.Option(
            help="From the online phase on the actor reads a frozen copy of the encoder, so the critics' "
            "updates of the shared one cannot move its mean."
        ),
    ] = False,
    actor_lr: Annotated[
        float, typer.Option(help="The actor's Adam learning rate (a smaller one drifts less per update).")
    ] = 3e-4,
    target_pessimism: Annotated[
        float | None,
        typer.Option(
            help="TD target: the target critics' mean Q minus this x their spread, in place of the "
            "random subset-min (unset: the subset-min).",
            show_default=False,
        ),
    ] = None,
    select_episodes: Annotated[
        int,
        typer.Option(
            help="Held-out trials per checkpoint; the best actor is kept in deploy_best/ (0: none)."
        ),
    ] = 0,
    checkpoint_every: Annotated[
        int,
        typer.Option(help="Online episodes between checkpoints (and held-out selections, and anchor moves)."),
    ] = 10,
    select_handoff: Annotated[
        str,
        typer.Option(
            help="The selection's handoffs: privileged (the env's, fast) or deploy (the staged pipeline "
            "with the tracker, as the actor is deployed)."
        ),
    ] = "privileged",
    select_margin: Annotated[
        float,
        typer.Option(
            help="A checkpoint that ties the best on seats replaces it only when its paired gain in the "
            "tie-break, on the same trials, exceeds this many standard errors (0: any gain)."
        ),
    ] = 0.0,
    anchor_to_best: Annotated[
        bool,
        typer.Option(
            help="With --anchor-weight and --select-episodes: each checkpoint the selection keeps becomes "
            "the anchor (a ratchet; default: the anchor stays the initial actor)."
        ),
    ] = False,
    recovery_fraction: Annotated[
        float,
        typer.Option(
            help="Recovery Buffer share of each batch (0.2: Demo : RL : Recovery = 4 : 4 : 2; 0: none)."
        ),
    ] = 0.0,
    failure_starts: Annotated[
        float,
        typer.Option(help="Share of online episodes begun from the S1 or S2 failure start (0: none)."),
    ] = 0.0,
    intervened_to_prior: Annotated[
        bool, typer.Option(help="Transitions a takeover executed go to the prior too (HIL-SERL's rule).")
    ] = False,
    teleop: Annotated[
        str | None,
        typer.Option(
            help="An operator may take over online episodes: spacemouse (a 3D mouse over hidapi), "
            "keyboard (keys typed in this terminal) or keyboard:/dev/input/eventN (a Linux keyboard device, "
            "whose key releases drop the deadman at once)."
        ),
    ] = None,
    global_model: Annotated[
        Path | None,
        typer.Option(
            help="A stage model (insertkit classify stages --out DIR): its frozen embedding of the global "
            "camera's view becomes an input of the policy (the seed's +Global)."
        ),
    ] = None,
    reward: Annotated[
        str,
        typer.Option(
            help="Insertion reward: sim (the simulator's event) or classifier (--success-model's verdict)."
        ),
    ] = "sim",
    success_model: Annotated[
        Path | None, typer.Option(help="With --reward classifier: a folder of `insertkit classify success`.")
    ] = None,
) -> None:
    """Train POLICY from a HANDOFF standoff, checkpointing and exporting `deploy/` as it goes, then
    evaluate the axial base vs the initial vs the trained actor on fresh trials (by default in the staged
    pipeline with deployable estimators; --eval-handoff privileged: from handoffs simulated from the
    truth, labelled so)."""
    import dataclasses

    from tqdm import tqdm

    from insertkit.lastmile.learned import KINDS
    from insertkit.lastmile.training.dagger import DaggerConfig, DaggerError
    from insertkit.lastmile.training.train import TrainConfig, Trainer, TrainingError
    from insertkit.lastmile.training.warmstart import WarmStartConfig

    if policy not in KINDS:
        raise UsageError(f"--policy {policy!r} is not a learned policy; use one of {', '.join(KINDS)}")
    if prior is not None and not (prior / "manifest.json").is_file():
        raise UsageError(f"--prior {prior}: no manifest.json there; record one with `insertkit demos record`")
    if (
        utd < 1
        or critics < 2
        or batch < 2
        or not init_temperature > 0
        or actor_bc_weight < 0
        or anchor_weight < 0
        or not residual_scale > 0
        or anchor_log_std < 0
        or not pessimism >= 0
        or not (target_pessimism is None or 0 <= target_pessimism < float("inf"))
        or select_episodes < 0
        or not 0 < actor_lr < 1
    ):
        raise UsageError(
            "--utd must be >= 1, --critics >= 2, --batch >= 2, --init-temperature > 0, --residual-scale > 0, "
            "--actor-bc-weight, --anchor-weight, --anchor-log-std, --pessimism, --target-pessimism (finite) "
            "and --select-episodes >= 0, --actor-lr in (0, 1)"
        )
    if teleop not in (None, "spacemouse", "keyboard") and not teleop.startswith("keyboard:"):
        raise UsageError(f"--teleop {teleop!r}: use spacemouse, keyboard or keyboard:/dev/input/eventN")
    sac = dataclasses.replace(
        TrainConfig().sac,
        utd_ratio=utd,
        num_critics=critics,
        actor_lr=actor_lr,
        actor_own_encoder=actor_own_encoder,
        init_temperature=init_temperature,
        actor_bc_weight=actor_bc_weight,
        target_entropy=target_entropy,
        anchor_weight=anchor_weight,
        anchor_log_std_weight=anchor_log_std,
        pessimism=pessimism,
        target_pessimism=target_pessimism,
    )
    try:
        if threads is not None:  # the CLI, not the trainer, sets the process's thread count
            from insertkit.tools.threads import set_torch_threads

            set_torch_threads(threads)
        config = TrainConfig(
            policy=policy,
            handoff=handoff,
            handoff_noise=handoff_noise,
            inhand_noise=cast(tuple[float, float], parse_floats(inhand_noise, "--inhand-noise", 2)),
            steps=steps,
            seed=seed,
            image_size=image_size,
            max_episode_steps=max_episode_steps,
            residual=residual,
            sac=sac,
            batch_size=batch,
            intervene=intervene,
            intervene_final=intervene_final,
            intervene_after=intervene_after,
            takeover=takeover,
            intervene_on=intervene_on,
            eval_episodes=eval_episodes,
            threads=threads,
            warm_start=WarmStartConfig(actor_steps=pretrain_actor, critic_steps=critic_warmup),
            expert_prior=expert_prior,
            prior_policy=prior_policy,
            dagger=DaggerConfig(dagger_rounds, dagger_episodes, dagger_updates),
            prior_options=tuple(parse_key_values(prior_option or [], "--prior-option").items()),
            ladder_rungs=tuple(r.strip() for r in rungs.split(",") if r.strip()),
            eval_handoff=eval_handoff,
            base=dataclasses.replace(TrainConfig().base, residual_scale=residual_scale),
            select_episodes=select_episodes,
            select_handoff=select_handoff,
            select_margin=select_margin,
            checkpoint_every=checkpoint_every,
            anchor_to_best=anchor_to_best,
            recovery_fraction=recovery_fraction,
            failure_starts=failure_starts,
            intervened_to_prior=intervened_to_prior,
            reward=reward,
            success_model=None if success_model is None else str(success_model),
            global_model=None if global_model is None else str(global_model),
        )
    except (TrainingError, DaggerError, ValueError) as e:
        raise UsageError(str(e)) from None
    trunk, channels = tracker_trunk() if KINDS[policy].images else (None, None)
    run_dir = logdir or Path("runs") / "train" / policy
    bar = tqdm(total=steps, desc=policy, unit="step", disable=None)

    def progress(event: str, data: dict) -> None:
        if event == "episode":
            bar.n = min(steps, int(data["env_steps"]))
            bar.set_postfix_str(
                f"ep {data['index']} {data['plug_type']} {data['tier3_kind']} T3 {data['tier3']:.0f}"
                + (f" ({takeover} took over)" if data["intervened"] else "")
            )
            bar.refresh()
        elif event == "bc":
            bar.n = int(data["step"])
            bar.set_postfix_str(f"loss {data['bc_loss']:.3f}")
            bar.refresh()
        elif event == "resume":
            bar.n = int(data["env_steps"])
            console.print(f"resuming {run_dir} at episode {data['episode']} ({data['env_steps']} env steps)")
            if "note" in data:
                console.print(f"resume: {data['note']}")
        elif event == "prior_stale":
            console.print(
                f"prior: the cached prior.npz was built from other inputs ({', '.join(data['changed'])}); rebuilding"
            )
        elif event == "prior":
            console.print(f"prior: {data['transitions']} demonstration transitions ({data['seconds']:.0f} s)")
        elif event == "warm_start":
            a, q = data.get("actor", {}), data.get("critic", {})
            console.print(
                "warm start: "
                + (f"actor BC mse {a['bc_mse']:.4f} " if a else "")
                + (f"critic loss {q['critic_loss']:.3f}, mean Q {q['q_mean']:.1f}" if q else "")
            )
        elif event == "dagger":
            console.print(
                f"dagger round {data['round']:.0f}: clone {data['full']:.0f}/{data['episodes']:.0f} full, "
                f"mean Tier 3 {data['mean_tier3']:.1f}; {data['labels']:.0f} labels, BC mse {data['bc_mse']:.4f}"
            )
        elif event == "checkpoint":
            console.print(f"checkpoint: {data['note']}")
        elif event == "health":
            console.print(f"learner health: {data['message']}")
        elif event == "select":
            console.print(
                f"held-out at episode {data['episode']}: {data['full']}/{data['n']} full, mean Tier 3 "
                f"{data['mean_tier3']:.1f}"
                + (f", mean total {data['mean_total']:.2f}" if "mean_total" in data else "")
                + (f", {data['margin_se']:+.1f} SE paired" if data.get("margin_se") is not None else "")
                + (" (best so far)" if data["selected"] else "")
                + (
                    f" (privileged: {', '.join(data['privileged'])})"
                    if data["privileged"]
                    else " (staged, deploy inputs)"
                )
            )
        elif event == "anchor":
            console.print(f"anchor: the actor of episode {data['episode']} (--anchor-to-best)")
        elif event == "eval":
            console.print(
                f"ladder {data['rung']:>9}: {data['full']}/{data['n']} full, {data['partial']} partial, "
                f"mean Tier 3 {data['mean_tier3']:.1f}, {data['seconds_per_episode']:.1f} s/episode "
                f"({_rung_label(data)})"
            )
        elif event == "eval_episode":  # a staged rung's episodes take seconds each
            bar.set_postfix_str(f"ladder {data['rung']} {data['done']}/{data['n']}")
            bar.refresh()
        elif event == "eval_handoff":
            console.print(f"ladder: {data['now']} handoffs (this folder's last ladder ran {data['was']})")

    operator: Any = None  # a SpaceMouseSource or a KeyboardSource
    if teleop == "spacemouse":
        from insertkit.lastmile.training.spacemouse import SpaceMouseError, SpaceMouseSource, hid_reader

        try:
            operator = SpaceMouseSource(hid_reader())
        except SpaceMouseError as e:
            raise UsageError(str(e)) from None
    elif teleop is not None:
        from insertkit.lastmile.training.keyboard import EvdevEvents, TerminalEvents
        from insertkit.lastmile.training.teleop import KeyboardSource, TeleopError

        try:
            device = teleop.partition(":")[2]
            operator = KeyboardSource(EvdevEvents(device) if device else TerminalEvents(sys.stdin))
        except TeleopError as e:
            raise UsageError(str(e)) from None
    staged = None
    if "deploy" in (config.eval_handoff, config.select_handoff):
        from insertkit.episodes.rungs import StagedRungs

        staged = StagedRungs()
    try:
        trainer = Trainer(
            config,
            run_dir,
            prior=prior,
            trunk=trunk,
            trunk_channels=channels,
            progress=progress,
            operator=operator,
            staged=staged,
        )
        summary = trainer.run()
    except TrainingError as e:
        raise UsageError(str(e)) from None
    finally:
        bar.close()
    console.print(
        f"wrote {run_dir}: deploy/ (TorchScript actor), ladder.json, curves.png, episodes.csv, learner.csv"
    )
    lad = summary["ladder"]
    console.print(
        f"ladder: {lad['eval_handoff']} handoffs ({lad['handoff']})"
        + (f"; privileged: {', '.join(lad['privileged'])}" if lad.get("privileged") else "")
    )
    for rung in config.ladder_rungs:
        if rung in lad:
            r = lad[rung]
            console.print(
                f"{rung:>9}: {r['full']}/{r['n']} full, {r['partial']} partial, mean Tier 3 {r['mean_tier3']:.1f}"
                f" ({_rung_label(r)})"
            )


def _rung_label(row: dict) -> str:
    """What a rung ran from: its estimators (deploy handoffs), and the ground truth it read, if any."""
    parts = [f"estimator {row['estimator']}, plug pose {row['plug_pose']}"] if "estimator" in row else []
    parts.append(f"privileged: {', '.join(row['privileged'])}" if row["privileged"] else "deployable")
    return "; ".join(parts)
