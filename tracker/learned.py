"""The learned keypoint detector: the trained :class:`~insertkit.tracker.nets.KeypointNet` on wrist images.

Two passes of the same network:

* **coarse** (no usable prior: the first frame, or the focus module not found yet): each whole view
  downscaled to 1/8 (144 x 128 for the cell's 1152 x 1024), every heatmap peak a detection; used for the
  association and the first fit (``sigma_coarse_px`` in full-resolution pixels);
* **fine** (a prior that has the focus module): per view two full-resolution ``fine_crop`` windows
  centred on where the prior puts the focus card's two SFP ports (or the SC port's two channel halves);
  the sub-pixel keypoints found there refine the target (``sigma_fine_px``). Peaks are refined by a 3 x 3
  probability-weighted vote of the offsets (``fine_refine``); a focus keypoint is taken from its own
  group's window only (not from the sibling window it may overlap); and each keypoint is corrected by the
  measured mean error of its (camera, type) (``fine_bias.json`` next to the weights, below).

Weights: ``tracker/weights/keypoint_trunk.pt`` (the ResNet18-GN trunk, saved apart for the RL policy) and
``tracker/weights/keypoint_head.pt`` (neck, head and the catalogue they were trained on), both int8 per
channel; or a training checkpoint (``runs/.../last.pt``).

The fine pass's bias table, ``fine_bias.json`` in the weights folder (:data:`BIAS_FILE`): per camera and
keypoint type, the mean (detected - true) pixel offset of the fine pass and the RMS left after removing
it, measured on fresh standoff renders of a seed disjoint from the validation seeds (the command that made
it is in the file; ``python benchmarks/tracker.py --fine-bias N --write-bias PATH``). It carries the
SHA-256 of the weights it was measured with and is applied only to those weights. Fallback, with a
``UserWarning`` saying why: no table (or one for other weights) leaves the fine keypoints uncorrected
with the fixed ``sigma_fine_px``; a malformed table raises ``CheckpointError``. A ``net`` passed in without
the provenance :func:`load_net` attaches gets no correction unless ``fine_bias`` names a table.

One idea in one file (a little over 400 lines): the detector, from its weights and their bias table to the
keypoints of one frame; how the network runs on this CPU is ``tracker/engine.py``'s.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.detection import Detection
from insertkit.tracker.engine import INT8_FILE, Engine, describe, engine_for, resolve_precision
from insertkit.tracker.errors import CheckpointError
from insertkit.tracker.geometry import project_world
from insertkit.tracker.keypoints import catalog, parse_module
from insertkit.tracker.nets import KeypointNet, decode, dequantize_state, load_trunk, to_input
from insertkit.transforms import Mat4, inv

if TYPE_CHECKING:
    from insertkit.tracker.result import TrackResult

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
TRUNK_FILE = "keypoint_trunk.pt"
HEAD_FILE = "keypoint_head.pt"
BIAS_FILE = "fine_bias.json"
BIAS_FORMAT = "insertkit-fine-bias/1"


@dataclass(frozen=True)
class LearnedConfig:
    coarse_scale: float = 1 / 8
    fine_crop: int = 96
    both_ports: bool = (
        True  # windows on both ports of the focus card (or both SC channels), not the target's only
    )
    # Fine updates (after ``set_focus``) that look at both groups; later ones look at the target's only
    # (half the windows). None: every fine update looks at both.
    both_ports_updates: int | None = None
    threshold: float = 0.3
    # Full-resolution pixels, per axis, measured on fresh renders (`benchmarks/tracker.py --pixel-errors`).
    # Committed weights on 20 fresh standoff scenes (`benchmarks/tracker.py --pixel-errors 20`): coarse RMS
    # 8.3 px (5.8 per axis), fine 0.60 px per axis before the bias correction, 0.31 after it (with the
    # 3 x 3 vote). ``sigma_fine_px`` is the sigma without a bias table: 0.6 inflated 1.5x, because the
    # frames of one standoff are nearly the same image (their errors correlate) and the per (camera, type)
    # biases (up to ~0.75 px, `fine_bias.json`) are then left in; with 0.6 the covariance was
    # overconfident (normalized position error 6.6 instead of 3 over 100 configurations).
    sigma_coarse_px: float = 5.8
    sigma_fine_px: float = 0.9
    # Fine-pass decoding (``nets.decode``'s ``refine``) and the per (camera, type) bias correction from
    # ``fine_bias.json`` (module docstring).
    fine_refine: str = "vote3"
    fine_bias: bool = True
    # With a bias table: the fine sigma per (camera, type) is this factor times the table's RMS left after
    # the correction (at least ``sigma_fine_min_px``); None keeps ``sigma_fine_px`` for all. Chosen on
    # seeds 99 + 777 (40 configurations each; docs/track.md): 1.0 / 1.5 / 2.0 / 3.0 gave median yaw
    # 0.058 / 0.049 / 0.046 / 0.052 deg. ``sigma_fine_px`` (0.9) stays the sigma without a table.
    sigma_fine_table_scale: float | None = 2.0
    sigma_fine_min_px: float = 0.4
    # The inference precision (``tracker/engine.py``): "auto" picks bfloat16 where the CPU has native
    # bf16 units, int8 on other x86-64 CPUs with AVX2 (about 2x float32 there), else float32; or force one
    # of "float32", "bfloat16", "int8". The thread count is the caller's (the CLI sets it once).
    precision: str = "auto"
    # Run the fine windows split over the torch threads, one intra-op thread each (``Engine``'s
    # ``parallel``), instead of one batch on one OpenMP team. Same numbers either way. On this 2-core AMD
    # EPYC (`python benchmarks/tracker.py --fine-split`): idle, the split costs 1.28x one batch; with the
    # other core busy it takes 0.29x. Off by default; on for a machine that is shared while it tracks.
    split_windows: bool = False


def weights_sha256(path: str | Path | None = None) -> str:
    """SHA-256 of the weight files (trunk then head of a weights folder, or a checkpoint file): the
    identity a bias table is tied to."""
    path = Path(path) if path is not None else WEIGHTS_DIR
    files = [path / TRUNK_FILE, path / HEAD_FILE] if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class FineBias:
    """A loaded ``fine_bias.json``: per camera, type name -> (mean offset (2,), RMS after removing it)."""

    path: Path
    weights_sha256: str
    table: dict[str, dict[str, tuple[NDArray[np.float64], float]]]

    def offsets(self, camera: str, names: Sequence[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(N, 2) offsets to subtract (0 for types not in the table) and (N,) RMS (NaN where absent)."""
        cam = self.table.get(camera, {})
        off = np.zeros((len(names), 2))
        rms = np.full(len(names), np.nan)
        for i, n in enumerate(names):
            e = cam.get(n)
            if e is not None:
                off[i], rms[i] = e
        return off, rms


