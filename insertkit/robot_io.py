"""What a robot cell gives (`RobotIO`) and what only a simulator knows (`Oracle`), as types.

A real cell, or the AIC bridge, implements `RobotIO` alone: the task, the clock, the TCP state, the wrist
F/T, the wrist images and their calibration, the configured grasp and the cell's fixed geometry, and the
motion commands. The simulated workcell (`sim.workcell.Workcell`) implements both. Ground truth (the true
port and grasp, the plug tip, the insertion event, the board's layout, the simulator's state) reaches only
code that is handed an `Oracle`: the teacher, the diagnostics, the privileged estimators and training
aids. Everything a real cell could run is typed against `RobotIO`.

`robot_view(cell)` is the simulated cell seen as a real one: every `Oracle` member (and any other member a
real cell would not have) raises `OracleAccessError`, so running a pipeline on the view shows what it reads.
`oracle_of(cell)` is the cell's oracle, or None for a view or a cell that has none.

Numpy only (this is the root layer); the types of a member's arguments are those of `insertkit.api`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from insertkit.errors import InsertkitError
from insertkit.transforms import Mat4


@runtime_checkable
class RobotIO(Protocol):
    """What a cell provides to a deployable policy or estimator."""

    task: Any  # board.config.Task: target module and port, plug type, time limit (what the eval gives)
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

    def move(self, world_T_target: Mat4, gains: Any = None, duration: float = 0.05) -> None: ...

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


def members(protocol: type) -> frozenset[str]:
    """The names a protocol declares: its attributes and its methods and properties."""
    names = set(getattr(protocol, "__annotations__", {}))
    names |= {
        n
        for n, v in vars(protocol).items()
        if not n.startswith("_") and (callable(v) or isinstance(v, property))
    }
    return frozenset(names)


ROBOT_IO_MEMBERS = members(RobotIO)
ORACLE_MEMBERS = members(Oracle)
# Optional on a cell: a camera that delivers no image this instant (an injected fault; a real cell's dropout).
OPTIONAL_ROBOT_MEMBERS = frozenset({"camera_live"})


class OracleAccessError(InsertkitError, RuntimeError):
    """Code handed a `RobotIO` read something a real cell does not give."""


class RobotView:
    """The simulated cell as a real one (see the module docstring); `read` holds what was read."""

    def __init__(self, cell: Any) -> None:
        object.__setattr__(self, "_cell", cell)
        object.__setattr__(self, "read", set())

    def __getattr__(self, name: str) -> Any:
        if name in ROBOT_IO_MEMBERS or name in OPTIONAL_ROBOT_MEMBERS:
            self.read.add(name)
            return getattr(self._cell, name)
        what = "ground truth (an Oracle member)" if name in ORACLE_MEMBERS else "not part of RobotIO"
        raise OracleAccessError(
            f"cell.{name} is {what}: deployable code gets only RobotIO ({', '.join(sorted(ROBOT_IO_MEMBERS))}); "
            "hand ground truth explicitly as an Oracle to code that is labelled privileged"
        )

    def __setattr__(self, name: str, value: Any) -> None:
        raise OracleAccessError(f"cell.{name} cannot be set through RobotIO")


def robot_view(cell: Any) -> RobotView:
    return RobotView(cell)


def oracle_of(cell: Any) -> Oracle | None:
    """The cell's ground truth, or None where it has none (a real cell, or `robot_view` of the simulated
    one)."""
    if isinstance(cell, RobotView):
        return None
    return cell if isinstance(cell, Oracle) else None


__all__ = [
    "ORACLE_MEMBERS",
    "ROBOT_IO_MEMBERS",
    "Oracle",
    "OracleAccessError",
    "RobotIO",
    "RobotView",
    "SimulatedCell",
    "members",
    "oracle_of",
    "robot_view",
]
