"""`calibrate import --bag`: a ROS 2 bag and a ROS 1 bag written with rosbags' own writers from rendered images and their
robot poses imports to the same capture set as the folder import of the same images and poses."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from insertkit.calib.captureset import load_capture_set
from insertkit.calib.synth.eye_to_hand import EyeToHandOptions, capture_eye_to_hand
from insertkit.tools.cli import main
from insertkit.transforms import inv, make_T, pose_to_dict, rot_z

rosbags = pytest.importorskip("rosbags", reason="the `rosbag` extra: pip install 'insertkit[rosbag]'")


TOOL0_T_TCP = make_T(rot_z(0.4), [0.0, 0.0, 0.2])  # a TCP offset past the flange, as a static transform


def _stamp_of(T, t: float):
    sec = int(t)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))


def _stamp(ts, t: float):
    return _stamp_of(ts.types, t)


def _write_bag(
    path: Path, views, images: dict[str, np.ndarray], stamps: dict[str, float], ros1: bool
) -> None:
    from rosbags import rosbag1, rosbag2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # Noetic's store has no tf2_msgs: its definition, as a ROS 1 bag carries it
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
        )
    T = ts.types
    Image = T["sensor_msgs/msg/Image"]
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def Header(stamp, frame_id):  # ROS 1 headers carry a sequence number
        extra = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **extra)

    with rosbag1.Writer(path) if ros1 else rosbag2.Writer(path, version=8) as w:
        ci = w.add_connection("/static/image_raw", Image.__msgtype__, typestore=ts)
        cc = w.add_connection(
            "/static/image_raw/compressed", T["sensor_msgs/msg/CompressedImage"].__msgtype__, typestore=ts
        )
        cp = w.add_connection("/robot/tcp_pose", T["geometry_msgs/msg/PoseStamped"].__msgtype__, typestore=ts)
        ct = w.add_connection("/tf", T["tf2_msgs/msg/TFMessage"].__msgtype__, typestore=ts)
        cs = w.add_connection("/tf_static", T["tf2_msgs/msg/TFMessage"].__msgtype__, typestore=ts)
        for k, v in enumerate(views):
            t = stamps[v.id]
            rgb = np.ascontiguousarray(images[v.id][..., ::-1])
            h, wd = rgb.shape[:2]
            img = Image(
                header=Header(stamp=_stamp(ts, t), frame_id="static_optical"),
                height=h, width=wd, encoding="rgb8", is_bigendian=0, step=3 * wd, data=rgb.reshape(-1),
            )  # fmt: skip
            w.write(ci, int(t * 1e9), serialize(img, Image.__msgtype__))
            png = np.frombuffer(cv2.imencode(".png", images[v.id])[1].tobytes(), np.uint8)  # lossless
            Compressed = T["sensor_msgs/msg/CompressedImage"]
            z = Compressed(
                header=Header(stamp=_stamp(ts, t), frame_id="static_optical"), format="png", data=png
            )
            w.write(cc, int(t * 1e9), serialize(z, Compressed.__msgtype__))
            d = pose_to_dict(v.base_T_tcp)
            (x, y, z), (qw, qx, qy, qz) = d["xyz"], d["quat_wxyz"]
            # the pose arrives 5 ms after the image, as a robot driver's would
            hdr = Header(stamp=_stamp(ts, t + 0.005), frame_id="base")
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            )
            ps = T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)
            w.write(cp, int((t + 0.005) * 1e9), serialize(ps, ps.__msgtype__))
            # /tf as robot_state_publisher writes it: base -> shoulder (moving) -> tool0, and on /tf_static
            # tcp -> tool0 (parent tcp: walked backwards); base -> world is a branch the chain leaves out
            base_T_shoulder = make_T(rot_z(0.3 * k), [0.0, 0.0, 0.163])
            shoulder_T_tool0 = inv(base_T_shoulder) @ v.base_T_tcp @ inv(TOOL0_T_TCP)
            moving = [("base", "shoulder", base_T_shoulder), ("shoulder", "tool0", shoulder_T_tool0)]
            moving.append(("base", "world", np.eye(4)))
            tf = T["tf2_msgs/msg/TFMessage"](transforms=[_tfs(T, Header, t + 0.005, *m) for m in moving])
            w.write(ct, int((t + 0.005) * 1e9), serialize(tf, tf.__msgtype__))
        static = T["tf2_msgs/msg/TFMessage"](
            transforms=[_tfs(T, Header, 0.0, "tcp", "tool0", inv(TOOL0_T_TCP))]
        )
        w.write(cs, 0, serialize(static, static.__msgtype__))


def _tfs(T, Header, t: float, parent: str, child: str, parent_T_child):
    d = pose_to_dict(parent_T_child)
    (x, y, z), (qw, qx, qy, qz) = d["xyz"], d["quat_wxyz"]
    tr = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
        rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    return T["geometry_msgs/msg/TransformStamped"](
        header=Header(_stamp_of(T, t), parent), child_frame_id=child, transform=tr
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("bag")
    capture_eye_to_hand(root / "rendered", seed=1, options=EyeToHandOptions(n_views=4))
    cs = load_capture_set(root / "rendered")
    images = {
        v.id: cv2.imread(str(root / "rendered" / "images" / "static" / f"{v.id}.png")) for v in cs.views
    }
    # the folder a cell records: images by id, a pose file in a named convention
    (root / "folder").mkdir()
    lines = []
    for v in cs.views:
        cv2.imwrite(str(root / "folder" / f"{v.id}.png"), images[v.id])
        d = pose_to_dict(v.base_T_tcp)
        lines.append(" ".join([v.id, *(repr(float(c)) for c in (*d["xyz"], *d["quat_wxyz"]))]))
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "target.yaml").write_text(yaml.safe_dump(cs.target.to_dict()))
    stamps = {v.id: 100.0 + 0.5 * k for k, v in enumerate(cs.views)}
    _write_bag(root / "bag", cs.views, images, stamps, ros1=False)  # a ROS 2 bag folder
    _write_bag(root / "ros1.bag", cs.views, images, stamps, ros1=True)
    return root, cs


def _same(a, b) -> None:
    assert a.image_sizes == b.image_sizes and a.setup == b.setup and a.target.to_dict() == b.target.to_dict()
    assert [v.id for v in a.views] == [v.id for v in b.views]
    for va, vb in zip(a.views, b.views, strict=True):
        assert np.allclose(va.base_T_tcp, vb.base_T_tcp, atol=1e-9)  # the /tf chain composes 3
        ia = cv2.imread(str(a.root / "images" / "static" / f"{va.id}.png"))
        ib = cv2.imread(str(b.root / "images" / "static" / f"{vb.id}.png"))
        assert np.array_equal(ia, ib)


def test_bag_import_equals_the_folder_import(recorded, tmp_path, capsys):
    root, cs = recorded
    common = ["--target", str(root / "target.yaml"), "--camera", "static", "--setup", "eye_to_hand"]
    main(["calibrate", "import", str(root / "folder"), "--poses", str(root / "poses.txt"),
          "--convention", "xyz_quat_wxyz", "--out", str(tmp_path / "from_folder"), *common])  # fmt: skip
    main(["calibrate", "import", "--bag", str(root / "bag"), "--image-topic", "/static/image_raw",
          "--pose-topic", "/robot/tcp_pose", "--out", str(tmp_path / "from_bag"), *common])  # fmt: skip
    main(["calibrate", "import", "--bag", str(root / "bag"), "--image-topic", "/static/image_raw",
          "--tf", "base", "tcp", "--out", str(tmp_path / "from_tf"), *common])  # fmt: skip
    main(["calibrate", "import", "--bag", str(root / "ros1.bag"), "--image-topic", "/static/image_raw",
          "--tf", "base", "tcp", "--out", str(tmp_path / "from_ros1"), *common])  # fmt: skip
    main(["calibrate", "import", "--bag", str(root / "bag"), "--image-topic", "/static/image_raw/compressed",
          "--pose-topic", "/robot/tcp_pose", "--out", str(tmp_path / "from_png"), *common])  # fmt: skip
    assert "wrote 4 captures of camera 'static'" in capsys.readouterr().out
    folder = load_capture_set(tmp_path / "from_folder")
    for name in ("from_bag", "from_tf", "from_ros1", "from_png"):
        _same(folder, load_capture_set(tmp_path / name))
    assert np.allclose(folder.views[2].base_T_tcp, cs.views[2].base_T_tcp, atol=1e-12)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--image-topic", "/nope", "--pose-topic", "/robot/tcp_pose"], "no topic '/nope'; topics: /robot/tcp_pose"),
        (["--image-topic", "/static/image_raw"], "exactly one of --pose-topic TOPIC or --tf"),
        (["--image-topic", "/static/image_raw", "--tf", "base", "flange"], "no chain of /tf transforms from base to flange; frames there: base, shoulder, tcp, tool0, world"),
        (["--image-topic", "/static/image_raw", "--pose-topic", "/robot/tcp_pose", "--max-dt", "0.001"],
         "image(s) with no pose within 0.001 s: 0000 (t 100.000 s, nearest pose +0.005 s)"),
    ],
)  # fmt: skip
def test_bag_mismatches_are_named_in_one_line(recorded, tmp_path, capsys, args, needle):
    root, _ = recorded
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "import", "--bag", str(root / "bag"), "--target", str(root / "target.yaml"),
              "--out", str(tmp_path / "x"), *args])  # fmt: skip
    err = capsys.readouterr().err
    assert exc.value.code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


def test_without_rosbags_the_error_names_the_extra(recorded, tmp_path, capsys, monkeypatch):
    import sys

    root, _ = recorded
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if the extra were not installed
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "import", "--bag", str(root / "bag"), "--target", str(root / "target.yaml"),
              "--image-topic", "/static/image_raw", "--tf", "base", "tool0", "--out", str(tmp_path / "x")])  # fmt: skip
    err = capsys.readouterr().err
    assert (
        exc.value.code == 2
        and "pip install 'insertkit[rosbag]'" in err
        and len(err.strip().splitlines()) == 1
    )
