"""The last-mile policy API: the contract a plugin imports, and nothing else of insertkit.

A last-mile policy (a plugin registered under the entry-point group `insertkit.lastmile`) and the code
that deploys it on a cell need only what is here: the observation it receives (keys, shapes, dtypes,
frames, the bounds values are clipped to, the camera order, the plug-type index), what it may command
(`LastMileAction`, `ImpedanceGains`, the action scale and the wrench cap), what the staged pipeline tells
it at the handoff (`Task`, `Handoff`), the protocol it implements (`LastMilePolicy`) and the parsing of
what it returns (`parse_action`, `InvalidActionError`). The two protocols of a cell are here too, typing
only: `RobotIO`, what a real cell gives the staged pipeline, its estimators and policies, and `Oracle`,
the simulator's ground truth that only labelled privileged code is handed (`insertkit.robot_io` has the
view of the simulated cell that refuses the Oracle, and `oracle_of`).

This module is a leaf: it imports the standard library, numpy and insertkit's numpy-only root modules
(`insertkit.transforms`, `insertkit.errors`), never the simulator (mujoco, gymnasium), the kinematics
(pinocchio), the estimators (gtsam, cv2, open3d) or torch, so a policy package can be installed and run
on a real cell without them (`tests/test_api_leaf.py` checks it in a fresh interpreter). Everything else
that needs these definitions (`sim.env`, the executor in `lastmile.interface`, the recorders) imports
them from here; there is no second copy.

A last-mile policy is any object with

    name: str
    reset(task, handoff) -> None      # once, when the staged pipeline hands over
    act(obs) -> action                # every `handoff.policy_dt` seconds until the insertion event
                                      # or the time cap

and optionally `fit(...)`, `save(path)`, `load(path)`.

Observations (`OBSERVATION_FIELDS`): `images` (3, n, n, 3) uint8 left/center/right, tared `ft` (6,)
float32 in the F/T sensor frame (axes of the TCP), `tcp_pose` (7,) float32 world xyz + quaternion wxyz,
`tcp_vel` (6,) float32 world linear + angular, `plug_type` int64 (`PLUG_INDEX`: 0 sfp, 1 sc). Where the
cell is configured with a global view (`calib.global_camera.GlobalView`: the executor's and the env's
`global_view`), `global` (g, g, 3) uint8 is the fixed global camera's view too (`GLOBAL_OBSERVATION`); a
policy that reads it says which view by its own `global_view` attribute.

An action is a bounded 6-DoF Cartesian delta of the commanded TCP target in the TCP frame: six numbers in
[-1, 1] scaled by `handoff.action_scale` (`DEFAULT_ACTION_SCALE`: 2 mm and 0.02 rad per step), or a
`LastMileAction` that also asks for impedance gains. The executor clips the delta to [-1, 1] and the
gains to the cell's limits (the per-axis wrench saturation never exceeds `MAX_WRENCH`, the challenge's
10 N / 10 N m); a non-finite action is an `InvalidActionError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.errors import InsertkitError
from insertkit.transforms import Mat4, rot_to_quat_wxyz

# --- observation ----------------------------------------------------------------------------------
CAMERAS = ("left", "center", "right")  # wrist cameras, in the order of the `images` axis 0
PLUG_INDEX = {"sfp": 0, "sc": 1}  # plug type -> the `plug_type` observation
PLUG_TYPE_OF_INDEX = tuple(sorted(PLUG_INDEX, key=PLUG_INDEX.__getitem__))  # the inverse, by index
IMAGE_SIZE = 64  # px, square, per wrist camera: the default of the env, the executor and the recorders
# Observation bounds: values are clipped to them, so an observation always lies inside its space.
FT_LIMIT = (500.0,) * 3 + (50.0,) * 3  # N, N m
POSITION_LIMIT = 3.0  # m from the world origin
VELOCITY_LIMIT = (5.0,) * 3 + (20.0,) * 3  # m/s, rad/s


@dataclass(frozen=True)
class ObservationField:
    """One observation entry. `shape` may name the image size "n"; `low`/`high` bound every element (a
    scalar or one value per element); `categories` > 0 makes it an index in range(categories)."""

    shape: tuple[int | str, ...]
    dtype: str  # numpy dtype name
    meaning: str
    low: float | tuple[float, ...] = 0.0
    high: float | tuple[float, ...] = 0.0
    categories: int = 0

    def shape_for(self, image_size: int = IMAGE_SIZE) -> tuple[int, ...]:
        """The concrete shape at `image_size` px."""
        return tuple(int(image_size) if d == "n" else int(d) for d in self.shape)


_POSE_LIMIT = (POSITION_LIMIT,) * 3 + (1.0,) * 4  # position, then a unit quaternion
OBSERVATION_FIELDS: dict[str, ObservationField] = {
    "images": ObservationField((len(CAMERAS), "n", "n", 3), "uint8", "left/center/right RGB", 0.0, 255.0),
    "ft": ObservationField(
        (6,), "float32", "tared F/T, sensor frame (N, N m)", tuple(-v for v in FT_LIMIT), FT_LIMIT
    ),
    "tcp_pose": ObservationField(
        (7,), "float32", "TCP world xyz (m) + quat wxyz", tuple(-v for v in _POSE_LIMIT), _POSE_LIMIT
    ),
    "tcp_vel": ObservationField(
        (6,),
        "float32",
        "TCP world linear (m/s) + angular",
        tuple(-v for v in VELOCITY_LIMIT),
        VELOCITY_LIMIT,
    ),
    "plug_type": ObservationField((), "int64", "0 sfp, 1 sc", categories=len(PLUG_INDEX)),
}
OBSERVATION_KEYS = tuple(OBSERVATION_FIELDS)
GLOBAL_OBSERVATION = "global"  # the optional global camera view (module docstring)


def state_observation(
    ft: ArrayLike, world_T_tcp: Mat4, tcp_vel: ArrayLike, plug_type: str
) -> tuple[dict[str, Any], bool]:
    """Every observation entry but `images`, from a cell's raw readings (tared F/T in the sensor frame,
    the measured TCP pose, its world twist), clipped to the bounds and cast to the observation dtypes;
    and whether the F/T reading was not finite (a sensor fault: read as zeros, the episode goes on)."""
    raw = np.asarray(ft, float)
    fault = not bool(np.all(np.isfinite(raw)))
    if fault:
        raw = np.zeros(6)
    T = np.asarray(world_T_tcp, float)
    pose = np.concatenate([np.clip(T[:3, 3], -POSITION_LIMIT, POSITION_LIMIT), rot_to_quat_wxyz(T[:3, :3])])
    vel_lim = np.asarray(VELOCITY_LIMIT)
    state = {
        "ft": np.clip(raw, -np.asarray(FT_LIMIT), FT_LIMIT).astype(np.float32),
        "tcp_pose": pose.astype(np.float32),
        "tcp_vel": np.clip(np.asarray(tcp_vel, float), -vel_lim, vel_lim).astype(np.float32),
        "plug_type": np.int64(PLUG_INDEX[plug_type]),
    }
    return state, fault


# --- gains and actions ----------------------------------------------------------------------------
MAX_WRENCH = (10.0, 10.0, 10.0, 10.0, 10.0, 10.0)  # challenge: maximum_wrench per axis (N, N m)
DEFAULT_ACTION_SCALE = (0.002, 0.02)  # m, rad per step at |a| = 1


@dataclass(frozen=True)
class ImpedanceGains:
    """Per-command Cartesian stiffness (N/m, N m/rad) and damping (N s/m, N m s/rad), [x y z rx ry rz]."""

    stiffness: tuple[float, ...] = (75.0,) * 6
    damping: tuple[float, ...] = (35.0,) * 6
    max_wrench: tuple[float, ...] = MAX_WRENCH

    def __post_init__(self) -> None:
        for name in ("stiffness", "damping", "max_wrench"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (6,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(
                    f"ImpedanceGains.{name} must be 6 finite non-negative values, got {v.tolist()}"
                )

    @cached_property
    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(K, D, max_wrench) as arrays, built once per gains object (the control loop reads them)."""
        return (
            np.asarray(self.stiffness, float),
            np.asarray(self.damping, float),
            np.asarray(self.max_wrench, float),
        )

    @staticmethod
    def uniform(
        k_lin: float, k_rot: float, d_lin: float, d_rot: float, max_wrench: tuple[float, ...] = MAX_WRENCH
    ) -> ImpedanceGains:
        return ImpedanceGains((k_lin,) * 3 + (k_rot,) * 3, (d_lin,) * 3 + (d_rot,) * 3, max_wrench)


