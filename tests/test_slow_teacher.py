"""The issue's acceptance figure for the workcell: the privileged teacher fully inserts in at least 95%
of 50 seeded random trials for SFP and for SC separately, with no off-limit contact.
Run with `python -m pytest -m slow` (about 2 minutes on 2 cores)."""

import pytest

from insertkit.board.config import random_trial_set
from insertkit.episodes.runner import run_batch
from insertkit.episodes.summary import summarize
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher


@pytest.mark.slow
@pytest.mark.parametrize("plug, seed", [("sfp", 100), ("sc", 200)])
def test_teacher_solves_random_trials(plug, seed):
    trials = random_trial_set(seed, 50, plug).trials
    records = run_batch(trials, PrivilegedTeacher, seed=seed, workers=2)
    s = summarize(records)[plug]
    assert s["aborted"] == 0
    assert s["full"] >= 48  # >= 95% of 50
    assert s["offlimit"] == 0 and s["wrong_port"] == 0
    assert s["mean_total"] > 90.0
