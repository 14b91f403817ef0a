"""Between the challenge's messages and insertkit's arrays: Observation out, MotionUpdate and
JointMotionUpdate in. Message classes are imported when called, so inside a run they are the stand-ins the
policy imports (the same classes).

Frames as the challenge names them: poses in `base_link`, images in `<name>_camera/optical`, the wrist
wrench in `ati/tool_link` (raw, untared, what the tool side applies to the sensor; the tare is
`controller_state.fts_tare_offset`, in the same frame).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, cast

import numpy as np

from insertkit.api import CAMERAS
from insertkit.geometry_ctrl.aic_controller import CartesianCommand, Trajectory
from insertkit.geometry_ctrl.joint_impedance import (
    DEFAULT_JOINT_DAMPING,
    DEFAULT_JOINT_STIFFNESS,
    JointTarget,
)
from insertkit.sim.world import JOINT_NAMES
from insertkit.transforms import Mat4, make_T, quat_wxyz_to_rot, rot_to_quat_wxyz

BASE_FRAME = "base_link"
TCP_FRAME = "gripper/tcp"
FT_FRAME = "ati/tool_link"
N_ARM = len(JOINT_NAMES)
# The Hand-E's one ros2_control joint, which the challenge's /joint_states carries too (here after the
# arm's; the challenge's order is its joint_state_broadcaster's, so a policy reads joints by name). The
# challenge gives no gripper command, so it stays where aic_gz_bringup.launch.py starts it (its
# gripper_initial_pos: 7.3 mm for sfp_sc_cable, 6.55 mm otherwise); the cell's fingers are rigid.
GRIPPER_JOINT = "gripper/left_finger_joint"
GRIPPER_INITIAL_POS = {"sfp_sc_cable": 0.0073}
GRIPPER_DEFAULT_POS = 0.00655


def gripper_position(cable_type: str) -> float:
    """The finger joint's position (m) for a trial's cable type, as the challenge's launch sets it."""
    return GRIPPER_INITIAL_POS.get(cable_type, GRIPPER_DEFAULT_POS)


__all__ = [
    "CAMERAS",
    "GRIPPER_JOINT",
    "cartesian_command",
    "gripper_position",
    "joint_target",
    "observation",
    "pose_matrix",
    "stamp_key",
]


# --- out ------------------------------------------------------------------------------------------
def _time_msg(t: float) -> Any:
    from builtin_interfaces.msg import Time

    ns = round(t * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def pose_msg(T: Mat4) -> Any:
    from geometry_msgs.msg import Point, Pose, Quaternion

    q = rot_to_quat_wxyz(T[:3, :3])
    x, y, z = (float(v) for v in T[:3, 3])
    return Pose(
        position=Point(x=x, y=y, z=z),
        orientation=Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3])),
    )


def _vec3(v: Any) -> Any:
    from geometry_msgs.msg import Vector3

    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _wrench_stamped(w: np.ndarray, stamp: Any) -> Any:
    from geometry_msgs.msg import Wrench, WrenchStamped
    from std_msgs.msg import Header

    return WrenchStamped(
        header=Header(stamp=stamp, frame_id=FT_FRAME), wrench=Wrench(force=_vec3(w[:3]), torque=_vec3(w[3:]))
    )


def image_msg(rgb: np.ndarray, stamp: Any, frame_id: str) -> Any:
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    h, w = rgb.shape[:2]
    return Image(
        header=Header(stamp=stamp, frame_id=frame_id),
        height=h,
        width=w,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * w,
        data=np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
    )


def _lazy_image_class(image_cls: type) -> type:
    """`sensor_msgs/Image` whose `data` is rendered when first read: a policy that never looks at an
    image costs no rendering (the challenge renders in the simulator, beside the policy)."""
    base = cast(Any, image_cls).data

    class Image(image_cls):  # same name and module: the policy sees a sensor_msgs/Image
        __slots__ = ("_render",)

        @property
        def data(self) -> Any:
            render = getattr(self, "_render", None)
            if render is not None:
                self._render = None
                pixels = render()
                base.fset(
                    self, pixels if isinstance(pixels, bytes) else np.ascontiguousarray(pixels).tobytes()
                )
            return base.fget(self)

        @data.setter
        def data(self, value: Any) -> None:
            self._render = None
            base.fset(self, value)

    Image.__qualname__ = image_cls.__qualname__
    return Image


