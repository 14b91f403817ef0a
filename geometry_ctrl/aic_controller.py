"""The challenge's controller (aic_controller) as a 500 Hz torque law: its target modes, commands and limits.

Two target modes, as `ChangeTargetMode` switches them: Cartesian (`CartesianCommand`) and joint
(`JointTarget`, `joint_impedance.py`). The Cartesian law is

    tau = J^T clamp(K e + D de/dt + W_ff + G (W_ff - W_sensed), +-max_wrench) + g(q)

with full 6x6 stiffness K and damping D (row-major in the message) smoothed toward the commanded ones at
c = 0.1 per cycle, the pose error e and its discrete-time derivative as in `impedance.py`, the feedforward
wrench W_ff clamped to 40 N / 5 N m and rate-limited to 500 N/s and 25 N m/s, and the wrench feedback
gains G in [0, 0.95] (clipped) on the force error, W_sensed being the tared F/T reading as the challenge
publishes it (`wrist_wrench` less `fts_tare_offset`: Gazebo's default child_to_parent direction, what the
tool side applies to the sensor, so a contact force F on the tool reads F). aic_controller subtracts that
reading as it is, so a contact is fed back with the sign it reads: pressing the plug down on a face reads an
upward force, and G times it is added downward (the [0, 0.95] bound keeps that loop's 1 / (1 - G) gain
finite). The feedforward wrench and the feedback act at the TCP in the TCP's axes. A position
target is applied as a step (as aic_controller does: no interpolation); in velocity mode the reference pose
is integrated every cycle from the commanded twist, clamped to 0.25 m/s per axis and 2 rad/s, given in
base_link axes or (frame `gripper/tcp`) in the TCP's. A target the arm cannot reach is dropped as
aic_controller drops it: when the largest pose-error component (m or rad) stays above 0.2 while changing
by less than 0.01 for more than 2 s, the reference becomes the current pose. Not modelled: the nullspace
term (stiffness 0, damping 10: the UR5e has no redundancy for a 6-D task, so it acts only at
singularities).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from insertkit.api import MAX_WRENCH
from insertkit.geometry_ctrl.impedance import GAIN_SMOOTHING, pose_error, saturate
from insertkit.geometry_ctrl.joint_impedance import JointImpedance, JointTarget
from insertkit.geometry_ctrl.kinematics import ArmKinematics
from insertkit.transforms import Mat4, so3_exp

DEFAULT_CARTESIAN_STIFFNESS = (75.0,) * 6  # aic_controller's defaults, N/m and N m/rad
DEFAULT_CARTESIAN_DAMPING = (35.0,) * 6
MAX_FEEDFORWARD_WRENCH = (40.0, 40.0, 40.0, 5.0, 5.0, 5.0)  # N, N m
FEEDFORWARD_WRENCH_RATE = (500.0, 500.0, 500.0, 25.0, 25.0, 25.0)  # N/s, N m/s
MAX_FEEDBACK_GAIN = 0.95
MAX_LINEAR_VELOCITY = 0.25  # m/s per axis (velocity mode)
MAX_ANGULAR_VELOCITY = 2.0  # rad/s per axis
STUCK_ERROR = 0.2  # m or rad: a larger error component, held ...
STUCK_CHANGE = 0.01  # ... changing by less than this ...
STUCK_TIME_S = 2.0  # ... for longer than this, drops the target


class TargetMode(IntEnum):  # the values of aic_control_interfaces/TargetMode
    UNSPECIFIED = 0
    CARTESIAN = 1
    JOINT = 2


class Trajectory(IntEnum):  # the values of aic_control_interfaces/TrajectoryGenerationMode
    UNSPECIFIED = 0
    VELOCITY = 1
    POSITION = 2


def _mat6(values: object, name: str) -> NDArray[np.float64]:
    m = np.asarray(values, dtype=float)
    if m.size != 36 or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be 36 finite values (a 6x6 row-major matrix), got {m.size}")
    return m.reshape(6, 6)


def _vec6(values: object, name: str) -> NDArray[np.float64]:
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size != 6 or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 6 finite values, got {v.tolist()}")
    return v


@dataclass
class CartesianCommand:
    """One Cartesian command in base_link: a pose target (`trajectory` POSITION) or a twist (VELOCITY),
    6x6 stiffness and damping, the feedforward wrench and the wrench feedback gains (TCP axes)."""

    trajectory: Trajectory
    base_T_target: Mat4 | None = None
    twist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))  # [v; w]
    twist_in_tcp: bool = False
    stiffness: NDArray[np.float64] = field(default_factory=lambda: np.diag(DEFAULT_CARTESIAN_STIFFNESS))
    damping: NDArray[np.float64] = field(default_factory=lambda: np.diag(DEFAULT_CARTESIAN_DAMPING))
    feedforward: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    feedback_gains: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        self.stiffness = _mat6(self.stiffness, "target_stiffness")
        self.damping = _mat6(self.damping, "target_damping")
        self.twist = _vec6(self.twist, "velocity")
        self.feedforward = _vec6(self.feedforward, "feedforward_wrench_at_tip")
        self.feedback_gains = np.clip(
            _vec6(self.feedback_gains, "wrench_feedback_gains_at_tip"), 0.0, MAX_FEEDBACK_GAIN
        )
        if self.trajectory == Trajectory.POSITION:
            T = np.asarray(self.base_T_target, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("a position command needs a finite pose target")
            self.base_T_target = T


def clamp_twist(twist: NDArray[np.float64]) -> NDArray[np.float64]:
    lin = np.clip(twist[:3], -MAX_LINEAR_VELOCITY, MAX_LINEAR_VELOCITY)
    ang = np.clip(twist[3:], -MAX_ANGULAR_VELOCITY, MAX_ANGULAR_VELOCITY)
    return np.concatenate([lin, ang])


def integrate_pose(base_T_ref: Mat4, twist: NDArray[np.float64], dt: float, in_tcp: bool) -> Mat4:
    """The reference pose after `dt` at `twist` ([v; w], base_link axes, or the reference's own)."""
    T = base_T_ref.copy()
    if in_tcp:
        R = base_T_ref[:3, :3]
        T[:3, 3] += R @ twist[:3] * dt
        T[:3, :3] = R @ so3_exp(twist[3:] * dt)
    else:
        T[:3, 3] += twist[:3] * dt
        T[:3, :3] = so3_exp(twist[3:] * dt) @ base_T_ref[:3, :3]
    return T


@dataclass
class AicController:
    """The challenge's controller: `torque(q, dq, wrench_sensed_tcp)` every cycle, commands in between."""

    kin: ArmKinematics
    dt: float
    max_wrench: tuple[float, ...] = MAX_WRENCH
    mode: TargetMode = TargetMode.CARTESIAN
    cartesian: CartesianCommand | None = None
    joint: JointTarget | None = None
    base_T_ref: Mat4 | None = None  # the Cartesian reference the law tracks (integrated in velocity mode)
    _prev_err: NDArray[np.float64] | None = field(default=None, init=False)
    _K: NDArray[np.float64] | None = field(default=None, init=False)
    _D: NDArray[np.float64] | None = field(default=None, init=False)
    _w_ff: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6), init=False)
    _joint_law: JointImpedance | None = field(default=None, init=False)
    last_error: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6), init=False)
    # The wrench the law commanded last (saturated, base_link axes).
    last_wrench: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6), init=False)
    dropped_targets: int = field(default=0, init=False)
    _stuck: tuple[float, float] | None = field(default=None, init=False)  # (seconds held, error then)

    @property
    def feedforward_wrench(self) -> NDArray[np.float64]:
        """The feedforward wrench in force now (TCP axes): the command's, clamped and rate-limited."""
        return self._w_ff.copy()

    def __post_init__(self) -> None:
        self._joint_law = JointImpedance(self.kin)

    def hold(self, q: NDArray[np.float64]) -> None:
        """Hold the arm where it is: a Cartesian position target at the current pose, default gains."""
        self.base_T_ref = self.kin.fk(q)
        self.cartesian = CartesianCommand(Trajectory.POSITION, self.base_T_ref.copy())
        self.joint = JointTarget(np.asarray(q, dtype=float).copy())

    def set_mode(self, mode: TargetMode, q: NDArray[np.float64]) -> None:
        """Switch the target mode; the new mode starts holding the current state (no jump)."""
        if mode == self.mode:
            return
        self.mode = TargetMode(mode)
        self._prev_err = None
        assert self._joint_law is not None  # set in __post_init__
        self._joint_law.reset()
        if mode == TargetMode.CARTESIAN:
            self.base_T_ref = self.kin.fk(q)
            self.cartesian = CartesianCommand(Trajectory.POSITION, self.base_T_ref.copy())
        elif mode == TargetMode.JOINT:
            self.joint = JointTarget(np.asarray(q, dtype=float).copy())

    def command_cartesian(self, cmd: CartesianCommand) -> None:
        self.cartesian = cmd
        if cmd.trajectory == Trajectory.POSITION:
            assert cmd.base_T_target is not None  # __post_init__ checks a position command's target
            self.base_T_ref = cmd.base_T_target.copy()

    def command_joint(self, target: JointTarget) -> None:
        self.joint = target

    def torque(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], wrench_sensed_tcp: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        if self.mode == TargetMode.JOINT and self.joint is not None:
            assert self._joint_law is not None  # set in __post_init__
            return self._joint_law.torque(q, dq, self.joint)
        return self._cartesian_torque(q, dq, wrench_sensed_tcp)

    def _cartesian_torque(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], wrench_sensed_tcp: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        cmd = self.cartesian
        if cmd is None or self.base_T_ref is None:
            self.hold(q)
            cmd = self.cartesian
        assert cmd is not None and self.base_T_ref is not None  # hold() sets both
        if cmd.trajectory == Trajectory.VELOCITY:
            self.base_T_ref = integrate_pose(
                self.base_T_ref, clamp_twist(cmd.twist), self.dt, cmd.twist_in_tcp
            )
        if self._K is None:
            self._K, self._D = cmd.stiffness.copy(), cmd.damping.copy()
        else:
            assert self._D is not None  # set with _K
            self._K += GAIN_SMOOTHING * (cmd.stiffness - self._K)
            self._D += GAIN_SMOOTHING * (cmd.damping - self._D)
        ff_max, rate = np.asarray(MAX_FEEDFORWARD_WRENCH), np.asarray(FEEDFORWARD_WRENCH_RATE) * self.dt
        self._w_ff += np.clip(np.clip(cmd.feedforward, -ff_max, ff_max) - self._w_ff, -rate, rate)
        base_T_tcp, J = self.kin.fk_and_jacobian(q)
        err = pose_error(self.base_T_ref, base_T_tcp)
        if self._unreachable(err):  # hold where the arm is, with the command's gains
            self.base_T_ref = base_T_tcp.copy()
            self.cartesian = cmd = CartesianCommand(
                Trajectory.POSITION, base_T_tcp.copy(), stiffness=cmd.stiffness, damping=cmd.damping
            )
            self.dropped_targets += 1
            err = np.zeros(6)
            self._prev_err = None
        d_err = -J @ dq if self._prev_err is None else (err - self._prev_err) / self.dt
        self._prev_err = err
        self.last_error = err
        tcp_wrench = self._w_ff + cmd.feedback_gains * (self._w_ff - wrench_sensed_tcp)
        R = base_T_tcp[:3, :3]
        wrench = self._K @ err + self._D @ d_err + np.concatenate([R @ tcp_wrench[:3], R @ tcp_wrench[3:]])
        wrench = saturate(wrench, np.asarray(self.max_wrench, dtype=float))
        self.last_wrench = wrench
        return J.T @ wrench + self.kin.gravity(q)

    def _unreachable(self, err: NDArray[np.float64]) -> bool:
        """The tracking-error reset's test, one control cycle at a time."""
        worst = float(np.max(np.abs(err)))
        if worst <= STUCK_ERROR:
            self._stuck = None
            return False
        if self._stuck is None or abs(worst - self._stuck[1]) >= STUCK_CHANGE:
            self._stuck = (0.0, worst)
            return False
        self._stuck = (self._stuck[0] + self.dt, self._stuck[1])
        if self._stuck[0] > STUCK_TIME_S:
            self._stuck = None
            return True
        return False
