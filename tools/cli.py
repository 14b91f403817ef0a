"""The `insertkit` command line: thin verbs over the library.

Bad input (a malformed config, an unknown policy or port) prints one line on stderr and exits 2.

The root command (its `--threads`, `threads.py`), the `sim` and `policies` verbs and the registry of the
others, each a thin typed front over the library in its own `*_cmd.py` (`episode`: `episode_cmd.py`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated

os.environ.setdefault("MUJOCO_GL", "egl")  # must be set before mujoco is imported

import typer

from insertkit.board.exceptions import InsertkitConfigError
from insertkit.errors import InsertkitError, UsageError, one_line
from insertkit.tools.console import cli_console
from insertkit.tools.episode_cmd import episode
from insertkit.tools.threads import default_threads, set_torch_threads
from insertkit.tools.trials import cli_trials

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Staged connector insertion toolkit.")
sim_app = typer.Typer(no_args_is_help=True, help="The embedded MuJoCo workcell.")
app.add_typer(sim_app, name="sim")
app.command()(episode)  # its own file: the verb with the most options
console = cli_console()


@app.callback()
def _root(
    threads: Annotated[
        int | None,
        typer.Option(
            help="Torch intra-op threads for every network this command runs (the tracker's detector, "
            "learned policies, training). Default: the CPUs this process may use, at most 4, shared "
            "out among --workers. On a busy or shared machine use 1: a thread that waits for a core "
            "stalls the others at every barrier.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Staged connector insertion toolkit."""
    set_torch_threads(default_threads() if threads is None else threads)


@sim_app.command("render")
def sim_render(
    out: Annotated[Path, typer.Option(help="Folder for the PNG images.")] = Path("renders"),
    config: Annotated[
        str | None,
        typer.Option(help="Packaged config name (aic_sample) or trial YAML (default: one random trial)."),
    ] = None,
    trial: Annotated[str | None, typer.Option(help="Trial name in --config (default: the first).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random trial and the grasp noise.")] = 0,
    scale: Annotated[float, typer.Option(help="Wrist camera resolution scale (1.0 = 1152 x 1024).")] = 0.25,
    depth: Annotated[bool, typer.Option(help="Also write depth images (16-bit PNG, millimetres).")] = False,
) -> None:
    """Render the three wrist views and an overview of a trial's workcell at the home pose."""
    import cv2
    import numpy as np

    from insertkit.sim.workcell import Workcell
    from insertkit.sim.world import WorldOptions

    if not 0.05 <= scale <= 1.0:
        raise UsageError(f"--scale {scale}: use a value in [0.05, 1.0]")
    trial_list = cli_trials(config, 1, seed, "mixed")
    chosen = trial_list[0] if trial is None else next((t for t in trial_list if t.name == trial), None)
    if chosen is None:
        raise UsageError(
            f"--trial {trial!r} is not in {config}; trials: {', '.join(t.name for t in trial_list)}"
        )
    cell = Workcell(chosen, seed=seed, options=WorldOptions(camera_scale=scale, arm_meshes=True))
    out.mkdir(parents=True, exist_ok=True)
    for cam in ("left", "center", "right", "overview"):
        img = cell.render(cam)
        cv2.imwrite(str(out / f"{cam}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if depth and cam != "overview":
            d = cell.render(cam, depth=True)
            cv2.imwrite(str(out / f"{cam}_depth.png"), np.clip(d * 1000.0, 0, 65535).astype(np.uint16))
    cell.close()
    console.print(f"wrote {out}/{{left,center,right,overview}}.png for {chosen.name}")


@app.command()
def policies() -> None:
    """List the installed episode policies."""
    from insertkit.episodes.policies import available

    for name in sorted(available()):
        console.print(name)


# Verbs that live in their own modules (one per stage); each exposes a typer `app`.
SUB_APPS = (
    ("calibrate", "insertkit.tools.calibrate_cmd"),
    ("track", "insertkit.tools.track_cmd"),
    ("demos", "insertkit.tools.demos_cmd"),
    ("train", "insertkit.tools.train_cmd"),
    ("datasets", "insertkit.tools.datasets_cmd"),
    ("doctor", "insertkit.tools.doctor_cmd"),
    ("aic", "insertkit.tools.aic_cmd"),
    ("classify", "insertkit.tools.classify_cmd"),
)


def _add_sub_apps() -> None:
    import importlib

    for name, module in SUB_APPS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:  # that stage is not built yet
                continue
            raise
        app.add_typer(mod.app, name=name)


_add_sub_apps()


def main(argv: list[str] | None = None) -> None:
    from insertkit.episodes.policies import UnknownPolicyError

    try:
        code = app(args=argv, standalone_mode=False)
    except (InsertkitConfigError, InsertkitError, UnknownPolicyError) as exc:
        print(f"insertkit: error: {one_line(str(exc))}", file=sys.stderr)
        raise SystemExit(2) from None
    except typer.Abort:
        raise SystemExit(130) from None
    except Exception as exc:
        import click

        # typer >= 0.20 parses with its own copy of click: its errors are not click's classes.
        parse_errors = (click.exceptions.ClickException, typer.exceptions.TyperException)
        if isinstance(exc, parse_errors) and hasattr(exc, "format_message"):
            print(f"insertkit: error: {one_line(exc.format_message())} (see --help)", file=sys.stderr)
            raise SystemExit(2) from None
        raise
    # Outside standalone mode typer returns an exit code instead of exiting (130 for a Ctrl-C in any verb).
    if isinstance(code, int) and not isinstance(code, bool) and code != 0:
        raise SystemExit(code)


if __name__ == "__main__":
    main()