def lazy_image_msg(
    render: Callable[[], bytes | np.ndarray], size: tuple[int, int], stamp: Any, frame_id: str
) -> Any:
    """An Image of `size` (width, height) whose pixels `render()` gives when `data` is first read."""
    import sensor_msgs.msg as sensor_msgs
    from std_msgs.msg import Header

    cls = getattr(sensor_msgs, "_LazyImage", None)
    if cls is None:  # one class per run's stand-in module
        cls = _lazy_image_class(sensor_msgs.Image)
        sensor_msgs._LazyImage = cls
    w, h = size
    img = cls(header=Header(stamp=stamp, frame_id=frame_id), height=h, width=w, encoding="rgb8", step=3 * w)
    img._render = render
    return img


def camera_info_msg(cam: Any, stamp: Any, frame_id: str) -> Any:
    from sensor_msgs.msg import CameraInfo
    from std_msgs.msg import Header

    K = np.asarray(cam.K, dtype=float)
    P = np.hstack([K, np.zeros((3, 1))])
    # ROS's models in OpenCV's order: plumb_bob k1 k2 p1 p2 k3, rational_polynomial adds k4 k5 k6
    d = [float(v) for v in cam.dist]
    model, n = ("rational_polynomial", 8) if len(d) > 5 else ("plumb_bob", 5)
    return CameraInfo(
        header=Header(stamp=stamp, frame_id=frame_id),
        height=int(cam.height),
        width=int(cam.width),
        distortion_model=model,
        d=d + [0.0] * (n - len(d)),
        k=K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1),
    )


def observation(snap: Any, render: Callable[[str], bytes | np.ndarray], cameras: dict[str, Any]) -> Any:
    """The Observation of one 20 Hz tick (`bridge.Snapshot`); `render(name)` gives a wrist image of the
    tick's state, called when the policy first reads that image's `data`."""
    from aic_control_interfaces.msg import ControllerState, TargetMode
    from aic_model_interfaces.msg import Observation
    from geometry_msgs.msg import Twist
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    from trajectory_msgs.msg import JointTrajectoryPoint

    stamp = _time_msg(snap.t)
    parts: dict[str, Any] = {}
    for name in CAMERAS:
        frame = f"{name}_camera/optical"
        cam = cameras[name]
        parts[f"{name}_image"] = lazy_image_msg(
            partial(render, name), (int(cam.width), int(cam.height)), stamp, frame
        )
        parts[f"{name}_camera_info"] = camera_info_msg(cameras[name], stamp, frame)
    q, dq = snap.qpos[:N_ARM], snap.qvel[:N_ARM]
    state = ControllerState(
        header=Header(stamp=stamp, frame_id=BASE_FRAME),
        tcp_pose=pose_msg(snap.base_T_tcp),
        tcp_velocity=Twist(linear=_vec3(snap.twist_base[:3]), angular=_vec3(snap.twist_base[3:])),
        reference_tcp_pose=pose_msg(snap.base_T_ref),
        tcp_error=[float(v) for v in snap.tcp_error],
        reference_joint_state=JointTrajectoryPoint(positions=[float(v) for v in snap.joint_ref]),
        target_mode=TargetMode(mode=int(snap.mode)),
        fts_tare_offset=_wrench_stamped(snap.tare_tcp, stamp),
    )
    joints = JointState(
        header=Header(stamp=stamp),
        name=[*JOINT_NAMES, GRIPPER_JOINT],
        position=[*(float(v) for v in q), float(snap.gripper)],
        velocity=[*(float(v) for v in dq), 0.0],
        effort=[],
    )
    return Observation(
        **parts, wrist_wrench=_wrench_stamped(snap.ft_raw, stamp), joint_states=joints, controller_state=state
    )


