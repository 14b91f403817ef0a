"""A last-mile policy may end the last mile itself (`LastMileAction.done`, its own seated verdict, e.g. a
learned success classifier on a real cell that has no insertion event)."""

from __future__ import annotations

import numpy as np

from insertkit.api import LastMileAction, parse_action
from insertkit.board.config import load_trials
from insertkit.episodes.staged import StagedConfig, StagedPolicy
from insertkit.sim.workcell import Workcell
from tests.conftest import SAMPLE_CONFIG


class DoneAfter:
    """Pushes along the port axis and says done at its `n`-th step."""

    name = "done_after"

    def __init__(self, n: int) -> None:
        self.n, self.steps = n, 0

    def reset(self, task, handoff) -> None:
        self.steps = 0

    def act(self, obs):
        self.steps += 1
        return LastMileAction(np.array([0, 0, 0.5, 0, 0, 0]), done=self.steps >= self.n)


def test_done_is_part_of_the_action_and_defaults_off():
    assert LastMileAction(np.zeros(6)).done is False
    delta, gains = parse_action(LastMileAction(np.zeros(6), done=True))  # parsing is unchanged
    assert delta.shape == (6,) and gains is None


def test_the_staged_pipeline_returns_when_the_policy_says_done():
    cell = Workcell(load_trials(SAMPLE_CONFIG).trials[0], seed=3)
    try:
        config = StagedConfig(
            lastmile="search", estimator="truth", plug_pose="truth", handoff=0.01, time_cap=5.0
        )
        policy = StagedPolicy(config)
        policy.lastmile = DoneAfter(3)
        assert policy.insert(cell) is True
        last = policy.diagnostics["lastmile"]
        assert last["steps"] == 3 and last["policy_done"] and not last["capped"]
        assert last["duration_s"] < 0.5  # three 50 ms steps, not the 5 s cap
        assert not cell.done  # the simulator's event did not end it: the plug is 1 cm out
    finally:
        cell.close()
