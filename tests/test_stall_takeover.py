"""The trainer's stall-triggered takeover (`--intervene-on stall`): the deployed `fallback` chain's rule in
the training loop, in the real last-mile env."""

from __future__ import annotations

import numpy as np
import pytest

from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer
from insertkit.lastmile.training.config import TrainConfig, TrainingError
from insertkit.lastmile.training.rollout import Rollout, plugin_takeover
from insertkit.sim.env import LastMileConfig


def test_a_held_actor_is_taken_over_by_search_once_it_stalls():
    # A non-residual actor that outputs zero holds the arm still: no progress along the axis, so the
    # 2 s / 0.5 mm rule fires at step 40 (50 ms a step), and `search` takes over from there, not earlier.
    rollout = Rollout(LastMileConfig(image_size=16, handoff=0.004, max_steps=70), (0.0003, 0.005))
    feat = Featurizer(KINDS["residual_sac"], BaseConfig(), residual=False)
    commands = []
    real_step = rollout.env.step

    def step(a):
        commands.append(rollout.env.commanded_world_T_tcp.copy())
        return real_step(a)

    rollout.env.step = step
    result = rollout.episode(
        0,
        lambda x: np.zeros(6),
        feat,
        seed=3,
        intervene_after=0,
        takeover=plugin_takeover("search"),
        stall=(2.0, 0.0005),
    )
    rollout.close()
    mask = result.intervened_mask
    assert mask[:40] == [False] * 40 and all(mask[40:]) and result.intervention_steps == len(mask) - 40
    # The held command did not move before the takeover; search's first command continues it (it starts
    # from the env's command, not the handoff's), and it then descends: the tip went deeper.
    assert np.allclose(commands[0], commands[39])
    assert np.linalg.norm(commands[41][:3, 3] - commands[40][:3, 3]) < 0.002
    assert result.depth_mm > -3.0  # from 4 mm before the mouth


def test_without_a_stall_the_takeover_never_starts():
    # The residual actor at zero is the axial base descent: steady progress 3 cm out, no stall in 25 steps.
    rollout = Rollout(LastMileConfig(image_size=16, handoff=0.03, max_steps=25), (0.0003, 0.005))
    result = rollout.episode(
        0,
        lambda x: np.zeros(6),
        Featurizer(KINDS["residual_sac"], BaseConfig()),
        seed=3,
        intervene_after=0,
        takeover=plugin_takeover("search"),
        stall=(1.0, 0.0005),
    )
    rollout.close()
    assert result.intervention_steps == 0 and not result.intervened


def test_bad_stall_settings_name_the_field():
    with pytest.raises(TrainingError, match="intervene_on"):
        TrainConfig(policy="residual_sac", intervene_on="later")
    with pytest.raises(TrainingError, match="stall_time"):
        TrainConfig(policy="residual_sac", intervene_on="stall", stall_time=0.0)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--intervene-on", "later"], "intervene_on 'later'"),
        (["--takeover", "nope"], "'nope' is not known"),
        (["--actor-lr", "0"], "--actor-lr in (0, 1)"),
    ],
)
def test_the_cli_refuses_bad_takeover_options_in_one_line(tmp_path, capsys, args, needle):
    from insertkit.tools.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["train", "--policy", "residual_sac", "--steps", "1", "--logdir", str(tmp_path), *args])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and needle in err and err.count("\n") == 1
