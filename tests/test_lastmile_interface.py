"""The last-mile plugin interface: registry and entry points (a policy from a separate, pip-installed-like
distribution, written against `insertkit.api` alone, runs in the staged pipeline with no change to
insertkit and imports without the simulator), the observation contract of sim.env, and the executor's
clipping of actions and gains."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from insertkit.api import (
    OBSERVATION_KEYS,
    Handoff,
    ImpedanceGains,
    InvalidActionError,
    LastMileAction,
    LastMilePolicy,
)
from insertkit.lastmile import registry
from insertkit.lastmile.geometric import GeometricDescent
from insertkit.lastmile.interface import LastMileExecutor, Observation
from insertkit.lastmile.search import SpiralSearch
from insertkit.tools.cli import main
from tests.conftest import install_plugin_dist

# A third-party plugin module: it imports numpy and insertkit.api, nothing else of insertkit.
PLUGIN = '''
import numpy as np

from insertkit.api import OBSERVATION_KEYS, Handoff, LastMileAction, Task


class CreepPolicy:
    """A third-party last-mile policy: creep along the plug axis, 1 mm per step."""

    name = "creep"

    def __init__(self, step=0.5):
        self.step = step
        self.resets = 0

    def reset(self, task: Task, handoff: Handoff) -> None:
        assert isinstance(task, Task) and isinstance(handoff, Handoff)
        self.resets += 1
        self.axis = handoff.insertion_axis_tcp

    def act(self, obs):
        assert tuple(obs) == OBSERVATION_KEYS
        return LastMileAction(np.concatenate([self.step * self.axis, np.zeros(3)]))


class NotAPolicy:
    pass
'''


@pytest.fixture
def plugin_dist(tmp_path, monkeypatch):
    """A distribution 'creep-policies' on sys.path declaring two `insertkit.lastmile` entry points."""
    install_plugin_dist(
        tmp_path,
        monkeypatch,
        "creep_policies",
        PLUGIN,
        "creep = creep_policies:CreepPolicy\nbroken = creep_policies:NotAPolicy\n"
        "missing = creep_policies_missing:Nope\n",
    )
    yield tmp_path


def test_builtins_are_registered_and_satisfy_the_protocol():
    found = registry.available()
    assert {"geometric", "search"} <= set(found)
    assert registry.load("geometric") is GeometricDescent and registry.load("search") is SpiralSearch
    for name in ("geometric", "search"):
        policy = registry.create(name)
        assert isinstance(policy, LastMilePolicy) and policy.name == name


def test_unknown_policy_lists_what_is_installed():
    with pytest.raises(registry.UnknownLastMilePolicyError, match=r"available: .*geometric.*search"):
        registry.load("nope")


def test_entry_point_plugin_from_another_distribution(plugin_dist):
    found = registry.available()
    assert found["creep"].source == "creep-policies"
    policy = registry.create("creep", step=0.25)
    assert policy.name == "creep" and policy.step == 0.25
    with pytest.raises(registry.BrokenLastMilePolicyError, match=r"without .*reset"):
        registry.create("broken")
    with pytest.raises(registry.BrokenLastMilePolicyError, match=r"creep-policies.*cannot be loaded"):
        registry.load("missing")


# Runs in a fresh interpreter with only the plugin's folder added to the path: deploying the plugin needs
# insertkit.api and numpy, not the simulator, the kinematics, the estimators or torch.
DEPLOY = """
import json, sys
import numpy as np
from insertkit.api import IMAGE_SIZE, CAMERAS, Handoff, Task, parse_action, state_observation
import creep_policies

