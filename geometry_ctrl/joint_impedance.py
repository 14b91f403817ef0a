"""Joint-space impedance, as the challenge's controller runs it in its joint target mode.

tau = K (q_ref - q) + D (dq_ref - dq) + tau_ff + g(q), per joint. K and D approach the commanded values by
exponential smoothing (the same c = 0.1 per cycle as the Cartesian law); the feedforward torque is clamped
(40 N m on the three large joints, 6 N m on the wrist) and changes by at most 1 N m per cycle. The motors'
own torque limits are the cell's (its actuators' ctrlrange).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from insertkit.geometry_ctrl.impedance import GAIN_SMOOTHING
from insertkit.geometry_ctrl.kinematics import N_JOINTS, ArmKinematics

DEFAULT_JOINT_STIFFNESS = (100.0, 100.0, 100.0, 50.0, 50.0, 50.0)  # N m / rad (aic_controller's)
DEFAULT_JOINT_DAMPING = (40.0, 40.0, 40.0, 15.0, 15.0, 15.0)  # N m s / rad
MAX_FEEDFORWARD_TORQUE = (40.0, 40.0, 40.0, 6.0, 6.0, 6.0)  # N m
MAX_FEEDFORWARD_STEP = 1.0  # N m per control cycle


@dataclass
class JointTarget:
    """A joint-space command: positions (rad), velocities (rad/s), per-joint K and D, feedforward torque."""

    q: NDArray[np.float64]
    dq: NDArray[np.float64] = field(default_factory=lambda: np.zeros(N_JOINTS))
    stiffness: NDArray[np.float64] = field(default_factory=lambda: np.asarray(DEFAULT_JOINT_STIFFNESS))
    damping: NDArray[np.float64] = field(default_factory=lambda: np.asarray(DEFAULT_JOINT_DAMPING))
    feedforward: NDArray[np.float64] = field(default_factory=lambda: np.zeros(N_JOINTS))

    def __post_init__(self) -> None:
        for name in ("q", "dq", "stiffness", "damping", "feedforward"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v)):
                raise ValueError(f"JointTarget.{name} must be {N_JOINTS} finite values, got {v.tolist()}")
            setattr(self, name, v)
        if np.any(self.stiffness < 0) or np.any(self.damping < 0):
            raise ValueError("JointTarget.stiffness and .damping must be >= 0")


@dataclass
class JointImpedance:
    """Stateful (smoothed gains, rate-limited feedforward) joint impedance over an ArmKinematics."""

    kin: ArmKinematics
    _K: NDArray[np.float64] | None = field(default=None, init=False)
    _D: NDArray[np.float64] | None = field(default=None, init=False)
    _tau_ff: NDArray[np.float64] = field(default_factory=lambda: np.zeros(N_JOINTS), init=False)

    @property
    def feedforward_torque(self) -> NDArray[np.float64]:
        """The feedforward torque in force now: the target's, clamped and rate-limited."""
        return self._tau_ff.copy()

    def reset(self) -> None:
        self._K = self._D = None
        self._tau_ff = np.zeros(N_JOINTS)

    def torque(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], target: JointTarget
    ) -> NDArray[np.float64]:
        if self._K is None:
            self._K, self._D = target.stiffness.copy(), target.damping.copy()
        else:
            assert self._D is not None  # set with _K
            self._K += GAIN_SMOOTHING * (target.stiffness - self._K)
            self._D += GAIN_SMOOTHING * (target.damping - self._D)
        limit = np.asarray(MAX_FEEDFORWARD_TORQUE)
        want = np.clip(target.feedforward, -limit, limit)
        self._tau_ff = self._tau_ff + np.clip(
            want - self._tau_ff, -MAX_FEEDFORWARD_STEP, MAX_FEEDFORWARD_STEP
        )
        return self._K * (target.q - q) + self._D * (target.dq - dq) + self._tau_ff + self.kin.gravity(q)