# The gains a last-mile step runs with when a policy asks for none (the env's too): compliant in
# rotation (mujoco_notes finds rotational stiffness, not translational, decides whether a plug jams).
DEFAULT_GAINS = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0)


class InvalidActionError(InsertkitError, ValueError):
    """A last-mile policy returned something that is not a finite 6-vector (or a LastMileAction)."""


@dataclass(frozen=True)
class LastMileAction:
    """An action with requested gains. `delta` as a plain action; `gains` None keeps the current ones.
    `done`: the policy's own verdict that the plug is seated (a real cell has no insertion event; e.g. a
    learned success classifier): this step runs, then the last mile ends and the pipeline returns."""

    delta: ArrayLike
    gains: ImpedanceGains | None = None
    done: bool = False


def parse_action(action: Any) -> tuple[NDArray[np.float64], ImpedanceGains | None]:
    """(delta, gains or None) of what a policy returned; raises InvalidActionError for anything else.
    The delta is not clipped here: the executor clips it (and counts it)."""
    gains = None
    if isinstance(action, LastMileAction):
        action, gains = action.delta, action.gains
        if gains is not None and not isinstance(gains, ImpedanceGains):
            raise InvalidActionError(
                f"LastMileAction.gains must be an ImpedanceGains or None, got {type(gains).__name__}"
            )
    try:
        a = np.asarray(action, dtype=float).reshape(6)
    except (TypeError, ValueError) as e:
        raise InvalidActionError(
            f"a last-mile action must be 6 numbers in [-1, 1] (or a LastMileAction), got {action!r}"
        ) from e
    if not np.all(np.isfinite(a)):
        raise InvalidActionError(f"a last-mile action must be 6 finite numbers, got {a.tolist()}")
    return a, gains


