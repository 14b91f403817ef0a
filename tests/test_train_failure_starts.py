"""`insertkit train --failure-starts R`: that share of online episodes begins from S1 or S2 (the error
states a Recovery Buffer is made of); without it, no episode does and nothing is drawn."""

from __future__ import annotations

import pytest

from insertkit.lastmile.training.config import TrainConfig, TrainingError
from insertkit.lastmile.training.scenarios import online_start


def test_the_share_of_failure_starts_and_both_kinds():
    starts = [
        online_start(TrainConfig(policy="residual_sac", failure_starts=0.5, seed=3).failure_starts, 3, k)
        for k in range(400)
    ]
    share = sum(s is not None for s in starts) / len(starts)
    assert 0.42 < share < 0.58  # 0.5 within about three binomial standard errors (0.025)
    assert {s for s in starts if s} == {"s1", "s2"}
    again = [
        online_start(TrainConfig(policy="residual_sac", failure_starts=0.5, seed=3).failure_starts, 3, k)
        for k in range(400)
    ]
    assert again == starts  # seeded by the run and the episode
    assert all(
        online_start(TrainConfig(policy="residual_sac").failure_starts, 0, k) is None for k in range(50)
    )
    assert all(online_start(1.0, 0, k) for k in range(50))


def test_a_bad_share_is_refused():
    with pytest.raises(TrainingError, match="failure_starts"):
        TrainConfig(policy="residual_sac", failure_starts=1.5)


def test_the_cli_refuses_a_bad_share_in_one_line(tmp_path, capsys):
    from tests.test_bad_input import _refused

    run = tmp_path / "run"
    _refused(
        [
            "train",
            "--policy",
            "residual_sac",
            "--steps",
            "10",
            "--logdir",
            str(run),
            "--failure-starts",
            "-0.1",
        ],
        capsys,
        "failure_starts",
    )
    assert not run.exists()


def test_online_episodes_begin_from_the_failure_start(tmp_path):
    import csv

    from insertkit.lastmile.training.train import Trainer
    from tests.test_train import tiny

    rows = {}
    for share in (0.0, 1.0):
        run = tmp_path / f"r{share}"
        Trainer(tiny(eval_episodes=0, steps=30, failure_starts=share), run).run()
        with (run / "episodes.csv").open() as f:
            rows[share] = next(csv.DictReader(f))
    # the same episode seed: nominally the tip starts on the axis 1 cm out; from S1/S2 it does not
    nominal, failed = rows[0.0], rows[1.0]
    assert (nominal["lateral_mm"], nominal["depth_mm"], nominal["ret"]) != (
        failed["lateral_mm"],
        failed["depth_mm"],
        failed["ret"],
    )
