"""UR5e kinematics and gravity with pinocchio, in the robot's base_link frame.

pinocchio's MJCF reader drops the root body's pose (Menagerie's base has quat 0 0 0 -1), so the first
joint placement is pre-multiplied by base_link_T_root here; FK then matches MuJoCo to ~1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from insertkit.transforms import Mat4, inv, so3_log

N_JOINTS = 6


@dataclass(frozen=True)
class Payload:
    """A rigid load on the last link: mass (kg), centre of mass and rotational inertia about the CoM,
    both expressed in the last joint's frame."""

    mass: float
    com: tuple[float, float, float]
    inertia: NDArray[np.float64]  # 3x3


class ArmKinematics:
    def __init__(
        self, mjcf_path: Path | str, base_link_T_root: Mat4, last_T_tcp: Mat4, payload: Payload | None = None
    ) -> None:
        self.model = pin.buildModelFromMJCF(str(mjcf_path))
        if self.model.nq != N_JOINTS:
            raise ValueError(f"{mjcf_path} has {self.model.nq} joints; the arm model needs {N_JOINTS}")
        self.model.jointPlacements[1] = pin.SE3(base_link_T_root) * self.model.jointPlacements[1]
        if payload is not None:
            self.model.inertias[N_JOINTS] = self.model.inertias[N_JOINTS] + pin.Inertia(
                payload.mass, np.asarray(payload.com, dtype=float), np.asarray(payload.inertia, dtype=float)
            )
        self.tcp_frame = self.model.addFrame(
            pin.Frame("tcp", N_JOINTS, 0, pin.SE3(last_T_tcp), pin.FrameType.OP_FRAME)
        )
        self.data = self.model.createData()

    def fk(self, q: NDArray[np.float64]) -> Mat4:
        """base_link_T_tcp."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tcp_frame].homogeneous.copy()

    def jacobian(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """6x6 Jacobian of the TCP, [linear; angular] in base_link axes (LOCAL_WORLD_ALIGNED)."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED)

    def fk_and_jacobian(self, q: NDArray[np.float64]) -> tuple[Mat4, NDArray[np.float64]]:
        J = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(self.model, self.data, self.tcp_frame)
        return self.data.oMf[self.tcp_frame].homogeneous.copy(), J

    def gravity(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def ik(
        self,
        base_T_target: Mat4,
        q0: NDArray[np.float64],
        iters: int = 200,
        tol: float = 1e-9,
        damping: float = 1e-6,
    ) -> NDArray[np.float64]:
        """Damped least-squares IK from q0; raises if it does not converge (unreachable target)."""
        q = np.array(q0, dtype=float)
        for _ in range(iters):
            T, J = self.fk_and_jacobian(q)
            err = np.concatenate(
                [base_T_target[:3, 3] - T[:3, 3], so3_log(base_T_target[:3, :3] @ T[:3, :3].T)]
            )
            if np.linalg.norm(err) < tol:
                return q
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
            q = q + dq
        raise ValueError(
            f"IK did not converge (residual {np.linalg.norm(err):.2e}) for target {base_T_target[:3, 3]}; "
            "the pose is out of reach"
        )


def relative_pose(a_T_b: Mat4, a_T_c: Mat4) -> Mat4:
    return inv(a_T_b) @ a_T_c
