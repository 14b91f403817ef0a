"""Port estimators and their registry: what the staged pipeline believes of the target port before it
moves (`PortEstimator.estimate(cell) -> (world_T_port, cov)`, cov 6x6 over [x y z rx ry rz] in the port
frame, m^2 and rad^2), each behind one small protocol so the source can be swapped by name.

- `tracker` (the default): insertkit's tracker (`insertkit.tracker`), imported when first used, with its
  learned keypoint detector (`detector="oracle"`: true keypoints plus pixel noise, a privileged diagnostic
  of the tracker's geometry). While the tracker or its trained weights are missing this raises
  `EstimatorUnavailableError` saying so and naming the estimators that work.
- `truth`: the simulator's port pose (privileged; for ablations only).
- `noisy`: truth plus Gaussian noise drawn from the trial's seed (privileged: it reads the true port), per
  port-frame axis `pos_sigma` (default 0.1 mm) and `rot_sigma` (default 0.1 deg). That is a tracker-like
  error: the cable-insertion seed's tracker measured 0.10 mm median position and 0.096 deg median yaw
  error at a 2 cm standoff; with 0.1 mm per axis the median 3-D error is 0.15 mm, a little worse.

Each estimator says what ground truth it reads in `privileged` (`insertkit.robot_io`'s labels; or
`privileged_for(options)` where its options decide). Estimators are found by name among the built-ins
above and the entry-point group `insertkit.port_estimators` (`insertkit.plugins`): a package adds one
without touching insertkit. A class may say how the staged CLI's values become its keyword arguments
(`cli_options(values)`), `retracks = True` where the staged pipeline may look around and re-track with
it, and `reusable = True` where one instance may serve a batch's trials. The plug-pose estimators live
with the staged pipeline (`insertkit.episodes.estimators`), which reads both.

All draws come from a generator seeded by the cell's trial seed and the estimator's own stream key, so
the same seed gives the same estimate and estimating never changes the cell's own noise sequence.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, cast

import numpy as np
from numpy.typing import NDArray

from insertkit import plugins
from insertkit.errors import InsertkitError
from insertkit.robot_io import PORT_TRUTH, Oracle, RobotIO, live_cameras, oracle_of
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
    entropy = cast(np.random.SeedSequence, cell.rng.bit_generator.seed_seq).entropy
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
                obs: dict[str, Any] = {
                    n: cell.render(n, self.cams[n].width, self.cams[n].height) for n in live
                }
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


# The built-ins; installed packages add more under the entry-point group (`insertkit.plugins`).
PORT_ESTIMATORS = {"truth": TruthPortEstimator, "noisy": NoisyPortEstimator, "tracker": TrackerPortEstimator}
PORT_GROUP, PORT_KIND = "insertkit.port_estimators", "port estimator"


def port_estimators() -> dict[str, plugins.PluginSpec]:
    """Every port estimator name -> where it comes from (built-ins win over a same-named entry point)."""
    return plugins.available(PORT_KIND, PORT_GROUP, PORT_ESTIMATORS)


def port_estimator_class(name: str) -> type:
    return cast(type, plugins.find(port_estimators(), name, PORT_KIND, UnknownEstimatorError).load())


def port_estimator(name: str, **kwargs: Any) -> PortEstimator:
    return port_estimator_class(name)(**kwargs)


def _tracker_privileged(detector: str) -> tuple[str, ...]:
    # Oracle keypoints are the true board's keypoints projected into the views: the true port.
    return (PORT_TRUTH,) if detector == "oracle" else ()


__all__ = [
    "PORT_ESTIMATORS",
    "PORT_GROUP",
    "PORT_KIND",
    "EstimatorUnavailableError",
    "NoisyPortEstimator",
    "PortEstimator",
    "TrackerPortEstimator",
    "TrackerSession",
    "TruthPortEstimator",
    "UnknownEstimatorError",
    "perturb",
    "port_estimator",
    "port_estimator_class",
    "port_estimators",
    "trial_stream",
    "truth_of",
]
