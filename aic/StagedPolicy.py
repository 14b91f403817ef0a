"""`insertkit.aic.StagedPolicy`: insertkit's staged pipeline as a challenge policy (an `aic_model.policy.Policy`).

Load it as the challenge loads any policy, by the module's dotted name: `insertkit aic run
insertkit.aic.StagedPolicy ...` here, `policy:=insertkit.aic.StagedPolicy` in the challenge (with insertkit
installed in the model's container). It reaches the cell through the policy callbacks only
(`insertkit.aic.robot.CallbackCell`): the learned tracker on the observation's images, the in-hand plug pose
from the same images, the standoff planner, then the registered last-mile plugin, exactly the pipeline
`insertkit episode` runs natively (`insertkit.episodes.staged.StagedPolicy`).

Configuration: a YAML file named by the environment variable `INSERTKIT_AIC_CONFIG` (no file: defaults),
with any of `lastmile` (a registered last-mile plugin, default `search`), `lastmile_options`, `handoff`
(m), `time_cap` (s), `estimator` / `plug_pose` and their `_options`, `retrack`, `look_around` (the
`insertkit.episodes.staged.StagedConfig` fields of those names), `calibration` (an `insertkit calibrate`
file; default the nominal rig), `move_substeps`, `seed`. Unknown keys are an error naming the known ones.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml
from aic_model.policy import Policy

from insertkit.aic.robot import CallbackCell, CellConfig
from insertkit.errors import UsageError

CONFIG_ENV = "INSERTKIT_AIC_CONFIG"
# StagedConfig fields the file may set (the estimators' too: a privileged one fails, there is no truth here).
PIPELINE_KEYS: tuple[str, ...] = (
    "lastmile",
    "lastmile_options",
    "handoff",
    "time_cap",
    "estimator",
    "estimator_options",
)
PIPELINE_KEYS += ("plug_pose", "plug_pose_options", "retrack", "look_around")
CELL_KEYS = ("calibration", "move_substeps", "seed")


def read_config(path: str | os.PathLike[str] | None) -> dict[str, Any]:
    """The configuration file's mapping ({} without one); bad keys are a UsageError naming the known ones."""
    if not path:
        return {}
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{CONFIG_ENV}={path}: no such file; unset it for the defaults")
    doc = yaml.safe_load(p.read_text()) or {}
    if not isinstance(doc, dict):
        raise UsageError(f"{CONFIG_ENV}={path}: expected a mapping of {', '.join(PIPELINE_KEYS + CELL_KEYS)}")
    unknown = sorted(set(doc) - set(PIPELINE_KEYS + CELL_KEYS))
    if unknown:
        raise UsageError(f"{path}: unknown key(s) {unknown}; known: {', '.join(PIPELINE_KEYS + CELL_KEYS)}")
    return doc


def cell_geometry(plug_type: str) -> tuple[float, list[Any]]:
    """The cell's fixed geometry from insertkit's model of it, not from the live cell: the board's top
    (the same on every layout) and the hand's CAD (occluders, in the TCP frame) for this plug type."""
    import numpy as np

    from insertkit.board.config import random_trial
    from insertkit.sim.workcell import Workcell

    model = Workcell(random_trial(np.random.default_rng(0), plug_type), seed=0, grasp_noise=False)
    try:
        return model.board_top_z(), model.gripper_occluders()
    finally:
        model.close()


class StagedPolicy(Policy):
    def __init__(self, parent_node: Any) -> None:
        super().__init__(parent_node)
        from insertkit.episodes.staged import StagedConfig
        from insertkit.episodes.staged import StagedPolicy as Pipeline
        from insertkit.sim.world import WORLD_T_ROBOT_BASE

        doc = read_config(os.environ.get(CONFIG_ENV))
        self.pipeline = Pipeline(StagedConfig(**{k: doc[k] for k in PIPELINE_KEYS if k in doc}))
        cameras: dict[str, Any] = {}
        if doc.get("calibration"):
            from insertkit.calib.io import load_calibration

            cameras = {"cameras": load_calibration(doc["calibration"]).cameras}
        self._cell_options: dict[str, Any] = {
            "world_T_base": WORLD_T_ROBOT_BASE,
            **cameras,
            **{k: doc[k] for k in ("move_substeps", "seed") if k in doc},
        }
        self._geometry: dict[str, tuple[float, list[Any]]] = {}
        self.diagnostics: dict[str, Any] = {}
        self.get_logger().info(f"StagedPolicy: {self.pipeline.config.describe()}")

    def insert_cable(self, task: Any, get_observation: Any, move_robot: Any, send_feedback: Any) -> bool:
        if task.plug_type not in self._geometry:
            self._geometry[task.plug_type] = cell_geometry(task.plug_type)
        board_top, occluders = self._geometry[task.plug_type]
        config = CellConfig(board_top_z=board_top, **self._cell_options)
        cell = CallbackCell(self, task, get_observation, move_robot, send_feedback, config, occluders)
        ok = bool(self.pipeline.insert(cell))
        self.diagnostics = dict(self.pipeline.diagnostics)
        self.get_logger().info(f"StagedPolicy: returns {ok}; {self.diagnostics.get('failure', '')}")
        return ok