# --- in -------------------------------------------------------------------------------------------
def pose_matrix(pose: Any) -> Mat4:
    """A geometry_msgs/Pose as a 4x4; a quaternion far from unit length is an error (the controller
    would drop it), a nearly unit one is normalised."""
    o = pose.orientation
    q = np.array([o.w, o.x, o.y, o.z], dtype=float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or abs(n - 1.0) > 1e-2:
        raise ValueError(f"pose orientation must be a unit quaternion, got norm {n:.4g}")
    p = pose.position
    return make_T(quat_wxyz_to_rot(q / n), (p.x, p.y, p.z))


def stamp_key(stamp: Any) -> tuple[int, int]:
    return (int(stamp.sec), int(stamp.nanosec))


def cartesian_command(
    msg: Any, base_T_tcp: Callable[[], Mat4], last_tcp_stamp: tuple[int, int] | None
) -> CartesianCommand | None:
    """The controller's command of a MotionUpdate; None when the controller ignores it (mode
    UNSPECIFIED, or a `gripper/tcp` pose whose header stamp has not changed). ValueError: dropped."""
    mode = Trajectory(int(msg.trajectory_generation_mode.mode))
    if mode == Trajectory.UNSPECIFIED:
        return None
    frame = msg.header.frame_id
    if frame not in (BASE_FRAME, TCP_FRAME):
        raise ValueError(f"header.frame_id {frame!r} must be {BASE_FRAME!r} or {TCP_FRAME!r}")
    w = msg.feedforward_wrench_at_tip
    common: dict[str, Any] = {
        "stiffness": np.asarray(msg.target_stiffness, dtype=float),
        "damping": np.asarray(msg.target_damping, dtype=float),
        "feedforward": [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z],
        "feedback_gains": np.asarray(msg.wrench_feedback_gains_at_tip, dtype=float),
    }
    if mode == Trajectory.VELOCITY:
        v = msg.velocity
        twist = [v.linear.x, v.linear.y, v.linear.z, v.angular.x, v.angular.y, v.angular.z]
        return CartesianCommand(
            mode, twist=np.asarray(twist, dtype=float), twist_in_tcp=frame == TCP_FRAME, **common
        )
    target = pose_matrix(msg.pose)
    if frame == TCP_FRAME:  # an offset from the current TCP, applied once per header stamp
        if last_tcp_stamp == stamp_key(msg.header.stamp):
            return None
        target = base_T_tcp() @ target
    return CartesianCommand(mode, base_T_target=target, **common)


def joint_target(msg: Any) -> JointTarget:
    """The controller's joint target of a JointMotionUpdate (ValueError: size mismatch, dropped)."""
    s = msg.target_state
    n = len(s.positions)
    if n != N_ARM:
        raise ValueError(
            f"target_state.positions has {n} values; the arm has {N_ARM} joints ({', '.join(JOINT_NAMES)})"
        )

    def per_joint(values: Any, name: str, default: Any) -> np.ndarray:
        v = np.asarray(values, dtype=float)
        if v.size == 0:
            return np.asarray(default, dtype=float)
        if v.size != N_ARM:
            raise ValueError(f"{name} has {v.size} values; give {N_ARM} (one per joint) or none")
        return v

    return JointTarget(
        q=np.asarray(s.positions, dtype=float),
        dq=per_joint(s.velocities, "target_state.velocities", np.zeros(N_ARM)),
        stiffness=per_joint(msg.target_stiffness, "target_stiffness", DEFAULT_JOINT_STIFFNESS),
        damping=per_joint(msg.target_damping, "target_damping", DEFAULT_JOINT_DAMPING),
        feedforward=per_joint(msg.target_feedforward_torque, "target_feedforward_torque", np.zeros(N_ARM)),
    )
