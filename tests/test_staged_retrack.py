"""The tracker's re-track at a hover pose and the look-around when the start pose misses the target:
the hover refines the estimate (learned keypoints; oracle keypoints where no weights are installed), the
look-around moves the cameras over where the target should be until it is found, and a target found
nowhere fails the trial cleanly (the policy returns False, says why, and Tier 1 stands)."""

import numpy as np
import pytest

from insertkit.board.config import random_trial
from insertkit.episodes import estimators
from insertkit.episodes.runner import run_episode
from insertkit.episodes.staged import StagedConfig, StagedPolicy, staged_factory
from insertkit.episodes.staged_batch import run_staged_batch
from insertkit.episodes.viewing import expected_port_position, look_poses, nominal_world_T_board, view_centre
from insertkit.sim.workcell import Workcell


def _balanced(n: int, seed: int = 100):
    """The first n trials of `insertkit episode --plug balanced --seed 100`."""
    rng = np.random.default_rng(seed)
    return [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(n)]


def _weights() -> bool:
    try:
        from insertkit.tracker.learned import WEIGHTS_DIR
    except ImportError:
        return False
    return WEIGHTS_DIR.is_dir() and any(WEIGHTS_DIR.iterdir())


@pytest.mark.parametrize("detector", ["learned", "oracle"])
def test_hover_retrack_refines_the_estimate(detector):
    """Balanced trial 1 (seed 100): from the start pose the learned tracker is 2.9 mm / 3.1 deg off; the
    hover re-track brings it under 0.3 mm / 0.5 deg and `search` seats the plug. Never worse."""
    if detector == "learned" and not _weights():
        pytest.skip("the tracker's trained detector is not installed")
    pytest.importorskip("insertkit.tracker.tracker")
    factory = staged_factory(
        "search", estimator="tracker", plug_pose="vision", estimator_options={"detector": detector}
    )
    (res,) = run_staged_batch(_balanced(1), factory, seed=100)
    rt, pe = res.diagnostics["retrack"], res.diagnostics["port_estimate"]
    assert rt["used"] and pe == rt["refined"]
    assert rt["refined"]["pos_err_mm"] <= rt["first"]["pos_err_mm"] + 0.02
    assert rt["refined"]["rot_err_deg"] <= rt["first"]["rot_err_deg"] + 0.02
    assert pe["pos_err_mm"] < 0.3 and pe["rot_err_deg"] < 0.5
    assert "retrack" in res.record.stage_times_s and not res.record.offlimit_contacts
    if detector == "learned":  # (with oracle keypoints this SFP trial ends at the seat: a last-mile miss)
        assert res.record.full_insertion


def test_switches_off_give_the_single_estimate_pipeline(sample_trials):
    pytest.importorskip("insertkit.tracker.tracker")
    cfg = StagedConfig(
        lastmile="search", estimator="tracker", estimator_options={"detector": "oracle"}, retrack=False
    )
    cell = Workcell(sample_trials.trials[0], seed=3)
    assert StagedPolicy(cfg)._session(cell) is not None  # look-around still on
    assert StagedPolicy(StagedConfig(**{**cfg.__dict__, "look_around": False}))._session(cell) is None
    assert StagedPolicy(StagedConfig(estimator="noisy"))._session(cell) is None  # no session to track
    cell.close()


# --- the look-around, with a stand-in tracker that sees the target only near the view centre ----------
class _Result:
    def __init__(self, modules):
        self.modules = tuple(modules)


class _NearSession:
    """Finds the target once the cameras' view centre is within `reach` of it (a stand-in for a detector
    that misses a target at the edge of the views); reports the true board from the first frame."""

    reach = 0.03

    def __init__(self, cell):
        self.cell, self.cams = cell, cell.spec.cameras
        self.module, self.port_name = cell.task.target_module_name, cell.task.port_name
        self.found, self.result, self.observed_at = False, None, []

    def observe(self, cell, frames=1):
        true = cell.port().world_T_port[:3, 3]
        c = view_centre(cell.world_T_tcp(), self.cams, true[2])
        self.observed_at.append(cell.world_T_tcp()[:3, 3].copy())
        self.found = self.found or bool(np.linalg.norm(c[:2] - true[:2]) < self.reach)
        self.result = _Result([self.module] if self.found else ["nic_card_mount_4"])
        return self.result

    def restart(self):
        self.found = False

    def world_T_board(self):
        return self.cell.trial.board.pose.to_matrix()

    def port(self):
        return self.cell.port().world_T_port.copy(), np.zeros((6, 6))


