"""RobotIO and Oracle as types: the simulated cell implements both, its every member is one or the other
(or the simulator's own), `robot_view` refuses every Oracle member, and a staged deployable episode
(`--estimator tracker --plug-pose vision`) runs on that view, so it reads no ground truth at all; on the
full cell the same episode moves the arm identically and only the diagnostics gain the truth."""

import json
import subprocess
import sys

import numpy as np
import pytest

from insertkit.episodes.estimators import EstimatorUnavailableError
from insertkit.episodes.staged import StagedConfig, StagedPolicy
from insertkit.robot_io import (
    ORACLE_MEMBERS,
    ROBOT_IO_MEMBERS,
    Oracle,
    OracleAccessError,
    RobotIO,
    oracle_of,
    robot_view,
)
from insertkit.sim.workcell import Workcell
from tests.test_api_leaf import HEAVY
from tests.test_staged import _tracker_weights

# Members of the workcell that are neither what a real cell gives nor ground truth: the simulator's
# machinery (controller, indices, stepping, teleporting) and the runner's bookkeeping. The view refuses
# them too; a new member must be put in one of the three.
SIM_INTERNALS = {
    "close", "controller", "ft_force_adr", "ft_site", "ft_torque_adr", "gains", "geom_names", "home_q",
    "interp", "is_offlimit", "is_plug_contact", "is_robot", "kin", "options", "place_arm", "plug_body",
    "recording", "reset", "run", "stage_times", "t0", "tcp_site", "time_limit", "time_offset", "torque_law",
    "trace",
}  # fmt: skip
TRUTH_KEYS = {"port_estimate", "plug_estimate", "handoff_true"}


@pytest.fixture(scope="module")
def cell(request):
    from insertkit.board.config import load_trials
    from tests.conftest import SAMPLE_CONFIG

    c = Workcell(load_trials(SAMPLE_CONFIG).trials[0], seed=3)
    yield c
    c.close()


def test_the_protocols_live_in_the_numpy_only_api():
    """A backend types against RobotIO with insertkit.api alone; insertkit.robot_io re-exports the one
    definition."""
    import insertkit.api as api
    import insertkit.robot_io as robot_io

    assert robot_io.RobotIO is api.RobotIO and robot_io.Oracle is api.Oracle
    assert api.RobotIO.__module__ == api.Oracle.__module__ == "insertkit.api"
    probe = (
        "import json, sys; from insertkit.api import Oracle, RobotIO; print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    loaded = {m.split(".")[0] for m in json.loads(out.stdout)}
    assert not loaded & set(HEAVY)


def test_the_workcell_is_both_and_every_member_is_classified(cell):
    assert isinstance(cell, RobotIO) and isinstance(cell, Oracle) and oracle_of(cell) is cell
    public = {n for n in dir(cell) if not n.startswith("_")}
    assert public - ROBOT_IO_MEMBERS - ORACLE_MEMBERS - SIM_INTERNALS == set()
    assert not ROBOT_IO_MEMBERS & ORACLE_MEMBERS
    assert ORACLE_MEMBERS <= public and ROBOT_IO_MEMBERS <= public  # the protocols name real members


@pytest.mark.parametrize("name", sorted(ORACLE_MEMBERS | SIM_INTERNALS))
def test_the_view_refuses_every_oracle_member(cell, name):
    view = robot_view(cell)
    with pytest.raises(OracleAccessError, match="ground truth" if name in ORACLE_MEMBERS else "not part"):
        getattr(view, name)
    assert oracle_of(view) is None and not view.read


def test_the_view_gives_what_a_real_cell_gives(cell):
    view = robot_view(cell)
    assert np.array_equal(view.world_T_tcp(), cell.world_T_tcp()) and view.plug_type == cell.plug_type
    with pytest.raises(OracleAccessError):
        view.event = None  # nor can it be written through


def _episode(on_view: bool, lastmile: str = "search", options: tuple = ()):
    from insertkit.board.config import load_trials
    from tests.conftest import SAMPLE_CONFIG

    cell = Workcell(load_trials(SAMPLE_CONFIG).trials[0], seed=3)
    config = StagedConfig(
        lastmile=lastmile, handoff=0.01, time_cap=0.3, look_around=False, lastmile_options=options
    )
    policy = StagedPolicy(config)
    view = robot_view(cell)
    ok = policy.insert(view if on_view else cell)
    out = (ok, cell.world_T_tcp(), dict(policy.diagnostics), view.read)
    cell.close()
    return out


def test_a_deployable_staged_episode_reads_no_ground_truth():
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    assert StagedConfig().estimator == "tracker" and StagedConfig().plug_pose == "vision"  # the defaults
    ok, _, diag, read = _episode(on_view=True)  # any Oracle member touched would have raised
    assert ok and "lastmile" in diag and not TRUTH_KEYS & set(diag)
    assert read and read <= ROBOT_IO_MEMBERS | {"camera_live"}
    assert {"render", "calibration", "move", "done", "board_top_z", "gripper_occluders"} <= read


def test_a_learned_last_mile_in_the_staged_pipeline_reads_no_ground_truth(tmp_path):
    """A deployed residual_sac actor finishing a deployable staged episode on the view: its observations
    come through RobotIO only (any Oracle member would have raised)."""
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    from insertkit.lastmile.training.train import Trainer
    from tests.test_train import tiny

    Trainer(tiny("residual_sac", steps=1, eval_episodes=0), tmp_path / "run").run()
    ok, _, diag, read = _episode(True, "residual_sac", (("path", str(tmp_path / "run" / "deploy")),))
    assert ok and diag["lastmile"]["steps"] > 0 and not TRUTH_KEYS & set(diag)
    assert read <= ROBOT_IO_MEMBERS | {"camera_live"} and {"ft_tared", "tcp_twist_world"} <= read


@pytest.mark.slow
def test_the_oracle_feeds_only_the_diagnostics():
    """The same episode on the view and on the full cell moves the arm identically (slow: two episodes;
    `python -m pytest tests/test_robot_io.py -m slow`)."""
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    ok, tcp, _, _ = _episode(on_view=True)
    full_ok, full_tcp, full_diag, _ = _episode(on_view=False)
    assert ok and full_ok and np.array_equal(tcp, full_tcp)
    assert TRUTH_KEYS <= set(full_diag)


def test_privileged_estimators_refuse_a_cell_without_an_oracle(cell):
    from insertkit.episodes.estimators import plug_pose_estimator, port_estimator

    view = robot_view(cell)
    for est in (port_estimator("truth"), port_estimator("noisy"), plug_pose_estimator("truth")):
        with pytest.raises(EstimatorUnavailableError, match="reads ground truth"):
            est.estimate(view)
