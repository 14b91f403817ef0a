"""What a robot cell gives (`RobotIO`) and what only a simulator knows (`Oracle`), as types, and the
simulated cell seen as a real one.

A real cell, or the AIC bridge, implements `RobotIO` alone: the task, the clock, the TCP state, the wrist
F/T, the wrist images and their calibration, the configured grasp and the cell's fixed geometry, and the
motion commands. The simulated workcell (`sim.workcell.Workcell`) implements both. Ground truth (the true
port and grasp, the plug tip, the insertion event, the board's layout, the simulator's state) reaches only
code that is handed an `Oracle`: the teacher, the diagnostics, the privileged estimators and training
aids. Everything a real cell could run is typed against `RobotIO`.

The two protocols are defined in the numpy-only leaf `insertkit.api` (a backend or a plugin types against
them without importing anything else of insertkit) and re-exported here, beside the runtime side:

`robot_view(cell)` is the simulated cell seen as a real one: every `Oracle` member (and any other member a
real cell would not have) raises `OracleAccessError`, so running a pipeline on the view shows what it reads.
`oracle_of(cell)` is the cell's oracle, or None for a view or a cell that has none.

`board_top_z()` is RobotIO although the simulator computes it from its state: the randomization moves the
board in x, y and yaw only and every layout holds a NIC card, so its top is the same on every trial (to
2e-16 m). It is the cell's fixed geometry, which a real cell is configured with once, as it is with its
camera calibration (`aic.robot.CellConfig.board_top_z`); it tells nothing about the trial's layout.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from insertkit.api import Oracle, RobotIO, SimulatedCell
from insertkit.errors import InsertkitError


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

# What a run read of the Oracle, as the labels every summary table and JSON carries (`episodes.privileged`):
# the true port pose, and the true grasp (the plug's pose in the hand).
PORT_TRUTH = "port truth"
PLUG_TRUTH = "plug truth"
LABELS = (PORT_TRUTH, PLUG_TRUTH)


def live_cameras(cell: Any, names: Iterable[str]) -> list[str]:
    """The cameras among `names` that deliver an image now (all of them on a cell without `camera_live`)."""
    live = getattr(cell, "camera_live", None)
    return [n for n in names if live is None or live(n)]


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
    "LABELS",
    "ORACLE_MEMBERS",
    "PLUG_TRUTH",
    "PORT_TRUTH",
    "ROBOT_IO_MEMBERS",
    "Oracle",
    "OracleAccessError",
    "RobotIO",
    "RobotView",
    "SimulatedCell",
    "live_cameras",
    "members",
    "oracle_of",
    "robot_view",
]
