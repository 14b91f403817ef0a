"""The last-mile executor: the cell side of the plugin contract. `Observation` reads a cell into the
observation a policy receives; `LastMileExecutor` runs a policy's actions on the cell and enforces the
limits.

The contract itself (observation keys, shapes, dtypes and bounds, cameras, `ImpedanceGains`, `Handoff`,
`LastMileAction`, the `LastMilePolicy` protocol, `parse_action`, `InvalidActionError`) is defined in
`insertkit.api`, the numpy-only module a plugin imports; see its docstring. The names are re-exported here
so that `from insertkit.lastmile.interface import Handoff` keeps working.

The executor clips the delta to [-1, 1] and the gains to the cell's limits: the per-axis wrench
saturation never exceeds the cap (10 N / 10 N m, the challenge's `maximum_wrench`), whatever a policy asks
for, and stiffness and damping stay within what the control law keeps stable. Clipping is counted
(`LastMileExecutor.clipped_actions`, `clipped_gains`), never an error. A non-finite action is an error
(`InvalidActionError`).

`cell` is a `RobotIO` (`insertkit.robot_io`; this module reads `ft_tared()`, `world_T_tcp()`,
`tcp_twist_world()`, `plug_type`, `render(camera, w, h)` and calls `move(target, gains, duration)`), so
it imports no simulator: the executor runs on a simulated `Workcell` or on any real cell.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from insertkit.api import (
    CAMERAS,
    DEFAULT_ACTION_SCALE,
    DEFAULT_GAINS,
    GLOBAL_OBSERVATION,
    IMAGE_SIZE,
    MAX_WRENCH,
    OBSERVATION_KEYS,
    Handoff,
    ImpedanceGains,
    InvalidActionError,
    LastMileAction,
    LastMilePolicy,
    Task,
    parse_action,
    state_observation,
)
from insertkit.calib.global_camera import GlobalView, render_global
from insertkit.geometry_ctrl.actions import apply_delta, clip_gains
from insertkit.robot_io import RobotIO
from insertkit.transforms import Mat4


# --- observations ---------------------------------------------------------------------------------
class Observation(Mapping):
    """The deploy observation of a cell (`insertkit.api.OBSERVATION_FIELDS`, as `sim.env.LastMileEnv`
    observes it), with images rendered on first access; with `global_view`, the global camera's view too
    (`global`)."""

    def __init__(
        self,
        cell: RobotIO,
        image_size: int,
        ft: NDArray[np.float64] | None = None,
        global_view: GlobalView | None = None,
    ) -> None:
        self._cell, self._n, self._global = cell, int(image_size), global_view
        raw = cell.ft_tared() if ft is None else ft
        self._data, self.sensor_fault = state_observation(
            raw, cell.world_T_tcp(), cell.tcp_twist_world(), cell.plug_type
        )
        self._keys = OBSERVATION_KEYS + ((GLOBAL_OBSERVATION,) if global_view is not None else ())

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys:
            raise KeyError(f"observation has no key {key!r}; keys: {list(self._keys)}")
        if key == "images" and "images" not in self._data:
            n = self._n
            self._data["images"] = np.stack([self._cell.render(c, n, n) for c in CAMERAS]).astype(np.uint8)
        if key == GLOBAL_OBSERVATION and key not in self._data:
            assert self._global is not None
            self._data[key] = render_global(self._cell, self._data["tcp_pose"], self._global)
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def images_rendered(self) -> bool:
        return "images" in self._data


@dataclass
class LastMileExecutor:
    """Runs a last-mile policy's actions on a cell: accumulates the deltas on the commanded target,
    clips actions and gains, and executes each over `handoff.policy_dt` with the compliant law."""

    cell: RobotIO
    handoff: Handoff
    image_size: int = IMAGE_SIZE
    global_view: GlobalView | None = None  # the global camera's view in every observation (`global`)
    world_T_cmd: Mat4 = field(init=False)
    gains: ImpedanceGains = field(init=False)
    steps: int = field(default=0, init=False)
    clipped_actions: int = field(default=0, init=False)
    clipped_gains: int = field(default=0, init=False)
    finished: bool = field(default=False, init=False)  # the policy said done (`LastMileAction.done`)

    def __post_init__(self) -> None:
        self.world_T_cmd = np.asarray(self.handoff.world_T_tcp, float).copy()
        self.gains = clip_gains(self.handoff.gains, self.handoff.wrench_cap)

    def observe(self) -> Observation:
        return Observation(self.cell, self.image_size, global_view=self.global_view)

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
        self.finished = isinstance(action, LastMileAction) and bool(action.done)


__all__ = [
    "CAMERAS",
    "DEFAULT_ACTION_SCALE",
    "DEFAULT_GAINS",
    "MAX_WRENCH",
    "OBSERVATION_KEYS",
    "Handoff",
    "ImpedanceGains",
    "InvalidActionError",
    "LastMileAction",
    "LastMileExecutor",
    "LastMilePolicy",
    "Observation",
    "Task",
    "parse_action",
]
