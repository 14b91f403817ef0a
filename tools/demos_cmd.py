"""`insertkit demos ...`: record last-mile demonstrations (see docs/demos.md)."""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console

if TYPE_CHECKING:
    from insertkit.geometry_ctrl.teacher import TeacherConfig

app = typer.Typer(no_args_is_help=True, help="Last-mile demonstrations (privileged teacher).")
console = cli_console()


@app.command("record")
def record(
    out: Annotated[Path, typer.Option(help="Folder for the shards and manifest.json.")],
    policy: Annotated[
        str, typer.Option(help="Demonstrator: an episode policy (teacher) or a staged last-mile policy.")
    ] = "teacher",
    n: Annotated[int, typer.Option(help="Number of random trials to record.")] = 10,
    seed: Annotated[
        int, typer.Option(help="Seed of the random trials and of trial i's noise (seed + i).")
    ] = 0,
    plug: Annotated[
        str, typer.Option(help="Plug types: sfp, sc, mixed or balanced (alternating).")
    ] = "balanced",
    handoff: Annotated[
        float, typer.Option(help="Keep each episode from this standoff before the port mouth on, m.")
    ] = 0.04,
    image_size: Annotated[int, typer.Option(help="Square image size per wrist camera, px.")] = 64,
    shard_size: Annotated[int, typer.Option(help="Episodes per .npz shard.")] = 8,
    keep_failures: Annotated[bool, typer.Option(help="Keep episodes without a correct insertion.")] = False,
) -> None:
    """Record demonstrations as mouth-relative transitions, sharded .npz plus a JSON manifest.

    Running the same command again on the same --out resumes after the last complete shard."""
    from tqdm import tqdm

    from insertkit.episodes.policies import factory, kind
    from insertkit.geometry_ctrl.teacher import PrivilegedTeacher, TeacherConfig
    from insertkit.lastmile.training.demos import DemoConfig, DemoEpisode, record_demos
    from insertkit.tools.trials import episode_trials

    if n < 1:
        raise UsageError(f"--n {n}: need at least 1 trial")
    if not 0.0 <= handoff <= 0.1:
        raise UsageError(f"--handoff {handoff}: use a standoff in [0, 0.1] m (e.g. 0.04 or 0.01)")
    if image_size < 8 or shard_size < 1:
        raise UsageError("--image-size must be >= 8 and --shard-size >= 1")
    make: Callable[..., Any]
    if policy == "teacher":
        # Come down the axis from above the cut, so every kept segment starts on the axis.
        teacher_cfg = TeacherConfig(approach_height=max(TeacherConfig().approach_height, handoff + 0.005))
        make = _TeacherFactory(teacher_cfg)
        _ = PrivilegedTeacher  # the demonstrator
    else:
        make = factory(policy, handoff=handoff) if kind(policy) == "lastmile" else factory(policy)
    trials = episode_trials(None, n, seed, plug)
    config = DemoConfig(
        handoff=handoff, image_size=image_size, episodes_per_shard=shard_size, keep_failures=keep_failures
    )
    bar = tqdm(total=n, desc="demos", unit="episode", disable=None)
    command = "insertkit " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else None

    def tick(ep: DemoEpisode) -> None:
        bar.update(1)
        bar.set_postfix_str(f"{ep.trial}: {'ok' if ep.success else ep.status} {ep.transitions} steps")

    manifest = record_demos(trials, out, make, seed, config, policy, tick, command)
    bar.close()
    kept = len(manifest["episodes"])
    steps = sum(e["transitions"] for e in manifest["episodes"])
    console.print(
        f"wrote {out}: {kept} episodes, {steps} transitions in {len(manifest['shards'])} shard(s); "
        f"{len(manifest['dropped'])} dropped"
    )


class _TeacherFactory:
    """Picklable zero-argument factory of a configured teacher."""

    def __init__(self, config: TeacherConfig) -> None:
        self.config = config

    def __call__(self):
        from insertkit.geometry_ctrl.teacher import PrivilegedTeacher

        return PrivilegedTeacher(self.config)
