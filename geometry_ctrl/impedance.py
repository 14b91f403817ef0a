"""The compliant execution law: SE(3) pose error -> saturated PD wrench -> joint torques.

As in the USB-insertion seed and the challenge's controller: the error is the relative pose between the
interpolated target and the TCP (translation difference and the SO(3) log of R_target R^T), the wrench
is K e + D (e_k - e_{k-1}) / dt with discrete-time differencing, clamped per axis (the challenge caps
10 N and 10 N m), and tau = J^T W + g(q). Stiffness and damping are per-command parameters and approach
the commanded values by exponential smoothing (c = 0.1 per cycle, as aic_controller does). The gains
type (`ImpedanceGains`) and the cap (`MAX_WRENCH`) are defined in `insertkit.api`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# The gains and the wrench cap are part of the policy API (a plugin may request gains); re-exported so
# that `from insertkit.geometry_ctrl.impedance import ImpedanceGains` keeps working.
from insertkit.api import MAX_WRENCH as MAX_WRENCH
from insertkit.api import ImpedanceGains
from insertkit.geometry_ctrl.kinematics import ArmKinematics
from insertkit.transforms import Mat4, so3_exp, so3_log

CONTROL_RATE_HZ = 500.0
GAIN_SMOOTHING = 0.1


def pose_error(base_T_target: Mat4, base_T_tcp: Mat4) -> NDArray[np.float64]:
    """[p_target - p; log(R_target R^T)] in base axes."""
    return np.concatenate(
        [base_T_target[:3, 3] - base_T_tcp[:3, 3], so3_log(base_T_target[:3, :3] @ base_T_tcp[:3, :3].T)]
    )


def saturate(wrench: NDArray[np.float64], limits: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.minimum(np.maximum(wrench, -limits), limits)


@dataclass
class CartesianImpedance:
    """Stateful (previous error, smoothed gains) 500 Hz impedance law over an ArmKinematics."""

    kin: ArmKinematics
    dt: float = 1.0 / CONTROL_RATE_HZ
    _prev_err: NDArray[np.float64] | None = field(default=None, init=False)
    _K: NDArray[np.float64] | None = field(default=None, init=False)
    _D: NDArray[np.float64] | None = field(default=None, init=False)
    last_wrench: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6), init=False)

    def reset(self) -> None:
        self._prev_err = None
        self._K = self._D = None

    def torque(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        base_T_target: Mat4,
        gains: ImpedanceGains,
        wrench_ff: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        K_cmd, D_cmd, limits = gains.arrays
        if self._K is None:
            self._K, self._D = K_cmd.copy(), D_cmd.copy()
        else:
            assert self._D is not None  # set with _K
            self._K += GAIN_SMOOTHING * (K_cmd - self._K)
            self._D += GAIN_SMOOTHING * (D_cmd - self._D)
        base_T_tcp, J = self.kin.fk_and_jacobian(q)
        err = pose_error(base_T_target, base_T_tcp)
        # Discrete-time differencing of the error; the first cycle uses the measured twist instead.
        d_err = -J @ dq if self._prev_err is None else (err - self._prev_err) / self.dt
        self._prev_err = err
        wrench = self._K * err + self._D * d_err
        if wrench_ff is not None:
            wrench = wrench + wrench_ff
        wrench = saturate(wrench, limits)
        self.last_wrench = wrench
        return J.T @ wrench + self.kin.gravity(q)


@dataclass
class TargetInterpolator:
    """Turns policy-rate pose targets into control-rate targets: linear in position, geodesic in rotation."""

    start: Mat4
    goal: Mat4
    steps: int = 1
    _i: int = 0

    def __post_init__(self) -> None:
        self._dR = so3_log(self.goal[:3, :3] @ self.start[:3, :3].T)  # constant until the next retarget

    def retarget(self, current: Mat4, goal: Mat4, steps: int) -> None:
        self.start, self.goal, self.steps, self._i = current.copy(), goal.copy(), max(1, int(steps)), 0
        self._dR = so3_log(self.goal[:3, :3] @ self.start[:3, :3].T)

    def _at(self, s: float) -> Mat4:
        T = np.eye(4)
        T[:3, 3] = (1 - s) * self.start[:3, 3] + s * self.goal[:3, 3]
        T[:3, :3] = so3_exp(s * self._dR) @ self.start[:3, :3]
        return T

    def next(self) -> Mat4:
        self._i = min(self._i + 1, self.steps)
        return self._at(self._i / self.steps)

    @property
    def current(self) -> Mat4:
        return self._at(self._i / self.steps)
