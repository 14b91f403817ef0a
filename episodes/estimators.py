"""What the staged pipeline believes before it moves: the target port's pose (the port estimators and
their registry belong to the tracker side, `insertkit.tracker.estimators`, and are re-exported here) and
the plug's pose in the gripper (`PlugPoseEstimator.estimate(cell) -> tcp_T_tip`), each found by name.

Plug-pose estimators:

- `vision` (the default): fitted from the wrist images (`geometry_ctrl/inhand.py`), starting from the
  configured grasp, with the gripper's CAD as occluders.
- `nominal`: the configured grasp without noise: the trial's grasp, which a real cell knows from the task
  without looking, so it is deployable (but off by the grasp error, ~2 mm / 0.04 rad in eval).
- `truth`: the grasp the cell really holds (privileged).

Each estimator says what ground truth it reads in `privileged` (labels of `episodes.privileged`; or
`privileged_for(options)` where its options decide); `privileged_inputs(estimator, plug_pose, options)`
gives them by name, without building anything. Plug-pose estimators are found by name among the
built-ins above and the entry-point group `insertkit.plug_pose_estimators` (`insertkit.plugins`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, cast

import numpy as np

from insertkit import plugins
from insertkit.episodes.privileged import PLUG_TRUTH, ordered
from insertkit.robot_io import RobotIO, live_cameras
from insertkit.tracker.estimators import (
    PORT_ESTIMATORS,
    PORT_GROUP,
    PORT_KIND,
    EstimatorUnavailableError,
    NoisyPortEstimator,
    PortEstimator,
    TrackerPortEstimator,
    TrackerSession,
    TruthPortEstimator,
    UnknownEstimatorError,
    perturb,
    port_estimator,
    port_estimator_class,
    port_estimators,
    trial_stream,
    truth_of,
)
from insertkit.transforms import Mat4


class PlugPoseEstimator(Protocol):
    name: str

    def estimate(self, cell: RobotIO) -> Mat4: ...


# --- plug in the hand ------------------------------------------------------------------------------
@dataclass(frozen=True)
class NominalPlugPose:
    name: str = "nominal"
    privileged: ClassVar[tuple[str, ...]] = ()  # the trial's configured grasp: known from the task

    def estimate(self, cell: RobotIO) -> Mat4:
        return np.asarray(cell.tcp_T_tip_nominal, float).copy()


@dataclass(frozen=True)
class TruthPlugPose:
    name: str = "truth"
    privileged: ClassVar[tuple[str, ...]] = (PLUG_TRUTH,)

    def estimate(self, cell: RobotIO) -> Mat4:
        return np.asarray(truth_of(cell, "plug-pose estimator 'truth'").tcp_T_tip_true, float).copy()


def gripper_occluders(cell: RobotIO) -> list[Any]:
    """The gripper's CAD as convex parts in the TCP frame: what can hide the plug from a wrist camera
    (the cell's `gripper_occluders`, `sim.hand` on the workcell)."""
    return cell.gripper_occluders()


@dataclass(frozen=True)
class VisionPlugPose:
    """Fit the plug's pose in the gripper to the wrist images (`geometry_ctrl.inhand`), starting from the
    configured grasp, at the pose the cell is in (the start pose: the plug is in view of all three
    cameras). Cameras are the cell's calibrated models at `scale` of the full 1152 x 1024. A fit that
    does not converge falls back to the nominal grasp."""

    scale: float = 1.0
    rounds: int = 4
    name: str = "vision"
    privileged: ClassVar[tuple[str, ...]] = ()  # images, the configured grasp and the hand's CAD

    def estimate(self, cell: RobotIO) -> Mat4:
        fit = self.fit(cell)
        return fit.tcp_T_tip if fit is not None and fit.converged else cell.tcp_T_tip_nominal.copy()

    def fit(self, cell: RobotIO) -> Any:
        """The in-hand fit, or None when no camera delivers an image (an injected fault)."""
        from insertkit.geometry_ctrl.inhand import fit_inhand_pose

        calibration = cell.calibration(self.scale)
        cams = {  # a dropped camera's view is left out
            name: calibration[name] for name in live_cameras(cell, calibration)
        }
        if not cams:
            return None
        images = {name: cell.render(name, cam.width, cam.height) for name, cam in cams.items()}
        return fit_inhand_pose(
            images, cams, cell.plug_type, cell.tcp_T_tip_nominal, gripper_occluders(cell), rounds=self.rounds
        )


# The built-ins; installed packages add more under the entry-point group (`insertkit.plugins`).
PLUG_POSE_ESTIMATORS = {"nominal": NominalPlugPose, "truth": TruthPlugPose, "vision": VisionPlugPose}
PLUG_POSE_GROUP, PLUG_POSE_KIND = "insertkit.plug_pose_estimators", "plug-pose estimator"


def plug_pose_estimators() -> dict[str, plugins.PluginSpec]:
    return plugins.available(PLUG_POSE_KIND, PLUG_POSE_GROUP, PLUG_POSE_ESTIMATORS)


def plug_pose_estimator_class(name: str) -> type:
    return cast(
        type, plugins.find(plug_pose_estimators(), name, PLUG_POSE_KIND, UnknownEstimatorError).load()
    )


def cli_options(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """An estimator class's keyword arguments from the staged CLI's values (its ``cli_options``; none)."""
    make = getattr(cls, "cli_options", None)
    return dict(make(values)) if make is not None else {}


def _privileged_of(cls: type, options: Mapping[str, Any]) -> tuple[str, ...]:
    by_options = getattr(cls, "privileged_for", None)
    return tuple(by_options(options)) if by_options is not None else tuple(getattr(cls, "privileged", ()))


def privileged_inputs(
    estimator: str, plug_pose: str, estimator_options: Mapping[str, Any] | None = None
) -> list[str]:
    """The ground truth the named estimators read (`episodes.privileged` labels; [] when deployable),
    from their classes' `privileged` (or `privileged_for(options)`), without building them."""
    return ordered(
        [
            *_privileged_of(port_estimator_class(estimator), dict(estimator_options or {})),
            *_privileged_of(plug_pose_estimator_class(plug_pose), {}),
        ]
    )


def plug_pose_estimator(name: str, **kwargs: Any) -> PlugPoseEstimator:
    return plug_pose_estimator_class(name)(**kwargs)


__all__ = [
    "PLUG_POSE_ESTIMATORS",
    "PLUG_POSE_GROUP",
    "PLUG_POSE_KIND",
    "PORT_ESTIMATORS",
    "PORT_GROUP",
    "PORT_KIND",
    "EstimatorUnavailableError",
    "NoisyPortEstimator",
    "NominalPlugPose",
    "PlugPoseEstimator",
    "PortEstimator",
    "TrackerPortEstimator",
    "TrackerSession",
    "TruthPlugPose",
    "TruthPortEstimator",
    "UnknownEstimatorError",
    "VisionPlugPose",
    "cli_options",
    "gripper_occluders",
    "perturb",
    "plug_pose_estimator",
    "plug_pose_estimator_class",
    "plug_pose_estimators",
    "port_estimator",
    "port_estimator_class",
    "port_estimators",
    "privileged_inputs",
    "trial_stream",
    "truth_of",
]
