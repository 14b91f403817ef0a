"""The trials a command runs: a trial YAML or packaged config, or seeded random trials (`--plug sfp|sc|mixed`,
and the episode verb's `balanced`), with the checks of `--trials` and `--seed`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from insertkit.errors import UsageError, quoted

if TYPE_CHECKING:
    from insertkit.board.config import Trial


def cli_trials(config: str | None, n: int, seed: int, plug: str) -> tuple[Trial, ...]:
    from insertkit.board.config import load_trials, random_trial_set
    from insertkit.resources import resolve_config

    if config is not None:
        path = resolve_config(config)  # a packaged name (aic_sample) or a path
        if not path.is_file():
            raise UsageError(
                f"--config {config}: not a file; pass a trial YAML or a packaged name (aic_sample)"
            )
        return load_trials(path).trials
    if plug not in ("sfp", "sc", "mixed"):
        raise UsageError(f"--plug {plug!r} is not known; use sfp, sc or mixed")
    check_trials_and_seed(n, seed)
    return random_trial_set(seed, n, None if plug == "mixed" else plug).trials


MAX_TRIALS = 100_000  # a batch's journal holds a line per trial; more is a typo, not a batch


def check_trials_and_seed(n: int, seed: int) -> None:
    if not 1 <= n <= MAX_TRIALS:
        raise UsageError(f"--trials {n}: use 1 to {MAX_TRIALS} trials")
    if seed < 0:  # numpy's generators take seeds >= 0 (trial i gets seed + i)
        raise UsageError(f"--seed {seed}: use a seed >= 0")


def episode_trials(config: str | None, n: int, seed: int, plug: str) -> Sequence[Trial]:
    """The episode verb's trials: `cli_trials`, plus `--plug balanced` (alternating SFP and SC, so N trials
    hold N/2 of each, from one seeded generator)."""
    if config is not None or plug != "balanced":
        return cli_trials(config, n, seed, plug)
    import numpy as np

    from insertkit.board.config import random_trial

    check_trials_and_seed(n, seed)
    rng = np.random.default_rng(seed)
    return [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(n)]


def check_file_names(trial_list: Sequence[Any], flag: str) -> None:
    """A trial's name becomes a file name in `flag`'s folder, so it must not reach outside it."""
    for t in trial_list:
        name = str(t.name)
        if name in ("", ".", "..") or Path(name).name != name or "\\" in name or "\0" in name:
            raise UsageError(
                f"trial {quoted(name)}: not a plain file name, so it cannot name a file in {flag}"
            )


__all__ = ["MAX_TRIALS", "check_file_names", "check_trials_and_seed", "cli_trials", "episode_trials"]
