"""The `tf2_ros` stand-in: `Buffer.lookup_transform`, `TransformListener` and the TF exceptions.

A buffer answers from a frame source (frame name -> its pose in the cell's world, evaluated when asked,
so a lookup at `Time()` is the latest transform). The bridge gives the node's buffer the ground-truth
frames only with `--ground-truth`; otherwise the buffer holds no frame and every lookup raises
`LookupException`, as the challenge's does for frames nobody publishes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from insertkit.transforms import Mat4, inv, rot_to_quat_wxyz


class TransformException(Exception):  # noqa: N818  (tf2_ros's names)
    pass


class LookupException(TransformException):
    pass


class ConnectivityException(TransformException):
    pass


class ExtrapolationException(TransformException):
    pass


class InvalidArgumentException(TransformException):
    pass


class TimeoutException(TransformException):
    pass


FrameSource = Mapping[str, Callable[[], Mat4]]  # frame -> world_T_frame, read when looked up


class Buffer:
    def __init__(self, cache_time: Any = None, node: Any = None) -> None:
        self._frames: FrameSource = {}
        self._stamp: Callable[[], Any] | None = None

    def _connect(self, frames: FrameSource, stamp: Callable[[], Any] | None) -> None:
        self._frames, self._stamp = frames, stamp

    def all_frames_as_string(self) -> str:
        return "".join(f"Frame {name} exists\n" for name in sorted(self._frames))

    def can_transform(
        self, target_frame: str, source_frame: str, time: Any = None, timeout: Any = None
    ) -> bool:
        return target_frame in self._frames and source_frame in self._frames

    def lookup_transform(
        self, target_frame: str, source_frame: str, time: Any = None, timeout: Any = None
    ) -> Any:
        """`target_T_source` as a `geometry_msgs/TransformStamped` (header.frame_id = target)."""
        for frame in (target_frame, source_frame):
            if frame not in self._frames:
                known = ", ".join(sorted(self._frames)) or "none (ground-truth frames need --ground-truth)"
                raise LookupException(f'"{frame}" passed to lookupTransform does not exist; frames: {known}')
        T = inv(self._frames[target_frame]()) @ self._frames[source_frame]()
        return transform_stamped(T, target_frame, source_frame, self._stamp() if self._stamp else None)


class TransformListener:
    """Fills `buffer` with what the node's own buffer sees (the run's frame source)."""

    def __init__(self, buffer: Buffer, node: Any, spin_thread: bool = False, **_: Any) -> None:
        own = getattr(node, "_tf_buffer", None)
        if isinstance(own, Buffer) and own is not buffer:
            buffer._connect(own._frames, own._stamp)
        self.buffer = buffer


def transform_stamped(T: Mat4, frame_id: str, child_frame_id: str, stamp: Any = None) -> Any:
    from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3
    from std_msgs.msg import Header

    q = rot_to_quat_wxyz(T[:3, :3])
    x, y, z = (float(v) for v in np.asarray(T[:3, 3]))
    header = Header(frame_id=frame_id) if stamp is None else Header(frame_id=frame_id, stamp=stamp)
    return TransformStamped(
        header=header,
        child_frame_id=child_frame_id,
        transform=Transform(
            translation=Vector3(x=x, y=y, z=z),
            rotation=Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3])),
        ),
    )
