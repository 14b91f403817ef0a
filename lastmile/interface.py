"""The last-mile plugin interface: what a policy receives at the handoff, what it observes each step,
what it may command, and the executor that enforces the limits.

A last-mile policy is any object with

    name: str
    reset(task, handoff) -> None      # once, when the staged pipeline hands over
    act(obs) -> action                # every `handoff.policy_dt` seconds until the insertion event
                                      # or the time cap

and optionally `fit(...)`, `save(path)`, `load(path)`. It is found by name through the entry-point group
`insertkit.lastmile` (see `lastmile/registry.py`).

`task` is the challenge's Task (`insertkit.board.config.Task`: plug type, target module and port, time
limit). `handoff` (`Handoff`) says where the geometry left the plug: the estimated standoff, the commanded
TCP target the actions start from, and the estimates the geometry used (port pose and covariance, plug
pose in the hand). A learned policy need not read the estimates; classical finishes do.

Observations follow `sim.env.LastMileEnv` exactly (keys, shapes, dtypes, frames, clipping):
`images` (3, n, n, 3) uint8 left/center/right, tared `ft` (6,) float32 in the F/T sensor frame (axes of
the TCP), `tcp_pose` (7,) world xyz + quaternion wxyz, `tcp_vel` (6,) world linear + angular, `plug_type`
(0 sfp, 1 sc). Images are rendered on first access, so a policy that never reads them costs nothing.

An action is a bounded 6-DoF Cartesian delta of the commanded TCP target in the TCP frame: six numbers in
[-1, 1] scaled by `handoff.action_scale` (2 mm and 0.02 rad per step by default), or a `LastMileAction`
that also asks for impedance gains. The executor clips the delta to [-1, 1] and the gains to the cell's
limits: the per-axis wrench saturation never exceeds the cap (10 N / 10 N m, the challenge's
`maximum_wrench`), whatever a policy asks for, and stiffness and damping stay within what the control law
keeps stable. Clipping is counted (`LastMileExecutor.clipped_actions`, `clipped_gains`), never an error.
A non-finite action is an error (`InvalidActionError`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the first mujoco import

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.board.config import Task
from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.actions import DEFAULT_ACTION_SCALE, apply_delta, clip_gains
from insertkit.geometry_ctrl.impedance import MAX_WRENCH, ImpedanceGains
from insertkit.sim.env import CAMERAS, FT_LIMIT, PLUG_INDEX, POSITION_LIMIT, VELOCITY_LIMIT
from insertkit.transforms import Mat4, rot_to_quat_wxyz

OBSERVATION_KEYS = ("images", "ft", "tcp_pose", "tcp_vel", "plug_type")
# The executor's gains when a policy asks for none: those of sim.env.LastMileConfig (compliant in
# rotation: mujoco_notes finds rotational stiffness, not translational, decides whether a plug jams).
DEFAULT_GAINS = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0)


class InvalidActionError(InsertkitError, ValueError):
    """A last-mile policy returned something that is not a finite 6-vector (or a LastMileAction)."""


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


@dataclass(frozen=True)
class LastMileAction:
    """An action with requested gains. `delta` as a plain action; `gains` None keeps the current ones."""

    delta: ArrayLike
    gains: ImpedanceGains | None = None


@runtime_checkable
class LastMilePolicy(Protocol):
    name: str

    def reset(self, task: Task, handoff: Handoff) -> None: ...

    def act(self, obs: Mapping[str, Any]) -> ArrayLike | LastMileAction: ...


# --- observations ---------------------------------------------------------------------------------
class Observation(Mapping):
    """The deploy observation of `sim.env.LastMileEnv`, with images rendered on first access."""

    def __init__(self, cell: Any, image_size: int, ft: NDArray[np.float64] | None = None) -> None:
        self._cell, self._n = cell, int(image_size)
        raw = cell.ft_tared() if ft is None else np.asarray(ft, float)
        self.sensor_fault = not bool(np.all(np.isfinite(raw)))
        if self.sensor_fault:
            raw = np.zeros(6)
        T = cell.world_T_tcp()
        pose = np.concatenate(
            [np.clip(T[:3, 3], -POSITION_LIMIT, POSITION_LIMIT), rot_to_quat_wxyz(T[:3, :3])]
        )
        vel_lim = np.asarray(VELOCITY_LIMIT)
        self._data: dict[str, Any] = {
            "ft": np.clip(raw, -np.asarray(FT_LIMIT), FT_LIMIT).astype(np.float32),
            "tcp_pose": pose.astype(np.float32),
            "tcp_vel": np.clip(cell.tcp_twist_world(), -vel_lim, vel_lim).astype(np.float32),
            "plug_type": np.int64(PLUG_INDEX[cell.plug_type]),
        }

    def __getitem__(self, key: str) -> Any:
        if key == "images" and "images" not in self._data:
            n = self._n
            self._data["images"] = np.stack([self._cell.render(c, n, n) for c in CAMERAS]).astype(np.uint8)
        if key not in OBSERVATION_KEYS:
            raise KeyError(f"observation has no key {key!r}; keys: {list(OBSERVATION_KEYS)}")
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(OBSERVATION_KEYS)

    def __len__(self) -> int:
        return len(OBSERVATION_KEYS)

    @property
    def images_rendered(self) -> bool:
        return "images" in self._data


def parse_action(action: Any) -> tuple[NDArray[np.float64], ImpedanceGains | None]:
    """(delta, gains or None) of what a policy returned; raises InvalidActionError for anything else."""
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


@dataclass
class LastMileExecutor:
    """Runs a last-mile policy's actions on a cell: accumulates the deltas on the commanded target,
    clips actions and gains, and executes each over `handoff.policy_dt` with the compliant law."""

    cell: Any
    handoff: Handoff
    image_size: int = 64
    world_T_cmd: Mat4 = field(init=False)
    gains: ImpedanceGains = field(init=False)
    steps: int = field(default=0, init=False)
    clipped_actions: int = field(default=0, init=False)
    clipped_gains: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.world_T_cmd = np.asarray(self.handoff.world_T_tcp, float).copy()
        self.gains = clip_gains(self.handoff.gains, self.handoff.wrench_cap)

    def observe(self) -> Observation:
        return Observation(self.cell, self.image_size)

    def step(self, action: Any) -> None:
        a, gains = parse_action(action)
        if np.any(np.abs(a) > 1.0):
            self.clipped_actions += 1
        if gains is not None:
            limited = clip_gains(gains, self.handoff.wrench_cap)
            if limited != gains:
                self.clipped_gains += 1
            self.gains = limited
        self.world_T_cmd = apply_delta(self.world_T_cmd, a, self.handoff.action_scale)
        self.steps += 1
        self.cell.move(self.world_T_cmd, self.gains, self.handoff.policy_dt)
