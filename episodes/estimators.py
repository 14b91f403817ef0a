"""What the staged pipeline believes before it moves: the target port's pose and the plug's pose in the
gripper, each behind a small protocol so the source can be swapped by name.

Port estimators (`PortEstimator.estimate(cell) -> (world_T_port, cov)`, cov 6x6 over
[x y z rx ry rz] in the port frame, m^2 and rad^2):

- `tracker` (the default): insertkit's tracker (`insertkit.tracker`), imported when first used, with its
  learned keypoint detector (`detector="oracle"`: true keypoints plus pixel noise, a privileged diagnostic
  of the tracker's geometry). While the tracker or its trained weights are missing this raises
  `EstimatorUnavailableError` saying so and naming the estimators that work.
- `truth`: the simulator's port pose (privileged; for ablations only).
- `noisy`: truth plus Gaussian noise drawn from the trial's seed (privileged: it reads the true port), per
  port-frame axis
  `pos_sigma` (default 0.1 mm) and `rot_sigma` (default 0.1 deg). That is a tracker-like error: the
  cable-insertion seed's tracker measured 0.10 mm median position and 0.096 deg median yaw error at a
  2 cm standoff; with 0.1 mm per axis the median 3-D error is 0.15 mm, a little worse than that.

Plug-pose estimators (`PlugPoseEstimator.estimate(cell) -> tcp_T_tip`):

- `vision` (the default): fitted from the wrist images (`geometry_ctrl/inhand.py`), starting from the
  configured grasp, with the gripper's CAD as occluders.
- `nominal`: the configured grasp without noise: the trial's grasp, which a real cell knows from the task
  without looking, so it is deployable (but off by the grasp error, ~2 mm / 0.04 rad in eval).
- `truth`: the grasp the cell really holds (privileged).

Each estimator says what ground truth it reads in `privileged` (labels of `episodes.privileged`; or
`privileged_for(options)` where its options decide); `privileged_inputs(estimator, plug_pose, options)`
gives them by name, without building anything. Estimators are found by name among the built-ins above
and the entry-point groups `insertkit.port_estimators` and `insertkit.plug_pose_estimators`
(`insertkit.plugins`): a package adds one without touching insertkit. A class may say how the staged CLI's
values become its keyword arguments (`cli_options(values)`), and `retracks = True` where the staged
pipeline may look around and re-track with it.

All draws come from a generator seeded by the cell's trial seed and the estimator's own stream key, so
the same seed gives the same estimate and estimating never changes the cell's own noise sequence.

One idea in one file (about 400 lines): the estimators by name, each a small class behind the same two
protocols.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from insertkit import plugins
from insertkit.episodes.faults import live_cameras
from insertkit.episodes.privileged import PLUG_TRUTH, PORT_TRUTH, ordered
from insertkit.errors import InsertkitError
from insertkit.robot_io import Oracle, RobotIO, oracle_of
from insertkit.transforms import Mat4, make_T, so3_exp


class EstimatorUnavailableError(InsertkitError, RuntimeError):
    """The estimator exists by name but its implementation is not installed or not built yet."""


class UnknownEstimatorError(plugins.UnknownPluginError):
    pass


class PortEstimator(Protocol):
    """A deployable estimator reads the cell as `RobotIO`; a privileged one (`privileged` non-empty) reads
    the truth through `oracle_of(cell)` and refuses a cell that has none."""

    name: str

    def estimate(self, cell: RobotIO) -> tuple[Mat4, NDArray[np.float64]]: ...


class PlugPoseEstimator(Protocol):
    name: str

    def estimate(self, cell: RobotIO) -> Mat4: ...


def truth_of(cell: RobotIO, who: str) -> Oracle:
    """The cell's ground truth for a privileged estimator, or an error saying that this cell has none."""
    oracle = oracle_of(cell)
    if oracle is None:
        raise EstimatorUnavailableError(
            f"{who} reads ground truth, which this cell does not give (it is a RobotIO without an Oracle); "
            "use the deployable estimators: --estimator tracker --plug-pose vision (or nominal)"
        )
    return oracle