# --- what a policy receives -----------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """One ``aic_task_interfaces/Task`` goal (``name`` is the message ``id``); ``time_limit`` in seconds.
    Defined here (and re-exported by `insertkit.board.config`) because a policy's `reset` receives it."""

    name: str
    cable_type: str
    cable_name: str
    plug_type: str
    plug_name: str
    port_type: str
    port_name: str
    target_module_name: str
    time_limit: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time_limit", float(self.time_limit))


@dataclass(frozen=True)
class Handoff:
    """What the staged pipeline tells a last-mile policy when it hands over (SI units, world frame)."""

    standoff: float  # m: estimated tip distance before the mouth along the port axis (0: at the mouth)
    world_T_tcp: Mat4  # the commanded TCP target at the handoff; actions are deltas from it
    world_T_port: Mat4  # the port estimate the geometry used
    port_cov: NDArray[np.float64]  # 6x6 covariance of that estimate ([x y z rx ry rz], port frame)
    tcp_T_tip: Mat4  # the plug-in-hand estimate the geometry used
    entrance_depth: float  # m, mouth to seat for this plug type
    plug_type: str
    policy_dt: float = 0.05  # s per act()
    action_scale: tuple[float, float] = DEFAULT_ACTION_SCALE
    gains: ImpedanceGains = DEFAULT_GAINS
    time_cap: float = 20.0  # s the policy has before the pipeline returns
    wrench_cap: tuple[float, ...] = MAX_WRENCH

    @property
    def insertion_axis_tcp(self) -> NDArray[np.float64]:
        """The estimated plug axis (the insertion direction once aligned) in the TCP frame."""
        return np.asarray(self.tcp_T_tip, float)[:3, 2].copy()


@runtime_checkable
class LastMilePolicy(Protocol):
    """What the registry accepts and the staged pipeline runs (see the module docstring)."""

    name: str

    def reset(self, task: Task, handoff: Handoff) -> None: ...

    def act(self, obs: Mapping[str, Any]) -> ArrayLike | LastMileAction: ...


