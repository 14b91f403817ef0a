"""The issue's acceptance figure for the staged pipeline: on 100 seeded trials (50 SFP, 50 SC) with the
`search` finish, tracker-like port noise and the in-hand plug pose from the wrist images (or none: the
configured grasp), at least 90 full insertions, no wrong port, no off-limit contact, mean total >= 80.
Run with `python -m pytest -m slow` (about 1.5 minutes per case on 2 cores; the learned-tracker case about 3)."""

import numpy as np
import pytest

from insertkit.board.config import random_trial
from insertkit.episodes.staged import staged_factory
from insertkit.episodes.staged_batch import run_staged_batch
from insertkit.episodes.summary import summarize


@pytest.mark.slow
@pytest.mark.parametrize("plug_pose", ["vision", "nominal"])
def test_search_finish_meets_the_issue_figure(plug_pose):
    rng = np.random.default_rng(100)  # as `insertkit episode --trials 100 --plug balanced --seed 100`
    trials = [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(100)]
    factory = staged_factory("search", estimator="noisy", plug_pose=plug_pose, handoff=0.04)
    results = run_staged_batch(trials, factory, seed=100, workers=2)
    s = summarize([r.record for r in results])["all"]
    assert s["aborted"] == 0
    assert s["full"] >= 90 and s["wrong_port"] == 0 and s["offlimit"] == 0
    assert s["mean_total"] >= 80.0


@pytest.mark.slow
def test_search_with_the_learned_tracker_meets_the_issue_figure():
    """The same figure with insertkit's tracker and its learned detector (look-around and the hover
    re-track on, the defaults): 98/100 full when measured (docs/episode.md)."""
    rng = np.random.default_rng(100)
    trials = [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(100)]
    factory = staged_factory(
        "search",
        estimator="tracker",
        estimator_options={"detector": "learned"},
        plug_pose="vision",
        handoff=0.04,
    )
    results = run_staged_batch(trials, factory, seed=100, workers=2)
    s = summarize([r.record for r in results])["all"]
    assert s["aborted"] == 0
    assert s["full"] >= 90 and s["wrong_port"] == 0 and s["offlimit"] == 0
    assert s["mean_total"] >= 80.0
