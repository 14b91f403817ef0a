"""`fallback`: the first policy until it stalls, then the second from where the arm is."""

import numpy as np
import pytest

from insertkit.api import Handoff
from insertkit.lastmile import registry
from insertkit.lastmile.fallback import Fallback, FallbackConfigError
from insertkit.transforms import rot_to_quat_wxyz, translation

E = 0.0156


class Scripted:
    """+x in the TCP frame for `moves` steps, then still."""

    name = "scripted"

    def __init__(self, moves=10):
        self.moves = moves

    def reset(self, task, handoff):
        self.k = 0

    def act(self, obs):
        self.k += 1
        return np.array([0.5, 0, 0, 0, 0, 0]) if self.k <= self.moves else np.zeros(6)


class Recorder:
    name = "recorder"

    def reset(self, task, handoff):
        self.handoff = handoff

    def act(self, obs):
        return np.zeros(6)


def _handoff():
    world_T_tcp = translation(0.0, 0.0, -(E + 0.01) - 0.05)  # the tip 10 mm before the mouth
    return Handoff(0.01, world_T_tcp, np.eye(4), np.eye(6), translation(0, 0, 0.05), E, "sc")


def _obs(world_T_tcp):
    return {"tcp_pose": np.r_[world_T_tcp[:3, 3], rot_to_quat_wxyz(world_T_tcp[:3, :3])]}


def test_it_hands_over_after_the_stall_from_the_command_the_executor_holds():
    h = _handoff()
    then = Recorder()
    chain = Fallback(first=Scripted(moves=10), then=then, stall_time=1.0)
    chain.reset(None, h)
    steps = 0
    while chain.switched_at is None:
        chain.act(_obs(h.world_T_tcp))  # the measured pose never moves: no progress
        steps += 1
    assert chain.switched_at == pytest.approx(1.0) and steps == 21  # 20 steps of 50 ms, then the switch
    # The first policy's ten +x steps of 0.5 x 2 mm moved the command 10 mm; the second starts there.
    np.testing.assert_allclose(
        then.handoff.world_T_tcp[:3, 3] - h.world_T_tcp[:3, 3], [0.010, 0, 0], atol=1e-12
    )
    assert then.handoff.standoff == pytest.approx(0.01) and then.handoff.world_T_port is h.world_T_port
    assert chain.log[-1][1].startswith("then: recorder at standoff 10.0 mm")


def test_progress_along_the_axis_keeps_the_first_policy():
    h = _handoff()
    chain = Fallback(first=Scripted(moves=0), then=Recorder(), stall_time=0.5, first_time=3.0)
    chain.reset(None, h)
    for k in range(59):  # the tip advances 1 mm every 0.25 s
        chain.act(_obs(h.world_T_tcp @ translation(0, 0, 0.001 * (k // 5))))
    assert chain.switched_at is None
    chain.act(_obs(h.world_T_tcp))
    chain.act(_obs(h.world_T_tcp))
    assert chain.switched_at == pytest.approx(3.0)  # first_time caps it whatever the progress


def test_bad_options_name_the_field():
    with pytest.raises(FallbackConfigError, match="stall_time"):
        Fallback(first=Scripted(), then=Recorder(), stall_time=0)
    with pytest.raises(FallbackConfigError, match="first_time"):
        Fallback(first=Scripted(), then=Recorder(), first_time=float("nan"))
    with pytest.raises(FallbackConfigError, match="chain itself"):
        Fallback(first="fallback", then=Recorder())
    with pytest.raises(FallbackConfigError, match="registry name"):
        Fallback(first=Scripted(), then=Recorder(), first_options={"moves": 2})
    assert "fallback" in registry.available()
    # Each part's options reach its constructor: two settings of search in one chain.
    chain = Fallback(first="search", then="search", first_options={"follow_gain": 0.0})
    assert chain.first.config.follow_gain == 0.0 and chain.then.config.follow_gain == 0.3


def test_a_stalled_first_policy_is_finished_by_search_in_the_cell(sample_trials):
    """A first policy that holds still at the handoff: after the stall, `search` seats the SC plug."""
    from insertkit.episodes.staged import staged_factory
    from insertkit.episodes.staged_batch import run_staged_batch

    factory = staged_factory(
        "fallback",
        estimator="noisy",
        plug_pose="nominal",
        handoff=0.01,
        time_cap=8.0,
        look_around=False,
        lastmile_options={"first": Scripted(moves=0), "stall_time": 1.0},
    )
    trial = next(t for t in sample_trials.trials if t.tasks[0].plug_type == "sc")
    (res,) = run_staged_batch([trial], factory, seed=4)
    states = res.diagnostics["lastmile"]["states"]
    assert res.record.insertion_correct, states
    assert states[0] == [0.0, "first: scripted"] and states[1][0] == pytest.approx(1.0)
    assert states[1][1].startswith("then: search at standoff") and states[2][1] == "then descend"
