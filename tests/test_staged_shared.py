"""A staged batch loads the tracker's network once: `StagedFactory` shares a reusable port estimator
between the policies it makes, and the shared one gives the same episode as a fresh one."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from insertkit.board.config import load_trials
from insertkit.episodes.runner import run_episode
from insertkit.episodes.staged import StagedConfig, StagedFactory
from tests.conftest import SAMPLE_CONFIG

FAST = StagedConfig(lastmile="search", handoff=0.01, time_cap=0.3, look_around=False)


def _tracker_weights() -> bool:
    from insertkit.tracker.learned import WEIGHTS_DIR

    return (WEIGHTS_DIR / "keypoint_trunk.pt").is_file()


def test_the_tracker_is_built_once_per_factory_and_not_pickled():
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    factory = StagedFactory(FAST)
    first, second = factory(), factory()
    assert first is not second and first.port_estimator is second.port_estimator
    assert first.plug_estimator is not second.plug_estimator  # not reusable: fresh per trial
    copy = pickle.loads(pickle.dumps(factory))
    assert copy == factory and copy().port_estimator is not first.port_estimator  # a worker builds its own


def test_a_non_reusable_estimator_is_built_per_trial():
    factory = StagedFactory(StagedConfig(lastmile="search", estimator="noisy", plug_pose="truth"))
    assert factory().port_estimator is not factory().port_estimator


def test_the_shared_tracker_gives_the_episode_a_fresh_one_gives():
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    trial = load_trials(SAMPLE_CONFIG).trials[0]
    shared = StagedFactory(FAST)
    fresh = run_episode(trial, shared, seed=3).to_json()  # the first trial builds the estimator
    again = run_episode(trial, shared, seed=3).to_json()  # the second is handed the first one's
    for rec in (again, fresh):
        rec.pop("wall_time_s", None)
    assert again.keys() == fresh.keys()
    for key in again:
        a, b = again[key], fresh[key]
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, key


def test_a_replaced_config_shares_nothing():
    import dataclasses

    factory = StagedFactory(StagedConfig(lastmile="search", estimator="truth", plug_pose="truth"))
    factory._shared["port"] = object()  # as if built
    other = dataclasses.replace(factory, config=FAST)
    assert other._shared == {} and factory._shared