# --- what a cell gives, and its ground truth -------------------------------------------------------
@runtime_checkable
class RobotIO(Protocol):
    """What a cell provides to a deployable policy or estimator."""

    task: Task  # target module and port, plug type, time limit (what the eval gives)
    plug_type: str  # "sfp" or "sc"
    tcp_T_tip_nominal: Mat4  # the trial's configured grasp: known from the task, without looking
    rng: np.random.Generator  # the cell's random stream; its seed keys each estimator's own stream

    @property
    def time(self) -> float:
        """Seconds since the episode started."""
        ...

    @property
    def done(self) -> bool:
        """The cell ended the trial (the challenge's engine does so on an insertion): stop commanding."""
        ...

    def world_T_tcp(self) -> Mat4: ...

    def tcp_twist_world(self) -> NDArray[np.float64]:
        """[linear; angular] TCP velocity in world axes (m/s, rad/s)."""
        ...

    def ft_raw(self) -> NDArray[np.float64]: ...

    def ft_tared(self) -> NDArray[np.float64]: ...

    def tare(self, samples: int = 50) -> None: ...

    def render(self, camera: str, width: int | None = None, height: int | None = None) -> NDArray[np.uint8]:
        """A wrist camera's image now (H x W x 3)."""
        ...

    def calibration(self, scale: float = 1.0) -> Mapping[str, Any]:
        """The wrist cameras' models (calib.camera.CameraModel) at `scale` of the full 1152 x 1024."""
        ...

    def gripper_occluders(self) -> list[Any]:
        """The hand's CAD (F/T body, hand, fingers) as convex parts in the TCP frame, as they are now."""
        ...

    def entrance_depth(self) -> float:
        """The plug's engagement depth (m): the CAD of the task's port type."""
        ...

    def board_top_z(self) -> float:
        """World z of the highest point of the board with its tallest part: the cell's fixed geometry (the
        randomization moves the board in x, y and yaw only; a real cell gives its configured value)."""
        ...

    def move(
        self, world_T_target: Mat4, gains: ImpedanceGains | None = None, duration: float = 0.05
    ) -> None: ...

    def mark_stage(self, name: str) -> None: ...


@runtime_checkable
class Oracle(Protocol):
    """Ground truth of the simulated cell: only for the teacher, diagnostics, privileged estimators and
    training aids, never for what a real cell runs."""

    trial: Any  # the whole trial, the board's layout included
    spec: Any  # the built world (true ports, the rig the images were rendered with)
    tcp_T_tip_true: Mat4  # the grasp the hand really holds
    event: Any  # the insertion event (module, port, time) or None
    offlimit_contacts: list[Any]
    world_T_tip_start: Mat4  # the true plug tip when the episode started
    port_keys: list[Any]  # the ports of the plug's type on this board: the layout
    plate_port: Any  # which contact plate is which port, and the touch under way (the event's making)
    touch_port: Any
    touch_start: Any
    touch_last: Any
    model: Any  # the simulator's model and state
    data: Any

    def port(self, module: str | None = None, port: str | None = None) -> Any:
        """The true port (`world_T_port` and its frames)."""
        ...

    def world_T_tip(self) -> Mat4: ...

    def tip_in_port(self, module: str | None = None, port: str | None = None) -> Mat4: ...


class SimulatedCell(RobotIO, Oracle, Protocol):
    """A cell that is both: the simulated workcell."""


__all__ = [
    "CAMERAS",
    "DEFAULT_ACTION_SCALE",
    "DEFAULT_GAINS",
    "FT_LIMIT",
    "GLOBAL_OBSERVATION",
    "IMAGE_SIZE",
    "MAX_WRENCH",
    "OBSERVATION_FIELDS",
    "OBSERVATION_KEYS",
    "PLUG_INDEX",
    "PLUG_TYPE_OF_INDEX",
    "POSITION_LIMIT",
    "VELOCITY_LIMIT",
    "Handoff",
    "ImpedanceGains",
    "InvalidActionError",
    "LastMileAction",
    "LastMilePolicy",
    "ObservationField",
    "Oracle",
    "RobotIO",
    "SimulatedCell",
    "Task",
    "parse_action",
    "state_observation",
]
