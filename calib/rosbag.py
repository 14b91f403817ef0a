"""Capture sets from a ROS bag (ROS 1 .bag or a ROS 2 bag folder), read with the `rosbags` library
(the `rosbag` extra, imported only here): one image topic (sensor_msgs Image or CompressedImage) and the
robot's base_T_tcp from a pose topic (geometry_msgs PoseStamped or TransformStamped) or from /tf and
/tf_static (FRAME_A to FRAME_B through the tree, as robot_state_publisher writes the arm's chain). Each
image takes, per transform, the sample nearest its header stamp within `max_dt` (a static one any time);
every image without one is named. Images are numbered 0000, 0001, ... in stamp
order. The capture set is written as the folder
import writes it (importer.write_imported)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from insertkit.calib.captureset import SETUPS
from insertkit.calib.errors import CaptureSetError
from insertkit.calib.importer import ImportResult, write_imported
from insertkit.calib.target import Target
from insertkit.errors import InsertkitError, quoted
from insertkit.transforms import Mat4, inv, make_T, quat_wxyz_to_rot

EXTRA = "rosbag"
MAX_DT_S = 0.02  # s between an image's stamp and its pose's
POSE_EDGE = ("", "pose")  # a pose topic, held as the one edge of a chain


class MissingExtraError(InsertkitError):
    pass


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _image_bgr(msg: Any, where: str) -> np.ndarray:
    if hasattr(msg, "format"):  # CompressedImage
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise CaptureSetError(f"{where}: compressed image ({msg.format!r}) does not decode")
        return img
    enc = msg.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
    if enc not in channels:
        raise CaptureSetError(f"{where}: image encoding {quoted(msg.encoding)}; use one of {list(channels)}")
    c = channels[enc]
    rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
    img = rows[:, : msg.width * c].reshape(msg.height, msg.width, c)
    conv = {
        "rgb8": cv2.COLOR_RGB2BGR,
        "mono8": cv2.COLOR_GRAY2BGR,
        "rgba8": cv2.COLOR_RGBA2BGR,
        "bgra8": cv2.COLOR_BGRA2BGR,
    }
    return cv2.cvtColor(img, conv[enc]) if enc in conv else img.copy()


def _pose(p: Any, q: Any) -> Mat4:
    return make_T(quat_wxyz_to_rot(np.array([q.w, q.x, q.y, q.z], dtype=float)), [p.x, p.y, p.z])


def _tf_chain(
    edges: dict[tuple[str, str], list[tuple[float, Mat4]]], frames: tuple[str, str], bag: Path
) -> list[tuple[tuple[str, str], bool]]:
    """The /tf edges from frames[0] to frames[1] (breadth-first over the tree, either direction):
    (edge, True) composes parent_T_child, (edge, False) its inverse."""
    start, goal = frames
    prev: dict[str, tuple[str, tuple[str, str], bool] | None] = {start: None}
    queue = [start]
    while queue and goal not in prev:
        f = queue.pop(0)
        for p, c in edges:
            for nxt, fwd in ((c, True), (p, False)):
                here = p if fwd else c
                if here == f and nxt not in prev:
                    prev[nxt] = (f, (p, c), fwd)
                    queue.append(nxt)
    if goal not in prev:
        known = sorted({x for e in edges for x in e})
        raise CaptureSetError(
            f"{bag}: no chain of /tf transforms from {start} to {goal}; frames there: {', '.join(known) or 'none'}"
        )
    chain, f = [], goal
    while prev[f] is not None:
        f, e, fwd = prev[f]  # type: ignore[misc]
        chain.append((e, fwd))
    return chain[::-1]


def import_bag(
    bag: str | os.PathLike[str],
    image_topic: str,
    target: Target,
    out: str | os.PathLike[str],
    pose_topic: str | None = None,
    tf: tuple[str, str] | None = None,
    camera: str = "camera",
    setup: str = "eye_in_hand",
    overwrite: bool = False,
    max_dt: float = MAX_DT_S,
) -> ImportResult:
    """Write a capture set from a bag's image topic and the robot's poses (`pose_topic` or `tf`)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MissingExtraError(
            f"--bag needs the `rosbags` library: pip install 'insertkit[{EXTRA}]'"
        ) from None
    if (pose_topic is None) == (tf is None):
        raise CaptureSetError("--bag: give exactly one of --pose-topic TOPIC or --tf FRAME_A FRAME_B")
    if setup not in SETUPS:
        raise CaptureSetError(f"--setup {quoted(setup)}: use one of {list(SETUPS)}")
    bag = Path(bag)
    if not bag.exists():
        raise CaptureSetError(f"--bag {bag}: no such bag file or folder")
    images: list[tuple[float, np.ndarray]] = []
    # edge (parent, child) -> samples (stamp, parent_T_child); a pose topic is the one edge ("", "pose")
    edges: dict[tuple[str, str], list[tuple[float, Mat4]]] = {}
    static: set[tuple[str, str]] = set()
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = sorted({c.topic for c in reader.connections})
        wanted = [pose_topic] if pose_topic is not None else ["/tf", "/tf_static"]
        for topic in (image_topic, wanted[0]):
            if topic not in topics:
                raise CaptureSetError(f"{bag}: no topic {quoted(topic)}; topics: {', '.join(topics)}")
        conns = [c for c in reader.connections if c.topic == image_topic or c.topic in wanted]
        for con, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, con.msgtype)
            if con.topic == image_topic:
                images.append((_stamp(msg), _image_bgr(msg, f"{bag} {image_topic}")))
            elif tf is not None:
                for t in msg.transforms:
                    e = (t.header.frame_id, t.child_frame_id)
                    edges.setdefault(e, []).append(
                        (_stamp(t), _pose(t.transform.translation, t.transform.rotation))
                    )
                    if con.topic == "/tf_static":
                        static.add(e)
            elif hasattr(msg, "pose"):  # PoseStamped
                edges.setdefault(POSE_EDGE, []).append(
                    (_stamp(msg), _pose(msg.pose.position, msg.pose.orientation))
                )
            else:  # TransformStamped
                edges.setdefault(POSE_EDGE, []).append(
                    (_stamp(msg), _pose(msg.transform.translation, msg.transform.rotation))
                )
    if not images:
        raise CaptureSetError(f"{bag}: no messages on {image_topic}")
    if tf is None and not edges:
        raise CaptureSetError(f"{bag}: no poses on {pose_topic}")
    chain = [(POSE_EDGE, True)] if tf is None else _tf_chain(edges, tf, bag)
    series = {e: (np.array([t for t, _ in edges[e]]), [T for _, T in edges[e]]) for e, _ in chain}
    images.sort(key=lambda x: x[0])
    ids, base_T_tcp, imgs, unmatched = [], {}, {}, []
    for n, (t, img) in enumerate(images):
        i = f"{n:04d}"  # in stamp order, named as the simulated sets name theirs
        T, late = np.eye(4), []
        for e, forward in chain:
            stamps, Ts = series[e]
            j = len(Ts) - 1 if e in static else int(np.argmin(np.abs(stamps - t)))
            if e not in static and abs(stamps[j] - t) > max_dt:
                label = "pose" if e == POSE_EDGE else f"{e[0]} -> {e[1]}"
                late.append(f"nearest {label} {stamps[j] - t:+.3f} s")
            T = T @ (Ts[j] if forward else inv(Ts[j]))
        if late:
            unmatched.append(f"{i} (t {t:.3f} s, {', '.join(late)})")
            continue
        ids.append(i)
        base_T_tcp[i], imgs[i] = T, img
    if unmatched:
        raise CaptureSetError(
            f"{bag}: image(s) with no pose within {max_dt} s: {', '.join(unmatched[:10])}"
            + (f" and {len(unmatched) - 10} more" if len(unmatched) > 10 else "")
        )
    sizes = {im.shape[:2] for im in imgs.values()}
    if len(sizes) > 1:
        raise CaptureSetError(f"{bag} {image_topic}: images of different sizes {sorted(sizes)}")
    source: dict[str, Any] = {"kind": "rosbag", "bag": str(bag), "image_topic": image_topic}
    source.update({"pose_topic": pose_topic} if pose_topic else {"tf": list(tf or ())})
    return write_imported(out, overwrite, target, camera, setup, ids, base_T_tcp, imgs, source)