policy = creep_policies.CreepPolicy(step=0.5)
task = Task("t", "sfp_sc_cable", "cable_0", "sfp", "sfp_tip", "sfp", "sfp_port_0", "nic_card_mount_0", 180)
policy.reset(task, Handoff(0.01, np.eye(4), np.eye(4), np.eye(6), np.eye(4), 0.0458, "sfp"))
state, _ = state_observation(np.zeros(6), np.eye(4), np.zeros(6), "sfp")
obs = {"images": np.zeros((len(CAMERAS), IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8), **state}
delta, gains = parse_action(policy.act(obs))
print(json.dumps({"delta": delta.tolist(), "modules": sorted(sys.modules)}))
"""


def test_plugin_deploys_with_the_api_alone(plugin_dist):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dist), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", DEPLOY], capture_output=True, text=True, env=env, check=False)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["delta"] == [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
    heavy = {"mujoco", "pinocchio", "gtsam", "torch", "cv2", "open3d", "gymnasium"}
    loaded = {m.split(".")[0] for m in got["modules"]}
    assert not loaded & heavy, sorted(loaded & heavy)
    assert not {m for m in got["modules"] if m.startswith("insertkit.")} - {
        "insertkit.api",
        "insertkit.errors",
        "insertkit.transforms",
    }


def test_plugin_runs_in_the_staged_pipeline(plugin_dist, sample_trials, capsys):
    """`insertkit episode --policy creep` with no change to insertkit; `insertkit policies` lists it."""
    from insertkit.episodes.policies import kind
    from insertkit.episodes.runner import run_episode
    from insertkit.episodes.staged import StagedPolicy, staged_factory

    assert kind("creep") == "lastmile"
    made = []
    factory = staged_factory("creep", estimator="truth", plug_pose="truth", handoff=0.01, time_cap=1.0)
    rec = run_episode(sample_trials.trials[2], lambda: made.append(factory()) or made[-1], seed=0)
    assert rec.status == "ok" and rec.policy == "creep"
    policy = made[0]
    assert isinstance(policy, StagedPolicy) and policy.lastmile.resets == 1
    assert policy.diagnostics["lastmile"]["steps"] > 0
    assert "lastmile" in rec.stage_times_s
    main(["policies"])
    listed = capsys.readouterr().out.split()
    assert {"teacher", "geometric", "search", "creep"} <= set(listed)


def test_observation_follows_the_env_conventions():
    from insertkit.sim.env import LastMileConfig, LastMileEnv

    env = LastMileEnv(LastMileConfig(image_size=16, plug_type="sc", max_steps=2))
    env.reset(seed=0)
    obs = Observation(env._cell, 16)
    assert not obs.images_rendered  # rendered on first access only
    assert tuple(obs) == OBSERVATION_KEYS and len(obs) == 5
    as_dict = {k: obs[k] for k in obs}
    assert obs.images_rendered
    assert env.observation_space.contains(as_dict)
    with pytest.raises(KeyError, match="keys"):
        obs["tip_in_port"]  # privileged values are not observations
    env.close()


def _handoff(cell):
    from insertkit.sim.world import WORLD_T_ROBOT_BASE

    return Handoff(
        standoff=0.04,
        world_T_tcp=WORLD_T_ROBOT_BASE @ cell.interp.current,
        world_T_port=cell.port().world_T_port,
        port_cov=np.zeros((6, 6)),
        tcp_T_tip=cell.tcp_T_tip_nominal,
        entrance_depth=cell.entrance_depth(),
        plug_type=cell.plug_type,
    )


def test_executor_clips_actions_and_gains(sample_trials):
    from insertkit.sim.workcell import Workcell
    from insertkit.transforms import inv

    cell = Workcell(sample_trials.trials[0], seed=0)
    ex = LastMileExecutor(cell, _handoff(cell), image_size=16)
    start = ex.world_T_cmd.copy()
    ex.step([5.0, 0, 0, 0, 0, 0])  # asks for 10 mm in one step: clipped to 2 mm
    assert ex.clipped_actions == 1
    assert (inv(start) @ ex.world_T_cmd)[0, 3] == pytest.approx(0.002)
    greedy = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0, max_wrench=(40.0,) * 6)
    ex.step(LastMileAction(np.zeros(6), greedy))
    assert ex.clipped_gains == 1 and ex.gains.max_wrench == (10.0,) * 6
    assert np.all(np.abs(cell.controller.last_wrench) <= 10.0 + 1e-9)
    for bad in ([np.nan, 0, 0, 0, 0, 0], [1, 2, 3], "down"):
        with pytest.raises(InvalidActionError):
            ex.step(bad)
    with pytest.raises(InvalidActionError, match="ImpedanceGains"):
        ex.step(LastMileAction(np.zeros(6), gains={"k": 1}))
    cell.close()


def test_pyproject_declares_the_builtins():
    """The entry-point table a fresh install reads is the registry's built-in list."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    from tests.conftest import REPO

    table = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    assert table["insertkit.lastmile"] == registry.BUILTIN
