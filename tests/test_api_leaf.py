"""The policy API is a leaf: `insertkit.api` imports in a fresh interpreter without the simulator, the
kinematics, the estimators or torch, and it holds the one definition of the contract everything else
re-exports."""

import json
import subprocess
import sys

HEAVY = ("mujoco", "pinocchio", "gtsam", "torch", "cv2", "open3d", "gymnasium", "trimesh")

# Runs in a fresh interpreter: what a plugin package deployed on a real cell does with the API.
PROBE = """
import json, sys
import numpy as np
from insertkit.api import (
    DEFAULT_GAINS, OBSERVATION_FIELDS, OBSERVATION_KEYS, Handoff, ImpedanceGains, InvalidActionError,
    LastMileAction, LastMilePolicy, Task, parse_action, state_observation,
)

handoff = Handoff(0.01, np.eye(4), np.eye(4), np.eye(6), np.eye(4), 0.0156, "sc")
delta, gains = parse_action(LastMileAction(np.full(6, 0.5), ImpedanceGains.uniform(500, 10, 80, 1)))
plain, none = parse_action([0, 0, 1, 0, 0, 0])
try:
    parse_action([np.nan] * 6)
    rejected = False
except InvalidActionError:
    rejected = True
state, fault = state_observation(np.full(6, np.nan), np.eye(4), np.zeros(6), "sfp")
print(json.dumps({
    "axis": handoff.insertion_axis_tcp.tolist(),
    "gains": handoff.gains == DEFAULT_GAINS,
    "delta": delta.tolist(),
    "requested": list(gains.stiffness),
    "none": none is None,
    "rejected": rejected,
    "fault": fault,
    "state": sorted(state),
    "keys": list(OBSERVATION_KEYS) == list(OBSERVATION_FIELDS),
    "modules": sorted(sys.modules),
}))
"""


def _probe() -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_api_imports_and_runs_without_heavy_dependencies():
    got = _probe()
    loaded = {m.split(".")[0] for m in got["modules"]}
    assert not loaded & set(HEAVY), f"insertkit.api pulled in {sorted(loaded & set(HEAVY))}"
    # Only the numpy-only root modules of insertkit, none of its sub-packages.
    ours = {m for m in got["modules"] if m.startswith("insertkit")}
    assert ours <= {"insertkit", "insertkit.api", "insertkit.errors", "insertkit.transforms"}, ours
    assert got["axis"] == [0.0, 0.0, 1.0] and got["gains"]
    assert got["delta"] == [0.5] * 6 and got["requested"] == [500.0] * 3 + [10.0] * 3 and got["none"]
    assert got["rejected"] and got["fault"]
    assert got["state"] == ["ft", "plug_type", "tcp_pose", "tcp_vel"] and got["keys"]


def test_one_definition_everything_else_reexports():
    import insertkit.api as api
    from insertkit.board import config, trial
    from insertkit.geometry_ctrl import actions, impedance
    from insertkit.lastmile import interface
    from insertkit.sim import env

    assert config.Task is trial.Task is api.Task
    assert (
        impedance.ImpedanceGains is actions.ImpedanceGains is interface.ImpedanceGains is api.ImpedanceGains
    )
    assert impedance.MAX_WRENCH is api.MAX_WRENCH and actions.DEFAULT_ACTION_SCALE is api.DEFAULT_ACTION_SCALE
    for name in ("Handoff", "LastMileAction", "LastMilePolicy", "InvalidActionError", "parse_action"):
        assert getattr(interface, name) is getattr(api, name)
    assert interface.OBSERVATION_KEYS is api.OBSERVATION_KEYS and interface.DEFAULT_GAINS is api.DEFAULT_GAINS
    cfg = env.LastMileConfig()
    assert cfg.gains is api.DEFAULT_GAINS and cfg.action_scale is api.DEFAULT_ACTION_SCALE
    assert cfg.image_size == api.IMAGE_SIZE and env.CAMERAS is api.CAMERAS


def test_env_space_is_the_api_spec():
    """The env's observation space is built from the API's fields: shapes, dtypes, bounds, categories."""
    import numpy as np

    import insertkit.api as api
    from insertkit.board.config import PLUG_TYPES
    from insertkit.sim.env import LastMileConfig, LastMileEnv

    env = LastMileEnv(LastMileConfig(image_size=16))
    space = env.observation_space.spaces
    assert set(space) == set(api.OBSERVATION_KEYS)
    assert space["images"].shape == (3, 16, 16, 3) and space["images"].dtype == np.uint8
    assert np.array_equal(space["ft"].high, np.asarray(api.FT_LIMIT, np.float32))
    assert np.array_equal(space["tcp_vel"].low, -np.asarray(api.VELOCITY_LIMIT, np.float32))
    assert space["tcp_pose"].high.tolist() == [api.POSITION_LIMIT] * 3 + [1.0] * 4
    assert space["plug_type"].n == len(api.PLUG_INDEX)
    assert api.PLUG_TYPE_OF_INDEX == tuple(PLUG_TYPES)  # the board's plug types, in index order
    env.close()