def trial_stream(cell: RobotIO, key: int) -> np.random.Generator:
    """A generator for one estimator in one trial: seeded by the cell's seed and `key`, independent of
    the cell's own stream (sensor noise), so adding an estimator changes nothing else."""
    entropy = cell.rng.bit_generator.seed_seq.entropy
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(int(key),)))


def perturb(T: Mat4, rng: np.random.Generator, pos_sigma: float, rot_sigma: float) -> Mat4:
    """T moved by N(0, pos_sigma) per axis and rotated by N(0, rot_sigma) per axis, in T's own frame."""
    dp = rng.normal(0.0, pos_sigma, 3)
    dw = rng.normal(0.0, rot_sigma, 3)
    return np.asarray(T, float) @ make_T(so3_exp(dw), dp)


# --- port ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthPortEstimator:
    name: str = "truth"
    privileged: ClassVar[tuple[str, ...]] = (PORT_TRUTH,)

    def estimate(self, cell: RobotIO) -> tuple[Mat4, NDArray[np.float64]]:
        return truth_of(cell, "port estimator 'truth'").port().world_T_port.copy(), np.zeros((6, 6))


@dataclass(frozen=True)
class NoisyPortEstimator:
    pos_sigma: float = 1e-4  # m per port-frame axis
    rot_sigma: float = float(np.deg2rad(0.1))  # rad per axis
    name: str = "noisy"
    stream: int = 0x504F5254  # "PORT"
    privileged: ClassVar[tuple[str, ...]] = (PORT_TRUTH,)  # the true port, plus noise

    def __post_init__(self) -> None:
        for f in ("pos_sigma", "rot_sigma"):
            v = getattr(self, f)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"NoisyPortEstimator.{f} must be finite and >= 0, got {v!r}")

    @classmethod
    def cli_options(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """Its keyword arguments from the staged CLI's values (``--port-noise-mm``, ``--port-noise-deg``)."""
        return {
            "pos_sigma": values["port_noise_mm"] * 1e-3,
            "rot_sigma": float(np.deg2rad(values["port_noise_deg"])),
        }

    def estimate(self, cell: RobotIO) -> tuple[Mat4, NDArray[np.float64]]:
        true_port = truth_of(cell, "port estimator 'noisy'").port().world_T_port
        T = perturb(true_port, trial_stream(cell, self.stream), self.pos_sigma, self.rot_sigma)
        cov = np.diag([self.pos_sigma**2] * 3 + [self.rot_sigma**2] * 3)
        return T, cov


class TrackerPortEstimator:
    """insertkit's tracker (`insertkit.tracker`) behind the same protocol: `Tracker(cameras, config,
    detector)`, focused on the task's target, fed `frames` renders of the wrist cameras at the cell's
    current pose; `TrackResult.port(module, port)` gives the pose and covariance (reordered here from
    GTSAM's [rotation; translation] to [translation; rotation]).

    `detector="learned"` uses the trained keypoint detector (`tracker/weights`, or `weights`);
    `detector="oracle"` projects the true keypoints with pixel noise (privileged: a diagnostic of the
    tracker's geometry, not a deployable estimate). Missing pieces raise EstimatorUnavailableError with
    what to do."""

    name = "tracker"
    privileged: tuple[str, ...] = ()  # the learned detector reads only the wrist images
    retracks: ClassVar[bool] = True  # the staged pipeline may look around and re-track with it
    # Nothing of one trial stays in it (each trial's tracker is a fresh `session`), so a batch may share one
    # instance and load the network and build its int8 engine once (`StagedFactory`).
    reusable: ClassVar[bool] = True

    @classmethod
    def cli_options(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """Its keyword arguments from the staged CLI's values (``--tracker-detector``)."""
        return {"detector": values["tracker_detector"]}

    @classmethod
    def privileged_for(cls, options: Mapping[str, Any]) -> tuple[str, ...]:
        """What it reads of the truth with these options, without building it (the detector decides)."""
        return _tracker_privileged(str(options.get("detector", "learned")))

    def __init__(
        self, detector: str = "learned", weights: str | None = None, frames: int = 2, scale: float = 1.0
    ) -> None:
        if detector not in ("learned", "oracle"):
            raise UnknownEstimatorError(f"tracker detector {detector!r} is not known; use learned or oracle")
        try:
            from insertkit.tracker.config import TrackerConfig
            from insertkit.tracker.tracker import Tracker
        except ImportError as e:
            raise EstimatorUnavailableError(
                "port estimator 'tracker' needs insertkit.tracker.Tracker, which is not built yet "
                f"({type(e).__name__}: {e}); or use --estimator noisy (privileged: the true port plus "
                "tracker-like noise) or truth"
            ) from None
        self._tracker_cls, self._config_cls = Tracker, TrackerConfig
        self.detector, self.frames, self.scale = detector, int(frames), float(scale)
        self.privileged = _tracker_privileged(detector)
        self._net = None
        if detector == "learned":
            try:
                from insertkit.tracker.learned import load_net

                self._net = load_net(weights)
            except ImportError as e:
                raise EstimatorUnavailableError(f"the tracker's learned detector cannot load: {e}") from None
            except (OSError, ValueError) as e:  # CheckpointError is a ValueError
                raise EstimatorUnavailableError(
                    f"port estimator 'tracker' has no trained keypoint detector: {e}; "
                    "or use --estimator noisy (privileged: the true port plus tracker-like noise) or truth"
                ) from None

    def engine(self) -> dict[str, str] | None:
        """How the learned detector runs here (precision, backend, why; ``tracker/engine.py``), or None
        for the oracle detector."""
        if self._net is None:
            return None
        from insertkit.tracker.learned import LearnedConfig, detector_precision

        return detector_precision(self._net, LearnedConfig().precision)  # reported, not built here

    def cameras(self, cell: RobotIO) -> dict[str, Any]:
        return dict(cell.calibration(self.scale))

    def session(self, cell: RobotIO) -> TrackerSession:
        """A fresh tracker for this trial, focused on the task's target (see `TrackerSession`)."""
        return TrackerSession(self, cell)

    def estimate(self, cell: RobotIO) -> tuple[Mat4, NDArray[np.float64]]:
        s = self.session(cell)
        s.observe(cell, self.frames)
        return s.port()

    stream = 0x5452434B  # "TRCK"


class TrackerSession:
    """One trial's tracker, fed from wherever the cell is: `observe(cell, frames)` renders the wrist views
    at the current pose and updates; `port()` gives the target's `(world_T_port, cov)` (cov reordered to
    [translation; rotation]) or raises the tracker's `UnknownTargetError` while the target is not found.
    The staged pipeline uses it to look around from other poses and to re-track at a hover pose."""

    def __init__(self, est: TrackerPortEstimator, cell: RobotIO) -> None:
        self.est = est
        self.cams = cams = est.cameras(cell)
        self.module, self.port_name = cell.task.target_module_name, cell.task.port_name
        if est.detector == "learned":
            from insertkit.tracker.learned import LearnedDetector

            self.tracker = est._tracker_cls(
                cams, est._config_cls(), detector=LearnedDetector(cams, net=est._net)
            )
            self._oracle = None
        else:
            from insertkit.tracker.oracle import OracleDetector

            self.tracker = est._tracker_cls(cams, est._config_cls())
            self._oracle = OracleDetector(cams)
        self._rng = trial_stream(cell, est.stream)
        self.tracker.set_focus(self.module, self.port_name)
        self.result: Any = None
        self.updates = 0
        self.blind_updates = 0  # observations with no camera delivering an image

    def restart(self) -> None:
        """Forget everything seen so far (a fresh tracker, same detector and focus)."""
        self.tracker.reset()
        self.result = None

    def observe(self, cell: RobotIO, frames: int = 1) -> Any:
        for _ in range(max(1, int(frames))):
            world_T_tcp = cell.world_T_tcp()
            live = live_cameras(cell, self.cams)  # a dropped camera's view is left out
            if self._oracle is None:
                obs = {n: cell.render(n, self.cams[n].width, self.cams[n].height) for n in live}
            else:
                board = truth_of(cell, "tracker detector 'oracle'").trial.board
                obs = self._oracle.detect(board, world_T_tcp, self._rng)
                obs = {n: v for n, v in obs.items() if n in live}
            if not obs:  # no usable view (tracking loss): nothing to update with
                self.blind_updates += 1
                continue
            self.result = self.tracker.update(obs, world_T_tcp)
            self.updates += 1
        return self.result

    @property
    def found(self) -> bool:
        r = self.result
        return bool(r is not None and r.ok and self.module in r.components)

    def world_T_board(self) -> Mat4 | None:
        r = self.result
        return None if r is None or r.world_T_board is None else np.asarray(r.world_T_board, float)

    def port(self) -> tuple[Mat4, NDArray[np.float64]]:
        if self.result is None:
            from insertkit.tracker.errors import UnknownTargetError

            raise UnknownTargetError("the tracker has not been updated yet")
        world_T_port, cov = self.result.port(self.module, self.port_name)
        order = [3, 4, 5, 0, 1, 2]
        cov = np.asarray(cov, float)[np.ix_(order, order)]
        return np.asarray(world_T_port, float), cov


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


# The built-ins; installed packages add more under the entry-point groups (`insertkit.plugins`).
PORT_ESTIMATORS = {"truth": TruthPortEstimator, "noisy": NoisyPortEstimator, "tracker": TrackerPortEstimator}
PLUG_POSE_ESTIMATORS = {"nominal": NominalPlugPose, "truth": TruthPlugPose, "vision": VisionPlugPose}
PORT_GROUP, PORT_KIND = "insertkit.port_estimators", "port estimator"
PLUG_POSE_GROUP, PLUG_POSE_KIND = "insertkit.plug_pose_estimators", "plug-pose estimator"


def port_estimators() -> dict[str, plugins.PluginSpec]:
    """Every port estimator name -> where it comes from (built-ins win over a same-named entry point)."""
    return plugins.available(PORT_KIND, PORT_GROUP, PORT_ESTIMATORS)


def plug_pose_estimators() -> dict[str, plugins.PluginSpec]:
    return plugins.available(PLUG_POSE_KIND, PLUG_POSE_GROUP, PLUG_POSE_ESTIMATORS)


def port_estimator_class(name: str) -> type:
    return plugins.find(port_estimators(), name, PORT_KIND, UnknownEstimatorError).load()


def plug_pose_estimator_class(name: str) -> type:
    return plugins.find(plug_pose_estimators(), name, PLUG_POSE_KIND, UnknownEstimatorError).load()


def cli_options(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """An estimator class's keyword arguments from the staged CLI's values (its ``cli_options``; none)."""
    make = getattr(cls, "cli_options", None)
    return dict(make(values)) if make is not None else {}


def _privileged_of(cls: type, options: Mapping[str, Any]) -> tuple[str, ...]:
    by_options = getattr(cls, "privileged_for", None)
    return tuple(by_options(options)) if by_options is not None else tuple(getattr(cls, "privileged", ()))


def _tracker_privileged(detector: str) -> tuple[str, ...]:
    # Oracle keypoints are the true board's keypoints projected into the views: the true port.
    return (PORT_TRUTH,) if detector == "oracle" else ()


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


def port_estimator(name: str, **kwargs: Any) -> PortEstimator:
    return port_estimator_class(name)(**kwargs)


def plug_pose_estimator(name: str, **kwargs: Any) -> PlugPoseEstimator:
    return plug_pose_estimator_class(name)(**kwargs)