def load_fine_bias(path: str | Path) -> FineBias:
    """Read and check a bias table: ``CheckpointError`` if malformed, ``FileNotFoundError`` if absent."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != BIAS_FORMAT:
        raise CheckpointError(f"{path}: not a fine-pass bias table (format {BIAS_FORMAT!r} expected)")
    try:
        table = {
            cam: {n: (np.array(e["bias_px"], float).reshape(2), float(e["rms_px"])) for n, e in types.items()}
            for cam, types in d["cameras"].items()
        }
        sha = str(d["weights_sha256"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: malformed bias table ({exc!r})") from None
    return FineBias(path, sha, table)


def load_net(path: str | Path | None = None) -> KeypointNet:
    """The network from ``tracker/weights`` (default), a weights folder, or a training checkpoint. The
    returned net carries ``weights_path`` and ``weights_sha256`` (for the bias table's check)."""
    path = Path(path) if path is not None else WEIGHTS_DIR
    names = [t.name for t in catalog()]
    net = KeypointNet(len(names))
    if path.is_dir():
        trunk_p, head_p = path / TRUNK_FILE, path / HEAD_FILE
        if not trunk_p.exists() or not head_p.exists():
            raise CheckpointError(
                f"{path} has no {TRUNK_FILE} + {HEAD_FILE}; train with `insertkit track train-keypoints` "
                "and export, or pass --weights PATH"
            )
        head = torch.load(head_p, map_location="cpu", weights_only=True)
        if head.get("catalog") != names:
            raise CheckpointError(f"{head_p} was trained on another keypoint catalogue; retrain or re-export")
        net.trunk.load_state_dict(load_trunk(trunk_p).state_dict())
        missing = net.load_state_dict(dequantize_state(head["state"]), strict=False)
        if missing.unexpected_keys or any(not k.startswith("trunk.") for k in missing.missing_keys):
            raise CheckpointError(f"{head_p} does not match KeypointNet: {missing}")
    elif path.is_file():
        blob = torch.load(path, map_location="cpu", weights_only=False)
        if blob.get("catalog") != names:
            raise CheckpointError(f"{path} was trained on another keypoint catalogue")
        net.load_state_dict(blob["model"])
    else:
        raise CheckpointError(f"no detector weights at {path}")
    net.weights_path = path
    net.weights_sha256 = weights_sha256(path)
    return net.eval()


def export_weights(checkpoint: str | Path, out_dir: str | Path = WEIGHTS_DIR) -> tuple[Path, Path]:
    """Write ``keypoint_trunk.pt`` and ``keypoint_head.pt`` (int8) from a training checkpoint."""
    from insertkit.atomic import atomic_write
    from insertkit.tracker.nets import quantize_state, save_trunk

    net = load_net(checkpoint)
    out_dir = Path(out_dir)
    save_trunk(net, out_dir / TRUNK_FILE)
    head = {k: v for k, v in net.state_dict().items() if not k.startswith("trunk.")}
    blob = {"catalog": [t.name for t in catalog()], "state": quantize_state(head)}
    atomic_write(out_dir / HEAD_FILE, lambda f: torch.save(blob, f))
    return out_dir / TRUNK_FILE, out_dir / HEAD_FILE


def int8_ranges_path(net: KeypointNet) -> Path | None:
    """``keypoint_int8.pt`` beside the net's weights (None for a net without provenance)."""
    src = getattr(net, "weights_path", None)
    return None if src is None else (src if src.is_dir() else src.parent) / INT8_FILE


def detector_engine(net: KeypointNet, precision: str = "auto") -> Engine:
    """The net's engine at ``precision`` (``tracker/engine.py``), with the int8 ranges of its weights
    folder; built once per net and precision."""
    return engine_for(net, precision, int8_ranges_path(net))


def detector_precision(net: KeypointNet, precision: str = "auto") -> dict[str, str]:
    """What :func:`detector_engine` would run in here and why, without building it (``Engine.describe``)."""
    resolved, reason, _ = resolve_precision(net, precision, int8_ranges_path(net))
    return describe(resolved, reason)


def focus_groups(module: str, port: str) -> list[NDArray[np.int64]]:
    """Keypoint groups the fine pass looks at: each SFP port of the focus card (the sibling port lengthens
    the baseline for yaw), or each channel half of an SC port; one window per group and camera."""
    kind, _ = parse_module(module)
    cat = [t for t in catalog() if t.kind == kind]
    if kind == "nic_card":
        return [np.array([t.index for t in cat if f"/{p}_" in t.name]) for p in ("sfp_port_0", "sfp_port_1")]
    x = np.array([t.model[0, 0] for t in cat])
    return [np.array([t.index for t, xi in zip(cat, x, strict=True) if xi * sign > 0]) for sign in (1, -1)]


def focus_type_ids(module: str, port: str) -> NDArray[np.int64]:
    """Keypoint types of one port: the SFP port's mouth and cage corners, or all of an SC port's."""
    kind, _ = parse_module(module)
    if kind == "nic_card":
        return np.array([t.index for t in catalog() if t.kind == kind and f"/{port}_" in t.name])
    return np.array([t.index for t in catalog() if t.kind == kind])


class LearnedDetector:
    def __init__(
        self,
        cameras: Mapping[str, CameraModel],
        weights: str | Path | None = None,
        config: LearnedConfig | None = None,
        net: KeypointNet | None = None,
        fine_bias: str | Path | None = None,
    ) -> None:
        """``fine_bias``: a bias table to use instead of the weights folder's ``fine_bias.json``."""
        self.cameras = dict(cameras)
        self.config = config or LearnedConfig()
        self.net = net if net is not None else load_net(weights)
        self.net.eval()
        self.bias: FineBias | None = self._load_bias(fine_bias)
        self.engine: Engine = detector_engine(self.net, self.config.precision)
        self.focus: tuple[str, str] | None = None
        self.fine_updates = 0
        self.names = [t.name for t in catalog()]

    def _load_bias(self, path: str | Path | None) -> FineBias | None:
        if not self.config.fine_bias:
            return None
        src = getattr(self.net, "weights_path", None)
        sha = getattr(self.net, "weights_sha256", None)
        if path is None:
            if src is None:
                return None  # a net without provenance (training, tests): uncorrected, by design
            path = (src if src.is_dir() else src.parent) / BIAS_FILE
        path = Path(path)
        fix = (
            "the fine keypoints stay uncorrected; measure a table with `python benchmarks/tracker.py "
            f"--fine-bias 240 --seed 5000 --write-bias {path}`"
        )
        if not path.is_file():
            warnings.warn(f"no fine-pass bias table at {path}: {fix}", stacklevel=3)
            return None
        bias = load_fine_bias(path)
        if sha is not None and bias.weights_sha256 != sha:
            warnings.warn(f"{path} was measured with other weights (SHA-256 differs): {fix}", stacklevel=3)
            return None
        return bias

    def set_focus(self, module: str, port: str) -> None:
        self.focus = (module, port)
        self.fine_updates = 0

    # --- passes ---------------------------------------------------------------------------------
    def _detection(
        self,
        camera: str,
        dets: Sequence[tuple[int, float, float, float]],
        uv: NDArray[np.float64],
        sigma: float,
    ) -> Detection:
        """Keypoints inside the image only (a peak's offset can point just past the border)."""
        cam = self.cameras[camera]
        ok = (
            (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= cam.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= cam.height - 0.5)
        )
        idx = np.flatnonzero(ok)
        return Detection(
            camera,
            tuple(self.names[dets[int(i)][0]] for i in idx),
            uv[idx],
            np.array([dets[int(i)][3] for i in idx]),
            np.full(len(idx), sigma),
        )

    @torch.inference_mode()
    def _run(self, batch: list[NDArray[np.uint8]], refine: str = "peak", parallel: bool = False):
        """One forward of the whole batch (all views' windows together) and the decoded peaks
        (``parallel``: the batch split over the threads, ``Engine``)."""
        x = to_input(torch.from_numpy(np.stack(batch)))
        heat, off = self.net.split(self.engine(x, parallel=parallel))
        return decode(heat, off, self.config.threshold, refine=refine)

    def coarse(self, images: Mapping[str, NDArray[np.uint8]]) -> dict[str, Detection]:
        s = self.config.coarse_scale
        names = list(images)
        small: list[Any] = []
        for n in names:
            h, w = images[n].shape[:2]
            small.append(cv2.resize(images[n], (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA))
        shapes = {im.shape for im in small}
        runs = self._run(small) if len(shapes) == 1 else [self._run([im])[0] for im in small]
        out = {}
        for n, dets in zip(names, runs, strict=True):
            uv = np.array([[(u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5] for _, u, v, _ in dets]).reshape(-1, 2)
            out[n] = self._detection(n, dets, uv, self.config.sigma_coarse_px)
        return out

    def fine_windows(
        self, world_T_tcp: Mat4, world_T_comp: Mat4, module: str, port: str, with_groups: bool = False
    ) -> dict[str, list[tuple]]:
        """Top-left corners of each camera's fine windows, one per keypoint group of the focus module
        (``focus_groups``) whose predicted pixels fall in the image. ``with_groups``: each window is
        ``(x0, y0, types)``, the group's type ids, which :meth:`fine` takes from that window only."""
        cat = catalog()
        size = self.config.fine_crop
        out: dict[str, list[tuple]] = {}
        n_both = self.config.both_ports_updates
        both = self.config.both_ports and (n_both is None or self.fine_updates < n_both)
        groups = focus_groups(module, port) if both else [focus_type_ids(module, port)]
        pts = [
            np.array([world_T_comp[:3, :3] @ cat[t].model[0] + world_T_comp[:3, 3] for t in tids])
            for tids in groups
        ]
        ends = np.cumsum([len(p) for p in pts])
        types = [frozenset(int(t) for t in tids) for tids in groups]
        # one projection per camera for every group's points, not one per group and camera
        uv_all = {
            n: np.split(project_world(cam, inv(world_T_tcp @ cam.tool_T_cam), np.concatenate(pts)), ends[:-1])
            for n, cam in self.cameras.items()
        }
        for g in range(len(groups)):
            for n, cam in self.cameras.items():
                uv = uv_all[n][g]
                ok = np.all(np.isfinite(uv), axis=1)
                ok &= (
                    (uv[:, 0] > 0) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height - 1)
                )
                if ok.sum() < 2:
                    continue
                c = uv[ok].mean(0)
                x0 = min(max(round(c[0] - size / 2), 0), cam.width - size)
                y0 = min(max(round(c[1] - size / 2), 0), cam.height - size)
                out.setdefault(n, []).append((x0, y0, types[g]) if with_groups else (x0, y0))
        return out

    def fine(
        self, images: Mapping[str, NDArray[np.uint8]], windows: Mapping[str, list[tuple]]
    ) -> dict[str, Detection]:
        """Keypoints in the windows (``(x0, y0)`` or ``(x0, y0, types)`` per window, ``fine_windows``): a
        type some window of the camera owns comes from that window only; then the bias correction."""
        c = self.config
        size = c.fine_crop
        jobs = [(n, w) for n in images if n in windows for w in windows[n]]
        out = {n: Detection.empty(n) for n in images}
        if not jobs:
            return out
        crops = [images[n][w[1] : w[1] + size, w[0] : w[0] + size] for n, w in jobs]
        owned: dict[str, set[int]] = {}
        for n, w in jobs:
            owned.setdefault(n, set()).update(w[2] if len(w) > 2 else ())
        per_cam: dict[str, tuple[list, list]] = {}
        for (n, w), dets in zip(jobs, self._run(crops, c.fine_refine, parallel=c.split_windows), strict=True):
            x0, y0 = w[0], w[1]
            mine = w[2] if len(w) > 2 else frozenset()
            dets = [dt for dt in dets if dt[0] in mine or dt[0] not in owned[n]]
            d, uv = per_cam.setdefault(n, ([], []))
            d.extend(dets)
            uv.extend([u + x0, v + y0] for _, u, v, _ in dets)
        for n, (dets, uv) in per_cam.items():
            det = self._detection(n, dets, np.array(uv, float).reshape(-1, 2), c.sigma_fine_px)
            if self.bias is not None and len(det):
                off, rms = self.bias.offsets(n, det.names)
                sigma = det.sigma_px
                if c.sigma_fine_table_scale is not None:
                    s = np.maximum(c.sigma_fine_table_scale * rms, c.sigma_fine_min_px)
                    sigma = np.where(np.isfinite(s), s, c.sigma_fine_px)
                det = Detection(n, det.names, det.uv - off, det.confidence, sigma)
            out[n] = det
        return out

    # --- the Detector protocol ------------------------------------------------------------------
    def detect(
        self, images: Mapping[str, NDArray[np.uint8]], world_T_tcp: Mat4, prior: TrackResult | None
    ) -> dict[str, Detection]:
        if self.focus is not None and prior is not None and prior.ok and self.focus[0] in prior.components:
            module, port = self.focus
            windows = self.fine_windows(
                world_T_tcp, prior.components[module].world_T_component, module, port, with_groups=True
            )
            if windows:
                self.fine_updates += 1
                return self.fine(images, windows)
        return self.coarse(images)


__all__ = [
    "BIAS_FILE",
    "FineBias",
    "LearnedConfig",
    "LearnedDetector",
    "detector_engine",
    "detector_precision",
    "export_weights",
    "focus_groups",
    "focus_type_ids",
    "load_fine_bias",
    "load_net",
    "weights_sha256",
]