class _NearEstimator:
    name, frames = "near", 1
    made: list = []  # noqa: RUF012

    def session(self, cell):
        _NearEstimator.made.append(_NearSession(cell))
        return _NearEstimator.made[-1]

    def estimate(self, cell):
        raise AssertionError("the pipeline must use the session")


class _BlindSession(_NearSession):
    reach = -1.0  # never


class _BlindEstimator(_NearEstimator):
    def session(self, cell):
        return _BlindSession(cell)


@pytest.fixture
def stand_ins(monkeypatch):
    monkeypatch.setitem(estimators.PORT_ESTIMATORS, "near", _NearEstimator)
    monkeypatch.setitem(estimators.PORT_ESTIMATORS, "blind", _BlindEstimator)
    _NearEstimator.made = []


def test_look_poses_centre_the_views_on_the_target():
    cams = Workcell(_balanced(1)[0], seed=0).spec.cameras
    start = np.eye(4)
    start[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool z down
    start[:3, 3] = (0.17, 0.0, 1.47)
    target = expected_port_position(nominal_world_T_board(), "sc_port_1", "sc_port_base")
    for pose, rise in zip(look_poses(start, cams, target, [0.0, 0.06]), [0.0, 0.06], strict=True):
        assert np.allclose(pose[:3, :3], start[:3, :3]) and pose[2, 3] == pytest.approx(1.47 + rise)
        assert np.allclose(view_centre(pose, cams, target[2])[:2], target[:2], atol=1e-9)


def test_look_around_finds_a_target_the_start_pose_misses(stand_ins, probe_lastmile):
    trial = _balanced(11)[10]  # nic_card_mount_0: at the start pose at the border of the views
    cfg = StagedConfig(lastmile="hold", estimator="near", plug_pose="truth", retrack=False, time_cap=0.1)
    policy = StagedPolicy(cfg)
    cell = Workcell(trial, seed=110)
    assert policy.insert(cell) is True
    (session,) = _NearEstimator.made
    look = policy.diagnostics["look_around"]
    assert look["found"] and look["views"] == 1 and look["tried"][0]["found"] == "running"
    assert len(session.observed_at) == 2  # the start pose, then one view
    assert np.linalg.norm(session.observed_at[1][:2] - session.observed_at[0][:2]) > 0.05
    assert policy.diagnostics["port_estimate"]["pos_err_mm"] < 1e-6
    assert list(cell.stage_times)[:3] == ["estimate", "look", "approach"]
    cell.close()


def test_a_target_found_nowhere_fails_the_trial_cleanly(stand_ins, probe_lastmile):
    trial = _balanced(1)[0]
    cfg = StagedConfig(lastmile="hold", estimator="blind", plug_pose="truth", look_rises=(0.0, 0.05, 0.1))
    rec = run_episode(trial, lambda: _keep(StagedPolicy(cfg)), seed=100)
    diag = _keep.last.diagnostics
    assert rec.policy_ok and not rec.success_returned and rec.abort_reason is None
    assert rec.score["tier1"] > 0 and rec.score["tier3_kind"] != "full"
    assert diag["look_around"] == {**diag["look_around"], "views": 3, "found": False}
    assert "not found" in diag["failure"] and "3 look-around views" in diag["failure"]
    assert "nic_card_mount_4" in diag["failure"]


def _keep(policy):
    _keep.last = policy
    return policy


class _Hold:
    name = "hold"

    def reset(self, task, handoff):
        pass

    def act(self, obs):
        return np.zeros(6)


@pytest.fixture
def probe_lastmile(monkeypatch):
    from insertkit.lastmile import registry

    monkeypatch.setitem(registry.BUILTIN, "hold", "tests.test_staged_retrack:_Hold")
