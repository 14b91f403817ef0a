"""WorldOptions extras for simulated calibration: a textured ChArUco plate fixed in the cell, and seeded
camera mount errors (so a capture's truth is not the nominal rig a broken solver might return)."""

from __future__ import annotations

import hashlib
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike

from insertkit.atomic import atomic_write
from insertkit.calib.target import CharucoTarget
from insertkit.transforms import Mat4, make_T, quat_wxyz_to_rot, rot_to_quat_wxyz, so3_exp

PLATE_BODY = "calib_target"
_OPT_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV optical frame <-> MuJoCo camera frame


def _fmt(values: ArrayLike) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def texture_file(target: CharucoTarget, px_per_square: int) -> Path:
    """The board image as a PNG in a per-user cache, written once (atomically) per definition."""
    key = hashlib.sha1(repr((target.to_dict(), px_per_square)).encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / "insertkit-charuco" / f"{key}.png"
    if not path.is_file():
        ok, buf = cv2.imencode(".png", target.image(px_per_square))
        if not ok:
            raise OSError("could not encode the ChArUco texture")
        atomic_write(path, lambda f: f.write(buf.tobytes()))
    return path


@dataclass(frozen=True)
class CharucoPlate:
    """A thin plate printed with `target`, its target frame at `world_T_target` (z into the plate), on a
    stand down to `floor_z`. Visual only (no contacts): captures teleport the arm."""

    target: CharucoTarget
    world_T_target: tuple[tuple[float, ...], ...]
    floor_z: float
    px_per_square: int = 200
    thickness: float = 0.004
    parent: str = ""  # a body to carry the plate (then world_T_target is relative to it), "" = the world
    name: str = PLATE_BODY

    @staticmethod
    def at(target: CharucoTarget, world_T_target: Mat4, floor_z: float, **kw) -> CharucoPlate:
        return CharucoPlate(target, tuple(map(tuple, np.asarray(world_T_target, dtype=float))), floor_z, **kw)

    @property
    def pose(self) -> Mat4:
        return np.asarray(self.world_T_target, dtype=float)

    def __call__(self, worldbody: ET.Element, asset: ET.Element) -> None:
        tex = texture_file(self.target, self.px_per_square)
        n = self.name
        ET.SubElement(asset, "texture", name=n, type="2d", file=str(tex))
        ET.SubElement(
            asset, "material", name=n, texture=n, specular="0", shininess="0", reflectance="0", rgba="1 1 1 1",
        )  # fmt: skip
        W, H = self.target.size_m
        t = self.thickness
        verts, uv = [], []
        for z in (0.0, t):  # printed face at z = 0 (seen from -z), back face at z = t
            for x, y in ((0, 0), (W, 0), (W, H), (0, H)):
                verts += [x, y, z]
                uv += [x / W, y / H]  # texture row 0 at target y = 0 (checked against renders)
        faces = [
            0,
            2,
            1,
            0,
            3,
            2,
            4,
            5,
            6,
            4,
            6,
            7,
            0,
            1,
            5,
            0,
            5,
            4,
            1,
            2,
            6,
            1,
            6,
            5,
            2,
            3,
            7,
            2,
            7,
            6,
            3,
            0,
            4,
            3,
            4,
            7,
        ]
        ET.SubElement(
            asset,
            "mesh",
            name=n,
            vertex=_fmt(verts),
            texcoord=_fmt(uv),
            face=" ".join(map(str, faces)),
        )
        T = self.pose
        parent = worldbody
        if self.parent:
            found = next((b for b in worldbody.iter("body") if b.get("name") == self.parent), None)
            if found is None:
                raise ValueError(f"plate parent body {self.parent!r} is not in the world")
            parent = found
        body = ET.SubElement(
            parent, "body", name=n, pos=_fmt(T[:3, 3]), quat=_fmt(rot_to_quat_wxyz(T[:3, :3]))
        )
        ET.SubElement(
            body, "geom", name=f"{n}/plate", type="mesh", mesh=n, material=n,
            contype="0", conaffinity="0", group="0",
        )  # fmt: skip
        if self.parent:
            return  # carried by the robot: no stand
        # the stand: a post from the floor to the plate's back, under its centre
        centre = T @ np.array([W / 2, H / 2, t, 1.0])
        height = centre[2] - self.floor_z
        if height > 0.005:
            ET.SubElement(
                worldbody, "geom", name=f"{n}/stand", type="box", contype="0", conaffinity="0",
                group="0", rgba="0.35 0.35 0.37 1", size=_fmt([0.02, 0.02, height / 2]),
                pos=_fmt([centre[0], centre[1], self.floor_z + height / 2]),
            )  # fmt: skip


# A camera's pose error: rotation vector, translation.
_PoseDelta = tuple[float, float, float, float, float, float]


def _attr(el: ET.Element, key: str) -> str:
    """An attribute the world's wrist cameras always have (`sim.world._cameras`)."""
    value = el.get(key)
    assert value is not None, key
    return value


@dataclass(frozen=True)
class CameraMountError:
    """Moves named wrist cameras by a small pose error (rotation vector and translation, in the camera's
    optical frame) and scales their vertical field of view: a cell whose cameras are not at nominal."""

    errors: tuple[tuple[str, _PoseDelta, float], ...]

    @staticmethod
    def sample(
        rng: np.random.Generator,
        cameras: Iterable[str],
        rot_deg: float = 0.5,
        trans_m: float = 0.002,
        fovy_rel: float = 0.004,
    ):
        errs: list[tuple[str, _PoseDelta, float]] = []
        for name in cameras:
            r = rng.normal(0.0, np.deg2rad(rot_deg), 3)
            t = rng.normal(0.0, trans_m, 3)
            delta = cast(_PoseDelta, (*map(float, r), *map(float, t)))
            errs.append((name, delta, float(1.0 + rng.normal(0.0, fovy_rel))))
        return CameraMountError(tuple(errs))

    def __call__(self, worldbody: ET.Element, asset: ET.Element) -> None:
        by_name = {el.get("name"): el for el in worldbody.iter("camera")}
        for name, delta, fovy_scale in self.errors:
            el = by_name.get(name)
            if el is None:
                raise ValueError(f"camera {name!r} is not in the world; cameras: {sorted(by_name, key=str)}")
            parent_T_mj = make_T(
                quat_wxyz_to_rot([float(v) for v in _attr(el, "quat").split()]),
                [float(v) for v in _attr(el, "pos").split()],
            )
            d = make_T(so3_exp(delta[:3]), delta[3:])
            new = parent_T_mj @ _OPT_FLIP @ d @ _OPT_FLIP
            el.set("pos", _fmt(new[:3, 3]))
            el.set("quat", _fmt(rot_to_quat_wxyz(new[:3, :3])))
            el.set("fovy", f"{float(_attr(el, 'fovy')) * fovy_scale:.12g}")


@dataclass(frozen=True)
class StaticCamera:
    """A camera fixed in the cell (eye-to-hand), its OpenCV optical frame at `world_T_cam`."""

    name: str
    world_T_cam: tuple[tuple[float, ...], ...]
    fovy_deg: float

    def __call__(self, worldbody: ET.Element, asset: ET.Element) -> None:
        T = np.asarray(self.world_T_cam, dtype=float) @ _OPT_FLIP
        ET.SubElement(
            worldbody, "camera", name=self.name, fovy=f"{self.fovy_deg:.12g}", pos=_fmt(T[:3, 3]),
            quat=_fmt(rot_to_quat_wxyz(T[:3, :3])),
        )  # fmt: skip
