"""What the tracker answers after a frame: the board, every component found and its covariance, which
cameras it rests on; ``TrackResult.port(module, port)`` is the target's pose and covariance, never a
neighbour's."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.tracker import graph as G  # noqa: N812
from insertkit.tracker.errors import UnknownTargetError
from insertkit.tracker.keypoints import PORT_NAMES, module_name, parse_module, port_frames
from insertkit.transforms import Mat4, inv

if TYPE_CHECKING:
    from insertkit.tracker.reassociation import Slot


def target_kind(module: str, port: str, role: str = "") -> str:
    """The kind of a board module that has ``port``, or UnknownTargetError naming what would be valid
    (``role``: how the message names the pair, e.g. "focus")."""
    what = f"{role} " if role else ""
    try:
        kind, _ = parse_module(module)
    except ValueError:
        raise UnknownTargetError(
            f"{what}module {module!r} is not a board module; use nic_card_mount_0..4 or sc_port_0..1"
        ) from None
    if port not in PORT_NAMES[kind]:
        raise UnknownTargetError(
            f"{what}port {port!r} is not on a {kind}; its ports: {list(PORT_NAMES[kind])}"
        )
    return kind


@dataclass(frozen=True)
class ComponentEstimate:
    module: str
    kind: str
    rail: int
    world_T_component: Mat4
    translation: float  # m along the rail
    yaw: float  # rad, on the rail
    cov6: NDArray[np.float64]  # of world_T_component, GTSAM [rot; trans] body-frame convention
    observations: int  # associated keypoints in this frame


@dataclass(frozen=True)
class TrackResult:
    """The tracker's state after one update."""

    ok: bool
    frame: int
    world_T_board: Mat4 | None
    board_cov6: NDArray[np.float64] | None
    components: dict[str, ComponentEstimate]
    cameras_used: tuple[str, ...]
    cameras_missing: tuple[str, ...]
    n_detections: int
    n_associated: int
    n_rejected: int
    rms_px: float
    latency_s: float
    timings_s: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def degraded(self) -> bool:
        """True when a camera gave nothing this frame (the estimate rests on fewer views)."""
        return bool(self.cameras_missing)

    @property
    def modules(self) -> tuple[str, ...]:
        return tuple(sorted(self.components))

    def port(self, module: str, port: str) -> tuple[Mat4, NDArray[np.float64]]:
        """``(world_T_port, cov6)`` of the named port. cov6 is over [rotation (rad); translation (m)] of a
        right perturbation ``world_T_port @ Exp(delta)`` (the port frame), GTSAM's convention."""
        kind = target_kind(module, port)
        if module not in self.components:
            raise UnknownTargetError(
                f"module {module!r} was not found on the board (found: {list(self.modules) or 'none'}); "
                "the tracker never substitutes a neighbour"
            )
        est = self.components[module]
        c_T_p = port_frames()[kind][port]
        world_T_port = est.world_T_component @ c_T_p
        A = gtsam.Pose3(inv(c_T_p)).AdjointMap()
        return world_T_port, A @ est.cov6 @ A.T

    def port_position_cov_world(self, module: str, port: str) -> NDArray[np.float64]:
        """3x3 covariance of the port origin in world axes (m^2)."""
        T, cov = self.port(module, port)
        R = T[:3, :3]
        return R @ cov[3:, 3:] @ R.T


def estimates(
    isam: gtsam.ISAM2, values: gtsam.Values, slots: Mapping[int, Slot], counts: Mapping[int, int]
) -> tuple[dict[str, ComponentEstimate], Mat4, NDArray[np.float64] | None]:
    """Every component's estimate with its iSAM2 marginal (NaN where it cannot be had), and the board's
    pose and covariance (None where it cannot be had); ``counts``: associations per pose key."""
    comps: dict[str, ComponentEstimate] = {}
    for s, slot in sorted(slots.items()):
        key = G.comp_key(s)
        try:
            cov_v = isam.marginalCovariance(key)
        except RuntimeError:
            cov_v = np.full((6, 6), np.nan)
        r = values.atVector(G.rail_key(s))
        wT = G.world_T_component(values, s)
        est = ComponentEstimate(
            module_name(slot.kind, slot.rail),
            slot.kind,
            slot.rail,
            wT,
            float(r[0]),
            float(r[1]),
            G.inverse_cov(inv(wT), cov_v, np.eye(4)),
            counts.get(key, 0),
        )
        comps[est.module] = est
    try:
        cov_b = isam.marginalCovariance(G.B_KEY)
        wTb = G.world_T_board(values)
        board_cov = G.inverse_cov(inv(wTb), cov_b, np.eye(4))
    except RuntimeError:
        wTb, board_cov = G.world_T_board(values), None
    return comps, wTb, board_cov


__all__ = ["ComponentEstimate", "TrackResult", "estimates"]
